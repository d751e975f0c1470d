"""The loop's delay, from the computed voltage and the armature current.

A recording that logs what the controller computed (``/rig/controller`` ``u_v``) shows the
delay through the armature, L i' = U - R i - K_e w: with the delay d = n + f periods, the
drive holds u(k - n - 1) for the first f T of period k and u(k - n) for the rest, so,
exactly for the electrical part (w taken as its period mean, Delta theta / T),

    R (i(k+1) - a i(k)) + (1 - a) K_e Delta theta / T - (1 - a) u(k - n - 1)
        = (1 - g) (u(k - n) - u(k - n - 1)),        a = e^{-R T/L},  g = e^{-R (1 - f) T/L}.

For each whole n the slope 1 - g is fitted (least squares, block standard errors); the n
that fits best, and f = 1 + (L/(R T)) ln g from its slope, give the delay with a 95 %
interval. R, L, K_e are the configured motor's. The applied voltage the drive logs
(``/rig/motor`` ``voltage_v``, at the sample instant) is not needed; it is u(k - ceil d).
"""

import math
from dataclasses import dataclass

import numpy as np

from lowg.core.fields import param, validate
from lowg.recording import Recording
from lowg.rig import MotorParams
from lowg.rig.parameters import PARAMETER

from .result import Estimate
from .signals import fit_linear

__all__ = ["DelaySettings", "fit_delay"]

NAME = "loop.delay_periods"


@dataclass(frozen=True)
class DelaySettings:
    """The [identify.delay] table."""

    max_periods: int = param(lo=0, hi=10)  # whole delays tried: 0..max_periods
    block_s: float = param(lo=0.0, lo_open=True, hi=100.0, unit="s")
    max_half_width_periods: float = param(lo=0.0, lo_open=True, hi=10.0, unit="periods")

    def __post_init__(self) -> None:
        validate(self, "identify.delay")


def _columns(rec: Recording, motor: MotorParams, n: int):
    """(z, x) of one recording for a whole delay n, on the samples where both exist."""
    d = rec.data
    ts = rec.sample_time_s
    u = d["controller_voltage_v"].to_numpy()
    i = d["current_a"].to_numpy()
    th = d["drum_angle_rad"].to_numpy()
    r, ind, ke = motor.resistance_ohm, motor.inductance_h, motor.back_emf_v_s_per_rad
    a = math.exp(-r * ts / ind)
    k = np.arange(n + 1, len(u) - 1)
    z = (r * (i[k + 1] - a * i[k]) + (1 - a) * ke * (th[k + 1] - th[k]) / ts
         - (1 - a) * u[k - n - 1])
    return z, (u[k - n] - u[k - n - 1])[:, None], a


def fit_delay(recs: list[Recording], motor: MotorParams, configured_periods: float,
              s: DelaySettings) -> dict[str, Estimate]:
    """The delay in control periods with its 95 % interval, or, where no recording logs
    the computed voltage or the voltage barely moves, the configured delay, kept."""
    usable = [r for r in recs if "controller_voltage_v" in r.data
              and np.isfinite(r.data["controller_voltage_v"].to_numpy()).all()]
    sources = tuple(sorted(r.path.name for r in usable))

    def kept(why: str) -> dict[str, Estimate]:
        return {NAME: Estimate(configured_periods, None, PARAMETER[NAME].unit, False, sources,
                               f"not identified ({why}); configured value kept")}

    if not usable:
        return kept("no recording logs the computed voltage, /rig/controller u_v")
    ts = usable[0].sample_time_s
    block = max(1, round(s.block_s / ts))
    best = None
    for n in range(s.max_periods + 1):
        parts = [_columns(r, motor, n) for r in usable]
        z = np.concatenate([p[0] for p in parts])
        x = np.vstack([p[1] for p in parts])
        if len(z) < 10 * block or not np.any(x):
            return kept("too few samples with a changing voltage")
        fit = fit_linear(x, z, block=block)
        rss = float(np.sum(fit.residual**2))
        if best is None or rss < best[0]:
            best = (rss, n, fit, parts[0][2])
    _, n, fit, a = best
    ratio = motor.inductance_h / (motor.resistance_ohm * ts)

    def periods(slope: float) -> float:
        g = min(max(1.0 - slope, a), 1.0)  # f in [0, 1]
        return n + 1.0 + ratio * math.log(g)

    slope, half = float(fit.coef[0]), float(fit.half_width[0])
    value = periods(slope)
    lo, hi = sorted((periods(slope + half), periods(slope - half)))
    if hi - lo > 2 * s.max_half_width_periods:
        return kept(f"the voltage moves too little: the interval [{lo:.2f}, {hi:.2f}] "
                    "periods is too wide")
    return {NAME: Estimate(value, (lo, hi), PARAMETER[NAME].unit, True, sources)}
