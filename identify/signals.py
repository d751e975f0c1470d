"""Zero-lag derivatives and robust regression with block (cluster) standard errors.

Derivatives come from Savitzky-Golay filters (a local cubic fitted around each sample):
centred, so they do not lag. Regressions report coefficients with standard errors that
allow for correlated residuals (the ripple is held for milliseconds, the filters smear):
the residuals are summed over blocks of consecutive samples (a cluster-robust, "sandwich"
covariance). A block is at least ``block`` samples and at least twice the residual's own
correlation window (Sokal's: the smallest M with M >= 5 tau_int(M)), so a rig whose
residual stays correlated for longer than ours gets longer blocks, not narrower intervals.

The 95 % quantile is Student's t on each coefficient's effective number of blocks,
(sum a_g^2)^2 / sum a_g^4 with a_g the block's share of the coefficient's error (Carter,
Schnepel and Steigerwald 2017): where a few blocks carry a coefficient (the buffer's
inertia, from the chirp's fast end), its variance estimate rests on those few, and the
interval widens accordingly; less one, and never more than the blocks less the
coefficients.
"""

from dataclasses import dataclass

import numpy as np

__all__ = ["Fit", "correlation_window", "derivative", "fit_linear", "segments"]


def derivative(x: np.ndarray, dt_s: float, order: int, window_s: float) -> np.ndarray:
    """The ``order``-th time derivative of x, Savitzky-Golay (cubic) over window_s."""
    import scipy.signal  # 1 s to import: only where it is used
    n = max(5, round(window_s / dt_s) | 1)
    return scipy.signal.savgol_filter(x, n, 3, deriv=order, delta=dt_s, mode="interp")


def segments(mask: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    """(start, end) of each run of True in mask at least min_len long."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    return [(int(s), int(e)) for s, e in zip(starts, ends, strict=True) if e - s >= min_len]


@dataclass(frozen=True, eq=False)
class Fit:
    """Coefficients, their covariance, the 95 % half widths (``t95`` standard errors, per
    coefficient), residuals, and the blocks the covariance was summed over (count and
    length, samples)."""

    coef: np.ndarray
    cov: np.ndarray
    half_width: np.ndarray
    residual: np.ndarray
    blocks: int
    block: int
    t95: np.ndarray


def correlation_window(r: np.ndarray, max_lag: int) -> int:
    """Sokal's window of a series, samples: the smallest M with M >= 5 tau_int(M), where
    tau_int(M) = 1/2 + sum_{k=1..M} rho_k (rho the autocorrelation); max_lag if none."""
    x = r - r.mean()
    n = len(x)
    if n < 2 or not np.any(x):
        return 1
    size = 1 << (2 * n - 1).bit_length()
    spec = np.fft.rfft(x, size)
    acf = np.fft.irfft(spec * np.conj(spec), size)[:min(max_lag, n - 1) + 1]
    tau = 0.5 + np.cumsum(acf[1:] / acf[0])
    lags = np.arange(1, len(tau) + 1)
    ok = lags >= 5 * tau
    return int(lags[ok][0]) if ok.any() else max_lag


def fit_linear(x: np.ndarray, y: np.ndarray, *, block: int, huber: float | None = None,
               lower: np.ndarray | None = None, instruments: np.ndarray | None = None) -> Fit:
    """Least squares y ~ x @ coef, Huber-reweighted if ``huber`` (in units of y), with
    coefficients clamped at ``lower`` (refit with a clamped column held there), block-robust
    CI (blocks of at least ``block`` samples and twice the residual's correlation window).

    ``instruments`` (shaped as x): instrumental variables, z' W (y - x coef) = 0, for
    regressors the noise itself moves (the drum speed, which the ripple torque shakes).
    Solved by the normal equations: z'x once, and per Huber step only the few samples
    whose weight is below 1 change it (z' W x = z'x - z_d' (1 - w_d) x_d).
    """
    import scipy.stats  # 0.6 s to import: only where it is used
    z = x if instruments is None else instruments
    n, p = x.shape
    ztx, zty = z.T @ x, z.T @ y
    w = np.ones(n)
    active = np.ones(p, bool)
    coef = np.zeros(p)
    for _ in range(p + (20 if huber else 1)):  # a clamp or a Huber step each round
        down = np.nonzero(w < 1.0)[0]
        zd = z[down] * (1.0 - w[down])[:, None]
        gram, rhs = ztx - zd.T @ x[down], zty - zd.T @ y[down]
        rhs = rhs[active] - gram[np.ix_(active, ~active)] @ coef[~active]
        coef[active] = np.linalg.lstsq(gram[np.ix_(active, active)], rhs, rcond=None)[0]
        if lower is not None and active.sum() > 1 and np.any(coef[active] < lower[active]):
            bad = np.argmin(np.where(active, coef - lower, np.inf))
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
    bread = np.linalg.inv(gram[np.ix_(active, active)])
    block = max(block, 2 * correlation_window(r, max_lag=max(n // 20, 1)))
    nb = max(n // block, 1)
    v = w * r
    m = nb * block
    score = np.matmul(v[:m].reshape(nb, 1, block), z[:m].reshape(nb, block, p))[:, 0, :]
    if n > m:
        score = np.vstack([score, v[m:] @ z[m:]])
    score = score[:, active]
    g = len(score)
    meat = score.T @ score * g / max(g - 1, 1)
    cov = np.zeros((p, p))
    cov[np.ix_(active, active)] = bread @ meat @ bread.T
    share = (score @ bread.T) ** 2  # (blocks, active): each block's part of the variance
    blocks_eff = share.sum(axis=0) ** 2 / np.maximum((share**2).sum(axis=0), 1e-300)
    t = np.zeros(p)
    t[active] = scipy.stats.t.ppf(0.975, np.clip(np.minimum(blocks_eff - 1, g - active.sum()),
                                                 1, None))
    return Fit(coef, cov, t * np.sqrt(np.diag(cov)), r, g, block, t)
