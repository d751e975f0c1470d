"""The stress set: the plants a table must also hold on, beside the nominal one.

What a rig's table cannot know exactly, one case each (the others at their nominal value):

- ``delay+N``: the loop delay ``extra_delay_periods`` longer (a slower computation);
- ``sensor_lags_xK``: both sensor lags ``sensor_lag_factor`` times longer;
- ``friction-`` / ``friction+``: every friction term scaled by 1 -/+ the spread;
- ``damping-`` / ``damping+``: the buffer damping scaled by 1 -/+ the spread;
- ``ideal_loop``: no delay and ideal sensors (the paper's loop, which a table must hold on
  too: a shorter delay is not always safer for a sampled loop);
- for a controller that carries a model of the plant (a disturbance observer's family,
  ``model_error``), the model-error suite in place of the four cases of friction and
  damping alone: ``model_error_f±d±m±``, the eight sign patterns of the friction, the
  buffer damping and the rest of the identified model (the buffer's inertia and stiffness,
  ``model_spread``) off together, the observer's model left where it was identified;

the spread being ``friction_spread`` (``damping_spread``, ``model_spread``), or the
identified 95 % interval's relative half width where that is wider. The load halfway to
the next row of a schedule (the interpolated controller) is the tuner's and the
validation's business: they know the rows (``halfway_masses``). One definition, used by the
tuner's objective and by the validation alike.
"""

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from lowg.core.fields import param, validate

from .parameters import PARAMETERS, with_fields
from .params import RigParams

__all__ = ["MODEL_ERROR", "StressCase", "StressSettings", "halfway_masses", "stress_cases"]

MODEL_ERROR = "model_error_"  # the model-error suite's cases: this, then their signs


@dataclass(frozen=True)
class StressSettings:
    """The [stress] table."""

    extra_delay_periods: float = param(1.0, lo=0.0, hi=10.0, unit="control periods")
    sensor_lag_factor: float = param(2.0, lo=1.0, hi=100.0)
    friction_spread: float = param(0.3, lo=0.0, hi=0.95)
    damping_spread: float = param(0.3, lo=0.0, hi=0.95)
    model_spread: float = param(0.05, lo=0.0, hi=0.95)
    ideal_loop: bool = True

    def __post_init__(self) -> None:
        validate(self, "stress")


@dataclass(frozen=True)
class StressCase:
    """One plant of the stress set, named for reports."""

    name: str
    plant: RigParams


def _scaled(plant: RigParams, factors: Mapping[str, float]) -> RigParams:
    """The plant with every parameter of each spread group (rig.parameters) scaled by that
    group's factor."""
    return with_fields(plant, {p.plant_field: p.of(plant) * factors[p.spread]
                               for p in PARAMETERS if p.spread in factors})


def stress_cases(plant: RigParams, s: StressSettings,
                 relative_ci: Mapping[str, float] | None = None, *,
                 model_error: bool = False) -> list[StressCase]:
    """The nominal plant, then each stressed one (``model_error``: and the model-error
    suite). ``relative_ci``: the identified intervals' relative half widths by group
    (``"friction"``, ``"damping"``, ``"model"``), widening the spreads."""
    ci = relative_ci or {}
    fs, ds, ms = (min(0.95, max(spread, ci.get(group, 0.0))) for group, spread in (
        ("friction", s.friction_spread), ("damping", s.damping_spread),
        ("model", s.model_spread)))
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
            if size > 0 and not model_error:
                cases.append(StressCase(f"{spread}{name}",
                                        _scaled(plant, {spread: 1.0 + sign * size})))
    if s.ideal_loop and not (loop.delay_periods == 0 and loop.force_sensor_lag_s == 0
                             and loop.accel_sensor_lag_s == 0):
        cases.append(StressCase("ideal_loop", plant.replace(loop=loop.replace(
            delay_periods=0.0, force_sensor_lag_s=0.0, accel_sensor_lag_s=0.0))))
    if model_error:
        for signs in itertools.product((1.0, -1.0), repeat=3):
            name = "".join(f"{g}{'+' if k > 0 else '-'}" for g, k in zip("fdm", signs,
                                                                         strict=True))
            cases.append(StressCase(f"{MODEL_ERROR}{name}", _scaled(plant, {
                group: 1.0 + k * size for group, k, size in zip(
                    ("friction", "damping", "model"), signs, (fs, ds, ms), strict=True)})))
    return cases


def halfway_masses(masses_kg: Sequence[float], i: int) -> list[float]:
    """The loads halfway from row i to its neighbours, kg."""
    m = np.asarray(masses_kg, dtype=float)
    return [float((m[i] + m[j]) / 2) for j in (i - 1, i + 1) if 0 <= j < len(m)]
