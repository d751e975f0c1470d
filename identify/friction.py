"""Drum friction from the torque balance of the recordings where the drum turns.

    y = K_T i - J w' - r F = tau_friction(w) - tau_ripple

with F the measured tension, w and w' from the encoder angle by zero-lag (Savitzky-Golay)
derivatives. Where the drum slides (|w| above ``min_speed``, away from reversals),
``tau_friction = (c_pos + s_pos g(w)) [w > 0] - (c_neg + s_neg g(w)) [w < 0] + B w`` with
``g(w) = exp(-(w/w_s)^2)`` (the Stribeck terms only where the data slides below 2 w_s;
w_s is the configured velocity) is fitted by Huber-reweighted least squares with
non-negative coefficients, jointly with the ripple's harmonics; the ripple is what is
left, and its correlation is allowed for in the intervals (block standard errors).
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


def _terms(omega: np.ndarray, prior: FrictionParams, s: FrictionSettings) -> list[tuple]:
    """The friction model's terms: (key, unit, regressor, identifiable, configured, why)."""
    pos, neg = omega > 0, omega < 0
    have_pos, have_neg = pos.sum() >= s.min_samples, neg.sum() >= s.min_samples
    spread = max(np.std(omega[pos]) if have_pos else 0.0, np.std(omega[neg]) if have_neg else 0.0)
    ws = prior.stribeck_velocity_rad_s
    bump = np.exp(-(omega / ws) ** 2)
    slow = np.abs(omega) < 2 * ws  # sliding samples where the Stribeck term shows
    return [
        ("friction.coulomb_pos_nm", "N m", pos * 1.0, have_pos, prior.coulomb_pos_nm,
         "too few sliding samples winding"),
        ("friction.coulomb_neg_nm", "N m", -1.0 * neg, have_neg, prior.coulomb_neg_nm,
         "too few sliding samples unwinding"),
        ("friction.viscous_nm_s_per_rad", "N m s/rad", omega,
         (have_pos or have_neg) and spread >= s.min_speed_spread_rad_s,
         prior.viscous_nm_s_per_rad, "too little speed range"),
        ("friction.stribeck_pos_nm", "N m", pos * bump, (pos & slow).sum() >= s.min_samples,
         prior.stribeck_pos_nm, f"too few sliding samples winding below {2 * ws:g} rad/s"),
        ("friction.stribeck_neg_nm", "N m", -1.0 * neg * bump, (neg & slow).sum() >= s.min_samples,
         prior.stribeck_neg_nm, f"too few sliding samples unwinding below {2 * ws:g} rad/s"),
    ]


def fit_friction(data: list[FrictionData], prior: FrictionParams, s: FrictionSettings,
                 max_order: int) -> tuple[dict[str, Estimate], HarmonicFit | None]:
    """Coulomb per direction, viscous and (where slow sliding shows it) Stribeck friction
    with 95 % intervals, fitted jointly with the ripple's harmonics of orders
    1..max_order (which would bias a friction-only fit). The Stribeck velocity is the
    configured one.

    A term the data cannot determine (too few sliding samples in a direction, too little
    speed range for the viscous term, no slow sliding for Stribeck) keeps its configured
    value, marked so, and that value is taken off the torque before the fit.
    """
    omega, y, angle = (_stacked(data, n) for n in ("omega_rad_s", "y_nm", "angle_rad"))
    sources = tuple(sorted({d.source for d in data if d.segments}))
    ts = data[0].sample_time_s if data else 1e-3
    terms = _terms(omega, prior, s)
    fitted = [t for t in terms if t[3]]
    target = y - sum((t[4] * t[2] for t in terms if not t[3]), np.zeros_like(y))
    out: dict[str, Estimate] = {}
    harmonics = None
    if fitted:
        # Harmonics are fitted where the sliding samples span two drum revolutions or more:
        # over a shorter stretch of angle, sines of different orders are nearly dependent
        # (and the low ones look like the Coulomb terms).
        span = float(np.ptp(angle)) if len(angle) else 0.0
        orders = np.arange(1, max_order + 1) if span >= 4 * np.pi else np.arange(0)
        waves = [f(k * angle) for k in orders for f in (np.sin, np.cos)]
        x = np.column_stack([t[2] for t in fitted] + waves)
        p = len(fitted)
        lower = np.concatenate([np.zeros(p), np.full(len(waves), -np.inf)])
        fit = fit_linear(x, target, block=max(1, round(s.block_s / ts)), huber=s.huber_nm,
                         lower=lower)
        for t, v, h in zip(fitted, fit.coef[:p], fit.half_width[:p], strict=True):
            out[t[0]] = Estimate(float(v), (float(v - h), float(v + h)), t[1], True, sources)
        harmonics = HarmonicFit(orders, fit.coef[p:], fit.cov[p:, p:], target - x @ fit.coef,
                                angle)
    for key, unit, _, ok, configured, why in terms:
        if not ok:
            out[key] = Estimate(configured, None, unit, False, sources,
                                f"not identified ({why}); configured value kept")
    return {t[0]: out[t[0]] for t in terms}, harmonics


def friction_torque(omega: np.ndarray, est: dict[str, Estimate],
                    stribeck_velocity_rad_s: float) -> np.ndarray:
    """The fitted sliding friction torque at speeds omega, N m."""
    bump = np.exp(-(omega / stribeck_velocity_rad_s) ** 2)
    return ((est["friction.coulomb_pos_nm"].value + est["friction.stribeck_pos_nm"].value * bump)
            * (omega > 0)
            - (est["friction.coulomb_neg_nm"].value + est["friction.stribeck_neg_nm"].value * bump)
            * (omega < 0)
            + est["friction.viscous_nm_s_per_rad"].value * omega)
