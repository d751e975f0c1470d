"""The nightly on rigs it has never seen, and its table on them in three loops (issue 10,
must-show 4, as an independent simulator would try it).

Each rig is drawn (seeded) with other friction, buffer damping, ripple, delay and sensor
lags than data/rig.toml's; a day of its recordings is simulated with its truth, and
``lowg nightly`` runs on that day with the default config (which knows none of it). The
deployed table then runs on the true rig in section 4.3's disturbance (the paper's
validation case), over several noise seeds, in the ideal loop, with one period of delay
and a 2 ms force-sensor lag, and with two periods of delay; beside it, the paper's PID +
FF (paper gains) on the same plant and loop. Printed per rig and load: divergence and the
10 ms-averaged peak ratio tuned / PID + FF (the issue's targets: no divergence, at most
0.6 with the delay and lag, at most 0.5 in the ideal loop). Also in the two loops of
issue 21's must-show 6 (the independent simulator's): the rig's own loop, and one period
more with the force sensor's lag at 2 ms (our reading of "plus a 2 ms force-sensor lag":
the lag is 2 ms, as in the "delay 1 + lag 2 ms" loop), against at most 0.5 and 0.6.

With ``--oracle``, beside the table: the best that any fixed PID + FF the table could hold
reaches on the true rig, knowing its truth (a bound, not a controller): PIDs on a wide grid
of integral corners, derivative times and filters, at fractions of the largest k_p that
keeps the margin limits on the rig's own loop, each run like the table; printed per load,
the smallest ratio in the ideal loop, the smallest with the delay and lag, and the pair of
the one PID that is best against both targets at once (max of ratio/target), none
diverging in any of the three loops.

With ``--verdicts`` (issue 21, must-show 1), judged as the validation judges, on the rig's
truth (its plant in its own loop, the validation's criteria, realisations and sensors'
noise): per load, whether the oracle meets the criteria (a fixed PID + FF within the margin
limits on the true loop whose every nominal and stress case passes: the PIDs of the oracle's
grid screened on 4 realisations of the paper's case and the sweep, the best 10 judged in
turn over the validation's 32, each until a case fails), and, for a deployed table, the
share of 64 realisations in which its row breaks a nominal criterion (paper's case, sweep,
step). Printed per rig: deployed or
not, the family, and "oracle meets" at every load or not; then the two counts of the issue.

    .venv/bin/python bench/unseen_rigs.py [--rigs N] [--seeds N] [--seed S] [--delays D ...]
        [--oracle] [--verdicts] [--json]
"""

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from lowg.pipeline.config import load_config
from lowg.pipeline.fleet import draw_rig
from lowg.pipeline.nightly import run_nightly
from lowg.rig import Controller, FeedForward, LoopParams, PIDGains, simulate
from lowg.rig.criteria import SCENARIOS, case_metrics, failures, union_failures
from lowg.rig.experiments import DEFAULT_DURATIONS_S, EPOCH_NS, simulate_experiment
from lowg.rig.judge import BANDED, Judge
from lowg.rig.margins import LoopModel
from lowg.rig.metrics import averaged_peaks
from lowg.rig.stress import stress_cases
from lowg.tune.grid import margin_limited_kp
from lowg.tune.table import controller_of_row, family_of, read_gains

TARGETS = {"ideal": 0.5, "delay 1 + lag 2 ms": 0.6}  # the ratio targets
# The oracle's PIDs: integral corners (rad/s), derivative times and filters (s), fractions
# of the margin-limited k_p.
ORACLE_CORNERS_RAD_S = (25.0, 50.0, 100.0, 200.0, 400.0, 800.0)
ORACLE_DERIVATIVE_TIMES_S = (0.0, 0.00015, 0.0003, 0.0005, 0.0008, 0.0012, 0.002)
ORACLE_FILTERS_S = (0.0, 0.0005)
ORACLE_KP_FRACTIONS = (0.6, 0.8, 1.0)
ORACLE_TRIES = 10  # --verdicts: the best nominal PIDs judged on the stress set, in turn


EXTERNAL = {"own": 0.5, "own + 1 + lag 2 ms": 0.6}  # issue 21, must-show 6: the limits


def external_loops(truth: LoopParams) -> dict[str, LoopParams]:
    """The loops of issue 21's must-show 6: the rig's own, and one period more with a 2 ms
    force-sensor lag."""
    return {"own": truth, "own + 1 + lag 2 ms": truth.replace(
        delay_periods=truth.delay_periods + 1.0, force_sensor_lag_s=0.002)}


def loops(truth: LoopParams) -> dict[str, LoopParams]:
    """The three loops of the independent check."""
    return {"ideal": truth.replace(delay_periods=0.0, force_sensor_lag_s=0.0,
                                   accel_sensor_lag_s=0.0),
            "delay 1 + lag 2 ms": truth.replace(delay_periods=1.0, force_sensor_lag_s=0.002),
            "delay 2": truth.replace(delay_periods=2.0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--delays", type=float, nargs="+", default=[1.0, 2.0],
                    help="the delays (control periods) a rig is drawn with")
    ap.add_argument("--oracle", action="store_true",
                    help="also the best fixed PID + FF within the margins, knowing the truth")
    ap.add_argument("--skip", type=int, default=0,
                    help="draw the first N rigs but do not run them (a run in parts)")
    ap.add_argument("--verdicts", action="store_true",
                    help="judged as the validation judges: the oracle meets the criteria or not, "
                         "the deployed table's nominal failure share over 64 realisations")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    base = load_config()
    out = []
    with tempfile.TemporaryDirectory(prefix="lowg-unseen-") as tmp:
        for k in range(args.rigs):
            overrides = draw_rig(rng, args.delays)
            if k < args.skip:
                continue
            truth = load_config(overrides=overrides)
            day = Path(tmp) / f"day{k}"
            for j, exp in enumerate(DEFAULT_DURATIONS_S):
                simulate_experiment(truth.experiments(), exp, 30.0, day / f"{exp}.mcap",
                                    seed=100 * k + j, start_ns=EPOCH_NS + j * 3600 * 10**9)
            t0 = time.perf_counter()
            code, run = run_nightly(Path(tmp) / f"runs{k}", logs=day)
            wall = time.perf_counter() - t0
            gains = read_gains(run / "tune" / "gains.json")
            entry = {"rig": overrides, "nightly_exit": code, "nightly_s": wall,
                     "family": family_of(gains), "loads": []}
            for row in gains["rows"]:
                plant = truth.rig.at_mass(row["mass_kg"])
                tuned = controller_of_row(gains, row)
                pid_ff = base.controller.pid_controller(FeedForward.from_motor(plant.motor))
                res = {"mass_kg": row["mass_kg"]}
                for name, loop in {**loops(plant.loop), **external_loops(plant.loop)}.items():
                    res[name] = _ratio(_peaks(truth, plant.replace(loop=loop),
                                              [tuned, pid_ff], args.seeds))
                if args.oracle:
                    res["oracle"] = oracle(truth, plant, pid_ff, args.seeds)
                if args.verdicts:
                    res["oracle_meets"] = oracle_meets(truth, plant, pid_ff)
                    res["nominal_failure_share"] = failure_share(truth, plant, tuned)
                entry["loads"].append(res)
            out.append(entry)
            if args.verdicts and not args.json:
                _print_rig(k, entry)
    if args.json:
        print(json.dumps(out, indent=2))
        return
    if args.verdicts:
        _print_verdicts(out)
        return
    for k, e in enumerate(out):
        print(f"rig {k}: " + " ".join(o.split(".", 1)[1] for o in e["rig"]))
        print(f"  nightly exit {e['nightly_exit']} in {e['nightly_s']:.0f} s")
        for res in e["loads"]:
            cells = [f"{name}: {v['diverged']} div, peak {v['tuned_peak_n']:.3f} / "
                     f"{v['pid_ff_peak_n']:.3f} = {v['ratio']:.2f}"
                     for name, v in res.items() if name not in ("mass_kg", "oracle")]
            print(f"  {res['mass_kg']:4g} kg  " + "  |  ".join(cells))
            if "oracle" in res:
                o = res["oracle"]
                print(f"           oracle ({o['candidates']} PIDs): best ideal "
                      f"{o['best_ideal']:.2f}, best delay + lag {o['best_delay_lag']:.2f}; "
                      f"best at both: {o['joint'][0]:.2f} / {o['joint'][1]:.2f} "
                      f"({o['joint_gains']})")
    deployed = [e for e in out if e["nightly_exit"] == 0]
    for name, limit in EXTERNAL.items():
        held = sum(all(r[name]["diverged"] == 0 and r[name]["ratio"] <= limit
                       for r in e["loads"]) for e in deployed)
        print(f"{name}: {held} of {len(deployed)} deployed tables never diverge and keep at "
              f"most {limit:g} of PID + FF at every load")


def oracle_meets(truth, plant, pid_ff: Controller) -> dict:
    """Whether some fixed PID + FF of the oracle's grid (within the margin limits on the
    true loop) passes every nominal and stress case of the validation on the truth."""
    judge = Judge(truth.validate.judge(truth.scenarios, truth.sensors), truth.simulator)
    quick = Judge(dataclasses.replace(judge.s, realisations=4), truth.simulator)
    pids = _oracle_pids(truth, plant, pid_ff)
    band = np.zeros(len(pids))
    for name in BANDED:
        ms = quick.run(plant, pids, name)[0]
        band = np.maximum(band, [np.inf if m["peak_error_n"] is None else m["peak_error_n"]
                                 for m in ms])
    best = None
    for i in np.argsort(band)[:ORACLE_TRIES]:
        if _passes(judge, truth, plant, pids[i]):
            best = pids[i].gains
            break
    limit = truth.validate.criteria().peak_limit_n(plant.mass_kg, plant.weight_n)
    return {"meets": best is not None, "screen_band_n": float(band.min()), "limit_n": limit,
            "gains": None if best is None else (f"kp {best.kp_v_per_nm:.3g}, ki "
                                                f"{best.ki_v_per_nm_s:.3g}, kd "
                                                f"{best.kd_v_s_per_nm:.2g}")}


def _passes(judge: Judge, truth, plant, ctrl: Controller) -> bool:
    """Whether ``ctrl`` passes every case of the validation's stress set on ``plant`` (and
    the nominal plant's scenarios together, rig.criteria.union_failures)."""
    for case in stress_cases(plant, truth.stress):
        stress = case.name != "nominal"
        figures = []
        for name in SCENARIOS:
            m = judge.run(case.plant, [ctrl], name, stress=stress)[0][0]
            if failures(m, name, plant.mass_kg, plant.weight_n, judge.s.criteria_of(stress)):
                return False
            figures.append(m)
        if not stress and union_failures(figures, judge.s.quantile):
            return False
    return True


def failure_share(truth, plant, tuned: Controller, n: int = 64) -> float:
    """The share of ``n`` realisations in which ``tuned`` breaks a nominal criterion on the
    true plant in any of the judged scenarios (a realisation fails if any of its runs does)."""
    judge = Judge(dataclasses.replace(truth.validate.judge(truth.scenarios, truth.sensors),
                                      realisations=n), truth.simulator)
    crit = judge.s.criteria
    broken = np.zeros(n, bool)
    for name in SCENARIOS:
        _, r, e, _ = judge.run(plant, [tuned], name)
        start = judge.s.scenarios[name][1]
        for k in range(n):
            m = case_metrics(e[k], r.time_s, name, start, plant.weight_n,
                             crit.fluctuation_fraction_at_max_load, crit.fluctuation_n)
            broken[k] |= bool(failures(m, name, plant.mass_kg, plant.weight_n, crit))
    return float(broken.mean())


def _print_rig(k: int, e: dict) -> None:
    meets = all(res["oracle_meets"]["meets"] for res in e["loads"])
    worst = max(res["nominal_failure_share"] for res in e["loads"])
    print(f"rig {k} (delay {_delay(e):g}): "
          f"{'deployed' if e['nightly_exit'] == 0 else 'not deployed'} "
          f"({e['family']}, {e['nightly_s']:.0f} s); oracle meets the criteria at every "
          f"load: {'yes' if meets else 'no'}; worst nominal failure share of the table "
          f"over 64 realisations {worst:.0%}", flush=True)
    for res in e["loads"]:
        o = res["oracle_meets"]
        print(f"    {res['mass_kg']:4g} kg: oracle {'meets' if o['meets'] else 'fails'} "
              f"(screen band {o['screen_band_n']:.3f} N against {o['limit_n']:.3g} N"
              f"{'; ' + o['gains'] if o['gains'] else ''}); table breaks a nominal "
              f"criterion in {res['nominal_failure_share']:.0%}", flush=True)


def _print_verdicts(out: list[dict]) -> None:
    feasible = deployed_feasible = deployed = breaking = 0
    for e in out:
        meets = all(res["oracle_meets"]["meets"] for res in e["loads"])
        dep = e["nightly_exit"] == 0
        worst = max(res["nominal_failure_share"] for res in e["loads"])
        feasible += meets
        deployed_feasible += meets and dep
        deployed += dep
        breaking += dep and worst > 0.05
    print(f"{deployed_feasible} of {feasible} rigs where the oracle meets the criteria deployed; "
          f"{deployed} of {len(out)} rigs deployed, {breaking} of them breaking a nominal "
          "criterion in more than 5 % of 64 realisations")


def _delay(e: dict) -> float:
    return float(next(o.split("=")[1] for o in e["rig"] if o.startswith("loop.delay_periods")))


def _oracle_pids(truth, plant, pid_ff: Controller) -> list[Controller]:
    """The oracle's fixed PIDs + FF within the margin limits on the plant's own loop."""
    model = LoopModel(plant, pid_ff.sample_time_s)
    gains = []
    for f in ORACLE_FILTERS_S:  # a derivative filter only where there is a derivative
        ws = [(w, t) for w in ORACLE_CORNERS_RAD_S for t in ORACLE_DERIVATIVE_TIMES_S
              if t > 0 or f == 0]
        kp_lim = margin_limited_kp(model, [w for w, _ in ws], [t for _, t in ws],
                                   truth.margins, filter_s=f)
        gains += [PIDGains(q * k, q * k * w, q * k * t, f)
                  for (w, t), k in zip(ws, kp_lim, strict=True) if np.isfinite(k)
                  for q in ORACLE_KP_FRACTIONS]
    return [Controller("pid", g, pid_ff.sample_time_s, pid_ff.feedforward) for g in gains]


def _peaks(truth, plant, controllers: list, n_seeds: int) -> tuple[np.ndarray, np.ndarray]:
    """Each controller's 10 ms-averaged peak (N, from the disturbance on) on each of n_seeds
    seeds in section 4.3's case, and whether it diverged: two (controllers, seeds) arrays."""
    seeds = list(range(n_seeds))
    r = simulate(plant, [c for c in controllers for _ in seeds],
                 truth.scenarios.paper_validation(6.0), seeds * len(controllers),
                 signals=["tension_n", "reference_n"], settings=truth.simulator)
    shape = (len(controllers), n_seeds)
    return (averaged_peaks(r.tension_error_n, r.time_s, 10, 3.0).reshape(shape),
            np.isfinite(r.diverged_at_s).reshape(shape))


def _ratio(peaks_diverged) -> dict:
    """The table (first controller) against PID + FF (second): worst over seeds."""
    peaks, diverged = peaks_diverged
    tuned, pid_ff = peaks
    return {"diverged": int(diverged[0].sum()), "tuned_peak_n": float(tuned.max()),
            "pid_ff_peak_n": float(pid_ff.max()), "ratio": float(np.max(tuned / pid_ff))}


def oracle(truth, plant, pid_ff: Controller, n_seeds: int) -> dict:
    """The best ratios of fixed PID + FF within the margin limits on the rig's own loop."""
    pids = _oracle_pids(truth, plant, pid_ff)
    gains = [p.gains for p in pids]
    ratios, diverged = {}, np.zeros(len(pids), bool)
    for name, loop in loops(plant.loop).items():
        peaks, div = _peaks(truth, plant.replace(loop=loop), [*pids, pid_ff], n_seeds)
        ratios[name] = np.max(peaks[:-1] / peaks[-1], axis=1)
        diverged |= div[:-1].any(axis=1)
    masked = {n: np.where(diverged, np.inf, ratios[n]) for n in TARGETS}
    ideal, delay_lag = masked.values()
    joint = int(np.argmin(np.max([masked[n] / target for n, target in TARGETS.items()],
                                 axis=0)))
    g = gains[joint]
    return {"candidates": len(pids), "best_ideal": float(ideal.min()),
            "best_delay_lag": float(delay_lag.min()),
            "joint": [float(ideal[joint]), float(delay_lag[joint])],
            "joint_gains": f"kp {g.kp_v_per_nm:.3g}, ki {g.ki_v_per_nm_s:.3g}, "
                           f"kd {g.kd_v_s_per_nm:.2g}, filter {g.derivative_filter_s:g} s"}


if __name__ == "__main__":
    main()
