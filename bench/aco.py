"""Benchmark of the paper's ant colony against random search and differential evolution.

Equal numbers of objective evaluations (default 50 050: 50 ants, 1000 iterations) on the
sphere (box +-5) and Rosenbrock (box +-2) functions in 6, 12 and 18 dimensions; the best
value found, median over three seeds (the optimum is 0). Run from the repository root::

    .venv/bin/python bench/aco.py [--iterations N] [--json]
"""

import argparse
import json

import numpy as np
import scipy.optimize

from tune import aco_minimize


def sphere(x):
    return np.sum(x**2, axis=-1)


def rosenbrock(x):
    return np.sum(100 * (x[..., 1:] - x[..., :-1] ** 2) ** 2 + (1 - x[..., :-1]) ** 2, axis=-1)


def random_search(f, bounds, budget, seed):
    lo, hi = np.array(bounds).T
    x = lo + np.random.default_rng(seed).random((budget, len(lo))) * (hi - lo)
    return float(min(f(x[k:k + 10000]).min() for k in range(0, budget, 10000)))


def differential_evolution(f, bounds, budget, seed):
    pop = 15 * len(bounds)
    r = scipy.optimize.differential_evolution(
        lambda x: f(x.T), bounds, popsize=15, maxiter=max(budget // pop - 1, 1), polish=False,
        tol=0, seed=seed, vectorized=True, updating="deferred")
    return float(r.fun), int(r.nfev)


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
    if args.json:
        print(json.dumps(rows))
        return
    print(f"best value found (median of 3 seeds), {budget} evaluations each")
    print(f"  {'function':11s} {'d':>3s} {'ant colony':>12s} {'random':>12s} {'DE':>12s}")
    for r in rows:
        print(f"  {r['function']:11s} {r['dim']:3d} {r['aco']:12.4g} {r['random']:12.4g} "
              f"{r['de']:12.4g}")


if __name__ == "__main__":
    main()
