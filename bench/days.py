"""Simulated days of one rig, night after night: does every night deploy?

Runs ``lowg nightly`` (the default config, a simulated day) once per seed
(``nightly.simulated_seed`` 0 to N-1) into one runs folder, as a rig's nights follow each
other (its history, drift gate and deployment as in the lab), each in a fresh process, and
prints per night: the exit status and verdict, the family of the table, its worst nominal
and worst stress 95th-percentile 10 ms peaks of the paper's case and the sweep (N; the
limit is 1 N, 0.98 N at 50 kg, and 1.5 times that in the stress set), and the wall time.
Last, how many nights deployed. Extra ``--set`` overrides apply to every night (e.g. the
loop's delay). Run from the repository root::

    .venv/bin/python bench/days.py [--days 10] [--set loop.delay_periods=0 ...] [--json]
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lowg.core.jsonio import read_json
from lowg.pipeline.runs import judged_peaks, read_history, read_run
from lowg.reports.fleet import band_n


def _night(runs: Path, seed: int, sets: list[str]) -> dict:
    """One nightly of simulated day ``seed``: what it did and how long it took (s)."""
    args = [sys.executable, "-m", "lowg", "nightly", "--runs", str(runs), "--quiet",
            "--set", f"nightly.simulated_seed={seed}", *(a for s in sets for a in ("--set", s))]
    before = sum(len(read_history(p)) for p in runs.iterdir() if p.is_dir())
    t0 = time.perf_counter()
    done = subprocess.run(args, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - t0
    (store,) = [p for p in runs.iterdir() if p.is_dir()]
    history = read_history(store)
    if len(history) == before:  # the night ended before its record: its error line
        return {"seed": seed, "code": done.returncode, "status": "error", "deployed": False,
                "family": None, "nominal_peak_n": None, "stress_peak_n": None,
                "seconds": round(seconds, 1), "failures": done.stderr.splitlines()[-1:]}
    row = history[-1]
    run = read_run(store / row["run_id"] / "run.json")
    table = json.loads((store / row["run_id"] / "tune" / "gains.json").read_text())
    nominal, stress = band_n(judged_peaks(read_json(
        store / row["run_id"] / "validate" / "validation.json")))
    return {"seed": seed, "code": done.returncode, "status": run["verdict"]["status"],
            "deployed": run["verdict"]["deployed"],
            "family": table.get("controller", {}).get("family", "rbf_pid"),
            "nominal_peak_n": nominal, "stress_peak_n": stress,
            "seconds": round(seconds, 1), "failures": run["verdict"]["failures"][:3]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--days", type=int, default=10)
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    nights = []
    with tempfile.TemporaryDirectory(prefix="lowg-days-") as tmp:
        for seed in range(args.days):
            nights.append(_night(Path(tmp), seed, args.sets))
            if not args.json:
                n = nights[-1]
                print(f"day {seed}: exit {n['code']} {n['status']}, "
                      f"{'deployed' if n['deployed'] else 'not deployed'} ({n['family']}), "
                      f"peaks {n['nominal_peak_n']} N nominal, {n['stress_peak_n']} N worst "
                      f"stress, {n['seconds']:.0f} s; {'; '.join(n['failures'])}", flush=True)
    deployed = sum(n["deployed"] for n in nights)
    if args.json:
        print(json.dumps({"sets": args.sets, "nights": nights, "deployed": deployed}, indent=1))
    else:
        print(f"{deployed} of {len(nights)} nights deployed ({' '.join(args.sets) or 'default'})")


if __name__ == "__main__":
    main()
