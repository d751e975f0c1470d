"""Rig parameters: the paper's Tables 1 and 2, friction, ripple, and the per-load plant.

Everything is SI. The buffer constants follow section 3.1 of Cao et al. (2023):

    K2  = k2 (1 - l_2 / |of - oe|)                       balance-spring equivalent stiffness
    T_p = (K1 l_b l_c - K2 l_f l_e) / l_a = m g          sets K1 for the load (spring seat)
    K_h = (K1 l_b l_cy + K2 l_f l_ey) / l_a              buffer stiffness, N/rad
    J_h = J_a / l_a,  eta_h = eta / l_a                  buffer inertia kg m, damping N s/rad
"""

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np

from lowg.core.errors import ConfigError, shown
from lowg.core.fields import param, validate
from lowg.core.ids import RIG_ID_RULE, is_rig_id

from .loop import LoopParams
from .parameters import LOAD_CURVE_NAMES, PARAMETER, with_fields

__all__ = [
    "BufferGeometry",
    "BufferOverride",
    "FrictionParams",
    "Harmonic",
    "LoadCurve",
    "MotorParams",
    "RigConfig",
    "RigParams",
    "RippleParams",
]


@dataclass(frozen=True)
class BufferGeometry:
    """Table 1: the swing-rod buffer mechanism (lengths in m)."""

    rod_length_m: float = param(lo=0.0, lo_open=True, hi=10.0, unit="m")  # l_a
    ob_length_m: float = param(lo=0.0, lo_open=True, hi=10.0, unit="m")  # l_b
    c_x_m: float = param(lo=0.0, lo_open=True, hi=10.0, unit="m")  # l_c
    c_y_m: float = param(lo=0.0, hi=10.0, unit="m")  # l_cy
    e_x_m: float = param(lo=0.0, hi=10.0, unit="m")  # l_e
    e_y_m: float = param(lo=0.0, hi=10.0, unit="m")  # l_ey
    f_length_m: float = param(lo=0.0, hi=10.0, unit="m")  # l_f
    rod_inertia_kg_m2: float = param(lo=0.0, lo_open=True, hi=100.0, unit="kg m^2")  # J_a
    rod_damping_n_m_s_per_rad: float = param(lo=0.0, hi=1e4, unit="N m s/rad")  # eta
    tension_spring_n_per_m: float = param(lo=0.0, lo_open=True, hi=1e7, unit="N/m")  # k1
    balance_spring_n_per_m: float = param(lo=0.0, hi=1e7, unit="N/m")  # k2
    balance_spring_free_length_m: float = param(lo=0.0, hi=10.0, unit="m")  # l_2
    balance_spring_span_m: float = param(lo=0.0, lo_open=True, hi=10.0, unit="m")  # |of - oe|

    def __post_init__(self) -> None:
        validate(self, "buffer")

    @property
    def balance_stiffness_n_per_m(self) -> float:
        """K2 = k2 (1 - l_2/|of - oe|), N/m."""
        return self.balance_spring_n_per_m * (
            1.0 - self.balance_spring_free_length_m / self.balance_spring_span_m
        )

    def tension_stiffness_n_per_m(self, preload_n: float) -> float:
        """K1 that makes T_p = preload_n at theta = 0, N/m."""
        k2 = self.balance_stiffness_n_per_m
        return (preload_n * self.rod_length_m + k2 * self.f_length_m * self.e_x_m) / (
            self.ob_length_m * self.c_x_m
        )

    def stiffness_n_per_rad(self, preload_n: float) -> float:
        """K_h = (K1 l_b l_cy + K2 l_f l_ey)/l_a at the preload that holds the load, N/rad."""
        k1 = self.tension_stiffness_n_per_m(preload_n)
        k2 = self.balance_stiffness_n_per_m
        return (k1 * self.ob_length_m * self.c_y_m + k2 * self.f_length_m * self.e_y_m) / (
            self.rod_length_m
        )

    @property
    def stiffness_slope_n_per_rad_per_n(self) -> float:
        """dK_h/dT_p = l_cy/l_c: how K_h moves with the preload (and so with the load)."""
        return self.c_y_m / self.c_x_m

    @property
    def inertia_kg_m(self) -> float:
        """J_h = J_a/l_a, kg m (N per rad/s^2)."""
        return self.rod_inertia_kg_m2 / self.rod_length_m

    @property
    def damping_n_s_per_rad(self) -> float:
        """eta_h = eta/l_a, N s/rad."""
        return self.rod_damping_n_m_s_per_rad / self.rod_length_m


@dataclass(frozen=True)
class BufferOverride:
    """Buffer constants measured on the rig, replacing the ones derived from Table 1.

    The stiffness is measured at one load; it is carried to other loads by the spring
    model, K_h(m) = K_h(m0) + g (l_cy/l_c) (m - m0): only K1 changes with the load.
    """

    inertia_kg_m: float | None = param(None, lo=0.0, lo_open=True, hi=100.0, unit="kg m")
    damping_n_s_per_rad: float | None = param(None, lo=0.0, hi=1e5, unit="N s/rad")
    stiffness_n_per_rad: float | None = param(None, lo=0.0, lo_open=True, hi=1e6, unit="N/rad")
    stiffness_load_mass_kg: float | None = param(None, lo=0.0, lo_open=True, hi=1000.0, unit="kg")

    def __post_init__(self) -> None:
        validate(self, "buffer.override")
        if (self.stiffness_n_per_rad is None) != (self.stiffness_load_mass_kg is None):
            raise ConfigError(
                "[buffer.override] stiffness_n_per_rad and stiffness_load_mass_kg go together"
            )


@dataclass(frozen=True)
class LoadCurve:
    """An identified parameter over the load (names as in lowg-identified/2): piecewise
    linear through its knots (kg); outside them the end knot's value, carried by
    ``outside_slope_per_kg`` (0: held; the buffer stiffness: the spring model's slope),
    and held where carrying it would reach zero."""

    name: str
    knots_kg: tuple[float, ...] = param(lo=0.0, lo_open=True, hi=1000.0, unit="kg")
    values: tuple[float, ...] = param(lo=0.0, hi=1e6)
    outside_slope_per_kg: float = param(0.0, lo=0.0, hi=1e6)

    def __post_init__(self) -> None:
        validate(self, f"load_curves.{self.name}")
        if self.name not in LOAD_CURVE_NAMES:
            raise ConfigError(f"[load_curves] {self.name!r} is not one of "
                              f"{', '.join(LOAD_CURVE_NAMES)}")
        k = self.knots_kg
        if not k or len(self.values) != len(k) or any(a >= b for a, b in itertools.pairwise(k)):
            raise ConfigError(f"[load_curves.{self.name}] knots_kg {list(k)} and values "
                              f"{list(self.values)}: one value per knot, knots increasing")

    def at(self, mass_kg: float) -> float:
        """The value at a load."""
        inside = float(np.interp(mass_kg, self.knots_kg, self.values))
        end = min(max(mass_kg, self.knots_kg[0]), self.knots_kg[-1])
        carried = inside + self.outside_slope_per_kg * (mass_kg - end)
        return carried if carried > 0 else inside

    def describe(self, mass_kg: float) -> str:
        """Where the value at a load comes from, in words."""
        k = self.knots_kg
        if mass_kg in k:
            return f"at {mass_kg:g} kg, a load seen"
        if k[0] < mass_kg < k[-1]:
            i = int(np.searchsorted(k, mass_kg))
            return f"between {k[i - 1]:g} and {k[i]:g} kg, loads seen"
        end = k[0] if mass_kg < k[0] else k[-1]
        if self.outside_slope_per_kg and self.at(mass_kg) != self.at(end):
            return f"carried from {end:g} kg, the nearest load seen, by the spring model"
        return f"held at {end:g} kg, the nearest load seen"


@dataclass(frozen=True)
class MotorParams:
    """Table 2: torque motor and drum, reduction folded into J."""

    inertia_kg_m2: float = param(lo=0.0, lo_open=True, hi=100.0, unit="kg m^2")  # J
    inductance_h: float = param(lo=0.0, lo_open=True, hi=10.0, unit="H")  # L
    resistance_ohm: float = param(lo=0.0, lo_open=True, hi=1000.0, unit="ohm")  # R
    torque_constant_n_m_per_a: float = param(lo=0.0, lo_open=True, hi=1000.0, unit="N m/A")
    back_emf_v_s_per_rad: float = param(lo=0.0, lo_open=True, hi=1000.0, unit="V s/rad")
    drum_radius_m: float = param(lo=0.0, lo_open=True, hi=10.0, unit="m")  # r

    def __post_init__(self) -> None:
        validate(self, "motor")


@dataclass(frozen=True)
class FrictionParams:
    """Drum friction (section 3.4): Coulomb per direction, viscous, optional Stribeck.

    Sliding friction torque, opposing omega:
    ``coulomb_dir + stribeck_dir * exp(-(omega/stribeck_velocity)^2) + viscous * |omega|``;
    the drum sticks while the rest of its torque stays within coulomb_dir + stribeck_dir.
    Positive direction winds the sling (load rising).
    """

    coulomb_pos_nm: float = param(lo=0.0, hi=1000.0, unit="N m")
    coulomb_neg_nm: float = param(lo=0.0, hi=1000.0, unit="N m")
    viscous_nm_s_per_rad: float = param(lo=0.0, hi=1000.0, unit="N m s/rad")
    stribeck_pos_nm: float = param(0.0, lo=0.0, hi=1000.0, unit="N m")
    stribeck_neg_nm: float = param(0.0, lo=0.0, hi=1000.0, unit="N m")
    stribeck_velocity_rad_s: float = param(0.1, lo=0.0, lo_open=True, hi=100.0, unit="rad/s")

    def __post_init__(self) -> None:
        validate(self, "friction")

    @classmethod
    def none(cls) -> "FrictionParams":
        """No friction at all."""
        return cls(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Harmonic:
    """An angle-locked ripple harmonic: amplitude * sin(order * drum_angle + phase), N m."""

    order: int = param(lo=1, hi=1000)
    amplitude_nm: float = param(lo=0.0, hi=100.0, unit="N m")
    phase_rad: float = param(0.0, lo=-2 * math.pi, hi=2 * math.pi, unit="rad")

    def __post_init__(self) -> None:
        validate(self, "ripple.harmonics")


@dataclass(frozen=True)
class RippleParams:
    """Motor torque ripple (section 3.5): band-limited white noise plus harmonics.

    Band-limited noise in the usual convention: a held random value, new every
    ``sample_time_s``, with variance ``noise_power / sample_time_s``.
    """

    noise_power: float = param(lo=0.0, hi=1.0, unit="(N m)^2 s")
    sample_time_s: float = param(lo=0.0, lo_open=True, hi=1.0, unit="s")
    harmonics: tuple[Harmonic, ...] = ()

    def __post_init__(self) -> None:
        validate(self, "ripple")

    @property
    def std_nm(self) -> float:
        """Standard deviation of the held noise, N m."""
        return math.sqrt(self.noise_power / self.sample_time_s)

    @classmethod
    def none(cls) -> "RippleParams":
        """No ripple at all."""
        return cls(0.0, 0.005)


@dataclass(frozen=True)
class RigParams:
    """The plant for one load: everything the simulator and the linear model need."""

    mass_kg: float
    gravity_m_s2: float
    motor: MotorParams
    friction: FrictionParams
    ripple: RippleParams
    rod_length_m: float  # l_a
    buffer_inertia_kg_m: float  # J_h
    buffer_damping_n_s_per_rad: float  # eta_h
    buffer_stiffness_n_per_rad: float  # K_h
    k1_n_per_m: float
    k2_n_per_m: float
    loop: LoopParams  # delay, sensor lags and drive limit between the controller and the plant

    @property
    def weight_n(self) -> float:
        """m g, the tension that holds the load, N."""
        return self.mass_kg * self.gravity_m_s2

    @property
    def effective_inertia_kg_m2(self) -> float:
        """Drum inertia with the buffer's folded in: J + r^2 J_h / l_a, kg m^2."""
        r = self.motor.drum_radius_m
        return self.motor.inertia_kg_m2 + r * r * self.buffer_inertia_kg_m / self.rod_length_m

    def replace(self, **changes) -> "RigParams":
        """A copy with some fields changed (e.g. ``friction=FrictionParams.none()``)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class RigConfig:
    """The rig as configured: geometry, motor, friction and ripple for any load."""

    rig_id: str
    gravity_m_s2: float = param(lo=0.0, lo_open=True, hi=100.0, unit="m/s^2")
    mass_min_kg: float = param(lo=0.0, lo_open=True, hi=1000.0, unit="kg")
    mass_max_kg: float = param(lo=0.0, lo_open=True, hi=1000.0, unit="kg")
    buffer: BufferGeometry = None  # type: ignore[assignment]
    buffer_override: BufferOverride = BufferOverride()
    load_curves: tuple[LoadCurve, ...] = ()  # identified values that depend on the load
    motor: MotorParams = None  # type: ignore[assignment]
    friction: FrictionParams = None  # type: ignore[assignment]
    ripple: RippleParams = None  # type: ignore[assignment]
    loop: LoopParams = dataclasses.field(default_factory=LoopParams)

    def __post_init__(self) -> None:
        if not is_rig_id(self.rig_id):
            raise ConfigError(f"[rig] rig_id = {shown(self.rig_id)} cannot name a rig "
                              f"({RIG_ID_RULE})")
        validate(self, "rig")
        if self.mass_min_kg > self.mass_max_kg:
            raise ConfigError(
                f"[rig] mass_min_kg = {self.mass_min_kg} is above mass_max_kg = {self.mass_max_kg}"
            )
        for name in ("buffer", "motor", "friction", "ripple"):
            if getattr(self, name) is None:
                raise ConfigError(f"[{name}] missing table")

    @property
    def spring_slope_n_per_rad_per_kg(self) -> float:
        """dK_h/dm of the spring model, g l_cy/l_c: N/rad per kg of load."""
        return self.gravity_m_s2 * self.buffer.stiffness_slope_n_per_rad_per_n

    def with_identified(self, values: dict[str, float], harmonics: tuple = (),
                        load_curves: tuple[LoadCurve, ...] = ()) -> "RigConfig":
        """This rig with identified values (keys as in lowg-identified/2) put in: ``values``
        those that hold at every load (friction and ripple at the reference load, buffer
        inertia and damping), ``load_curves`` those that depend on it (the stiffness
        always: it holds at a load)."""
        held = [k for k in values if PARAMETER[k].config_field is None]
        if held:
            raise ConfigError(f"{held[0]} holds at a load: give it as a load curve")
        rig = with_fields(self, {PARAMETER[k].config_field: v for k, v in values.items()})
        if harmonics:
            rig = dataclasses.replace(rig, ripple=dataclasses.replace(rig.ripple, harmonics=tuple(
                Harmonic(int(h["order"]), h["amplitude_nm"], h["phase_rad"]) for h in harmonics)))
        return dataclasses.replace(rig, load_curves=tuple(load_curves))

    def at_mass(self, mass_kg: float) -> RigParams:
        """The plant holding a load of ``mass_kg`` (the spring seat set so T_p = m g), the
        load curves' values at that load."""
        if not self.mass_min_kg <= mass_kg <= self.mass_max_kg:
            raise ConfigError(
                f"{mass_kg=} is outside {self.mass_min_kg:g}..{self.mass_max_kg:g} kg"
            )
        geo, ov = self.buffer, self.buffer_override
        weight_n = mass_kg * self.gravity_m_s2
        curve = {c.name: c.at(mass_kg) for c in self.load_curves}
        if "buffer.stiffness_n_per_rad" in curve:
            stiffness = curve["buffer.stiffness_n_per_rad"]
        elif ov.stiffness_n_per_rad is None:
            stiffness = geo.stiffness_n_per_rad(weight_n)
        else:
            dm = mass_kg - ov.stiffness_load_mass_kg
            stiffness = ov.stiffness_n_per_rad + self.spring_slope_n_per_rad_per_kg * dm
            if stiffness <= 0.0:
                raise ConfigError(
                    f"[buffer.override] stiffness carried to {mass_kg:g} kg is "
                    f"{stiffness:.3g} N/rad"
                )
        plant = RigParams(
            mass_kg=mass_kg,
            gravity_m_s2=self.gravity_m_s2,
            motor=self.motor,
            friction=self.friction,
            ripple=self.ripple,
            rod_length_m=geo.rod_length_m,
            buffer_inertia_kg_m=ov.inertia_kg_m if ov.inertia_kg_m is not None
            else geo.inertia_kg_m,
            buffer_damping_n_s_per_rad=ov.damping_n_s_per_rad
            if ov.damping_n_s_per_rad is not None else geo.damping_n_s_per_rad,
            buffer_stiffness_n_per_rad=stiffness,
            k1_n_per_m=geo.tension_stiffness_n_per_m(weight_n),
            k2_n_per_m=geo.balance_stiffness_n_per_m,
            loop=self.loop,
        )
        return with_fields(plant, {PARAMETER[k].plant_field: v for k, v in curve.items()})
