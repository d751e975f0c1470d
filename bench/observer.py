"""What a disturbance observer adds to the best PID (issue 22): per loop delay and load,
the best fixed PID + feed-forward and the best PID + feed-forward + observer compensation
(rig.observer), each found by a grid search among the controllers that keep the [margins]
limits, judged by the 95th percentile of the 10 ms-averaged peak over noise realisations
(ripple and the sensors' noise of [sensors], the observer reading current and encoder
through them) in the paper's case and the sweep; beside the paper's PID + FF.

    .venv/bin/python bench/observer.py [--masses 10 50] [--delays 0 1 2] [--screen 8]
                                       [--realisations 32] [--set KEY=VALUE ...]

Plant: the configured rig (data/rig.toml) at each load with its loop's delay replaced; the
observer is designed on that same plant (the identified model's role). Screen: every
candidate over --screen realisations; the best 6 of each family again over --realisations.
"""

import argparse
import itertools
import time

import numpy as np

from lowg.pipeline.config import load_config
from lowg.rig import Controller, FeedForward, PIDGains, simulate
from lowg.rig.criteria import realisation_seeds
from lowg.rig.margins import LoopModel
from lowg.rig.metrics import averaged_peaks
from lowg.rig.observer import ObserverSettings, design

PID_AXES = {"kp": (1.5, 2.0, 3.0, 4.0, 5.0, 6.0), "ki_ts": (0.1, 0.2, 0.3, 0.5, 0.8),
            "kd_over_ts": (0.5, 1.0, 2.0, 3.5)}
OBSERVER_AXES = {"rate": (10.0,), "gain": (0.2, 0.3, 0.4, 0.6), "lead": (0.0, 2.0, 4.0)}
FINALISTS = 6


CHUNK = 32  # controllers per simulate call (its traces are held in memory)


def _peaks(cfg, plant, ctrls, n_real):
    """95th-percentile peak per controller, max over the paper's case and the sweep, N."""
    if len(ctrls) > CHUNK:
        return np.concatenate([_peaks(cfg, plant, ctrls[i:i + CHUNK], n_real)
                               for i in range(0, len(ctrls), CHUNK)])
    worst = np.zeros(len(ctrls))
    for name, sc, start in (("paper", cfg.scenarios.paper_validation(6.0), 3.0),
                            ("sweep", cfg.scenarios.sweep(), 1.0)):
        seeds = realisation_seeds(cfg.validate.seed, name, n_real)
        r = simulate(plant, [c for c in ctrls for _ in seeds], sc, seeds * len(ctrls),
                     sensors=cfg.sensors, signals=["tension_n", "reference_n"],
                     settings=cfg.simulator)
        pk = averaged_peaks(r.tension_error_n, r.time_s, 10, start).reshape(len(ctrls), -1)
        pk[np.isfinite(r.diverged_at_s).reshape(len(ctrls), -1)] = np.inf
        worst = np.maximum(worst, np.quantile(pk, 0.95, axis=1))
    return worst


def _best(cfg, plant, ctrls, args):
    """(peak, index) of the best controller: screened, then the finalists in full."""
    if not ctrls:
        return None, None
    screen = _peaks(cfg, plant, ctrls, args.screen)
    finalists = list(np.argsort(screen)[:FINALISTS])
    full = _peaks(cfg, plant, [ctrls[i] for i in finalists], args.realisations)
    k = int(np.argmin(full))
    return float(full[k]), finalists[k]


def _fmt(v) -> str:
    return f"{v:.3f}" if v is not None and np.isfinite(v) else "-"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--masses", type=float, nargs="+", default=[10.0, 50.0])
    ap.add_argument("--delays", type=float, nargs="+", default=[0.0, 1.0, 2.0])
    ap.add_argument("--screen", type=int, default=8)
    ap.add_argument("--realisations", type=int, default=32)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    cfg = load_config(overrides=args.set)
    ts = cfg.controller.sample_time_s
    print(f"{'delay':>5} {'kg':>4} {'PID+FF':>7} {'best PID':>8} {'+observer':>9}  "
          "observer row (k_p, k_i T_s, k_d/T_s; rate, gain, lead)   s")
    for delay, mass in itertools.product(args.delays, args.masses):
        t0 = time.perf_counter()
        plant = cfg.rig.at_mass(mass)
        plant = plant.replace(loop=plant.loop.replace(delay_periods=delay))
        ff = FeedForward.from_motor(plant.motor)
        model = LoopModel(plant, ts)
        pids = [PIDGains(kp, ki / ts, kd * ts) for kp, ki, kd in itertools.product(
            *PID_AXES.values())]
        feasible = [g for g, m in zip(pids, model.margins_of(pids), strict=True)
                    if m.meets(cfg.margins)]
        pid_peak, _ = _best(cfg, plant, [Controller("pid", g, ts, ff) for g in feasible],
                                args)
        observed, labels = [], []
        for g, (rate, gain, lead) in itertools.product(
                pids, itertools.product(*OBSERVER_AXES.values())):
            ob = design(plant, ts, ObserverSettings(rate, gain, lead), cfg.sensors)
            if model.margins(g, ob).meets(cfg.margins):
                observed.append(Controller("pid", g, ts, ff, observer=ob))
                labels.append((g.kp_v_per_nm, g.ki_v_per_nm_s * ts, g.kd_v_s_per_nm / ts,
                               rate, gain, lead))
        ob_peak, i_ob = _best(cfg, plant, observed, args)
        paper = _peaks(cfg, plant, [cfg.controller.pid_controller(ff)], args.realisations)[0]
        row = labels[i_ob] if i_ob is not None else ()
        print(f"{delay:5g} {mass:4g} {_fmt(paper):>7} {_fmt(pid_peak):>8} {_fmt(ob_peak):>9}  "
              f"{', '.join(f'{v:g}' for v in row):<44} {time.perf_counter() - t0:5.0f}",
              flush=True)


if __name__ == "__main__":
    main()
