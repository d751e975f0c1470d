"""A deployed gain table on loops other than the one it was tuned for (issue 10, must-show 1).

For every row of the table and every loop of a grid (delay 0, 1, 2 control periods x
force-sensor lag 0, 2, 5 ms; the accelerometer's lag and the drive limit as configured),
the margins the linear model promises (stable, delay margin in periods, M_s) beside what
the compiled simulator does with the row's controller (learning on) in the paper's case
(section 4.3's disturbance) and the sweep, over several noise seeds: diverged runs and the
largest 10 ms-averaged peak; and the paper's PID + FF on the same plant and loop.

    .venv/bin/python bench/loop.py [--run RUN] [--seeds N] [--coulomb-off] [--json]

With --coulomb-off the plant's Coulomb and Stribeck friction are 0 (viscous kept): what is
left of the peaks is the ripple's.

RUN: a nightly run folder (default: the newest under runs/<rig_id>/); its identified rig is the
plant, its table the controller.
"""

import argparse
import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np

from lowg.identify.result import read_identified, rig_with
from lowg.pipeline.config import load_config
from lowg.rig import FeedForward, simulate
from lowg.rig.margins import LoopModel
from lowg.rig.metrics import averaged_peaks
from lowg.tune.table import controller_of_row, read_gains

DELAYS = (0.0, 1.0, 2.0)
LAGS_S = (0.0, 0.002, 0.005)


def _peaks(plant, ctrl, scenario, seeds, start_s):
    r = simulate(plant, ctrl, scenario, list(seeds), signals=["tension_n", "reference_n"],
                 settings=CFG.simulator)
    diverged = int(np.isfinite(r.diverged_at_s).sum())
    return diverged, (float(np.max(averaged_peaks(r.tension_error_n, r.time_s, 10, start_s)))
                      if diverged < len(seeds) else None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--coulomb-off", action="store_true",
                    help="the plant without Coulomb and Stribeck friction")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    run = args.run or max((p for p in Path("runs").glob("*/2*") if p.is_dir()),
                                  key=lambda p: p.name)
    gains = read_gains(run / "tune" / "gains.json")
    rig = rig_with(CFG.rig, read_identified(run / "identify" / "identified.json"))
    seeds = range(args.seeds)
    out = []
    for row in gains["rows"]:
        base = rig.at_mass(row["mass_kg"])
        if args.coulomb_off:
            base = base.replace(friction=dataclasses.replace(
                base.friction, coulomb_pos_nm=0.0, coulomb_neg_nm=0.0, stribeck_pos_nm=0.0,
                stribeck_neg_nm=0.0))
        tuned = controller_of_row(gains, row)
        pid_ff = CFG.controller.pid_controller(FeedForward.from_motor(base.motor))
        for delay, lag in itertools.product(DELAYS, LAGS_S):
            plant = base.replace(loop=base.loop.replace(delay_periods=delay,
                                                        force_sensor_lag_s=lag))
            m = LoopModel(plant, CFG.controller.sample_time_s).margins(tuned.gains, tuned.observer)
            entry = {"mass_kg": row["mass_kg"], "delay_periods": delay,
                     "force_lag_ms": lag * 1e3, "margins": m.as_dict()}
            for name, sc, start in (("paper", CFG.scenarios.paper_validation(6.0), 3.0),
                                    ("sweep", CFG.scenarios.sweep(), 1.0)):
                entry[f"{name}_diverged"], entry[f"{name}_peak_n"] = _peaks(
                    plant, tuned, sc, seeds, start)
                _, entry[f"{name}_pid_ff_peak_n"] = _peaks(plant, pid_ff, sc, seeds, start)
            out.append(entry)
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"table {gains['content_sha256'][:12]} of {run}; {args.seeds} seeds per case"
          + ("; Coulomb and Stribeck friction off" if args.coulomb_off else ""))
    print("load  delay lag | margins: stable  DM   M_s | diverged paper/sweep | peak paper "
          "(PID+FF)   sweep (PID+FF)")
    for e in out:
        m = e["margins"]
        dm = "-" if m["delay_margin_periods"] is None else f"{m['delay_margin_periods']:.2f}"
        ms = "-" if m["sensitivity_peak"] is None else f"{m['sensitivity_peak']:.2f}"

        def pk(x):
            return "  -  " if x is None else f"{x:.3f}"
        print(f"{e['mass_kg']:4g}  {e['delay_periods']:3g}  {e['force_lag_ms']:3g} ms | "
              f"{'yes' if m['stable'] else 'NO ':>6s} {dm:>5s} {ms:>5s} | "
              f"{e['paper_diverged']}/{e['sweep_diverged']} of {args.seeds} | "
              f"{pk(e['paper_peak_n'])} ({pk(e['paper_pid_ff_peak_n'])})  "
              f"{pk(e['sweep_peak_n'])} ({pk(e['sweep_pid_ff_peak_n'])})")


CFG = load_config()

if __name__ == "__main__":
    main()
