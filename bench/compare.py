"""The four controllers of a validation, per load, nominal and over the stress set (issue 10,
must-show 3): the tuned table, its rows with learning frozen, the paper's PID and PID + FF.

Reads a run folder's validate/validation.json (computes nothing) and prints, per load and
controller, the paper's case (peak and RMS of the 10 ms-averaged error, settling into 1 N
after the disturbance) and the sweep's peak, on the nominal plant and the worst over the
stress set (a diverged case shows as "div", a settling that never happens as "never").

    .venv/bin/python bench/compare.py RUN [--json]
"""

import argparse
import json
from pathlib import Path

NAMES = {"rbf_pid_ff": "tuned", "frozen": "frozen", "pid": "PID", "pid_ff": "PID+FF"}


def summary(doc: dict) -> list[dict]:
    """Per load and controller: nominal and worst-over-stress metrics."""
    out = []
    cases = [c for c in doc["cases"] if c["stress"] != "halfway"]
    for mass in sorted({c["mass_kg"] for c in cases}):
        for ctrl in NAMES:
            mine = [c for c in cases if c["mass_kg"] == mass and c["controller"] == ctrl]
            row = {"mass_kg": mass, "controller": NAMES[ctrl]}
            for scenario, metric in (("paper", "peak_error_n"), ("paper", "rms_error_n"),
                                     ("paper", "settle_1n_s"), ("sweep", "peak_error_n")):
                values = {c["stress"]: c["metrics"][metric] for c in mine
                          if c["scenario"] == scenario}
                diverged = [k for k, c in ((c["stress"], c) for c in mine
                                           if c["scenario"] == scenario)
                            if c["metrics"]["rms_error_n"] is None]
                stressed = [v for k, v in values.items() if k != "nominal"]
                row[f"{scenario}_{metric}"] = values.get("nominal")
                row[f"{scenario}_{metric}_worst"] = (
                    "div" if diverged else "never" if None in stressed
                    else max(stressed, default=None))
            out.append(row)
    return out


def _cell(x) -> str:
    if isinstance(x, str):
        return x
    return "never" if x is None else f"{x:.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = summary(json.loads((args.run / "validate" / "validation.json").read_text()))
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print("load  controller | paper: peak (worst)   rms (worst)   settle 1 N (worst) | "
          "sweep: peak (worst)")
    for r in rows:
        print(f"{r['mass_kg']:4g}  {r['controller']:10s} | "
              f"{_cell(r['paper_peak_error_n'])} ({_cell(r['paper_peak_error_n_worst'])})  "
              f"{_cell(r['paper_rms_error_n'])} ({_cell(r['paper_rms_error_n_worst'])})  "
              f"{_cell(r['paper_settle_1n_s'])} ({_cell(r['paper_settle_1n_s_worst'])}) | "
              f"{_cell(r['sweep_peak_error_n'])} ({_cell(r['sweep_peak_error_n_worst'])})")


if __name__ == "__main__":
    main()
