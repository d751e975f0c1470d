"""The lowg command line: thin subcommands that call one library function each."""

import _thread
import argparse
import signal
import sys
import threading
import traceback
from multiprocessing import resource_tracker
from pathlib import Path

from rig import tf_buffer, tf_torque_over_voltage, tf_torque_over_voltage_minimal
from rig.errors import LowgError
from rig.experiments import DEFAULT_DURATIONS_S, EPOCH_NS
from rig.jsonio import dumps

from .config import load_config
from .outputs import out_file, out_folder
from .progress import Bar

__all__ = ["EXIT_INTERNAL", "EXIT_INTERRUPTED", "main"]

EXIT_INTERNAL = 3  # a killed worker, a task past its limit, a bug (docs/nightly.md)
EXIT_INTERRUPTED = 130  # SIGINT, as a shell reports it (128 + 2)
CANDIDATE = ("a candidate table: not validated, not deployed; lowg validate judges it, "
             "lowg nightly deploys only tables that pass")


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
        print(dumps(doc), end="")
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
        print(dumps([r.__dict__ for r in rows]), end="")
        return 0
    print(f"The paper's figures and ours ({cfg.path}):")
    for r in rows:
        print(f"  [{r.section}] {r.what}\n      paper: {r.paper}\n      ours:  {r.ours}")
    return 0


def _simulate(args) -> int:
    from rig.experiments import simulate_experiment

    cfg = load_config(args.config, args.set)
    setup = cfg.experiments()
    if args.day:
        for k, (mass, experiment) in enumerate(
                (m, e) for m in args.masses for e in DEFAULT_DURATIONS_S):
            out = args.day / f"{experiment}_{mass:g}kg.mcap"
            simulate_experiment(setup, experiment, mass, out, duration_s=args.duration,
                                seed=args.seed + k, start_ns=EPOCH_NS + k * 3600 * 10**9)
            print(out)
        return 0
    if not (args.experiment and args.mass is not None and args.out):
        raise LowgError("simulate needs --experiment, --mass and --out, or --day DIR")
    print(simulate_experiment(setup, args.experiment, args.mass, args.out,
                              duration_s=args.duration, seed=args.seed))
    return 0


def _inspect(args) -> int:
    from rig.recording import read_recording

    cfg = load_config(args.config)
    rec = read_recording(args.file, cfg.recording, salvage=args.salvage)
    kind = rec.rig.get("format") or ("rosbag2" if rec.path.is_dir() else "MCAP")
    doc = {
        "file": str(rec.path), "valid": True, "format": kind,
        "parts": [str(p) for p in rec.parts], "duration_s": rec.duration_s,
        "start_time_ns": rec.start_time_ns, "rig": rec.rig, "sources": rec.sources,
        "checks": rec.checks, "topics": rec.topics, "metadata": rec.metadata,
        "repairs": [r.__dict__ for r in rec.repairs], "lost": rec.lost,
        "signals": [c for c in rec.data.columns if c != "time_s"],
    }
    if args.json:
        print(dumps(doc), end="")
        return 0
    parts = f" ({len(rec.parts)} parts)" if len(rec.parts) > 1 else ""
    print(f"{rec.path}: valid {kind} recording{parts}, {rec.duration_s:.3f} s")
    print(f"  rig {rec.rig['rig_id']}, load {rec.load_mass_kg:g} kg, experiment "
          f"{rec.experiment}, controller {rec.rig['controller']}")
    for key, source in rec.sources.items():
        if source != "the 'rig' metadata record":
            print(f"  {key}: {source}")
    for topic, info in rec.topics.items():
        rate = f"{info['rate_hz']:.1f} Hz" if "rate_hz" in info else "on change"
        print(f"  {topic:18s} {info['messages']:8d} messages  {rate}")
    print(f"  checks: {', '.join(f'{k} {v}' for k, v in rec.checks.items()) or 'none'}")
    print(f"  repairs: {', '.join(f'{r.kind} {r.topic} {r.count}' for r in rec.repairs) or 'none'}")
    if rec.lost:
        print(f"  salvaged: {rec.lost}")
    if rec.truth:
        print(f"  truth: {len(rec.truth)} parameters (simulated recording)")
    return 0


def _identify(args) -> int:
    from identify.run import identify, write_outputs
    from rig.recording import read_recording

    cfg = load_config(args.config)
    recs = [read_recording(path, cfg.recording) for path in args.recordings]
    result, fit_data = identify(recs, cfg.rig, cfg.identify)
    path = write_outputs(result, fit_data, args.out)
    for dup in result.diagnostics["duplicates"]:
        print(f"  left out {dup['recording']}: {dup['why']} as {dup['same_as']}")
    for name, est in result.parameters.items():
        ci = f"[{est.ci95[0]:.5g}, {est.ci95[1]:.5g}]" if est.ci95 else "-"
        flag = "" if est.identified else f"  NOT IDENTIFIED: {est.note}"
        value = "-" if est.value is None else f"{est.value:.5g}"
        print(f"  {name:32s} {value:>12s} {est.unit:10s} 95 % {ci}{flag}")
    for name, model in result.load_models.items():
        groups = ", ".join(f"{g['load_mass_kg']:g} kg {g['value']:.5g}" for g in model["groups"])
        print(f"  {name} over the loads: {model['kind'].replace('_', ' ')} (each load: {groups})")
    for h in result.ripple_harmonics:
        print(f"  ripple harmonic order {h['order']}: {h['amplitude_nm']:.4g} N m, phase "
              f"{h['phase_rad']:.3f} rad")
    print(path)
    return 0


def _tune(args) -> int:
    from identify.result import read_identified, relative_half_widths, rig_with
    from tune.export import file_sha256, write_gains
    from tune.run import tune_loads

    cfg = load_config(args.config)
    rig, identified = cfg.rig, None
    inputs = []
    if args.identified:
        path = Path(args.identified)
        identified = read_identified(path)
        rig = rig_with(rig, identified)
        inputs.append({"path": str(path), "sha256": file_sha256(path)})
    with Bar("tune", quiet=args.quiet) as bar:
        schedule = tune_loads(rig, cfg.controller, cfg.scenarios, cfg.simulator, cfg.tune,
                              cfg.margins, cfg.stress, cfg.validate.criteria(),
                              relative_ci=relative_half_widths(identified), n_jobs=args.jobs,
                              scheduler=args.scheduler, progress=bar)
    doc = write_gains(schedule, args.out, rig=rig, controller=cfg.controller, run_id=None,
                      provenance={"inputs": inputs, "config": str(cfg.path),
                                  "config_sha256": file_sha256(cfg.path), "seed": cfg.tune.seed,
                                  "candidate": CANDIDATE})
    for row in doc["rows"]:
        print(f"  {row['mass_kg']:5g} kg: kp {row['kp_v_per_nm']:.3g} ki {row['ki_v_per_nm_s']:.3g}"
              f" kd {row['kd_v_s_per_nm']:.3g} eta {row['eta_p']:g}/{row['eta_i']:g}/"
              f"{row['eta_d']:g} ({row['learning']}); margins: gain {row['gain_margin']:.2f}, "
              f"phase {row['phase_margin_deg']:.0f} deg, delay {row['delay_margin_periods']:.2f} "
              f"periods, M_s {row['sensitivity_peak']:.2f}; nominal score "
              f"{row['score_nominal_n_s']:.3f} N s (PID {row['score_pid_n_s']:.3f}, PID+FF "
              f"{row['score_pid_ff_n_s']:.3f}, default RBF-PID "
              f"{row['score_default_rbf_pid_n_s']:.3f}), worst stress case "
              f"{row['score_worst_case_n_s']:.3f}")
    print(args.out / "gains.json", doc["content_sha256"], f"({CANDIDATE})")
    return 0


def _nightly(args) -> int:
    from .rigs import run_rigs, worst

    nights = run_rigs(args.runs, logs=args.logs, config=args.config, overrides=args.set,
                      rig=args.rig, quiet=args.quiet, accept_drift=args.accept_drift,
                      command=sys.argv, done=_rig_told)
    return worst([n.code for n in nights])


def _rig_told(night) -> None:
    """One rig's night on the terminal: failures, parameters not identified, drift and
    review reasons, the report, then one verdict line (stdout; an error on stderr)."""
    from identify.result import read_identified

    from .runs import read_run, verdict_status

    if night.run is None:
        if night.error:
            print(f"lowg: error: rig {night.rig_id}: {night.error}", file=sys.stderr)
        print(f"{night.rig_id}: {night.note or f'ended in an error (exit {night.code})'}")
        return
    doc = read_run(night.run / "run.json")
    v = doc["verdict"]
    params = read_identified(night.run / "identify" / "identified.json")["parameters"]
    for failure in v["failures"]:
        print(f"  FAILED {failure}")
    for name in v["unidentified"]:
        note = params[name].get("note") or "no reason given"
        print(f"  {name}: {note if 'not identified' in note else 'not identified: ' + note}")
    for line in v.get("drift", []):
        print(f"  drift{' (accepted)' if v.get('accepted_drift') else ''}: {line}")
    for line in v.get("review", []):
        if line not in v.get("drift", []):
            print(f"  review: {line}")
    print(night.run / "report.html")
    only_drift = set(v.get("review", [])) <= set(v.get("drift", []))
    verdict = {"passed": f"deployed, run {doc['run_id']}"
                         + (" (drift accepted)" if v.get("accepted_drift") else ""),
               "validation failed": "validation failed, nothing deployed",
               "needs review": "needs review, nothing deployed (the reasons above)"
                               + ("; --accept-drift deploys a table that only drift stopped"
                                  if only_drift else "")}
    print(f"{night.rig_id}: {verdict[verdict_status(v)]}")


def _history(args) -> int:
    from .rigs import rig_stores
    from .runs import deployed_run, read_history

    doc = {}
    for rig_id, store in rig_stores(args.runs, args.rig).items():
        now = deployed_run(store)
        doc[rig_id] = [{**row, "deployed_now": row["run_id"] == now}
                       for row in read_history(store)]
    if args.json:
        print(dumps(doc), end="")
        return 0
    if not doc:
        print(f"{args.runs}: no runs of any rig")
    for rig_id, rows in doc.items():
        print(f"{rig_id}: {len(rows)} run{'s' * (len(rows) != 1)} ({Path(args.runs) / rig_id})")
        for row in rows:
            flags = ["deployed" if row["deployed"] else "not deployed"]
            flags += ["drift accepted"] * row["accepted_drift"]
            if row["rolled_back"]:
                flags.append(f"rolled back {row['rolled_back']['at']} to "
                             f"{row['rolled_back']['to']}")
            flags += ["deployed now"] * row["deployed_now"]
            print(f"  {row['created_at']}  {row['run_id']}  {row['status']}; {', '.join(flags)}")
            print("    identified: " + (", ".join(f"{k} {v:.4g}" for k, v in
                                                    row["parameters"].items()) or "none"))
            print("    judged peaks (N): " + (", ".join(
                f"{k} {'-' if v is None else f'{v:.3g}'}" for k, v in row["metrics"].items()
                if not k.endswith("/stress")) or "none"))
    return 0


def _rollback(args) -> int:
    from .rigs import rollback

    rig_id, old, now = rollback(args.runs, args.rig)
    print(f"{rig_id}: rolled back; deployed again: the table of run {now} (that of {old} is "
          "kept beside it)")
    return 0


def _validate(args) -> int:
    from identify.result import read_identified, rig_with
    from reports.validate import validate_gains
    from tune.table import read_gains

    from .nightly import write_validation

    cfg = load_config(args.config)
    identified = read_identified(Path(args.identified))
    gains = read_gains(args.gains, loads_kg=cfg.tune.loads_kg,
                       sample_time_s=cfg.controller.sample_time_s)
    doc, traces = validate_gains(gains, rig_with(cfg.rig, identified), identified,
                                 cfg.controller, cfg.scenarios, cfg.simulator, cfg.validate,
                                 cfg.margins, cfg.stress)
    write_validation(args.out, doc, traces)
    for failure in doc["failures"]:
        print(f"  FAILED {failure}")
    print(args.out / "validation.json", "passed" if doc["passed"] else "failed")
    return 0 if doc["passed"] else 1


def _firmware(args) -> int:
    from tune.firmware import write_firmware
    from tune.table import read_gains

    cfg = load_config(args.config)
    doc = read_gains(Path(args.gains))
    folder = write_firmware(doc, Path(args.out), rig=cfg.rig, scenarios=cfg.scenarios,
                            simulator=cfg.simulator, sensors=cfg.sensors, seed=args.seed)
    print(f"{folder.path}: the table of rig {doc['rig_id']}, run {doc['run_id'] or 'none'} "
          f"({doc['content_sha256'][:12]}), {len(doc['rows'])} rows; {len(folder.vectors)} "
          f"golden vectors, {folder.samples} samples; check with: make -C {folder.path} test")
    return 0


def _report(args) -> int:
    from reports.html import render_report

    run = Path(args.run_dir)
    if not (run / "run.json").is_file():
        raise LowgError(f"{run}: not a run folder (no run.json)")
    print(render_report(run))
    return 0


def _positive_int(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of at least 1")
    return int(text)


def _seed(text: str) -> int:
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of at least 0")
    return int(text)


def _masses(text: str) -> list[float]:
    try:
        return [float(m) for m in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not comma-separated masses in kg, "
                                         "e.g. 10,30,50") from None


def _checked(check):
    """An argparse type from an output check: its LowgError as a usage error."""
    def convert(text: str) -> Path:
        try:
            return check(text)
        except LowgError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return convert


_folder, _file = _checked(out_folder), _checked(out_file)


class _Parser(argparse.ArgumentParser):
    """Usage mistakes as one line, like every other user mistake."""

    def error(self, message: str):
        print(f"lowg: error: {message}", file=sys.stderr)
        sys.exit(2)


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="lowg", description=__doc__)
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
    s = sub.add_parser("simulate", help="simulate rig experiments and write recordings")
    s.add_argument("--experiment", choices=list(DEFAULT_DURATIONS_S))
    s.add_argument("--mass", type=float, help="load mass, kg")
    s.add_argument("--duration", type=float, help="s (default per experiment)")
    s.add_argument("--seed", type=_seed, default=0)
    s.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override a config value, e.g. friction.coulomb_pos_nm=1.5")
    s.add_argument("--out", type=_file, help="the .mcap file to write")
    s.add_argument("--day", type=_folder, metavar="DIR",
                   help="one recording per experiment and mass")
    s.add_argument("--masses", type=_masses, default="10,30,50",
                   help="with --day: kg, comma-separated")
    s.add_argument("--config", help="rig config (default data/rig.toml)")
    s.set_defaults(run=_simulate)
    i = sub.add_parser("inspect", help="check a recording and say what it holds")
    i.add_argument("file", help="an .mcap file or a rosbag2 folder")
    i.add_argument("--json", action="store_true")
    i.add_argument("--salvage", action="store_true", help="read the intact part of a cut file")
    i.add_argument("--config", help="rig config (default data/rig.toml)")
    i.set_defaults(run=_inspect)
    d = sub.add_parser("identify", help="friction, ripple and buffer from recordings")
    d.add_argument("recordings", nargs="+", metavar="REC", help=".mcap files or rosbag2 folders")
    d.add_argument("--out", type=_folder, required=True, metavar="DIR")
    d.add_argument("--config", help="rig config (default data/rig.toml)")
    d.set_defaults(run=_identify)
    t = sub.add_parser("tune", help="RBF-PID gain schedule over load, exported")
    t.add_argument("--identified", metavar="identified.json",
                   help="identified rig (default: the configured rig)")
    t.add_argument("--jobs", type=_positive_int,
                   help="parallel workers (default [tune] n_jobs)")
    t.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the tasks on this Dask cluster, e.g. tcp://10.0.0.5:8786")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument("--out", type=_folder, required=True, metavar="DIR")
    t.add_argument("--config", help="rig config (default data/rig.toml)")
    t.set_defaults(run=_tune)
    _nightly_parser(sub)
    _history_parser(sub)
    _rollback_parser(sub)
    v = sub.add_parser("validate", help="validate a gain table on the identified plant")
    v.add_argument("--gains", required=True, metavar="gains.json")
    v.add_argument("--identified", required=True, metavar="identified.json")
    v.add_argument("--out", type=_folder, required=True, metavar="DIR")
    v.add_argument("--config", help="rig config (default data/rig.toml)")
    v.set_defaults(run=_validate)
    f = sub.add_parser("firmware", help="the C header, reference controller and golden "
                                        "vectors of a gain table")
    f.add_argument("--gains", required=True, metavar="gains.json")
    f.add_argument("--out", required=True, metavar="DIR")
    f.add_argument("--seed", type=int, default=0, help="noise seed of the golden runs")
    f.add_argument("--config", help="rig config: the plant of the golden runs "
                                    "(default data/rig.toml)")
    f.set_defaults(run=_firmware)
    p = sub.add_parser("report", help="re-render a run folder's report, computing nothing")
    p.add_argument("run_dir", metavar="RUN")
    p.set_defaults(run=_report)
    return ap


def _nightly_parser(sub) -> None:
    n = sub.add_parser("nightly", help="identify, tune, validate, report, deploy: each rig in "
                                       "RUNS/<rig_id>/")
    n.add_argument("--logs", metavar="DIR", help="the day's recordings (default: simulate one)")
    n.add_argument("--runs", type=_folder, default="runs", metavar="RUNS",
                   help="runs folders, one per rig (default runs)")
    n.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override a config value")
    n.add_argument("--quiet", action="store_true", help="no progress on the terminal")
    n.add_argument("--config", help="rig config, or a folder of <rig_id>.toml, one per rig "
                                    "(default data/rig.toml)")
    n.add_argument("--rig", metavar="ID", help="only this rig of the config folder")
    n.add_argument("--accept-drift", action="store_true",
                   help="deploy a table that passed validation but drifted from the history "
                        "(recorded as accepted)")
    n.set_defaults(run=_nightly)


def _store_parser(sub, name: str, about: str, rig_help: str, run) -> argparse.ArgumentParser:
    """A subcommand on the rigs' runs folders: --runs and --rig."""
    c = sub.add_parser(name, help=about)
    c.add_argument("--runs", default="runs", metavar="RUNS", help="runs folders (default runs)")
    c.add_argument("--rig", metavar="ID", help=rig_help)
    c.set_defaults(run=run)
    return c


def _history_parser(sub) -> None:
    _store_parser(sub, "history", "the runs of each rig: verdict, deployed, identified values, "
                  "judged peaks", "this rig only (default every rig in RUNS)", _history
                  ).add_argument("--json", action="store_true")


def _rollback_parser(sub) -> None:
    _store_parser(sub, "rollback", "deploy again the table deployed before the current one",
                  "the rig (needed when RUNS holds several)", _rollback)


def _sigint_to_main_thread() -> None:
    """Ctrl-C as KeyboardInterrupt in this process's main thread only. SIGINT is blocked
    before any worker process or thread exists, so the tuning's workers (which inherit the
    mask, even through exec) never print a traceback of their own when the terminal sends
    it to the whole process group; a watcher thread takes each SIGINT and interrupts the
    main thread, which ends the workers as before.

    The stdlib's resource tracker is started first: starting it unblocks SIGINT in the
    calling thread (multiprocessing/resource_tracker.py, SIG_UNBLOCK after its spawn), which
    would undo the block when loky starts it with the workers.
    """
    resource_tracker.ensure_running()
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})

    def watch() -> None:
        while True:
            signal.sigwait({signal.SIGINT})
            _thread.interrupt_main(signal.SIGINT)

    threading.Thread(target=watch, name="lowg-sigint", daemon=True).start()


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand. A LowgError becomes one line on stderr and its exit code (2 bad
    input, 3 internal failure, 75 runs folder busy); SIGINT one line and 130; anything else
    is a bug: its traceback, then one line, and 3."""
    args = _parser().parse_args(argv)
    _sigint_to_main_thread()
    try:
        return args.run(args)
    except LowgError as exc:
        print(f"lowg: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("lowg: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # a bug: say so, and not with the exit status of a verdict
        traceback.print_exc()
        print(f"lowg: internal error (a bug in lowg): {type(exc).__name__}: {exc}",
              file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
