"""The identified model on the recordings it came from and on held-out ones (issue 13,
must-show 3): a simulated day at 30 kg (default durations) of the configured rig, and of a
rig whose friction, buffer damping and ripple differ from the config; identified with the
default config; per closed-loop recording with load motion, the NRMSE fit (%) of the
tension and the drum speed for the identified model, the configured one, and the model
identified without that recording, and the residual tests' p-values.

    .venv/bin/python bench/model_check.py [--json]
"""

import argparse
import json
import tempfile
from pathlib import Path

from lowg.identify.run import identify
from lowg.pipeline.config import load_config
from lowg.recording import read_recording
from lowg.rig.experiments import DEFAULT_DURATIONS_S, EPOCH_NS, simulate_experiment

RIGS = {"configured": [],
        "other": ["friction.coulomb_pos_nm=3.0", "friction.coulomb_neg_nm=1.2",
                  "friction.viscous_nm_s_per_rad=0.09", "buffer.rod_damping_n_m_s_per_rad=0.8",
                  "ripple.noise_power=5e-4"]}


def check(overrides: list[str], folder: Path) -> dict:
    truth, cfg = load_config(overrides=overrides), load_config()
    recs = []
    for k, experiment in enumerate(DEFAULT_DURATIONS_S):
        path = simulate_experiment(truth.experiments(), experiment, 30.0,
                                   folder / f"{experiment}.mcap", seed=k,
                                   start_ns=EPOCH_NS + k * 3600 * 10**9)
        recs.append(read_recording(path, cfg.recording))
    result, _ = identify(recs, cfg.rig, cfg.identify, cfg.simulator)
    return result.model_check


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, overrides in RIGS.items():
            folder = Path(tmp) / name
            folder.mkdir()
            out[name] = check(overrides, folder)
    if args.json:
        print(json.dumps(out, indent=2))
        return

    def pct(x):
        return "  -  " if x is None else f"{x:6.1f}"
    for name, doc in out.items():
        print(f"rig {name} ({' '.join(RIGS[name]) or 'the config'}): check "
              f"{'passed' if doc['passed'] else 'FAILED'} (floor {doc['floor_pct']:g} %)")
        print("  recording              tension fit %: identified configured held-out | "
              "speed fit %: identified configured held-out | whiteness p, input p")
        for e in doc["recordings"]:
            print(f"  {e['recording']:22s} {pct(e['fit_tension_pct'])} "
                  f"{pct(e['fit_tension_pct_configured'])} {pct(e['fit_tension_pct_held_out'])}"
                  f" | {pct(e['fit_speed_pct'])} {pct(e['fit_speed_pct_configured'])} "
                  f"{pct(e['fit_speed_pct_held_out'])} | {e['whiteness_p']:.2g}, "
                  f"{e['input_correlation_p']:.2g}")


if __name__ == "__main__":
    main()
