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
0.6 with the delay and lag, at most 0.5 in the ideal loop).

    .venv/bin/python bench/unseen_rigs.py [--rigs N] [--seeds N] [--seed S] [--json]
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.config import load_config
from pipeline.nightly import run_nightly
from rig import FeedForward, LoopParams, simulate
from rig.experiments import DEFAULT_DURATIONS_S, EPOCH_NS, simulate_experiment
from rig.metrics import moving_average
from tune.export import controller_of_row
from tune.table import read_gains


def draw_rig(rng: np.random.Generator) -> list[str]:
    """Config overrides of one unseen rig (its truth)."""
    return [f"friction.coulomb_pos_nm={rng.uniform(1.0, 3.5):.3f}",
            f"friction.coulomb_neg_nm={rng.uniform(1.0, 3.5):.3f}",
            f"friction.viscous_nm_s_per_rad={rng.uniform(0.02, 0.1):.4f}",
            f"buffer.rod_damping_n_m_s_per_rad={rng.uniform(0.3, 0.8):.3f}",
            f"ripple.noise_power={rng.uniform(1e-4, 6e-4):.2e}",
            f"loop.delay_periods={rng.choice([1.0, 2.0])}",
            f"loop.force_sensor_lag_s={rng.uniform(0.0005, 0.002):.5f}",
            f"loop.accel_sensor_lag_s={rng.uniform(0.0005, 0.002):.5f}"]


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
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    base = load_config()
    out = []
    with tempfile.TemporaryDirectory(prefix="lowg-unseen-") as tmp:
        for k in range(args.rigs):
            overrides = draw_rig(rng)
            truth = load_config(overrides=overrides)
            day = Path(tmp) / f"day{k}"
            for j, exp in enumerate(DEFAULT_DURATIONS_S):
                simulate_experiment(truth.experiments(), exp, 30.0, day / f"{exp}.mcap",
                                    seed=100 * k + j, start_ns=EPOCH_NS + j * 3600 * 10**9)
            t0 = time.perf_counter()
            code, run = run_nightly(Path(tmp) / f"runs{k}", logs=day)
            wall = time.perf_counter() - t0
            gains = read_gains(run / "tune" / "gains.json")
            entry = {"rig": overrides, "nightly_exit": code, "nightly_s": wall, "loads": []}
            for row in gains["rows"]:
                plant = truth.rig.at_mass(row["mass_kg"])
                tuned = controller_of_row(gains, row)
                pid_ff = base.controller.pid_controller(FeedForward.from_motor(plant.motor))
                res = {"mass_kg": row["mass_kg"]}
                for name, loop in loops(plant.loop).items():
                    seeds = list(range(args.seeds))
                    r = simulate(plant.replace(loop=loop), [tuned] * len(seeds)
                                 + [pid_ff] * len(seeds), truth.scenarios.paper_validation(6.0),
                                 seeds * 2, signals=["tension_n", "reference_n"],
                                 settings=truth.simulator)
                    res[name] = _ratio(r, args.seeds)
                entry["loads"].append(res)
            out.append(entry)
    if args.json:
        print(json.dumps(out, indent=2))
        return
    for k, e in enumerate(out):
        print(f"rig {k}: " + " ".join(o.split(".", 1)[1] for o in e["rig"]))
        print(f"  nightly exit {e['nightly_exit']} in {e['nightly_s']:.0f} s")
        for res in e["loads"]:
            cells = [f"{name}: {v['diverged']} div, peak {v['tuned_peak_n']:.3f} / "
                     f"{v['pid_ff_peak_n']:.3f} = {v['ratio']:.2f}" for name, v in res.items()
                     if name != "mass_kg"]
            print(f"  {res['mass_kg']:4g} kg  " + "  |  ".join(cells))


def _ratio(r, n_seeds: int) -> dict:
    """Tuned (first half of the batch) against PID + FF (second half): worst over seeds."""
    e = np.abs(moving_average(r.tension_error_n, 10)[:, r.time_s >= 3.0])
    peaks = np.nanmax(e, axis=1)
    diverged = np.isfinite(r.diverged_at_s)
    tuned, pid_ff = peaks[:n_seeds], peaks[n_seeds:]
    return {"diverged": int(diverged[:n_seeds].sum()), "tuned_peak_n": float(tuned.max()),
            "pid_ff_peak_n": float(pid_ff.max()), "ratio": float(np.max(tuned / pid_ff))}


if __name__ == "__main__":
    main()
