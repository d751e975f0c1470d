"""What a disturbance observer adds to the best PID (issue 22): per loop delay and load,
the best fixed PID + feed-forward and the best PID + feed-forward + observer compensation
(rig.observer), each found by a grid search among the controllers that keep the [margins]
limits, judged by the 95th percentile of the 10 ms-averaged peak over noise realisations
(ripple and the sensors' noise of [sensors], the observer reading current and encoder
through them) in the paper's case and the sweep; beside the paper's PID + FF.

    .venv/bin/python bench/observer.py [--masses 10 50] [--delays 0 1 2] [--screen 8]
                                       [--realisations 32] [--force-lag-s S] [--any-stable]
                                       [--stress-stable]
                                       [--gains 0.2 0.4 ...] [--leads 0 4 ...]
                                       [--set KEY=VALUE ...]

Plant: the configured rig (data/rig.toml) at each load with its loop's delay replaced; the
observer is designed on that same plant (the identified model's role). Screen: every
candidate over --screen realisations; the best 6 of each family again over --realisations.
``--any-stable``: every stable loop is a candidate, whatever its margins (what the law can
reach on the plant, not what a table may hold); ``--stress-stable``: only candidates whose
loop is also stable on every plant of the stress set, the model-error suite's included (as
the tuner's observer grid requires, tune.grid.observer_points: the observer keeps its model
of the nominal plant there); ``--force-lag-s``: the force sensor's lag
replaced too (a study's "2 ms lag"); ``--gains``, ``--leads``: the compensation's axes. Each
best controller's figure is given as the 95th percentile and, after the slash, the median
over the realisations (a single run's figure is near the median, not the 95th percentile).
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
from lowg.rig.stress import stress_cases

PID_AXES = {"kp": (1.5, 2.0, 3.0, 4.0, 5.0, 6.0), "ki_ts": (0.1, 0.2, 0.3, 0.5, 0.8),
            "kd_over_ts": (0.5, 1.0, 2.0, 3.5)}
OBSERVER_AXES = {"rate": (10.0,), "gain": (0.2, 0.3, 0.4, 0.6), "lead": (0.0, 2.0, 4.0)}
FINALISTS = 6


CHUNK = 32  # controllers per simulate call (its traces are held in memory)


def _peaks(cfg, plant, ctrls, n_real, q=0.95):
    """The ``q`` quantile of each controller's peak over the realisations, max over the
    paper's case and the sweep, N: the judge's order statistic (the ceil(q n)-th smallest,
    rig.criteria.case_statistics), inf where the realisations it falls on diverged."""
    if len(ctrls) > CHUNK:
        return np.concatenate([_peaks(cfg, plant, ctrls[i:i + CHUNK], n_real, q)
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
        worst = np.maximum(worst, np.quantile(pk, q, axis=1, method="inverted_cdf"))
    return worst


def _best(cfg, plant, ctrls, args):
    """(95th-percentile peak, median peak, index) of the best controller: screened, then
    the finalists in full."""
    if not ctrls:
        return None, None, None
    screen = _peaks(cfg, plant, ctrls, args.screen)
    finalists = list(np.argsort(screen)[:FINALISTS])
    full = _peaks(cfg, plant, [ctrls[i] for i in finalists], args.realisations)
    k = int(np.argmin(full))
    median = _peaks(cfg, plant, [ctrls[finalists[k]]], args.realisations, 0.5)[0]
    return float(full[k]), float(median), finalists[k]


def _fmt(v, median=None) -> str:
    if v is None or not np.isfinite(v):
        return "-"
    return f"{v:.3f}" + ("" if median is None else f"/{median:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--masses", type=float, nargs="+", default=[10.0, 50.0])
    ap.add_argument("--delays", type=float, nargs="+", default=[0.0, 1.0, 2.0])
    ap.add_argument("--screen", type=int, default=8)
    ap.add_argument("--realisations", type=int, default=32)
    ap.add_argument("--force-lag-s", type=float, default=None)
    ap.add_argument("--any-stable", action="store_true")
    ap.add_argument("--stress-stable", action="store_true")
    ap.add_argument("--gains", type=float, nargs="+", default=list(OBSERVER_AXES["gain"]))
    ap.add_argument("--leads", type=float, nargs="+", default=list(OBSERVER_AXES["lead"]))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    cfg = load_config(overrides=args.set)
    ts = cfg.controller.sample_time_s
    axes = {**OBSERVER_AXES, "gain": tuple(args.gains), "lead": tuple(args.leads)}

    def kept(m) -> bool:
        return m.stable if args.any_stable else m.meets(cfg.margins)

    def stress_stable(stressed, gains, ob=None) -> bool:
        return all(s.stable(gains, ob) for s in stressed)

    print(f"{'delay':>5} {'kg':>4} {'PID+FF':>7} {'best PID':>11} {'+observer':>11}  "
          "observer row (k_p, k_i T_s, k_d/T_s; rate, gain, lead)   s")
    for delay, mass in itertools.product(args.delays, args.masses):
        t0 = time.perf_counter()
        plant = cfg.rig.at_mass(mass)
        lag = {} if args.force_lag_s is None else {"force_sensor_lag_s": args.force_lag_s}
        plant = plant.replace(loop=plant.loop.replace(delay_periods=delay, **lag))
        ff = FeedForward.from_motor(plant.motor)
        model = LoopModel(plant, ts)
        stressed = ([LoopModel(c.plant, ts) for c in stress_cases(
            plant, cfg.stress, model_error=True)[1:]] if args.stress_stable else [])
        pids = [PIDGains(kp, ki / ts, kd * ts) for kp, ki, kd in itertools.product(
            *PID_AXES.values())]
        feasible = [g for g, m in zip(pids, model.margins_of(pids), strict=True)
                    if kept(m) and stress_stable(stressed, g)]
        pid_peak, pid_median, _ = _best(
            cfg, plant, [Controller("pid", g, ts, ff) for g in feasible], args)
        observed, labels = [], []
        for g, (rate, gain, lead) in itertools.product(
                pids, itertools.product(*axes.values())):
            ob = design(plant, ts, ObserverSettings(rate, gain, lead), cfg.sensors)
            if kept(model.margins(g, ob)) and stress_stable(stressed, g, ob):
                observed.append(Controller("pid", g, ts, ff, observer=ob))
                labels.append((g.kp_v_per_nm, g.ki_v_per_nm_s * ts, g.kd_v_s_per_nm / ts,
                               rate, gain, lead))
        ob_peak, ob_median, i_ob = _best(cfg, plant, observed, args)
        paper = _peaks(cfg, plant, [cfg.controller.pid_controller(ff)], args.realisations)[0]
        row = labels[i_ob] if i_ob is not None else ()
        print(f"{delay:5g} {mass:4g} {_fmt(paper):>7} {_fmt(pid_peak, pid_median):>11} "
              f"{_fmt(ob_peak, ob_median):>11}  "
              f"{', '.join(f'{v:g}' for v in row):<44} {time.perf_counter() - t0:5.0f}",
              flush=True)


if __name__ == "__main__":
    main()
