"""A table's peaks over many noise seeds, where the validation judges one.

The validation runs every case on one noise realisation per scenario (``[validate] seed``):
the ripple and the load's noise. The 10 ms-averaged peak the criteria judge is the extreme
of a random process, so a row near its limit passes on one realisation and fails on
another. For each row of a run's table, on its identified plant and every plant of the
stress set, in the paper's case and the sweep: the judged controller's peak over N seeds
(median, 90th percentile, largest) and how many of them keep the row's limit, beside the
validation's own value.

    .venv/bin/python bench/noise_seeds.py [--run RUN] [--seeds N] [--json]

RUN: a nightly run folder (default: the newest under runs/<rig_id>/).
"""

import argparse
import json
from pathlib import Path

import numpy as np

from lowg.core.jsonio import read_json
from lowg.identify.result import read_identified, relative_half_widths, rig_with
from lowg.pipeline.config import load_config
from lowg.reports.validate import judged_scenarios
from lowg.rig import simulate
from lowg.rig.metrics import averaged_peaks
from lowg.rig.stress import stress_cases
from lowg.tune.table import controller_of_row, read_gains

SCENARIOS = ("paper", "sweep")  # the judged scenarios with a peak criterion
FIRST_SEED = 1000  # away from the validation's and the tuner's seeds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path)
    ap.add_argument("--seeds", type=int, default=64)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    run = args.run or max((p for p in Path("runs").glob("*/2*") if p.is_dir()),
                          key=lambda p: p.name)
    cfg = load_config(run / "config.toml")
    identified = read_identified(run / "identify" / "identified.json")
    rig = rig_with(cfg.rig, identified)
    gains = read_gains(run / "tune" / "gains.json")
    judged = {(c["mass_kg"], c["stress"], c["scenario"]): c["metrics"]["peak_error_n"]
              for c in read_json(run / "validate" / "validation.json")["cases"]
              if c["judged"]}
    criteria = cfg.validate.criteria()
    scenarios = judged_scenarios(cfg.scenarios, cfg.validate)
    samples = max(1, round(cfg.validate.average_s / cfg.controller.sample_time_s))
    spreads = relative_half_widths(identified)
    seeds = list(range(FIRST_SEED, FIRST_SEED + args.seeds))
    out = []
    for row in gains["rows"]:
        nominal = rig.at_mass(row["mass_kg"])
        limit = criteria.peak_limit_n(nominal.mass_kg, nominal.weight_n)
        ctrl = controller_of_row(gains, row)
        for case in stress_cases(nominal, cfg.stress, spreads):
            for name in SCENARIOS:
                sc, start_s = scenarios[name]
                r = simulate(case.plant, [ctrl] * len(seeds), sc, seeds,
                             signals=["tension_n", "reference_n"], settings=cfg.simulator)
                peaks = averaged_peaks(r.tension_error_n, r.time_s, samples, start_s)
                out.append({"mass_kg": row["mass_kg"], "stress": case.name, "scenario": name,
                            "limit_n": limit, "validation_peak_n": judged.get(
                                (row["mass_kg"], case.name, name)),
                            "median_n": float(np.median(peaks)),
                            "p90_n": float(np.quantile(peaks, 0.9)),
                            "max_n": float(peaks.max()),
                            "within": int(np.sum(peaks <= limit)), "seeds": len(seeds)})
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"table {gains['content_sha256'][:12]} of {run}; {args.seeds} seeds per case")
    print("load  case            scenario | validation | median   p90    max  | within limit")
    for e in out:
        v = e["validation_peak_n"]
        print(f"{e['mass_kg']:4g}  {e['stress']:15s} {e['scenario']:8s} | "
              f"{'-' if v is None else f'{v:.3f}':>10s} | {e['median_n']:.3f} {e['p90_n']:.3f} "
              f"{e['max_n']:.3f} | {e['within']}/{e['seeds']} within {e['limit_n']:.3g} N")


if __name__ == "__main__":
    main()
