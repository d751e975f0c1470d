"""The observer family's search, grid against the paper's ant colony at an equal simulation
budget (issue 22, item 2): per loop delay and load, the grid's points ([tune]
grid_observer_*, tune.grid.observer_points) and the colony's over the same span
(tune.grid.observer_colony_points), each kept to the points whose loop keeps the [margins]
limits and is stable on every plant of the stress set; both scored by the judge's
statistic, the 95th-percentile 10 ms peak (the worse of the paper's case and the sweep)
over --screen realisations, their best 6 again over --realisations.

    .venv/bin/python bench/observer_search.py [--masses 10 50] [--delays 1 2] [--screen 4]
                                              [--ants 32] [--iterations 16] [--seed 0]

Prints, per case, the candidates each search evaluated (each over --screen realisations of
both cases; an ant outside the margins costs none) and the best peak found, N.
"""

import argparse
import itertools
import time

import numpy as np
from observer import _fmt, _peaks

from lowg.pipeline.config import load_config
from lowg.rig import FeedForward, RBFNet
from lowg.rig.margins import LoopModel
from lowg.rig.stress import stress_cases
from lowg.tune.grid import observer_colony_points, observer_points

FINALISTS = 6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--masses", type=float, nargs="+", default=[10.0, 50.0])
    ap.add_argument("--delays", type=float, nargs="+", default=[1.0, 2.0])
    ap.add_argument("--screen", type=int, default=4)
    ap.add_argument("--realisations", type=int, default=32)
    ap.add_argument("--ants", type=int, default=32)
    ap.add_argument("--iterations", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    print(f"{'delay':>5} {'kg':>4} {'grid evals':>11} {'grid':>6} {'colony evals':>13} "
          f"{'colony':>6}    s")
    for delay, mass in itertools.product(args.delays, args.masses):
        t0 = time.perf_counter()
        grid, colony = _case(args, delay, mass)
        print(f"{delay:5g} {mass:4g} {grid[0]:11d} {_fmt(grid[1]):>6} {colony[0]:13d} "
              f"{_fmt(colony[1]):>6} {time.perf_counter() - t0:4.0f}", flush=True)


def _case(args, delay: float, mass: float) -> tuple[tuple[int, float | None], ...]:
    """(evaluations, best peak N) of the grid and of the colony at one delay and load."""
    cfg = load_config(overrides=[*args.set, f"loop.delay_periods={delay}"])
    ts = cfg.controller.sample_time_s
    plant = cfg.rig.at_mass(mass)
    others = [c.plant for c in stress_cases(plant, cfg.stress, None, model_error=True)
              if c.name != "nominal"]
    model = LoopModel(plant, ts)
    ff, net = FeedForward.from_motor(plant.motor), RBFNet.for_plant(plant, ts)
    spent = [0]

    def screen(points):
        spent[0] += len(points)
        return _peaks(cfg, plant, [p.controller(cfg.controller, net, ff) for p in points],
                      args.screen)

    def best(points):
        top = points[:FINALISTS]
        return float(np.min(_peaks(cfg, plant, [p.controller(cfg.controller, net, ff)
                                                for p in top], args.realisations))
                     ) if top else None

    grid = observer_points(model, plant, cfg.controller, cfg.tune.axes(), cfg.margins,
                           cfg.sensors, others)
    ranked = [grid[i] for i in np.argsort(screen(grid))]
    out = [(spent[0], best(ranked))]
    spent[0] = 0
    colony = observer_colony_points(model, plant, cfg.controller, cfg.tune.axes(), cfg.margins,
                                    cfg.sensors, others, screen, n_ants=args.ants,
                                    n_iter=args.iterations, rng=np.random.default_rng(args.seed))
    return (*out, (spent[0], best(colony)))

if __name__ == "__main__":
    main()
