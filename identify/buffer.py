"""The buffer mechanism from a braked-drum excitation: F = T_p + J_h th'' + eta_h th' + K_h th.

The rod angle th comes from the code disk. Equation error with a state-variable filter:
the same zero-phase low-pass L (Butterworth, forward and backward) is applied to the
tension and to the angle, and L F is regressed on [1, (L th)'', (L th)', L th], the
derivatives of the smooth L th by central differences. L is linear and time invariant, so
it commutes with the derivatives and biases nothing, while it removes the code disk's
quantisation noise that the second derivative would amplify. Block standard errors.
The stiffness holds at the load the recording was made with; other loads get it through
the spring model (``rig.BufferOverride``).
"""

from dataclasses import dataclass

import numpy as np
import scipy.signal

from rig._fields import param, validate
from rig.recording import Recording

from .result import Estimate
from .signals import fit_linear

__all__ = ["BufferSettings", "fit_buffer"]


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


def fit_buffer(recs: list[Recording], s: BufferSettings
               ) -> tuple[dict[str, Estimate], float | None, dict, dict]:
    """J_h, eta_h, K_h (and T_p) with 95 % intervals, the load they hold at, diagnostics,
    and the fit over the first recording (time_s; measured_n and fitted_n, filtered, N)."""
    keys = {"buffer.inertia_kg_m": "kg m", "buffer.damping_n_s_per_rad": "N s/rad",
            "buffer.stiffness_n_per_rad": "N/rad"}
    masses = {r.load_mass_kg for r in recs}
    usable = [r for r in recs if r.data["rod_angle_rad"].std() >= s.min_rod_angle_std_rad]
    n = sum(len(r.data) for r in usable)
    if not usable or n < s.min_samples or len(masses) != 1:
        why = ("no braked-drum buffer excitation" if not usable or n < s.min_samples
               else "buffer excitations at several loads; give one load's")
        return ({k: Estimate(None, None, u, False, (), f"not identified ({why}); the "
                             "configured buffer kept") for k, u in keys.items()},
                None, {}, {})
    rows, f_all, t_all = [], [], []
    for r in usable:
        ts = r.sample_time_s
        sos = scipy.signal.butter(4, s.filter_hz, fs=1 / ts, output="sos")
        th = scipy.signal.sosfiltfilt(sos, r.data["rod_angle_rad"].to_numpy())
        d1 = np.gradient(th, ts)
        d2 = np.gradient(d1, ts)
        cut = round(2.0 / s.filter_hz / ts)  # the filter's start-up at both ends
        rows.append(np.column_stack([np.ones(len(th)), d2, d1, th])[cut:-cut])
        f_all.append(scipy.signal.sosfiltfilt(sos, r.data["tension_n"].to_numpy())[cut:-cut])
        t_all.append(r.data["time_s"].to_numpy()[cut:-cut])
    x, f = np.vstack(rows), np.concatenate(f_all)
    fit = fit_linear(x, f, block=max(1, round(s.block_s / usable[0].sample_time_s)))
    sources = tuple(sorted(r.path.name for r in usable))
    out = {}
    for i, (k, unit) in enumerate(keys.items(), start=1):
        v, h = float(fit.coef[i]), float(fit.half_width[i])
        out[k] = Estimate(v, (v - h, v + h), unit, True, sources)
    diag = {"preload_n": float(fit.coef[0]), "preload_ci95_half_n": float(fit.half_width[0]),
            "residual_rms_n": float(np.sqrt(np.mean(fit.residual**2)))}
    n0 = len(f_all[0])
    trace = {"time_s": t_all[0], "measured_n": f_all[0], "fitted_n": x[:n0] @ fit.coef}
    return out, masses.pop(), diag, trace
