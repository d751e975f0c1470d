"""The buffer mechanism from braked-drum excitations: F = T_p + J_h th'' + eta_h th' + K_h th.

The rod angle th comes from the code disk. Equation error with a state-variable filter:
the same zero-phase low-pass L (Butterworth, forward and backward) is applied to the
tension and to the angle, and L F is regressed on [1, (L th)'', (L th)', L th], the
derivatives of the smooth L th by five-point central differences. L is linear and time invariant, so
it commutes with the derivatives and biases nothing, while it removes the code disk's
quantisation noise that the second derivative would amplify. Block standard errors.

Every excitation of the day is fitted at once: J_h and eta_h shared (the rod's, whatever
the load), the preload per recording, the stiffness per load (only the tension spring's
seat follows the load). Over several loads the stiffness is then a line in the load
(per load if three or more loads do not lie on one), and its slope is compared with the
spring model's, g l_cy/l_c; outside the loads seen it is carried by the spring model's
slope, unless the day disagrees with it (then held at the nearest load seen).
"""

from dataclasses import dataclass, field

import numpy as np

from lowg.core.fields import param, validate
from lowg.recording import Recording
from lowg.rig.parameters import PARAMETERS

from .loads import ALPHA, LoadModel, fit_line, kind_knots, load_basis
from .result import Estimate
from .signals import first_order_lag, fit_linear

__all__ = ["BufferFit", "BufferSettings", "fit_buffer"]

UNITS = {p.name: p.unit for p in PARAMETERS if p.name.startswith("buffer.")}
KEPT = "the configured buffer kept"


@dataclass(frozen=True)
class BufferSettings:
    """State-variable filter, block length and the least excitation that identifies
    (the [identify.buffer] table)."""

    filter_hz: float = param(lo=0.0, lo_open=True, hi=500.0, unit="Hz")
    block_s: float = param(lo=0.0, lo_open=True, hi=100.0, unit="s")
    min_samples: int = param(lo=1, hi=10**9)
    min_rod_angle_std_rad: float = param(lo=0.0, hi=1.0, unit="rad")

    def __post_init__(self) -> None:
        validate(self, "identify.buffer")


@dataclass(frozen=True, eq=False)
class BufferFit:
    """The buffer of a day: J_h and eta_h, the stiffness over the loads (a load model;
    None where not identified), the spring model's comparison, diagnostics, the fit of the
    first recording for the plot, and the notes of what was not identified."""

    shared: dict[str, Estimate]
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


def _filtered(r: Recording, s: BufferSettings, force_lag_s: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[(L G th)'', (L G th)', L G th], L F_m and the time of one excitation, filter
    start-up cut; G the force sensor's lag, through which F_m = G F shows the buffer's
    F = T_p + J_h th'' + eta_h th' + K_h th (so L F_m = T_p + J_h (L G th)'' + ...)."""
    import scipy.signal  # 1 s to import: only where it is used
    ts = r.sample_time_s
    sos = scipy.signal.butter(4, s.filter_hz, fs=1 / ts, output="sos")
    th = scipy.signal.sosfiltfilt(sos, first_order_lag(r.data["rod_angle_rad"].to_numpy(),
                                                       force_lag_s, ts))
    d1, d2 = _derivatives(th, ts)
    cut = round(2.0 / s.filter_hz / ts)  # the filter's start-up at both ends
    f = scipy.signal.sosfiltfilt(sos, r.data["tension_n"].to_numpy())
    return (np.column_stack([d2, d1, th])[cut:-cut], f[cut:-cut],
            r.data["time_s"].to_numpy()[cut:-cut])


def _unidentified(why: str, sources: dict) -> BufferFit:
    note = f"not identified ({why}); {KEPT}"
    shared = {k: Estimate(None, None, u, False, (), note) for k, u in UNITS.items()
              if k != "buffer.stiffness_n_per_rad"}
    return BufferFit(shared, None, note, sources)


def fit_buffer(recs: list[Recording], s: BufferSettings,
               spring_slope_n_per_rad_per_kg: float | None = None, *,
               force_lag_s: float = 0.0) -> BufferFit:
    """J_h and eta_h with 95 % intervals from every excitation of the day, K_h per load
    and over the loads, compared with the spring model's slope dK_h/dm (None: no
    comparison, and held outside the loads seen); the tension as read through the force
    sensor's first-order lag ``force_lag_s``."""
    usable = [r for r in recs if r.data["rod_angle_rad"].std() >= s.min_rod_angle_std_rad]
    masses = sorted({r.load_mass_kg for r in usable})
    sources = {m: tuple(sorted(r.path.name for r in usable if r.load_mass_kg == m))
               for m in masses}
    if not usable or sum(len(r.data) for r in usable) < s.min_samples:
        return _unidentified("no braked-drum buffer excitation", sources)
    parts = [_filtered(r, s, force_lag_s) for r in usable]
    x = np.vstack([p[0] for p in parts])
    f = np.concatenate([p[1] for p in parts])
    mass = np.concatenate([np.full(len(p[1]), r.load_mass_kg) for p, r in zip(parts, usable,
                                                                                strict=True)])
    preload = np.zeros((len(f), len(parts)))  # one preload per recording
    start = 0
    for j, p in enumerate(parts):
        preload[start:start + len(p[1]), j] = 1.0
        start += len(p[1])
    block = max(1, round(s.block_s / usable[0].sample_time_s))
    q = len(parts) + 2  # the columns before the stiffness's

    def solve(knots):
        design = np.column_stack([preload, x[:, :2], x[:, 2:3] * load_basis(mass, knots)])
        return fit_linear(design, f, block=block), design

    fit, design = solve(masses)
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
            fit, design = solve(kind_knots(kind, masses))
    knots = kind_knots(kind, masses)
    srcs = tuple(sorted(r.path.name for r in usable))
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
    n0 = len(parts[0][1])
    trace = {"time_s": parts[0][2], "measured_n": f[:n0], "fitted_n": design[:n0] @ fit.coef}
    return BufferFit(shared, None if bad else model, note, sources, diag, trace)
