"""The stress set: the plants a table must also hold on, beside the nominal one.

What a rig's table cannot know exactly, one case each (the others at their nominal value):

- ``delay+N``: the loop delay ``extra_delay_periods`` longer (a slower computation);
- ``sensor_lags_xK``: both sensor lags ``sensor_lag_factor`` times longer;
- ``friction-`` / ``friction+``: every friction term scaled by 1 -/+ the spread;
- ``damping-`` / ``damping+``: the buffer damping scaled by 1 -/+ the spread;
- ``ideal_loop``: no delay and ideal sensors (the paper's loop, which a table must hold on
  too: a shorter delay is not always safer for a sampled loop);

the spread being ``friction_spread`` (``damping_spread``), or the identified 95 % interval's
relative half width where that is wider. The load halfway to the next row of a schedule
(the interpolated controller) is the tuner's and the validation's business: they know the
rows (``halfway_masses``). One definition, used by the tuner's objective and by the
validation alike.
"""

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from lowg.core.fields import param, validate

from .parameters import PARAMETERS, with_fields
from .params import RigParams

__all__ = ["StressCase", "StressSettings", "halfway_masses", "stress_cases"]


@dataclass(frozen=True)
class StressSettings:
    """The [stress] table."""

    extra_delay_periods: float = param(1.0, lo=0.0, hi=10.0, unit="control periods")
    sensor_lag_factor: float = param(2.0, lo=1.0, hi=100.0)
    friction_spread: float = param(0.3, lo=0.0, hi=0.95)
    damping_spread: float = param(0.3, lo=0.0, hi=0.95)
    ideal_loop: bool = True

    def __post_init__(self) -> None:
        validate(self, "stress")


@dataclass(frozen=True)
class StressCase:
    """One plant of the stress set, named for reports."""

    name: str
    plant: RigParams


def _scaled(plant: RigParams, spread: str, factor: float) -> RigParams:
    """The plant with every parameter of one spread (rig.parameters) scaled by ``factor``."""
    return with_fields(plant, {p.plant_field: p.of(plant) * factor for p in PARAMETERS
                               if p.spread == spread})


def stress_cases(plant: RigParams, s: StressSettings,
                 relative_ci: Mapping[str, float] | None = None) -> list[StressCase]:
    """The nominal plant, then each stressed one. ``relative_ci``: the identified intervals'
    relative half widths by group (``"friction"``, ``"damping"``), widening the spreads."""
    ci = relative_ci or {}
    fs = min(0.95, max(s.friction_spread, ci.get("friction", 0.0)))
    ds = min(0.95, max(s.damping_spread, ci.get("damping", 0.0)))
    loop = plant.loop
    cases = [StressCase("nominal", plant)]
    if s.extra_delay_periods > 0:
        cases.append(StressCase(f"delay+{s.extra_delay_periods:g}", plant.replace(
            loop=loop.replace(delay_periods=loop.delay_periods + s.extra_delay_periods))))
    if s.sensor_lag_factor != 1.0 and (loop.force_sensor_lag_s or loop.accel_sensor_lag_s):
        k = s.sensor_lag_factor
        cases.append(StressCase(f"sensor_lags_x{k:g}", plant.replace(loop=loop.replace(
            force_sensor_lag_s=min(0.1, loop.force_sensor_lag_s * k),
            accel_sensor_lag_s=min(0.1, loop.accel_sensor_lag_s * k)))))
    for sign, name in ((-1.0, "-"), (1.0, "+")):
        for spread, size in (("friction", fs), ("damping", ds)):
            if size > 0:
                cases.append(StressCase(f"{spread}{name}",
                                        _scaled(plant, spread, 1.0 + sign * size)))
    if s.ideal_loop and not (loop.delay_periods == 0 and loop.force_sensor_lag_s == 0
                             and loop.accel_sensor_lag_s == 0):
        cases.append(StressCase("ideal_loop", plant.replace(loop=loop.replace(
            delay_periods=0.0, force_sensor_lag_s=0.0, accel_sensor_lag_s=0.0))))
    return cases


def halfway_masses(masses_kg: Sequence[float], i: int) -> list[float]:
    """The loads halfway from row i to its neighbours, kg."""
    m = np.asarray(masses_kg, dtype=float)
    return [float((m[i] + m[j]) / 2) for j in (i - 1, i + 1) if 0 <= j < len(m)]
