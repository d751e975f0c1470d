"""The buffer mechanism and the sensors' lags from braked-drum excitations.

With the drum braked the rod angle th (the code disk) is set by the stage, and

    F = T_p + J_h th'' + eta_h th' + K_h th,     F_m + T_f F_m' = F      (force sensor)
    y'' = -l_a th'',                              a_m + T_a a_m' = y''    (accelerometer)

Equation error with a state-variable filter: the same zero-phase low-pass L (Butterworth,
forward and backward) is applied to the tension, the acceleration and the angle, and
L F_m is regressed on [1, (L th)'', (L th)', L th, -(L F_m)'], L a_m on [1, (L th)'',
-(L a_m)'], the derivatives of the smooth filtered signals by five-point central
differences. L is linear and time invariant, so it commutes with the derivatives and
biases nothing, while it removes the code disk's quantisation noise that the second
derivative would amplify; the noise of F_m and of its zero-phase derivative are
uncorrelated at one instant, so the lag's column biases nothing either. Block standard
errors. The accelerometer's relation is kinematic (the coefficient of th'' is left free,
-l_a with a calibrated sensor), so T_a is read without the buffer's constants.

Every excitation of the day is fitted at once: J_h, eta_h and T_f shared (the rod's and the
sensor's, whatever the load), the preload per recording, the stiffness per load (only the
tension spring's seat follows the load). Over several loads the stiffness is then a line in
the load (per load if three or more loads do not lie on one), and its slope is compared
with the spring model's, g l_cy/l_c; outside the loads seen it is carried by the spring
model's slope, unless the day disagrees with it (then held at the nearest load seen). A
lag whose interval is wider than ``max_lag_half_width_s`` is not identified: the configured
one is kept, and the buffer fitted through it.
"""

from dataclasses import dataclass, field

import numpy as np

from lowg.core.fields import param, validate
from lowg.recording import Recording
from lowg.rig.parameters import PARAMETER, PARAMETERS

from .loads import ALPHA, LoadModel, fit_line, kind_knots, load_basis
from .result import Estimate
from .signals import fit_linear

__all__ = ["ACCEL_LAG", "FORCE_LAG", "BufferFit", "BufferSettings", "fit_buffer"]

UNITS = {p.name: p.unit for p in PARAMETERS if p.name.startswith("buffer.")}
KEPT = "the configured buffer kept"
FORCE_LAG, ACCEL_LAG = "loop.force_sensor_lag_s", "loop.accel_sensor_lag_s"


@dataclass(frozen=True)
class BufferSettings:
    """State-variable filter, block length and the least excitation that identifies
    (the [identify.buffer] table)."""

    filter_hz: float = param(lo=0.0, lo_open=True, hi=500.0, unit="Hz")
    block_s: float = param(lo=0.0, lo_open=True, hi=100.0, unit="s")
    min_samples: int = param(lo=1, hi=10**9)
    min_rod_angle_std_rad: float = param(lo=0.0, hi=1.0, unit="rad")
    max_lag_half_width_s: float = param(lo=0.0, lo_open=True, hi=0.1, unit="s")

    def __post_init__(self) -> None:
        validate(self, "identify.buffer")


@dataclass(frozen=True, eq=False)
class BufferFit:
    """The buffer of a day: J_h and eta_h, the stiffness over the loads (a load model;
    None where not identified), the spring model's comparison, the sensors' lags (identified
    or the configured ones kept), diagnostics, the fit of the first recording for the plot,
    and the notes of what was not identified."""

    shared: dict[str, Estimate]
    lags: dict[str, Estimate]
    stiffness: LoadModel | None
    stiffness_note: str
    sources: dict[float, tuple[str, ...]]
    diagnostics: dict = field(default_factory=dict)
    trace: dict = field(default_factory=dict)

    @property
    def load_mass_kg(self) -> float | None:
        """The heaviest load excited, where ``parameters`` gives the stiffness (None: no
        stiffness identified)."""
        return self.stiffness.knots_kg[-1] if self.stiffness else None

    def at(self, mass_kg: float) -> dict[str, Estimate]:
        """J_h, eta_h and K_h at a load."""
        srcs = tuple(sorted({x for v in self.sources.values() for x in v}))
        k = "buffer.stiffness_n_per_rad"
        if self.stiffness is None:
            est = Estimate(None, None, UNITS[k], False, srcs, self.stiffness_note)
        else:
            est = self.stiffness.estimate_at(mass_kg, self.sources.get(mass_kg, srcs))
        return {**self.shared, k: est}


def _derivatives(x: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """x' and x'' by five-point central differences: on a sinusoid of frequency w their
    relative errors are (w T)^4/30 and (w T)^4/90, against (w T)^2/6 and (w T)^2/3 for
    np.gradient applied twice (1e-4 at the chirp's 3 Hz and a 1 ms step: a bias beyond the
    fit's own interval on eta_h). The two samples at each end (cut with the filter's start
    up) by np.gradient."""
    d1 = np.gradient(x, ts)
    d2 = np.gradient(d1, ts)
    d1[2:-2] = (x[:-4] - 8.0 * x[1:-3] + 8.0 * x[3:-1] - x[4:]) / (12.0 * ts)
    d2[2:-2] = (-x[:-4] + 16.0 * x[1:-3] - 30.0 * x[2:-2] + 16.0 * x[3:-1] - x[4:]) / (
        12.0 * ts**2)
    return d1, d2


@dataclass(frozen=True, eq=False)
class _Filtered:
    """One excitation through the state-variable filter L, its start-up cut: the rod
    angle's [(L th)'', (L th)', L th], L F_m and (L F_m)', L a_m and (L a_m)', the time."""

    angle: np.ndarray
    tension_n: np.ndarray
    tension_rate_n_s: np.ndarray
    accel_m_s2: np.ndarray
    jerk_m_s3: np.ndarray
    time_s: np.ndarray


def _filtered(r: Recording, s: BufferSettings) -> _Filtered:
    """One excitation through the state-variable filter (above)."""
    import scipy.signal  # 1 s to import: only where it is used
    ts = r.sample_time_s
    sos = scipy.signal.butter(4, s.filter_hz, fs=1 / ts, output="sos")
    cut = slice(round(2.0 / s.filter_hz / ts), -round(2.0 / s.filter_hz / ts))  # start-up

    def smooth(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = scipy.signal.sosfiltfilt(sos, r.data[name].to_numpy())
        d1, d2 = _derivatives(x, ts)
        return x[cut], d1[cut], d2[cut]

    th, th1, th2 = smooth("rod_angle_rad")
    f, f1, _ = smooth("tension_n")
    a, a1, _ = smooth("load_accel_m_s2")
    return _Filtered(np.column_stack([th2, th1, th]), f, f1, a, a1,
                     r.data["time_s"].to_numpy()[cut])


def _lag(coef: float, half: float, configured_s: float, name: str, s: BufferSettings,
         sources: tuple[str, ...]) -> Estimate:
    """A sensor's lag from its column's coefficient, or the configured lag kept where the
    interval is wider than ``max_lag_half_width_s`` or lies below minus that (the sensor
    would lead the tension). A sensor does not lead: a coefficient below zero within that
    is read as zero lag (a true zero lag comes out so in about half the recordings)."""
    coef, half = float(coef), float(half)
    lo, hi = coef - half, coef + half
    if half > s.max_lag_half_width_s or hi < -s.max_lag_half_width_s:
        why = (f"its 95 % interval [{lo * 1e3:.3g}, {hi * 1e3:.3g}] ms "
               + (f"is wider than +-{s.max_lag_half_width_s * 1e3:g} ms"
                  if half > s.max_lag_half_width_s else "is below zero"))
        return _kept_lag(name, configured_s, why, sources)
    return Estimate(max(coef, 0.0), (max(lo, 0.0), max(hi, 0.0)), PARAMETER[name].unit, True,
                    sources)


def _kept_lag(name: str, configured_s: float, why: str, sources: tuple[str, ...]) -> Estimate:
    return Estimate(configured_s, None, PARAMETER[name].unit, False, sources,
                    f"not identified ({why}); the configured lag kept")


def _unidentified(why: str, sources: dict, lags_s: tuple[float, float]) -> BufferFit:
    note = f"not identified ({why}); {KEPT}"
    shared = {k: Estimate(None, None, u, False, (), note) for k, u in UNITS.items()
              if k != "buffer.stiffness_n_per_rad"}
    lags = {name: _kept_lag(name, v, why, ()) for name, v in zip((FORCE_LAG, ACCEL_LAG), lags_s,
                                                                   strict=True)}
    return BufferFit(shared, lags, None, note, sources)


def fit_buffer(recs: list[Recording], s: BufferSettings,
               spring_slope_n_per_rad_per_kg: float | None = None, *,
               lags_s: tuple[float, float] = (0.0, 0.0)) -> BufferFit:
    """J_h and eta_h with 95 % intervals from every excitation of the day, K_h per load
    and over the loads, compared with the spring model's slope dK_h/dm (None: no
    comparison, and held outside the loads seen), and the force sensor's and the
    accelerometer's lags; ``lags_s`` the configured lags (force, accelerometer), kept where
    the day cannot show them."""
    usable = [r for r in recs if r.data["rod_angle_rad"].std() >= s.min_rod_angle_std_rad]
    masses = sorted({r.load_mass_kg for r in usable})
    sources = {m: tuple(sorted(r.path.name for r in usable if r.load_mass_kg == m))
               for m in masses}
    if not usable or sum(len(r.data) for r in usable) < s.min_samples:
        return _unidentified("no braked-drum buffer excitation", sources, lags_s)
    parts = [_filtered(r, s) for r in usable]
    x = np.vstack([p.angle for p in parts])
    f = np.concatenate([p.tension_n for p in parts])
    f1 = np.concatenate([p.tension_rate_n_s for p in parts])
    mass = np.concatenate([np.full(len(p.tension_n), r.load_mass_kg)
                           for p, r in zip(parts, usable, strict=True)])
    preload = np.zeros((len(f), len(parts)))  # one preload (or offset) per recording
    start = 0
    for j, p in enumerate(parts):
        preload[start:start + len(p.tension_n), j] = 1.0
        start += len(p.tension_n)
    block = max(1, round(s.block_s / usable[0].sample_time_s))
    q = len(parts) + 2  # the columns before the stiffness's
    srcs = tuple(sorted(r.path.name for r in usable))

    accel = fit_linear(np.column_stack([preload, x[:, 0],
                                        -np.concatenate([p.jerk_m_s3 for p in parts])]),
                       np.concatenate([p.accel_m_s2 for p in parts]), block=block)

    def solve(knots, lag_s: float | None):
        """The fit with the force sensor's lag a column (None) or ``lag_s`` undone."""
        design = np.column_stack([preload, x[:, :2], x[:, 2:3] * load_basis(mass, knots),
                                  *([-f1] if lag_s is None else [])])
        return fit_linear(design, f + (lag_s or 0.0) * f1, block=block), design

    fit, design = solve(masses, None)
    lags = {FORCE_LAG: _lag(fit.coef[-1], fit.half_width[-1], lags_s[0], FORCE_LAG, s, srcs),
            ACCEL_LAG: _lag(accel.coef[-1], accel.half_width[-1], lags_s[1], ACCEL_LAG, s,
                            srcs)}
    fixed_lag_s = None if lags[FORCE_LAG].identified else lags_s[0]
    if fixed_lag_s is not None:
        fit, design = solve(masses, fixed_lag_s)
    diag = {"preload_n": {r.path.name: float(c)
                          for r, c in zip(usable, fit.coef[:len(usable)], strict=True)},
            "residual_rms_n": float(np.sqrt(np.mean(fit.residual**2))),
            "block_s": fit.block * usable[0].sample_time_s}
    groups, tests, extra, outside = (), {}, {}, spring_slope_n_per_rad_per_kg or 0.0
    kind = "pooled"
    if len(masses) > 1:
        sl = slice(q, q + len(masses))
        groups = tuple({"load_mass_kg": m, "value": float(v), "ci95": [float(v - h), float(v + h)]}
                       for m, v, h in zip(masses, fit.coef[sl], fit.half_width[sl], strict=True))
        slope, var, linear_p = fit_line(masses, fit.coef[sl], fit.cov[sl, sl])
        half = float(np.max(fit.t95[sl])) * float(np.sqrt(var))
        kind = "linear" if linear_p is None or linear_p >= ALPHA else "per_load"
        tests = {} if linear_p is None else {"linear_p": linear_p}
        extra = {"fitted_slope_per_kg": {"value": slope, "ci95": [slope - half, slope + half],
                                         "unit": "N/rad/kg"}}
        if spring_slope_n_per_rad_per_kg is not None:
            agrees = abs(slope - spring_slope_n_per_rad_per_kg) <= half
            extra |= {"spring_model_slope_per_kg": spring_slope_n_per_rad_per_kg,
                      "agrees_with_spring_model": agrees}
            outside = spring_slope_n_per_rad_per_kg if agrees else 0.0
        if kind != "per_load":
            fit, design = solve(kind_knots(kind, masses), fixed_lag_s)
    knots = kind_knots(kind, masses)
    shared = {}
    for i, k in ((q - 2, "buffer.inertia_kg_m"), (q - 1, "buffer.damping_n_s_per_rad")):
        v, h = float(fit.coef[i]), float(fit.half_width[i])
        shared[k] = Estimate(v, (v - h, v + h), UNITS[k], True, srcs).checked(None, KEPT)
    sl = slice(q, q + len(knots))
    model = LoadModel("buffer.stiffness_n_per_rad", UNITS["buffer.stiffness_n_per_rad"], kind,
                      knots, tuple(map(float, fit.coef[sl])),
                      tuple(map(tuple, fit.cov[sl, sl].tolist())), tuple(fit.t95[sl]), outside,
                      groups, tests, extra)
    bad = next((e.implausible() for m in knots
                if (e := model.estimate_at(m, srcs)).implausible()), None)
    note = f"not identified ({bad}); {KEPT}" if bad else ""
    n0 = len(parts[0].tension_n)
    trace = {"time_s": parts[0].time_s, "measured_n": f[:n0],
             "fitted_n": design[:n0] @ fit.coef - (fixed_lag_s or 0.0) * f1[:n0]}
    return BufferFit(shared, lags, None if bad else model, note, sources, diag, trace)
