"""Benchmark of the whole default nightly (simulated day, data/rig.toml) on this machine, and
of its runs store on a year of runs.

Runs ``lowg nightly`` in a fresh process on an empty runs folder and prints the wall time
(process start to exit) and each stage's time from run.json. Then clones that run folder
(hard links) into ``--store-runs`` finished runs and times opening the rig's store (lock and
recovery): the first open records every run the history lacks (what a rebuild of a damaged
history costs), the second is what every later night pays; and reading that history (what
``lowg history`` pays). Last, what grouping a day by rig costs (pipeline.rigs.rig_of, the
rig id of each recording read from its metadata, no signal decoded). Run from the
repository root::

    .venv/bin/python bench/nightly.py [--json] [--store-runs 365]
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

from pipeline.config import load_config
from pipeline.rigs import rig_of
from pipeline.runs import open_runs, read_history


def _store(run: Path, runs: Path, n: int) -> dict[str, float]:
    """Seconds to open the store over n clones of ``run``, a night each in the n days before
    it: first (recording them all), then again (nothing to do); then reading the history."""
    start = datetime.now(UTC).replace(hour=5, minute=15, second=0) - timedelta(days=n + 1)
    for k in range(n):
        stamp = (start + timedelta(days=k)).strftime("%Y%m%dT%H%M%SZ")
        shutil.copytree(run, runs / f"{stamp}-{k:08x}", copy_function=os.link)
    (runs / "history.sqlite").unlink()
    out = {}
    for name in ("rebuild_s", "open_s"):
        t0 = time.perf_counter()
        with open_runs(runs, runs.name) as store:
            out[name] = time.perf_counter() - t0
            out[f"{name[:-2]}_notes"] = len(store.recovered)
    t0 = time.perf_counter()
    out["history_rows"] = len(read_history(runs))
    out["history_s"] = time.perf_counter() - t0
    return out


def _grouping(day: Path) -> dict[str, float]:
    """Seconds per recording to read its rig id, over the day's recordings."""
    cfg, paths = load_config(), sorted(day.glob("*.mcap"))
    t0 = time.perf_counter()
    for path in paths:
        rig_of(path, cfg)
    return {"recordings": len(paths), "s_per_recording": (time.perf_counter() - t0) / len(paths),
            "bytes": sum(p.stat().st_size for p in paths)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--store-runs", type=int, default=365, help="run folders of the store test")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="lowg-bench-") as tmp:
        t0 = time.perf_counter()
        run = subprocess.run([sys.executable, "-m", "pipeline.cli", "nightly", "--runs", tmp,
                              "--quiet"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if run.returncode not in (0, 1):
            sys.exit(run.stderr.strip())
        rig_runs = Path(tmp) / load_config().rig.rig_id
        folder = next(p for p in rig_runs.iterdir() if (p / "run.json").is_file())
        doc = json.loads((folder / "run.json").read_text())
        grouping = _grouping(folder / "day")
        store = _store(folder, rig_runs, args.store_runs)
    out = {"wall_s": wall, "exit_code": run.returncode,
           "stages_s": {k: v["seconds"] for k, v in doc["stages"].items()},
           "store": {"runs": args.store_runs + 1, **store}, "grouping": grouping}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"default nightly: {wall:.1f} s wall, exit {run.returncode}")
    for name, seconds in out["stages_s"].items():
        print(f"  {name:10s} {seconds:6.1f} s")
    print(f"  {'other':10s} {wall - sum(out['stages_s'].values()):6.1f} s (start-up, deploy, "
          "history)")
    print(f"runs store of {args.store_runs + 1} finished runs: opening it with no history "
          f"(rebuilt: {store['rebuild_notes']} line) {store['rebuild_s']:.2f} s; a later open "
          f"({store['open_notes']} lines) {1e3 * store['open_s']:.0f} ms; reading its history "
          f"({store['history_rows']} rows) {1e3 * store['history_s']:.0f} ms")
    print(f"grouping a day by rig: {1e3 * grouping['s_per_recording']:.1f} ms per recording "
          f"({grouping['recordings']} recordings, {grouping['bytes'] / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
