"""The digital loop as a rig has it: computation delay, sensor dynamics, the drive's limit.

A 1 kHz controller samples the force at t_k and applies the voltage it computes from that
sample ``delay_periods`` control periods later (computation and output); the voltage is
held (zero-order hold) until the next one is applied. The force sensor and the
accelerometer the feed-forward reads are first-order lags,

    T_f F_m' = F - F_m,        T_a a_m' = a - a_m          (a time constant of 0: ideal),

and the drive clips the voltage at ``voltage_limit_v`` (the controller knows the limit:
its integrator holds what was applied, anti-windup).

The sensor lags are two more states of the plant, so every plant step stays an exact
zero-order-hold step; a delay is a shift of the held voltage, and a fractional delay
switches the held voltage inside the period (splitting the plant step it falls in into two
exact steps). The simulator's kernel (``rig.kernel``) and the margins (``rig.margins``) both take
their matrices from :func:`rig.linear.loop_state_space`, so the two can never disagree about
the loop.
"""

import dataclasses
import math
from dataclasses import dataclass

from lowg.core.fields import param, validate

__all__ = ["LoopParams"]


@dataclass(frozen=True)
class LoopParams:
    """The [loop] table: what lies between the controller's arithmetic and the plant."""

    delay_periods: float = param(1.0, lo=0.0, hi=10.0, unit="control periods")
    force_sensor_lag_s: float = param(0.001, lo=0.0, hi=0.1, unit="s")
    accel_sensor_lag_s: float = param(0.001, lo=0.0, hi=0.1, unit="s")
    voltage_limit_v: float = param(72.0, lo=0.0, lo_open=True, hi=math.inf, unit="V")

    def __post_init__(self) -> None:
        validate(self, "loop")

    @classmethod
    def ideal(cls) -> "LoopParams":
        """The paper's loop: no delay, ideal sensors, no voltage limit."""
        return cls(0.0, 0.0, 0.0, math.inf)

    @property
    def is_ideal(self) -> bool:
        return self == LoopParams.ideal()

    def replace(self, **changes) -> "LoopParams":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def delay_steps(self, substeps: int) -> tuple[int, int, float]:
        """(whole periods n, plant step s, fraction f) of the delay: period k's voltage is
        applied from the fraction f of plant step s of period k + n on."""
        steps = self.delay_periods * substeps
        whole = round(steps) if abs(steps - round(steps)) < 1e-9 else math.floor(steps)
        n, s = divmod(whole, substeps)
        return n, s, max(0.0, steps - whole)

    def describe(self) -> str:
        """One line: delay, sensor lags, drive limit."""
        if self.is_ideal:
            return "ideal loop (no delay, ideal sensors, no voltage limit)"
        return (f"delay {self.delay_periods:g} periods, force sensor lag "
                f"{self.force_sensor_lag_s * 1e3:g} ms, accelerometer lag "
                f"{self.accel_sensor_lag_s * 1e3:g} ms, drive limit {self.voltage_limit_v:g} V")
