"""Drum friction from the torque balance of the recordings where the drum turns.

    y = K_T i - J w' - r F = tau_friction(w) - tau_ripple

with F the measured tension, w and w' from the encoder angle by zero-lag (Savitzky-Golay)
derivatives. Where the drum slides (|w| above ``min_speed``, away from reversals),
``tau_friction = (c_pos + s_pos g(w)) [w > 0] - (c_neg + s_neg g(w)) [w < 0] + B w`` with
``g(w) = exp(-(w/w_s)^2)`` (the Stribeck terms only where the data slides below 2 w_s;
w_s is the configured velocity) is fitted by Huber-reweighted least squares with
non-negative coefficients, jointly with the ripple's harmonics; the ripple is what is
left, and its correlation is allowed for in the intervals (block standard errors).

A day of several loads: each term is fitted per load first (the harmonics, the motor's,
shared), then, as the loads say, pooled, linear in the load or kept per load
(``identify.loads``), and refitted so. A term that comes out where no rig can be (not
above zero, or an interval wider than its value) is pooled, and if it still is, not
identified: its configured value is kept and taken off the torque before the refit.
"""

from dataclasses import dataclass

import numpy as np

from lowg.core.fields import param, validate
from lowg.recording import Recording
from lowg.rig import FrictionParams, MotorParams
from lowg.rig.parameters import PARAMETERS

from .loads import LoadModel, choose_kind, kind_knots, load_basis
from .result import Estimate
from .signals import Fit, correlation_window, derivative, fit_linear, segments

__all__ = ["TERMS", "FrictionData", "FrictionFit", "FrictionSettings", "HarmonicFit",
           "fit_friction", "torque_balance"]

# The friction terms of the registry (rig.parameters), each a column of the fit (_regressors)
TERMS = {p.name: p.unit for p in PARAMETERS if p.name.startswith("friction.")}
SPEED_TERMS = ("friction.viscous_nm_s_per_rad", "friction.stribeck_pos_nm",
               "friction.stribeck_neg_nm")  # fitted with the earlier speed as instrument
KEPT = "configured value kept"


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
    """The sliding samples of one recording: speed, angle, torque-balance residual, and
    the load it was recorded with."""

    source: str
    omega_rad_s: np.ndarray
    angle_rad: np.ndarray
    y_nm: np.ndarray
    segments: list[tuple[int, int]]
    sample_time_s: float
    load_mass_kg: float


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
    return FrictionData(str(rec.path.name), omega, angle, y, segs, ts, rec.load_mass_kg)


def _stacked(data: list[FrictionData], name: str) -> np.ndarray:
    if name == "load_mass_kg":
        return np.concatenate([np.full(b - a, d.load_mass_kg) for d in data
                               for a, b in d.segments] or [[]])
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
    unresolved: str = ""  # why the harmonics could not be fitted (no intervals then)

    def wave(self, i: int) -> np.ndarray:
        """Order i's fitted part of y on the stacked samples."""
        k = self.orders[i]
        return (self.coef[2 * i] * np.sin(k * self.angle_rad)
                + self.coef[2 * i + 1] * np.cos(k * self.angle_rad))


def unresolved_note(span_rad: float) -> str:
    """Why values from sliding over ``span_rad`` get no interval."""
    return (f"no interval: the sliding spans {span_rad / (2 * np.pi):.2g} drum revolutions, "
            "under the 2 that tell an angle-locked ripple from friction and noise")


def _regressors(omega: np.ndarray, ws: float) -> dict[str, np.ndarray]:
    """Each term's column: the friction torque per unit of its coefficient."""
    pos, neg = omega > 0, omega < 0
    bump = np.exp(-(omega / ws) ** 2)
    return {"friction.coulomb_pos_nm": pos * 1.0, "friction.coulomb_neg_nm": -1.0 * neg,
            "friction.viscous_nm_s_per_rad": omega, "friction.stribeck_pos_nm": pos * bump,
            "friction.stribeck_neg_nm": -1.0 * neg * bump}


def _why_not(omega: np.ndarray, ws: float, s: FrictionSettings) -> dict[str, str | None]:
    """Why each term cannot be fitted from these sliding samples (None: it can)."""
    pos, neg = omega > 0, omega < 0
    have_pos, have_neg = pos.sum() >= s.min_samples, neg.sum() >= s.min_samples
    spread = max(np.std(omega[pos]) if have_pos else 0.0, np.std(omega[neg]) if have_neg else 0.0)
    slow = np.abs(omega) < 2 * ws  # sliding samples where the Stribeck term shows
    return {
        "friction.coulomb_pos_nm": None if have_pos else "too few sliding samples winding",
        "friction.coulomb_neg_nm": None if have_neg else "too few sliding samples unwinding",
        "friction.viscous_nm_s_per_rad": None if (have_pos or have_neg)
        and spread >= s.min_speed_spread_rad_s else "too little speed range",
        "friction.stribeck_pos_nm": None if (pos & slow).sum() >= s.min_samples
        else f"too few sliding samples winding below {2 * ws:g} rad/s",
        "friction.stribeck_neg_nm": None if (neg & slow).sum() >= s.min_samples
        else f"too few sliding samples unwinding below {2 * ws:g} rad/s",
    }


@dataclass(frozen=True, eq=False)
class FrictionFit:
    """The friction of a day: a load model per fitted term (one knot on a day of one
    load), the terms not identified (configured value and why), the ripple's harmonics
    fitted beside them, and the sources of each load."""

    models: dict[str, LoadModel]
    unidentified: dict[str, Estimate]
    harmonics: HarmonicFit | None
    sources: dict[float, tuple[str, ...]]

    def at(self, mass_kg: float) -> dict[str, Estimate]:
        """Every term at a load, in the order of TERMS."""
        srcs = tuple(sorted({x for v in self.sources.values() for x in v}))
        out = {k: m.estimate_at(mass_kg, srcs if m.kind == "pooled"
                                else self.sources.get(mass_kg, srcs))
               for k, m in self.models.items()}
        return {k: out.get(k) or self.unidentified[k] for k in TERMS}


def _solve(x_terms: dict[str, np.ndarray], z_terms: dict[str, np.ndarray] | None,
           mass: np.ndarray, structure: dict[str, tuple], target: np.ndarray,
           waves: np.ndarray, s: FrictionSettings, ts: float) -> tuple[Fit, dict[str, slice]]:
    """One Huber fit of the terms over their knots (non-negative) and the harmonics
    (``waves``, a column each), with ``z_terms`` the terms' instruments where they differ
    from the terms (None: least squares)."""
    where, cols = {}, []
    for key, knots in structure.items():
        basis = load_basis(mass, knots)
        where[key] = slice(len(cols), len(cols) + basis.shape[1])
        cols += list((x_terms[key][:, None] * basis).T)
    p = len(cols)
    x = np.hstack([np.column_stack(cols), waves])
    z = None
    if z_terms:
        z = x.copy()
        for key in structure.keys() & z_terms.keys():
            z[:, where[key]] = z_terms[key][:, None] * load_basis(mass, structure[key])
    lower = np.concatenate([np.zeros(p), np.full(waves.shape[1], -np.inf)])
    fit = fit_linear(x, target, block=max(1, round(s.block_s / ts)), huber=s.huber_nm,
                     lower=lower, instruments=z)
    return fit, where


def _lagged_speed(data: list[FrictionData], lag: int) -> np.ndarray:
    """The drum speed ``lag`` samples earlier, on the stacked sliding samples."""
    return np.concatenate([d.omega_rad_s[np.maximum(np.arange(a, b) - lag, 0)]
                           for d in data for a, b in d.segments] or [[]])


def _knot_estimates(fit: Fit, sl: slice, unit: str) -> list[Estimate]:
    return [Estimate(float(v), (float(v - h), float(v + h)), unit, True)
            for v, h in zip(fit.coef[sl], fit.half_width[sl], strict=True)]


def fit_friction(data: list[FrictionData], prior: FrictionParams, s: FrictionSettings,
                 max_order: int) -> FrictionFit:
    """Coulomb per direction, viscous and (where slow sliding shows it) Stribeck friction
    with 95 % intervals, per load or over the loads as they say, fitted jointly with the
    ripple's harmonics of orders 1..max_order (which would bias a friction-only fit). The
    Stribeck velocity is the configured one.

    A term the data cannot determine at any load (too few sliding samples in a direction,
    too little speed range for the viscous term, no slow sliding for Stribeck), or that
    comes out where no rig can be, keeps its configured value, marked so, and that value is
    taken off the torque before the fit. A load that cannot determine a term takes it from
    the loads that can (interpolated, or held at the nearest).
    """
    omega, y, angle, mass = (_stacked(data, n) for n in
                             ("omega_rad_s", "y_nm", "angle_rad", "load_mass_kg"))
    loads = sorted({d.load_mass_kg for d in data if d.segments})
    sources = {m: tuple(sorted({d.source for d in data if d.segments and d.load_mass_kg == m}))
               for m in loads}
    all_sources = tuple(sorted({x for v in sources.values() for x in v}))
    ts = data[0].sample_time_s if data else 1e-3
    ws = prior.stribeck_velocity_rad_s
    x_terms = _regressors(omega, ws)
    why = {m: _why_not(omega[mass == m], ws, s) for m in loads}
    knots = {k: tuple(m for m in loads if why[m][k] is None) for k in TERMS}
    fixed = {k: next((why[m][k] for m in loads), "no recording where the drum turns")
             for k in TERMS if not knots[k]}
    # Harmonics are fitted where the sliding samples span two drum revolutions or more:
    # over a shorter stretch of angle, sines of neighbouring orders are nearly dependent
    # (and the low ones look like the Coulomb terms). Below that, an angle-locked ripple
    # cannot be told from friction: the values stand, without an interval.
    span = float(np.ptp(angle)) if len(angle) else 0.0
    orders = np.arange(1, max_order + 1) if span >= 4 * np.pi else np.arange(0)
    unresolved = "" if span >= 4 * np.pi or max_order == 0 else unresolved_note(span)
    waves = (np.column_stack([f(k * angle) for k in orders for f in (np.sin, np.cos)])
             if len(orders) else np.zeros((len(y), 0)))
    kinds = {k: "per_load" if len(knots[k]) > 1 else "pooled" for k in TERMS if k not in fixed}

    def target() -> np.ndarray:  # the torque less the terms kept at their configured value
        return y - sum((getattr(prior, k.split(".")[1]) * x_terms[k] for k in fixed),
                       np.zeros_like(y))

    z_terms = None
    if kinds:  # instruments for the speed terms: the speed before the noise could move it
        first, _ = _solve(x_terms, None, mass, {k: knots[k][-1:] for k in kinds}, target(),
                          waves, s, ts)
        lag = correlation_window(first.residual, max(len(y) // 20, 1)) + round(
            s.derivative_window_s / ts)
        z_terms = {k: v for k, v in _regressors(_lagged_speed(data, lag), ws).items()
                   if k in SPEED_TERMS}
    groups: dict[str, tuple[dict, ...]] = {}
    tests: dict[str, dict] = {}
    fit = where = None
    chosen = False
    for _ in range(2 * len(TERMS) + 2):  # each round pools a term or fixes one
        if not kinds:
            break
        structure = {k: kind_knots(kinds[k], knots[k]) for k in kinds}
        fit, where = _solve(x_terms, z_terms, mass, structure, target(), waves, s, ts)
        if not chosen:  # the per-load fit: choose each term's model from it
            chosen = True
            for k in [k for k in kinds if kinds[k] == "per_load"]:
                sl = where[k]
                groups[k] = tuple({"load_mass_kg": m, "value": e.value, "ci95": list(e.ci95)}
                                  for m, e in zip(knots[k], _knot_estimates(fit, sl, TERMS[k]),
                                                  strict=True))
                kinds[k], tests[k] = choose_kind(knots[k], fit.coef[sl], fit.cov[sl, sl])
            if any(kinds[k] != "per_load" for k in kinds):
                continue
        bad = {k: e.implausible() for k in kinds
               for e in _knot_estimates(fit, where[k], TERMS[k]) if e.implausible()}
        if not bad:
            break
        for k, reason in bad.items():
            if kinds[k] != "pooled":
                kinds[k] = "pooled"
            else:
                fixed[k] = reason
                del kinds[k]
    else:  # pragma: no cover - every round changes a kind or fixes a term
        raise AssertionError("friction fit did not settle")
    models = {}
    for k in kinds:
        sl = where[k]
        models[k] = LoadModel(k, TERMS[k], kinds[k], kind_knots(kinds[k], knots[k]),
                              tuple(map(float, fit.coef[sl])),
                              tuple(map(tuple, fit.cov[sl, sl].tolist())), tuple(fit.t95[sl]),
                              groups=groups.get(k, ()), tests=tests.get(k, {}),
                              no_interval=unresolved)
    unidentified = {k: Estimate(getattr(prior, k.split(".")[1]), None, TERMS[k], False,
                                all_sources, f"not identified ({why_k}); {KEPT}")
                    for k, why_k in fixed.items()}
    harmonics = None
    if fit is not None:
        p = sum(sl.stop - sl.start for sl in where.values())
        harmonics = HarmonicFit(orders, fit.coef[p:], fit.cov[p:, p:], fit.residual, angle,
                                unresolved)
    return FrictionFit(models, unidentified, harmonics, sources)


def friction_torque(omega: np.ndarray, est: dict[str, Estimate],
                    stribeck_velocity_rad_s: float) -> np.ndarray:
    """The fitted sliding friction torque at speeds omega, N m."""
    x = _regressors(omega, stribeck_velocity_rad_s)
    return sum((est[k].value * x[k] for k in TERMS), np.zeros_like(omega))
