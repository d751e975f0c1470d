"""Benchmark of the default tuning (five loads, data/rig.toml) on this machine.

Each configuration runs in a fresh process: one worker on one core (NUMBA_NUM_THREADS=1),
one worker with the kernel threaded over the cores, and two worker processes. Prints the
wall time of ``tune_loads`` (imports and the kernels' cache load excluded, worker start-up
included), the closed-loop simulations it ran and their rate, and the speed-ups. Run from
the repository root::

    .venv/bin/python bench/tuning.py [--json]
"""

import argparse
import json
import os
import subprocess
import sys
import time

CONFIGS = [("1 worker, 1 core", 1, "1"), ("1 worker, kernel threaded", 1, None),
           ("2 workers", 2, None)]


def closed_loop_runs(cfg) -> tuple[int, int]:
    """(closed-loop simulations, simulated seconds) of the default tuning: per load one
    excitation; the screen of every grid point with the model-based net and of the adaptive
    ones with the colony's, one seed, the paper's case; the finalists over the stress set
    and the halfway loads (the nominal case on every objective seed, the others on the
    first) in the paper's case, the sweep and the step; three baselines on every objective
    seed in the paper's case and the sweep."""
    from lowg.rig.margins import LoopModel
    from lowg.rig.stress import stress_cases
    from lowg.tune.grid import grid_points

    s = cfg.tune
    paper_s, sweep_s, step_s = s.validation_s, cfg.scenarios.sweep().duration_s, s.step_s
    runs, sim_s = 0, 0.0
    for i, m in enumerate(s.loads_kg):
        plant = cfg.rig.at_mass(m)
        points = grid_points(LoopModel(plant, cfg.controller.sample_time_s), cfg.controller,
                             s.axes(), cfg.margins)
        screened = len(points) + sum(p.adaptive for p in points)
        cases = len(stress_cases(plant, cfg.stress)) + (1 if i in (0, len(s.loads_kg) - 1)
                                                        else 2)
        final_runs = s.screen_keep * (s.objective_seeds + cases - 1)
        runs += 1 + screened + 3 * final_runs + 2 * 3 * s.objective_seeds
        sim_s += (s.excitation_s + screened * paper_s + final_runs * (paper_s + sweep_s + step_s)
                  + 3 * s.objective_seeds * (paper_s + sweep_s))
    return runs, sim_s


def child(jobs: int) -> dict:
    from lowg.pipeline.config import load_config
    from lowg.tune.parallel import Workers
    from lowg.tune.run import tune_loads

    cfg = load_config()
    t0 = time.perf_counter()
    schedule = tune_loads(cfg.rig, cfg.controller, cfg.scenarios, cfg.simulator, cfg.tune,
                          cfg.margins, cfg.stress, cfg.validate.judge(cfg.scenarios, cfg.sensors),
                          sensors=cfg.sensors, workers=Workers(jobs))
    wall = time.perf_counter() - t0
    runs, sim_s = closed_loop_runs(cfg)
    return {"wall_s": wall, "closed_loop_runs": runs, "runs_per_s": runs / wall,
            "simulated_s_per_s": sim_s / wall,
            "kp_v_per_nm": schedule.columns["kp_v_per_nm"].tolist()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child)))
        return
    out = {}
    for name, jobs, threads in CONFIGS:
        env = dict(os.environ)
        if threads:
            env["NUMBA_NUM_THREADS"] = threads
        run = subprocess.run([sys.executable, __file__, "--child", str(jobs)], env=env,
                             capture_output=True, text=True, check=True)
        out[name] = json.loads(run.stdout.splitlines()[-1])
    base = out[CONFIGS[0][0]]["wall_s"]
    for r in out.values():
        r["speed_up"] = base / r["wall_s"]
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"default tuning, {os.cpu_count()} cores, {out[CONFIGS[0][0]]['closed_loop_runs']} "
          "closed-loop runs")
    for name, r in out.items():
        print(f"  {name:28s} {r['wall_s']:6.1f} s  {r['runs_per_s']:6.1f} runs/s  "
              f"{r['simulated_s_per_s']:7.0f} simulated s/s  speed-up {r['speed_up']:.2f}")


if __name__ == "__main__":
    main()
