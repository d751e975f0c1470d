"""The identified parameters, each written once: its name (the key of identified.json and
of the config, ``table.key``), unit, where its value sits in the plant of one load and in
the configured rig, whether it may depend on the load, whether a rig may have it at zero,
and which of the stress set's spreads scales it.

Read by identification (the order of its results, each fit's units), the result document
(what a rig may have, what may be a load curve), the configured rig and the plant of a
load (:meth:`rig.params.RigConfig.with_identified`, :meth:`~rig.params.RigConfig.at_mass`),
the stress set (:mod:`rig.stress`), the simulated experiments' truth, the drift review and
the report's table of each row's plant. Adding an identified parameter is an entry here
and the fit that produces it (docs/architecture.md shows such a change)."""

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from operator import attrgetter

__all__ = ["LOAD_CURVE_NAMES", "PARAMETER", "PARAMETERS", "Parameter", "with_fields"]


@dataclass(frozen=True)
class Parameter:
    """One identified parameter.

    ``plant_field``: its attribute path in :class:`rig.params.RigParams` (the plant of one
    load); ``config_field``: in :class:`rig.params.RigConfig`, where a value that holds at
    every load goes (None: it holds at one load only and goes in as a load curve);
    ``load_curve``: it may be fitted over the day's loads; ``zero_allowed``: a rig may have
    it at zero (else it is positive); ``spread``: the stress set's spread that scales it
    (``"friction"``, ``"damping"``, ``"model"``: ``[stress] friction_spread``...) and that
    its 95 % interval widens; ``model``: a parameter of the rig's model (False: a measurement
    derived from one, reported but not put into the plant nor watched for drift);
    ``drift_scale``: the least scale a night's change is measured against, in its unit,
    where the value itself may be near zero (the delay: one period)."""

    name: str
    unit: str
    plant_field: str
    config_field: str | None
    load_curve: bool = False
    zero_allowed: bool = False
    spread: str | None = None
    model: bool = True
    drift_scale: float = 0.0

    def of(self, plant) -> float:
        """Its value in a plant of one load (a RigParams), in its unit."""
        return attrgetter(self.plant_field)(plant)


def _friction(key: str, unit: str) -> Parameter:
    name = f"friction.{key}"
    return Parameter(name, unit, name, name, load_curve=True, spread="friction")


PARAMETERS = (
    _friction("coulomb_pos_nm", "N m"),
    _friction("coulomb_neg_nm", "N m"),
    _friction("viscous_nm_s_per_rad", "N m s/rad"),
    _friction("stribeck_pos_nm", "N m"),
    _friction("stribeck_neg_nm", "N m"),
    Parameter("ripple.noise_power", "(N m)^2 s", "ripple.noise_power", "ripple.noise_power",
              load_curve=True),
    Parameter("ripple.std_nm", "N m", "ripple.std_nm", None, model=False),
    Parameter("buffer.inertia_kg_m", "kg m", "buffer_inertia_kg_m",
              "buffer_override.inertia_kg_m", spread="model"),
    Parameter("buffer.damping_n_s_per_rad", "N s/rad", "buffer_damping_n_s_per_rad",
              "buffer_override.damping_n_s_per_rad", spread="damping"),
    Parameter("buffer.stiffness_n_per_rad", "N/rad", "buffer_stiffness_n_per_rad", None,
              load_curve=True, spread="model"),
    Parameter("loop.delay_periods", "control periods", "loop.delay_periods",
              "loop.delay_periods", zero_allowed=True, drift_scale=1.0),
    Parameter("loop.force_sensor_lag_s", "s", "loop.force_sensor_lag_s",
              "loop.force_sensor_lag_s", zero_allowed=True, drift_scale=1e-3),
    Parameter("loop.accel_sensor_lag_s", "s", "loop.accel_sensor_lag_s",
              "loop.accel_sensor_lag_s", zero_allowed=True, drift_scale=1e-3),
)
PARAMETER = {p.name: p for p in PARAMETERS}
LOAD_CURVE_NAMES = tuple(p.name for p in PARAMETERS if p.load_curve)


def with_fields(obj, values: Mapping[str, float]):
    """A copy of the (nested, frozen) dataclass ``obj`` with the fields at the attribute
    paths of ``values`` set (``{"friction.coulomb_pos_nm": 2.0}``); each inner object
    rebuilt once, so that its checks run once."""
    inner: dict[str, dict[str, float]] = {}
    top = {}
    for path, value in values.items():
        head, _, rest = path.partition(".")
        if rest:
            inner.setdefault(head, {})[rest] = value
        else:
            top[head] = value
    top |= {head: with_fields(getattr(obj, head), v) for head, v in inner.items()}
    return dataclasses.replace(obj, **top) if top else obj
