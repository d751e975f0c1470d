"""Zero-lag derivatives and robust regression with block (cluster) standard errors.

Derivatives come from Savitzky-Golay filters (a local cubic fitted around each sample):
centred, so they do not lag. Regressions report coefficients with standard errors that
allow for correlated residuals (the ripple is held for milliseconds, the filters smear):
the residuals are summed over blocks of ``block`` consecutive samples (a cluster-robust,
"sandwich" covariance).
"""

from dataclasses import dataclass

import numpy as np
import scipy.signal
import scipy.stats

__all__ = ["Fit", "derivative", "fit_linear", "segments"]


def derivative(x: np.ndarray, dt_s: float, order: int, window_s: float) -> np.ndarray:
    """The ``order``-th time derivative of x, Savitzky-Golay (cubic) over window_s."""
    n = max(5, round(window_s / dt_s) | 1)
    return scipy.signal.savgol_filter(x, n, 3, deriv=order, delta=dt_s, mode="interp")


def segments(mask: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    """(start, end) of each run of True in mask at least min_len long."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    return [(int(s), int(e)) for s, e in zip(starts, ends, strict=True) if e - s >= min_len]


@dataclass(frozen=True, eq=False)
class Fit:
    """Coefficients, their covariance, the 95 % half widths, residuals."""

    coef: np.ndarray
    cov: np.ndarray
    half_width: np.ndarray
    residual: np.ndarray
    blocks: int


def fit_linear(x: np.ndarray, y: np.ndarray, *, block: int, huber: float | None = None,
               lower: np.ndarray | None = None) -> Fit:
    """Least squares y ~ x @ coef, Huber-reweighted if ``huber`` (in units of y), with
    coefficients clamped at ``lower`` (refit without a clamped column), block-robust CI."""
    n, p = x.shape
    w = np.ones(n)
    active = np.ones(p, bool)
    coef = np.zeros(p)
    for _ in range(20 if huber else 1):
        xs = x[:, active] * np.sqrt(w)[:, None]
        c, *_ = np.linalg.lstsq(xs, y * np.sqrt(w), rcond=None)
        coef[:] = 0.0
        coef[active] = c
        if lower is not None and np.any(coef < lower) and active.sum() > 1:
            bad = np.argmin(coef - lower)
            active[bad] = False
            coef[bad] = lower[bad]
            continue
        r = y - x @ coef
        if huber is None:
            break
        w_new = np.minimum(1.0, huber / np.maximum(np.abs(r), 1e-300))
        if np.allclose(w_new, w, atol=1e-6):
            break
        w = w_new
    r = y - x @ coef
    xa = x[:, active] * w[:, None]
    bread = np.linalg.inv(x[:, active].T @ xa)
    nb = n // block
    score = (xa[:nb * block] * r[:nb * block, None]).reshape(nb, block, -1).sum(axis=1)
    if n > nb * block:
        score = np.vstack([score, (xa[nb * block:] * r[nb * block:, None]).sum(axis=0)])
    g = len(score)
    meat = score.T @ score * g / max(g - 1, 1)
    cov = np.zeros((p, p))
    cov[np.ix_(active, active)] = bread @ meat @ bread
    t = scipy.stats.t.ppf(0.975, max(g - active.sum(), 1))
    return Fit(coef, cov, t * np.sqrt(np.diag(cov)), r, g)
