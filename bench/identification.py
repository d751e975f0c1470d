"""Benchmark of identification: a simulated 10-minute day, read and identified.

The day: a 300 s friction sweep, 150 s buffer excitation, 100 s hold and 50 s disturbance
at 50 kg (10 minutes, about 3 million messages), written once; then timed: reading the
four recordings and identifying friction, ripple and buffer from them. Run from the
repository root::

    .venv/bin/python bench/identification.py [--json]
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

from identify import identify
from pipeline.config import load_config
from rig.experiments import simulate_experiment
from rig.recording import read_recording

DAY_S = {"friction_sweep": 300.0, "buffer_excitation": 150.0, "hold": 100.0, "disturbance": 50.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cfg = load_config()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        paths = [simulate_experiment(cfg.experiments(), e, 50.0, Path(tmp) / f"{e}.mcap",
                                     duration_s=d, seed=k)
                 for k, (e, d) in enumerate(DAY_S.items())]
        write_s = time.perf_counter() - t0
        read_recording(paths[-1], cfg.recording)  # warm the compiled splitter
        t0 = time.perf_counter()
        recs = [read_recording(p, cfg.recording) for p in paths]
        read_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        result, _ = identify(recs, cfg.rig.motor, cfg.rig.friction,
                             cfg.rig.ripple.sample_time_s, cfg.identify)
        fit_s = time.perf_counter() - t0
    res = {"day_s": sum(DAY_S.values()), "simulate_and_write_s": write_s, "read_s": read_s,
           "identify_s": fit_s, "read_and_identify_s": read_s + fit_s,
           "coulomb_pos_nm": result.parameters["friction.coulomb_pos_nm"].value,
           "noise_power": result.parameters["ripple.noise_power"].value}
    if args.json:
        print(json.dumps(res))
        return
    print(f"a {res['day_s']:g} s day at 50 kg")
    print(f"  simulate + write       {write_s:7.2f} s")
    print(f"  read four recordings   {read_s:7.2f} s")
    print(f"  identify               {fit_s:7.2f} s")
    print(f"  read + identify        {read_s + fit_s:7.2f} s")


if __name__ == "__main__":
    main()
