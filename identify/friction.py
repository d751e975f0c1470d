"""Drum friction from the torque balance of the recordings where the drum turns.

    y = K_T i - J w' - r F = tau_friction(w) - tau_ripple

with F the measured tension, w and w' from the encoder angle by zero-lag (Savitzky-Golay)
derivatives. Where the drum slides (|w| above ``min_speed``, away from reversals),
``tau_friction = c_pos [w > 0] - c_neg [w < 0] + B w`` (+ the Stribeck term where the data
reaches low speeds) is fitted by Huber-reweighted least squares with non-negative
coefficients; the ripple is what is left, and its correlation is allowed for in the
intervals (block standard errors).
"""

from dataclasses import dataclass

import numpy as np

from rig import FrictionParams, MotorParams
from rig._fields import param, validate
from rig.recording import Recording

from .result import Estimate
from .signals import derivative, fit_linear, segments

__all__ = ["FrictionData", "FrictionSettings", "HarmonicFit", "fit_friction", "torque_balance"]


@dataclass(frozen=True)
class FrictionSettings:
    """How the friction fit selects and weighs samples (the [identify.friction] table)."""

    derivative_window_s: float = param(lo=0.003, hi=1.0, unit="s")
    min_speed_rad_s: float = param(lo=0.0, lo_open=True, hi=100.0, unit="rad/s")
    min_segment_s: float = param(lo=0.0, hi=100.0, unit="s")
    block_s: float = param(lo=0.0, lo_open=True, hi=100.0, unit="s")
    huber_nm: float = param(lo=0.0, lo_open=True, hi=1e3, unit="N m")
    min_samples: int = param(lo=1, hi=10**9)
    min_speed_spread_rad_s: float = param(lo=0.0, hi=100.0, unit="rad/s")

    def __post_init__(self) -> None:
        validate(self, "identify.friction")


@dataclass(frozen=True, eq=False)
class FrictionData:
    """The sliding samples of one recording: speed, angle, torque-balance residual."""

    source: str
    omega_rad_s: np.ndarray
    angle_rad: np.ndarray
    y_nm: np.ndarray
    segments: list[tuple[int, int]]
    sample_time_s: float


def torque_balance(rec: Recording, motor: MotorParams, s: FrictionSettings) -> FrictionData:
    """The torque balance y = K_T i - J w' - r F of a recording, on its sliding stretches."""
    d = rec.data
    ts = rec.sample_time_s
    angle = d["drum_angle_rad"].to_numpy()
    omega = derivative(angle, ts, 1, s.derivative_window_s)
    accel = derivative(angle, ts, 2, s.derivative_window_s)
    y = (motor.torque_constant_n_m_per_a * d["current_a"].to_numpy()
         - motor.inertia_kg_m2 * accel - motor.drum_radius_m * d["tension_n"].to_numpy())
    sliding = np.abs(omega) > s.min_speed_rad_s
    segs = segments(sliding, round(s.min_segment_s / ts))
    trim = round(s.derivative_window_s / ts)  # away from the filter's reach of a stop
    segs = [(a + trim, b - trim) for a, b in segs if b - a > 2 * trim + 1]
    return FrictionData(str(rec.path.name), omega, angle, y, segs, ts)


def _stacked(data: list[FrictionData], name: str) -> np.ndarray:
    return np.concatenate([getattr(d, name)[a:b] for d in data for a, b in d.segments] or [[]])


@dataclass(frozen=True, eq=False)
class HarmonicFit:
    """The angle-locked ripple fitted beside the friction: sin/cos coefficients per order
    (of the friction torque balance's residual, so of minus the ripple) and covariance."""

    orders: np.ndarray
    coef: np.ndarray  # [sin_1, cos_1, sin_2, ...]
    cov: np.ndarray
    residual: np.ndarray  # y minus friction minus harmonics, on the stacked samples
    angle_rad: np.ndarray  # the stacked drum angle

    def wave(self, i: int) -> np.ndarray:
        """Order i's fitted part of y on the stacked samples."""
        k = self.orders[i]
        return (self.coef[2 * i] * np.sin(k * self.angle_rad)
                + self.coef[2 * i + 1] * np.cos(k * self.angle_rad))


def fit_friction(data: list[FrictionData], prior: FrictionParams, s: FrictionSettings,
                 max_order: int) -> tuple[dict[str, Estimate], HarmonicFit | None]:
    """Coulomb per direction and viscous friction with 95 % intervals, fitted jointly with
    the ripple's harmonics of orders 1..max_order (which would bias a friction-only fit).

    A parameter the data cannot determine (too few sliding samples in a direction, too
    little speed range for the viscous term) keeps its configured value, marked so.
    """
    omega, y, angle = (_stacked(data, n) for n in ("omega_rad_s", "y_nm", "angle_rad"))
    sources = tuple(sorted({d.source for d in data if d.segments}))
    pos, neg = omega > 0, omega < 0
    ts = data[0].sample_time_s if data else 1e-3
    block = max(1, round(s.block_s / ts))
    have_pos, have_neg = pos.sum() >= s.min_samples, neg.sum() >= s.min_samples
    spread = max(np.std(omega[pos]) if have_pos else 0.0, np.std(omega[neg]) if have_neg else 0.0)
    have_visc = (have_pos or have_neg) and spread >= s.min_speed_spread_rad_s
    cols, names = [], []
    if have_pos:
        cols.append(pos.astype(float))
        names.append("coulomb_pos")
    if have_neg:
        cols.append(-neg.astype(float))
        names.append("coulomb_neg")
    target = y.copy()
    if have_visc:
        cols.append(omega)
        names.append("viscous")
    else:
        target = target - prior.viscous_nm_s_per_rad * omega
    configured = {"coulomb_pos": prior.coulomb_pos_nm, "coulomb_neg": prior.coulomb_neg_nm,
                  "viscous": prior.viscous_nm_s_per_rad}
    if not have_pos:
        target = target - configured["coulomb_pos"] * pos
    if not have_neg:
        target = target + configured["coulomb_neg"] * neg
    fitted: dict[str, tuple[float, float]] = {}
    harmonics = None
    if cols:
        # Harmonics are fitted where the sliding samples span two drum revolutions or more:
        # over a shorter stretch of angle, sines of different orders are nearly dependent
        # (and the low ones look like the Coulomb terms).
        span = float(np.ptp(angle)) if len(angle) else 0.0
        orders = np.arange(1, max_order + 1) if span >= 4 * np.pi else np.arange(0)
        waves = [f(k * angle) for k in orders for f in (np.sin, np.cos)]
        x = np.column_stack(cols + waves)
        lower = np.concatenate([np.zeros(len(cols)), np.full(len(waves), -np.inf)])
        fit = fit_linear(x, target, block=block, huber=s.huber_nm, lower=lower)
        p = len(cols)
        fitted = {n: (float(c), float(h)) for n, c, h in zip(names, fit.coef[:p],
                                                              fit.half_width[:p], strict=True)}
        harmonics = HarmonicFit(orders, fit.coef[p:], fit.cov[p:, p:],
                                target - x @ fit.coef, angle)
    units = {"coulomb_pos": "N m", "coulomb_neg": "N m", "viscous": "N m s/rad"}
    keys = {"coulomb_pos": "friction.coulomb_pos_nm", "coulomb_neg": "friction.coulomb_neg_nm",
            "viscous": "friction.viscous_nm_s_per_rad"}
    why = {"coulomb_pos": "too few sliding samples winding",
           "coulomb_neg": "too few sliding samples unwinding",
           "viscous": "too little speed range"}
    out = {}
    for name, key in keys.items():
        if name in fitted:
            v, h = fitted[name]
            out[key] = Estimate(v, (v - h, v + h), units[name], True, sources)
        else:
            out[key] = Estimate(configured[name], None, units[name], False, sources,
                                f"not identified ({why[name]}); configured value kept")
    return out, harmonics


def friction_torque(omega: np.ndarray, est: dict[str, Estimate]) -> np.ndarray:
    """The fitted sliding friction torque at speeds omega, N m."""
    return (est["friction.coulomb_pos_nm"].value * (omega > 0)
            - est["friction.coulomb_neg_nm"].value * (omega < 0)
            + est["friction.viscous_nm_s_per_rad"].value * omega)
