"""Metrics of a tension-error trace: peak, settling time, steady error, RMS.

All take the error e = F - F_ref in N at the controller samples, time in s.
"""

import numpy as np

__all__ = ["averaged_peaks", "moving_average", "peak_abs", "settling_time_s", "steady_error"]


def peak_abs(e: np.ndarray, t: np.ndarray, after_s: float = 0.0) -> float:
    """max |e| from after_s on, N."""
    return float(np.max(np.abs(e[t >= after_s])))


def averaged_peaks(e: np.ndarray, t: np.ndarray, samples: int, after_s: float = 0.0
                   ) -> np.ndarray:
    """Each run's (row's) max |moving average of e over ``samples``| from after_s on, N;
    NaN samples (after a divergence) left out."""
    return np.nanmax(np.abs(moving_average(e, samples)[..., t >= after_s]), axis=-1)


def steady_error(e: np.ndarray, t: np.ndarray, last_s: float = 0.5) -> float:
    """Mean error over the last last_s seconds, N."""
    return float(np.mean(e[t >= t[-1] - last_s]))


def settling_time_s(e: np.ndarray, t: np.ndarray, band: float, *, after_s: float = 0.0,
                    target: float = 0.0) -> float:
    """Time from after_s until |e - target| stays within band to the end, s (inf if never)."""
    sel = t >= after_s
    outside = np.nonzero(np.abs(e[sel] - target) > band)[0]
    ts = t[sel]
    if len(outside) == 0:
        return 0.0
    if outside[-1] == len(ts) - 1:
        return float("inf")
    return float(ts[outside[-1] + 1] - after_s)


def moving_average(e: np.ndarray, samples: int) -> np.ndarray:
    """Causal moving average over the last ``samples`` samples (a force sensor's bandwidth)."""
    c = np.cumsum(np.concatenate([np.zeros((*e.shape[:-1], 1)), e], axis=-1), axis=-1)
    out = np.empty_like(e)
    k = np.arange(e.shape[-1])
    lo = np.maximum(k + 1 - samples, 0)
    out[...] = (c[..., k + 1] - c[..., lo]) / (k + 1 - lo)
    return out
