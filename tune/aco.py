"""The paper's ant colony search (section 4.2.3), on a colony held in the scaled box [0, 1]^d.

Each iteration T (from 1):

1. fitness f_i of every ant (the objective, evaluated for the whole colony at once);
2. transition probability P_i = (f_i - min f) / (max f - min f): 0 for the best ant;
3. an ant with P_i < p0 searches locally, x' = x + (2 r - 1) lambda with the step
   lambda = 1 / (10 + T) shrinking with the iteration (the printed "lambda = 1/10 + T");
   the others search globally, x' = x + (r - 0.5) (the printed (upper - lower)(r - 0.5),
   in scaled units); r uniform in [0, 1] for each coordinate, x' clipped into the box;
4. an ant moves only where x' is better (the printed algorithm is silent; without it the
   colony forgets its best positions);
5. stop at the fitness target or after n_iter iterations.

Readings of the silent or garbled points are also in docs/tune.md.
"""

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["AcoResult", "aco_minimize"]


@dataclass(frozen=True, eq=False)
class AcoResult:
    """The best point found, its value, the evaluations and iterations spent, the history."""

    x: np.ndarray
    fun: float
    nfev: int
    nit: int
    success: bool
    message: str
    history: list[float] = field(default_factory=list)  # best value after each iteration


def aco_minimize(f: Callable[[np.ndarray], np.ndarray | float],
                 bounds: Sequence[tuple[float, float]], *, n_ants: int = 50, n_iter: int = 10,
                 p0: float = 0.2, target: float | None = None,
                 x0: np.ndarray | None = None, vectorized: bool = False,
                 rng: int | np.random.Generator | None = None) -> AcoResult:
    """Minimise ``f`` over the box ``bounds`` with the paper's ant colony.

    ``vectorized``: ``f`` takes an (n, d) array of points and returns n values (one batch
    per iteration); otherwise it is called point by point. ``x0`` (optional) starts one
    ant there; the others start uniformly in the box. ``p0`` is the state-transition
    constant, which the paper does not give.
    """
    rng = np.random.default_rng(rng)
    lo, hi = (np.asarray(b, dtype=float) for b in zip(*bounds, strict=True))
    if np.any(hi <= lo):
        raise ValueError(f"bounds {list(bounds)} must have lower < upper")
    if n_ants < 2 or n_iter < 1:
        raise ValueError(f"{n_ants=} must be 2 or more and {n_iter=} 1 or more")
    d = len(lo)

    def evaluate(u: np.ndarray) -> np.ndarray:
        x = lo + u * (hi - lo)
        vals = f(x) if vectorized else np.array([f(row) for row in x])
        vals = np.asarray(vals, dtype=float).reshape(len(u))
        return np.where(np.isfinite(vals), vals, np.inf)  # a failed point never wins

    colony = rng.random((n_ants, d))
    if x0 is not None:
        colony[0] = np.clip((np.asarray(x0, dtype=float) - lo) / (hi - lo), 0.0, 1.0)
    fit = evaluate(colony)
    nfev = n_ants
    history: list[float] = []
    message = f"{n_iter} iterations done"
    nit = 0
    for t in range(1, n_iter + 1):
        nit = t
        if target is not None and fit.min() <= target:
            message = f"fitness target {target:g} reached"
            nit = t - 1
            break
        finite = np.isfinite(fit)
        best, worst = fit[finite].min(initial=np.inf), fit[finite].max(initial=-np.inf)
        spread = worst - best
        prob = np.where(finite, (fit - best) / spread if spread > 0 else 0.0, 1.0)
        local = prob < p0
        r = rng.random((n_ants, d))
        step = np.where(local[:, None], (2 * r - 1) / (10 + t), r - 0.5)
        trial = np.clip(colony + step, 0.0, 1.0)
        trial_fit = evaluate(trial)
        nfev += n_ants
        better = trial_fit < fit
        colony[better], fit[better] = trial[better], trial_fit[better]
        history.append(float(fit.min()))
    i = int(np.argmin(fit))
    reached = target is not None and fit[i] <= target
    return AcoResult(lo + colony[i] * (hi - lo), float(fit[i]), nfev, nit,
                     bool(reached or target is None), message if not reached else
                     f"fitness target {target:g} reached", history)
