"""Benchmark of the compiled closed-loop simulator against a plain solve_ivp loop.

Scenario: the 50 kg load, drum friction and torque ripple as in data/rig.toml, the
load-acceleration step (0.1 m/s^2 at 3 s) from equilibrium, 10 s at 1 kHz. Measured:

- ``first_call_s``: the first simulate() call (numba compile, or loading its on-disk cache);
- simulated seconds per wall second on one core, for one PID run and one RBF-PID run, and
  per candidate in a batch of 64 PID runs (best of 5 single runs, best of 3 batches;
  whole simulate() calls, Python set-up included, recording only the tension);
- wall seconds of a batch of 64 RBF-PID runs on all numba threads, and per candidate;
- the same PID loop written with scipy.integrate.solve_ivp (one call per 1 ms period,
  Coulomb friction regularised by tanh), its speed, our speed-up over it, and the largest
  tension difference between the two (N);
- with ``--against REV``: the kernel of git revision REV (rig/kernel.py there, compiled
  into a temporary folder) beside this one, on the very inputs of the PID and RBF-PID runs
  above: each kernel call's time alone (best of 15, one core), and whether both fill the
  same traces to the bit. The two kernels must take the same arguments.

Run from the repository root::

    .venv/bin/python bench/simulator.py [--json] [--against REV]
"""

import argparse
import importlib.util
import json
import math
import os
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np
from scipy.integrate import solve_ivp

from lowg import rig
from lowg.pipeline.config import LowgConfig, load_config
from lowg.rig import kernel
from lowg.rig.simulator import kernel_inputs

MASS_KG = 50.0
DURATION_S = 10.0
BATCH = 64
SINGLE_REPEATS = 5
BATCH_REPEATS = 3
KERNEL_REPEATS = 15
SEED = 0
FRICTION_SMOOTHING_RAD_S = 0.01  # Coulomb ~ tanh(omega / this) in the solve_ivp model
COLD_COMPILE_THRESHOLD_S = 5.0  # a first call faster than this loaded numba's cache


def best_wall_s(run: Callable[[], object], repeats: int) -> float:
    """Smallest wall time of ``repeats`` calls of ``run``, s."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return min(times)


def kernel_at(rev: str, folder: Path):
    """The module rig/kernel.py of git revision ``rev``, imported from ``folder``."""
    root = Path(__file__).resolve().parent.parent
    source = subprocess.run(["git", "-C", str(root), "show", f"{rev}:rig/kernel.py"],
                            capture_output=True, text=True, check=True).stdout
    path = folder / "kernel_before.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("kernel_before", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def kernel_against(before, inputs: dict[str, tuple]) -> dict:
    """Per run (its kernel inputs): the kernel call alone, this kernel and ``before``, one
    core (best of KERNEL_REPEATS, s), and whether both fill the same traces to the bit."""
    res = {}
    kernels = {"now": kernel.run_batch, "before": before.run_batch}
    for name, args in inputs.items():
        outs = {which: (*args[:-2], np.empty_like(args[-2]), np.full_like(args[-1], -1))
                for which in kernels}
        for which, run_batch in kernels.items():
            run_batch(*outs[which])  # compile, or load numba's cache
        times = {which: [] for which in kernels}
        for _ in range(KERNEL_REPEATS):  # taken in turns: the machine's moods hit both
            for which, run_batch in kernels.items():
                times[which].append(best_wall_s(lambda f=run_batch, m=outs[which]: f(*m), 1))
        for which in kernels:
            res[f"kernel_{name}_{which}_s"] = min(times[which])
        res[f"kernel_{name}_bit_identical"] = all(
            np.array_equal(a, b, equal_nan=True)
            for a, b in zip(outs["now"][-2:], outs["before"][-2:], strict=True))
    return res


def ripple_draws_nm(p: rig.RigParams, seed: int, n_samples: int, sample_time_s: float
                    ) -> np.ndarray:
    """The simulator's held ripple noise, one value per ripple period, N m.

    rig.simulator draws it from the first of four streams spawned from SeedSequence(seed).
    """
    t_last_s = (n_samples - 1) * sample_time_s
    n_draws = math.floor(t_last_s / p.ripple.sample_time_s + 1e-9) + 1
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[0])
    return rng.standard_normal(n_draws) * p.ripple.std_nm


def solve_ivp_pid(cfg: LowgConfig, p: rig.RigParams, duration_s: float, ripple_nm: np.ndarray,
                  method: str) -> tuple[np.ndarray, float]:
    """The PID loop with solve_ivp per 1 ms period; (tension at the samples in N, wall s).

    x' = A x + B [U, a, tau], tau = -r T_p + ripple - Coulomb(omega), F = T_p + C x + D u.
    """
    if p.ripple.harmonics:
        raise SystemExit("the solve_ivp model has no ripple harmonics; set harmonics = []")
    a_mat, b_mat, c_row, d_row = rig.drum_state_space(p, stuck=False)
    m, fr = p.motor, p.friction
    r_m, tp_n = m.drum_radius_m, p.weight_n
    ts_s = cfg.controller.sample_time_s
    kp, ki_ts, kd_over_ts = cfg.controller.pid.incremental(ts_s)
    step_time_s, step_accel_m_s2 = cfg.scenarios.step_time_s, cfg.scenarios.step_accel_m_s2
    b_torque = b_mat[:, 2].copy()

    def coulomb_nm(omega_rad_s: float) -> float:
        """Smoothed Coulomb (+ Stribeck) friction torque, N m, opposing omega."""
        pos = omega_rad_s >= 0.0
        level = fr.coulomb_pos_nm if pos else fr.coulomb_neg_nm
        level += (fr.stribeck_pos_nm if pos else fr.stribeck_neg_nm) * math.exp(
            -((omega_rad_s / fr.stribeck_velocity_rad_s) ** 2))
        return level * math.tanh(omega_rad_s / FRICTION_SMOOTHING_RAD_S)

    n = round(duration_s / ts_s)
    tension_n = np.empty(n)
    x = np.zeros(5)
    x[0] = r_m * tp_n / m.torque_constant_n_m_per_a  # current holding m g
    u_v = m.resistance_ohm * x[0]
    e1_nm = e2_nm = 0.0
    t0 = time.perf_counter()
    for k in range(n):
        t_s = k * ts_s
        accel_m_s2 = step_accel_m_s2 if t_s + 0.5 * ts_s >= step_time_s else 0.0
        ripple_k_nm = ripple_nm[int(t_s / p.ripple.sample_time_s + 1e-9)]
        u_in = np.array([u_v, accel_m_s2, -r_m * tp_n + ripple_k_nm - coulomb_nm(x[1])])
        tension_n[k] = tp_n + c_row @ x + d_row @ u_in
        e_nm = r_m * (tp_n - tension_n[k])
        u_v += kp * (e_nm - e1_nm) + ki_ts * e_nm + kd_over_ts * (e_nm - 2.0 * e1_nm + e2_nm)
        e2_nm, e1_nm = e1_nm, e_nm
        bu = b_mat @ np.array([u_v, accel_m_s2, -r_m * tp_n + ripple_k_nm])

        def rhs(_t: float, y: np.ndarray, bu: np.ndarray = bu) -> np.ndarray:
            return a_mat @ y + bu - b_torque * coulomb_nm(y[1])

        sol = solve_ivp(rhs, (t_s, t_s + ts_s), x, method=method, rtol=1e-6, atol=1e-9)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed at t = {t_s:g} s: {sol.message}")
        x = sol.y[:, -1]
    return tension_n, time.perf_counter() - t0


def measure(ivp_method: str, ivp_duration_s: float, against: str | None) -> dict:
    """Run every measurement; figures keyed by name (units in the names)."""
    cfg = load_config()
    p = cfg.rig.at_mass(MASS_KG)
    scenario = cfg.scenarios.accel_step(duration_s=DURATION_S)
    pid = cfg.controller.pid_controller()
    ts_s = cfg.controller.sample_time_s
    net = rig.RBFNet.for_plant(p, ts_s)
    rbf = cfg.controller.rbf_pid_controller(net, rig.FeedForward.from_motor(p.motor))
    batch_seeds = list(range(BATCH))
    all_threads = numba.config.NUMBA_NUM_THREADS

    def run(ctrl: rig.Controller, seeds: int | list[int]) -> rig.SimResult:
        return rig.simulate(p, ctrl, scenario, seeds=seeds, signals=["tension_n"],
                            settings=cfg.simulator)

    t0 = time.perf_counter()
    run(pid, SEED)
    first_call_s = time.perf_counter() - t0

    numba.set_num_threads(1)
    pid_s = best_wall_s(lambda: run(pid, SEED), SINGLE_REPEATS)
    rbf_s = best_wall_s(lambda: run(rbf, SEED), SINGLE_REPEATS)
    pid_batch_1core_s = best_wall_s(lambda: run(pid, batch_seeds), BATCH_REPEATS)
    rbf_batch_1core_s = best_wall_s(lambda: run(rbf, batch_seeds), BATCH_REPEATS)
    before = {}
    if against is not None:
        inputs = {name: kernel_inputs(p, ctrl, scenario, SEED, signals=["tension_n"],
                                      settings=cfg.simulator)[0]
                  for name, ctrl in (("pid", pid), ("rbf_pid", rbf))}
        with tempfile.TemporaryDirectory() as folder:
            before = {"against": against, **kernel_against(kernel_at(against, Path(folder)),
                                                           inputs)}
    numba.set_num_threads(all_threads)
    rbf_batch_s = best_wall_s(lambda: run(rbf, batch_seeds), BATCH_REPEATS)

    # Reference traces (untimed) and the solve_ivp run with the simulator's own ripple.
    ref = rig.simulate(p, pid, scenario, seeds=SEED, signals=["tension_n", "ripple_nm"],
                     settings=cfg.simulator)
    rbf_diverged = np.isfinite(run(rbf, batch_seeds).diverged_at_s).sum()
    n_ivp = round(ivp_duration_s / ts_s)
    ripple_nm = ripple_draws_nm(p, SEED, len(ref.time_s), ts_s)
    rip_index = (ref.time_s / p.ripple.sample_time_s + 1e-9).astype(np.int64)
    if not np.array_equal(ripple_nm[rip_index], ref["ripple_nm"][0]):
        raise RuntimeError("the reproduced ripple differs from the simulator's ripple_nm trace")
    ivp_tension_n, ivp_wall_s = solve_ivp_pid(cfg, p, ivp_duration_s, ripple_nm, ivp_method)
    diff_n = np.abs(ivp_tension_n - ref["tension_n"][0, :n_ivp])
    k_step = round(cfg.scenarios.step_time_s / ts_s)

    rf_pid = DURATION_S / pid_s
    rf_ivp = ivp_duration_s / ivp_wall_s
    return {
        "scenario": scenario.describe(),
        "mass_kg": MASS_KG,
        "simulated_s": DURATION_S,
        "cores": os.cpu_count(),
        "numba_threads_all": all_threads,
        "first_call_s": first_call_s,
        "numba_cache_warm": first_call_s < COLD_COMPILE_THRESHOLD_S,
        "pid_single_s": pid_s,
        "realtime_factor_pid": rf_pid,
        "batch64_pid_1core_s": pid_batch_1core_s,
        "realtime_factor_pid_batch64_per_candidate": BATCH * DURATION_S / pid_batch_1core_s,
        "rbf_pid_single_s": rbf_s,
        "realtime_factor_rbf_pid": DURATION_S / rbf_s,
        "batch64_rbf_pid_1core_s": rbf_batch_1core_s,
        "realtime_factor_rbf_pid_batch64_1core_per_candidate":
            BATCH * DURATION_S / rbf_batch_1core_s,
        "batch64_rbf_pid_s": rbf_batch_s,
        "realtime_factor_rbf_pid_batch64_per_candidate": BATCH * DURATION_S / rbf_batch_s,
        "rbf_pid_batch64_diverged": int(rbf_diverged),
        "solve_ivp_method": ivp_method,
        "solve_ivp_simulated_s": ivp_duration_s,
        "solve_ivp_wall_s": ivp_wall_s,
        "realtime_factor_solve_ivp": rf_ivp,
        "speedup_vs_solve_ivp": rf_pid / rf_ivp,
        "max_tension_diff_vs_solve_ivp_n": float(diff_n.max()),
        "max_tension_diff_vs_solve_ivp_before_step_n": float(diff_n[:k_step].max()),
        "max_tension_diff_vs_solve_ivp_after_step_n":
            float(diff_n[k_step:].max()) if n_ivp > k_step else None,
        **before,
    }


def print_table(res: dict) -> None:
    """The figures as a readable table."""
    cache = "warm" if res["numba_cache_warm"] else "cold"
    after = res["max_tension_diff_vs_solve_ivp_after_step_n"]
    n_all = res["numba_threads_all"]
    rows = [
        ("first simulate() call", f"{res['first_call_s']:.3f} s",
         "compile, or load from numba's cache"),
        ("PID, one run, 1 core", f"{res['realtime_factor_pid']:.0f} x real time",
         f"{res['pid_single_s'] * 1e3:.2f} ms per run"),
        ("PID, batch of 64, 1 core", f"{res['realtime_factor_pid_batch64_per_candidate']:.0f}"
         " x real time per candidate", f"{res['batch64_pid_1core_s']:.3f} s per batch"),
        ("RBF-PID, one run, 1 core", f"{res['realtime_factor_rbf_pid']:.0f} x real time",
         f"{res['rbf_pid_single_s'] * 1e3:.2f} ms per run"),
        ("RBF-PID, batch of 64, 1 core",
         f"{res['realtime_factor_rbf_pid_batch64_1core_per_candidate']:.0f}"
         " x real time per candidate", f"{res['batch64_rbf_pid_1core_s']:.3f} s per batch"),
        (f"RBF-PID, batch of 64, {n_all} threads",
         f"{res['realtime_factor_rbf_pid_batch64_per_candidate']:.0f}"
         " x real time per candidate", f"{res['batch64_rbf_pid_s']:.3f} s per batch"),
        (f"solve_ivp ({res['solve_ivp_method']}), one run",
         f"{res['realtime_factor_solve_ivp']:.3f} x real time",
         f"{res['solve_ivp_wall_s']:.2f} s for {res['solve_ivp_simulated_s']:g} s simulated"),
        ("speed-up vs solve_ivp (1 core)", f"{res['speedup_vs_solve_ivp']:.0f} x", ""),
        ("max |tension difference|", f"{res['max_tension_diff_vs_solve_ivp_n']:.3f} N",
         f"before the step {res['max_tension_diff_vs_solve_ivp_before_step_n']:.3f} N"
         + ("" if after is None else f", after it {after:.3f} N")),
    ]
    print(f"Scenario {res['scenario']}; {res['mass_kg']:g} kg, 1 kHz, friction and ripple on")
    print(f"Machine: {res['cores']} cores, {n_all} numba threads; times are best-of-N whole "
          "simulate() calls recording tension_n")
    print(f"numba cache: this run found it {cache} (first call {res['first_call_s']:.3f} s; "
          f"under {COLD_COMPILE_THRESHOLD_S:g} s means loaded from rig/__pycache__, a cold "
          "compile takes tens of seconds)")
    w0, w1 = max(len(r[0]) for r in rows), max(len(r[1]) for r in rows)
    for name, value, note in rows:
        print(f"  {name:<{w0}}  {value:<{w1}}  {note}".rstrip())
    print(f"  RBF-PID batch runs diverged: {res['rbf_pid_batch64_diverged']} of {BATCH} "
          "(a diverged run stops early, so its batch times are a little short)")
    print("  (tension difference: solve_ivp smooths Coulomb friction with "
          f"tanh(omega/{FRICTION_SMOOTHING_RAD_S:g} rad/s), so it has no stiction)")
    if "against" in res:
        print(f"The kernel call alone, 1 core, best of {KERNEL_REPEATS}: this tree against "
              f"{res['against']} on the same inputs")
        for name in ("pid", "rbf_pid"):
            now, was = res[f"kernel_{name}_now_s"], res[f"kernel_{name}_before_s"]
            same = "bit-identical" if res[f"kernel_{name}_bit_identical"] else "TRACES DIFFER"
            print(f"  {name:<8} {DURATION_S / was:6.0f} x -> {DURATION_S / now:6.0f} x real time "
                  f"({was * 1e3:.2f} -> {now * 1e3:.2f} ms), {same}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--ivp-method", default="RK45", choices=["RK45", "LSODA"],
                        help="solve_ivp method (default RK45)")
    parser.add_argument("--ivp-duration-s", type=float, default=DURATION_S,
                        help="simulated seconds of the solve_ivp run (default 10); shorter "
                        "runs miss the cheap sliding phase after the step and read slower")
    parser.add_argument("--against", metavar="REV",
                        help="also time the kernel of git revision REV on the same inputs")
    args = parser.parse_args()
    if not 0 < args.ivp_duration_s <= DURATION_S:
        parser.error(f"--ivp-duration-s must be in (0, {DURATION_S:g}]")
    res = measure(args.ivp_method, args.ivp_duration_s, args.against)
    if args.json:
        print(json.dumps(res))
    else:
        print_table(res)


if __name__ == "__main__":
    main()
