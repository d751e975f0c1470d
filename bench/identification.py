"""Benchmark of identification: its speed, and how often its 95 % intervals hold the truth.

Speed: a simulated 10-minute day (300 s friction sweep, 150 s buffer excitation, 140 s
hold, 10 s disturbance at 50 kg, about 3 million messages; the disturbance's acceleration
step drives the load ever faster, and at 50 kg the 72 V drive runs out of voltage about
20 s after it), then a day of three loads
(10, 30, 50 kg, every experiment at its default duration, Coulomb friction 1.7 / 2.3 /
2.9 N m), each read and identified.

Coverage (``--coverage N``): N seeded days (seed k: experiment j gets seed 1000 k + j),
identified; for every parameter, how many of its 95 % intervals hold the true value, and
on how many days it came without one. Cases: the paper's rig at 30 kg at the 6 s demo
day's durations (data/README.md) and at the default ones (rig.experiments
DEFAULT_DURATIONS_S); three other rigs (friction, damping, ripple and harmonics spread)
at both; the three-load day, per load. Run from the repository root::

    .venv/bin/python bench/identification.py [--json] [--coverage 20] [--cases demo,...]
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

from lowg.identify import identify
from lowg.pipeline.config import load_config
from lowg.recording import read_recording
from lowg.rig.experiments import DEFAULT_DURATIONS_S, EPOCH_NS, simulate_experiment

DAY_S = {"friction_sweep": 300.0, "buffer_excitation": 150.0, "hold": 140.0, "disturbance": 10.0}
DEMO_S = dict.fromkeys(DEFAULT_DURATIONS_S, 6.0)
DEMO_SET = ["scenarios.sweep_ramp_m_s2=0.3"]  # the staircase fits in 6 s (data/README.md)
SPREAD = {  # other rigs, as tests/test_identify.py's
    "low": ["friction.coulomb_pos_nm=0.5", "friction.coulomb_neg_nm=0.65",
            "friction.viscous_nm_s_per_rad=0.01", "buffer.rod_damping_n_m_s_per_rad=0.1",
            "ripple.noise_power=1e-4",
            "ripple.harmonics=[{order=6, amplitude_nm=0.1, phase_rad=0.5}]"],
    "high": ["friction.coulomb_pos_nm=5.0", "friction.coulomb_neg_nm=3.5",
             "friction.viscous_nm_s_per_rad=0.2", "buffer.rod_damping_n_m_s_per_rad=2.0",
             "ripple.noise_power=1e-3",
             "ripple.harmonics=[{order=3, amplitude_nm=0.3, phase_rad=-1.0}]"],
    "mid": ["friction.coulomb_pos_nm=1.2", "friction.coulomb_neg_nm=1.5",
            "friction.viscous_nm_s_per_rad=0.1", "buffer.rod_damping_n_m_s_per_rad=1.0",
            "ripple.noise_power=5e-4",
            "ripple.harmonics=[{order=12, amplitude_nm=0.15, phase_rad=2.0}, "
            "{order=1, amplitude_nm=0.2, phase_rad=0.0}]"],
}
COULOMB_BY_LOAD = {10.0: 1.7, 30.0: 2.3, 50.0: 2.9}
KEYS = ("friction.coulomb_pos_nm", "friction.coulomb_neg_nm", "friction.viscous_nm_s_per_rad",
        "ripple.noise_power", "buffer.inertia_kg_m", "buffer.damping_n_s_per_rad",
        "buffer.stiffness_n_per_rad")


def simulate_day(sets_by_mass: dict[float, list[str]], durations: dict[str, float], seed: int,
                 out: Path) -> tuple[list, dict[float, dict]]:
    """Every experiment at every load (each load's rig from its --set overrides), read
    back; and each load's truth."""
    recs, truth, k = [], {}, 0
    for mass, sets in sets_by_mass.items():
        cfg = load_config(overrides=sets)
        for experiment, duration in durations.items():
            path = simulate_experiment(cfg.experiments(), experiment, mass,
                                       out / f"{experiment}_{mass:g}kg.mcap",
                                       duration_s=duration, seed=1000 * seed + k,
                                       start_ns=EPOCH_NS + k * 3600 * 10**9)
            recs.append(read_recording(path, cfg.recording))
            truth[mass] = recs[-1].truth
            k += 1
    return recs, truth


def identify_recordings(recs: list):
    """The default config's identification of these recordings."""
    cfg = load_config()
    return identify(recs, cfg.rig, cfg.identify)[0]


def cases() -> dict[str, tuple[dict[float, list[str]], dict[str, float]]]:
    """Coverage cases: name -> (the rig's overrides per load, durations)."""
    out = {"demo": ({30.0: DEMO_SET}, DEMO_S), "long": ({30.0: []}, DEFAULT_DURATIONS_S)}
    for name, sets in SPREAD.items():
        out[f"{name}-demo"] = ({30.0: [*DEMO_SET, *sets]}, DEMO_S)
        out[f"{name}-long"] = ({30.0: sets}, DEFAULT_DURATIONS_S)
    out["three-loads"] = ({m: [f"friction.coulomb_pos_nm={c}", f"friction.coulomb_neg_nm={c}"]
                           for m, c in COULOMB_BY_LOAD.items()}, DEFAULT_DURATIONS_S)
    return out


def coverage(sets_by_mass: dict[float, list[str]], durations: dict[str, float],
             n_seeds: int) -> dict[str, dict[str, int]]:
    """Per parameter (and load, on a day of several): intervals that hold the truth, and
    days without an interval, over n_seeds days."""
    counts: dict[str, dict[str, int]] = {}
    for seed in range(n_seeds):
        with tempfile.TemporaryDirectory() as tmp:
            recs, truth = simulate_day(sets_by_mass, durations, seed, Path(tmp))
        result = identify_recordings(recs)
        for mass, params in result.loads:
            for key in KEYS:
                name = key if len(result.loads) == 1 else f"{key}@{mass:g}kg"
                c = counts.setdefault(name, {"covered": 0, "no_interval": 0, "days": 0})
                c["days"] += 1
                est = params[key]
                c["no_interval"] += est.ci95 is None
                c["covered"] += est.covers(truth[mass][key])
    return counts


def speed() -> dict[str, float]:
    cfg = load_config()
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        paths = [simulate_experiment(cfg.experiments(), e, 50.0, Path(tmp) / f"{e}.mcap",
                                     duration_s=d, seed=k, start_ns=EPOCH_NS + k * 3600 * 10**9)
                 for k, (e, d) in enumerate(DAY_S.items())]
        read_recording(paths[-1], cfg.recording)  # warm the compiled splitter
        t0 = time.perf_counter()
        recs = [read_recording(p, cfg.recording) for p in paths]
        res["read_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        identify_recordings(recs)
        res["identify_s"] = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        sets, durations = cases()["three-loads"]
        recs, _ = simulate_day(sets, durations, 0, Path(tmp))
        t0 = time.perf_counter()
        identify_recordings(recs)
        res["identify_three_loads_s"] = time.perf_counter() - t0
    res["day_s"] = sum(DAY_S.values())
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--coverage", type=int, default=0, metavar="N", help="days per case")
    ap.add_argument("--cases", default=",".join(cases()), help="comma-separated")
    args = ap.parse_args()
    res = {"speed": speed()}
    if args.coverage:
        res["coverage"] = {name: coverage(*cases()[name], args.coverage)
                           for name in args.cases.split(",")}
    if args.json:
        print(json.dumps(res))
        return
    s = res["speed"]
    print(f"a {s['day_s']:g} s day at 50 kg: read {s['read_s']:.2f} s, identify "
          f"{s['identify_s']:.2f} s; three loads at the default durations: identify "
          f"{s['identify_three_loads_s']:.2f} s")
    for name, counts in res.get("coverage", {}).items():
        print(f"{name}: 95 % intervals holding the truth (days without an interval)")
        for key, c in counts.items():
            flag = "" if c["covered"] >= 0.85 * (c["days"] - c["no_interval"]) else "   < 85 %"
            print(f"  {key:42s} {c['covered']:3d} of {c['days'] - c['no_interval']:3d}"
                  f"  ({c['no_interval']}){flag}")


if __name__ == "__main__":
    main()
