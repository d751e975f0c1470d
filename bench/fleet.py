"""Benchmark of a fleet's night (issue 25, must-show 1): a simulated fleet (``lowg simulate
--fleet N``) run by ``lowg nightly --config DIR/configs`` three ways on this machine, each
in a fresh process on an empty runs folder:

- serial: the rigs one after another (``--rigs-at-once 1``), each tuning on the workers;
- parallel: the rigs side by side on the same loky workers (the default);
- Dask: the same on a cluster this bench starts, a scheduler and two worker processes of
  one thread each on 127.0.0.1 (``--scheduler``).

Prints each way's wall time, its speed-up over serial, the exit status, and per rig the
table's content hash taken without the run id (``content_sha256`` binds the night's run
id, its stamp, so two nights' tables always differ by it; everything else the controller
reads must be equal across the three). ``--budget small`` (the default) is the tests'
small tuning (two loads, a few grid points, the paper's family: seconds a rig);
``--budget default`` the configured nightly (minutes a rig). Run from the repository
root::

    .venv/bin/python bench/fleet.py [--rigs 20] [--budget small|default] [--json]
"""

import argparse
import glob
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lowg.core.jsonio import read_json
from lowg.tune.table import content_sha256

# The tests' small tuning (tests/conftest.py `small`, without the lab's criteria: the
# paper's are judged, so that some rigs fail validation, as in a real fleet).
SMALL = ["tune.loads_kg=[10.0, 50.0]", "tune.aco_ants=6", "tune.aco_iterations=2",
         "tune.excitation_s=2.0", "tune.objective_seeds=1", "tune.screen_keep=2",
         "tune.grid_kp_fraction=[0.75, 1.0]", "tune.grid_integral_corner_rad_s=[50.0, 100.0]",
         "tune.grid_derivative_time_s=[0.00015]", "tune.grid_eta_p=[0.0, 30.0]",
         "tune.grid_eta_i=[0.0]", "tune.grid_eta_d=[0.0]", "tune.grid_dead_zone_n=[0.3]",
         "tune.check_realisations=4", "tune.final_checks=2", "validate.realisations=8",
         'tune.families=["rbf_pid"]']


def _night(fleet: Path, runs: Path, budget: list[str], *extra: str) -> dict:
    """One fleet night in a fresh process: wall time, exit status, each rig's table hash."""
    sets = [a for s in budget for a in ("--set", s)]
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "lowg", "nightly", "--logs",
                           str(fleet / "day"), "--config", str(fleet / "configs"), "--runs",
                           str(runs), "--quiet", *sets, *extra], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode not in (0, 1):
        sys.exit(f"bench/fleet.py: the night {' '.join(extra)} exited {done.returncode}:\n"
                 f"{done.stderr}")
    tables = {}
    for path in sorted(glob.glob(str(runs / "*" / "*" / "tune" / "gains.json"))):
        doc = read_json(Path(path))
        tables[doc["rig_id"]] = content_sha256({**doc, "run_id": None})
    return {"wall_s": round(wall, 1), "exit": done.returncode, "tables": tables}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="the fleet's draw")
    ap.add_argument("--budget", choices=("small", "default"), default="small")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    budget = SMALL if args.budget == "small" else []
    with tempfile.TemporaryDirectory(prefix="lowg-fleet-") as tmp:
        fleet = Path(tmp, "fleet")
        subprocess.run([sys.executable, "-m", "lowg", "simulate", "--fleet", str(args.rigs),
                        "--out", str(fleet), "--seed", str(args.seed)], check=True,
                       capture_output=True)
        nights = {"serial": _night(fleet, Path(tmp, "serial"), budget, "--rigs-at-once", "1"),
                  "parallel": _night(fleet, Path(tmp, "parallel"), budget)}
        from distributed import LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          host="127.0.0.1", dashboard_address=None) as cluster:
            nights["dask"] = _night(fleet, Path(tmp, "dask"), budget, "--scheduler",
                                    cluster.scheduler_address)
    serial = nights["serial"]["wall_s"]
    rigs = sorted(nights["serial"]["tables"])
    same = all(n["tables"] == nights["serial"]["tables"] for n in nights.values())
    doc = {"rigs": args.rigs, "budget": args.budget, "tables_equal": same,
           "nights": {k: {**v, "speed_up": round(serial / v["wall_s"], 2)}
                      for k, v in nights.items()}}
    if args.json:
        print(json.dumps(doc, indent=1))
        return
    print(f"fleet of {args.rigs} rigs, budget {args.budget}, 2 workers each way")
    for name, night in doc["nights"].items():
        print(f"  {name:8s} {night['wall_s']:7.1f} s  x{night['speed_up']:.2f}  "
              f"exit {night['exit']}  {len(night['tables'])} tables")
    print(f"  tables equal across the three: {same} ({len(rigs)} rigs with a table)")
    for rig in rigs:
        print(f"    {rig}: {' '.join(n['tables'].get(rig, '-')[:16] for n in nights.values())}")


if __name__ == "__main__":
    main()
