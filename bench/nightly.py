"""Benchmark of the whole default nightly (simulated day, data/rig.toml) on this machine.

Runs ``lowg nightly`` in a fresh process on an empty runs folder and prints the wall time
(process start to exit) and each stage's time from run.json. Run from the repository
root::

    .venv/bin/python bench/nightly.py [--json]
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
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
    out = {"wall_s": wall, "exit_code": run.returncode,
           "stages_s": {k: v["seconds"] for k, v in doc["stages"].items()}}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"default nightly: {wall:.1f} s wall, exit {run.returncode}")
    for name, seconds in out["stages_s"].items():
        print(f"  {name:10s} {seconds:6.1f} s")
    print(f"  {'other':10s} {wall - sum(out['stages_s'].values()):6.1f} s (start-up, deploy, "
          "history)")


if __name__ == "__main__":
    main()
