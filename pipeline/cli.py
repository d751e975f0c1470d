"""The lowg command line: thin subcommands that call one library function each."""

import argparse
import json
import sys

from rig import tf_buffer, tf_torque_over_voltage, tf_torque_over_voltage_minimal
from rig.errors import LowgError

from .config import load_config

__all__ = ["main"]


def _model(args) -> int:
    cfg = load_config(args.config)
    p = cfg.rig.at_mass(args.mass)
    doc = {
        "mass_kg": p.mass_kg,
        "weight_n": p.weight_n,
        "k1_n_per_m": p.k1_n_per_m,
        "k2_n_per_m": p.k2_n_per_m,
        "buffer": {"inertia_kg_m": p.buffer_inertia_kg_m,
                   "damping_n_s_per_rad": p.buffer_damping_n_s_per_rad,
                   "stiffness_n_per_rad": p.buffer_stiffness_n_per_rad},
        "effective_drum_inertia_kg_m2": p.effective_inertia_kg_m2,
        "tf_torque_over_voltage": tf_torque_over_voltage(p).as_dict(),
        "tf_torque_over_voltage_minimal": tf_torque_over_voltage_minimal(p).as_dict(),
        "tf_buffer": tf_buffer(p).as_dict(),
    }
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    b = doc["buffer"]
    print(f"load {p.mass_kg:g} kg, weight {p.weight_n:g} N ({cfg.path})")
    print(f"  K1 {p.k1_n_per_m / 1e3:.4f} N/mm   K2 {p.k2_n_per_m / 1e3:.4f} N/mm")
    print(f"  buffer J_h {b['inertia_kg_m']:.4f} kg m   eta_h {b['damping_n_s_per_rad']:.4f} "
          f"N s/rad   K_h {b['stiffness_n_per_rad']:.4f} N/rad")
    print(f"  effective drum inertia {p.effective_inertia_kg_m2:.5f} kg m^2")
    for name in ("tf_torque_over_voltage", "tf_torque_over_voltage_minimal", "tf_buffer"):
        tf = doc[name]
        print(f"  {name}:\n    num {_poly(tf['num'])}\n    den {_poly(tf['den'])}")
    return 0


def _poly(coeffs) -> str:
    n = len(coeffs) - 1
    return " + ".join(f"{c:.6g} s^{n - i}" if n - i else f"{c:.6g}" for i, c in enumerate(coeffs))


def _reproduce(args) -> int:
    from rig.paper import PaperSetup, figures

    cfg = load_config(args.config)
    rows = figures(PaperSetup(cfg.rig, cfg.controller, cfg.scenarios, cfg.simulator))
    if args.json:
        print(json.dumps([r.__dict__ for r in rows], indent=2))
        return 0
    print(f"The paper's figures and ours ({cfg.path}):")
    for r in rows:
        print(f"  [{r.section}] {r.what}\n      paper: {r.paper}\n      ours:  {r.ours}")
    return 0


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="lowg", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    m = sub.add_parser("model", help="derived parameters and transfer functions for one load")
    m.add_argument("--mass", type=float, required=True, help="load mass, kg")
    m.add_argument("--json", action="store_true")
    m.add_argument("--config", help="rig config (default data/rig.toml)")
    m.set_defaults(run=_model)
    r = sub.add_parser("reproduce", help="the paper's figures beside ours, from simulation")
    r.add_argument("--json", action="store_true")
    r.add_argument("--config", help="rig config (default data/rig.toml)")
    r.set_defaults(run=_reproduce)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; a LowgError becomes one line on stderr and its exit code."""
    args = _parser().parse_args(argv)
    try:
        return args.run(args)
    except LowgError as exc:
        print(f"lowg: error: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(main())
