"""Benchmark of the whole default nightly (simulated day, data/rig.toml) on this machine, and
of its runs store on a year of runs.

Runs ``lowg nightly`` in a fresh process on an empty runs folder and prints the wall time
(process start to exit) and each stage's time from run.json. Then clones that run folder
(hard links) into ``--store-runs`` finished runs and times opening the store (lock and
recovery): the first open records every run the history lacks (what a rebuild of a damaged
history costs), the second is what every later night pays. Run from the repository root::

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

from pipeline.runs import open_runs


def _store(run: Path, runs: Path, n: int) -> dict[str, float]:
    """Seconds to open the store over n clones of ``run``: first (recording them all), then
    again (nothing to do)."""
    start = datetime(2026, 1, 1, 5, 15, tzinfo=UTC)
    for k in range(n):
        stamp = (start + timedelta(days=k)).strftime("%Y%m%dT%H%M%SZ")
        shutil.copytree(run, runs / f"{stamp}-{k:08x}", copy_function=os.link)
    (runs / "history.sqlite").unlink()
    out = {}
    for name in ("rebuild_s", "open_s"):
        t0 = time.perf_counter()
        with open_runs(runs) as store:
            out[name] = time.perf_counter() - t0
            out[f"{name[:-2]}_notes"] = len(store.recovered)
    return out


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
        folder = next(p for p in Path(tmp).iterdir() if (p / "run.json").is_file())
        doc = json.loads((folder / "run.json").read_text())
        store = _store(folder, Path(tmp), args.store_runs)
    out = {"wall_s": wall, "exit_code": run.returncode,
           "stages_s": {k: v["seconds"] for k, v in doc["stages"].items()},
           "store": {"runs": args.store_runs + 1, **store}}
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
          f"({store['open_notes']} lines) {1e3 * store['open_s']:.0f} ms")


if __name__ == "__main__":
    main()
