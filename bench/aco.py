"""Benchmark of the paper's ant colony against random search and differential evolution.

Equal numbers of objective evaluations (default 50 050: 50 ants, 1000 iterations) on the
sphere (box +-5) and Rosenbrock (box +-2) functions in 6, 12 and 18 dimensions, and on the
RBF-initialisation objective (30 parameters, 50 kg, the paper's budget of 550
evaluations); the best value found, median over three seeds. Run from the repository
root::

    .venv/bin/python bench/aco.py [--iterations N] [--json]
"""

import argparse
import json

import numpy as np
import scipy.optimize

from lowg.pipeline.config import load_config
from lowg.tune import aco_minimize, excitation, rbf_bounds, rbf_fitness


def sphere(x):
    return np.sum(x**2, axis=-1)


def rosenbrock(x):
    return np.sum(100 * (x[..., 1:] - x[..., :-1] ** 2) ** 2 + (1 - x[..., :-1]) ** 2, axis=-1)


def random_search(f, bounds, budget, seed):
    lo, hi = np.array(bounds).T
    x = lo + np.random.default_rng(seed).random((budget, len(lo))) * (hi - lo)
    return float(min(f(x[k:k + 10000]).min() for k in range(0, budget, 10000)))


def differential_evolution(f, bounds, budget, seed):
    """scipy's DE with at most ``budget`` points: population multiplier 15, smaller where
    that would leave fewer than ten generations. Returns (best, points evaluated)."""
    d = len(bounds)
    multiplier = max(1, min(15, budget // (10 * d)))
    pop = multiplier * d
    r = scipy.optimize.differential_evolution(
        lambda x: f(x.T), bounds, popsize=multiplier, maxiter=max(budget // pop - 1, 1),
        polish=False, tol=0, seed=seed, vectorized=True, updating="deferred")
    return float(r.fun), int((r.nit + 1) * pop)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    budget = 50 * (args.iterations + 1)
    rows = []
    for name, f, b in (("sphere", sphere, 5.0), ("rosenbrock", rosenbrock, 2.0)):
        for d in (6, 12, 18):
            bounds = [(-b, b)] * d
            aco = [aco_minimize(f, bounds, n_iter=args.iterations, vectorized=True, rng=s).fun
                   for s in range(3)]
            rnd = [random_search(f, bounds, budget, s) for s in range(3)]
            de = [differential_evolution(f, bounds, budget, s) for s in range(3)]
            rows.append({"function": name, "dim": d, "evaluations": budget,
                         "aco": float(np.median(aco)), "random": float(np.median(rnd)),
                         "de": float(np.median([v for v, _ in de])),
                         "de_evaluations": de[0][1]})
    cfg = load_config()
    p = cfg.rig.at_mass(50.0)
    du, y = excitation(p, cfg.controller, cfg.scenarios.paper_validation(6.0), cfg.simulator, 0)

    def rbf(x):
        return rbf_fitness(np.atleast_2d(x), du, y, cfg.controller.rbf_pid)

    bounds = rbf_bounds(p)
    rbf_budget = 550
    aco = [aco_minimize(rbf, bounds, vectorized=True, rng=s).fun for s in range(3)]
    rnd = [random_search(rbf, bounds, rbf_budget, s) for s in range(3)]
    de = [differential_evolution(rbf, bounds, rbf_budget, s) for s in range(3)]
    rows.append({"function": "rbf_start", "dim": 30, "evaluations": rbf_budget,
                 "aco": float(np.median(aco)), "random": float(np.median(rnd)),
                 "de": float(np.median([v for v, _ in de])), "de_evaluations": de[0][1]})
    if args.json:
        print(json.dumps(rows))
        return
    print("best value found (median of 3 seeds), equal evaluations per row")
    print(f"  {'function':11s} {'d':>3s} {'evals':>6s} {'ant colony':>12s} {'random':>12s} "
          f"{'DE':>12s} {'DE evals':>8s}")
    for r in rows:
        print(f"  {r['function']:11s} {r['dim']:3d} {r['evaluations']:6d} {r['aco']:12.4g} "
              f"{r['random']:12.4g} {r['de']:12.4g} {r['de_evaluations']:8d}")


if __name__ == "__main__":
    main()
