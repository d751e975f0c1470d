"""The lowg command line: thin subcommands that call one library function each."""

import _thread
import argparse
import contextlib
import logging
import os
import signal
import sys
import textwrap
import threading
import traceback
from importlib.metadata import version
from multiprocessing import resource_tracker
from pathlib import Path

import psutil
import scipy.linalg  # noqa: F401 (its BLAS loaded, so that _one_blas_thread limits it)
from threadpoolctl import threadpool_limits

from lowg.core.errors import (
    ConfigError,
    ExitStatus,
    LowgError,
    UsageError,
    cannot_write,
    worst,
    write_error,
)
from lowg.core.jsonio import dumps
from lowg.rig.scenarios import DEFAULT_DURATIONS_S

from .config import load_config
from .outputs import out_file, out_folder, out_path
from .progress import TaskBar

__all__ = ["CONFIG_ENV", "RUNS_ENV", "main", "runs_default"]

CONFIG_ENV, RUNS_ENV = "LOWG_CONFIG", "LOWG_RUNS"  # the defaults of --config and --runs


def _config_path(args) -> str | None:
    """--config, else $LOWG_CONFIG, else None (the packaged default)."""
    return args.config or os.environ.get(CONFIG_ENV) or None


def _config(args):
    """The rig config of a subcommand, with its --set overrides."""
    return load_config(_config_path(args), args.set)


def _print_json(doc) -> int:
    """A subcommand's results as one JSON document on stdout; exit status 0."""
    print(dumps(doc), end="")
    return ExitStatus.DONE


CANDIDATE = ("a candidate table: not validated, not deployed; lowg validate judges it, "
             "lowg nightly deploys only tables that pass")


def _model(args) -> int:
    from lowg.rig import tf_buffer, tf_torque_over_voltage, tf_torque_over_voltage_minimal

    cfg = _config(args)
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
        return _print_json(doc)
    b = doc["buffer"]
    print(f"load {p.mass_kg:g} kg, weight {p.weight_n:g} N ({cfg.path})")
    print(f"  K1 {p.k1_n_per_m / 1e3:.4f} N/mm   K2 {p.k2_n_per_m / 1e3:.4f} N/mm")
    print(f"  buffer J_h {b['inertia_kg_m']:.4f} kg m   eta_h {b['damping_n_s_per_rad']:.4f} "
          f"N s/rad   K_h {b['stiffness_n_per_rad']:.4f} N/rad")
    print(f"  effective drum inertia {p.effective_inertia_kg_m2:.5f} kg m^2")
    for name in ("tf_torque_over_voltage", "tf_torque_over_voltage_minimal", "tf_buffer"):
        tf = doc[name]
        print(f"  {name}:\n    num {_poly(tf['num'])}\n    den {_poly(tf['den'])}")
    return ExitStatus.DONE


def _poly(coeffs) -> str:
    n = len(coeffs) - 1
    return " + ".join(f"{c:.6g} s^{n - i}" if n - i else f"{c:.6g}" for i, c in enumerate(coeffs))


def _reproduce(args) -> int:
    from lowg.rig.paper import PaperSetup, figures

    cfg = _config(args)
    rows = figures(PaperSetup(cfg.rig, cfg.controller, cfg.scenarios, cfg.simulator))
    if args.json:
        return _print_json([r.__dict__ for r in rows])
    print(f"The paper's figures and ours ({cfg.path}):")
    for r in rows:
        print(f"  [{r.section}] {r.what}\n      paper: {r.paper}\n      ours:  {r.ours}")
    return ExitStatus.DONE


def _simulate(args) -> int:
    from lowg.rig.experiments import simulate_experiment

    if args.fleet is not None:
        from .fleet import simulate_fleet

        if args.day or args.experiment or args.mass is not None or args.out is None:
            raise UsageError("simulate --fleet N needs --out DIR, and neither --day, "
                             "--experiment nor --mass")
        written = simulate_fleet(out_folder(args.out), args.fleet, seed=args.seed,
                                 masses=args.masses, config=_config_path(args),
                                 overrides=args.set, duration_s=args.duration)
        if args.json:
            return _print_json({"files": [str(w) for w in written]})
        print(f"{args.out}: {args.fleet} rigs, {len(written)} files (configs/, day/, truth.json)")
        return ExitStatus.DONE
    cfg = _config(args)
    if not args.day and not (args.experiment and args.mass is not None and args.out):
        raise UsageError("simulate needs --experiment, --mass and --out, or --day DIR, or "
                         "--fleet N --out DIR")
    if args.out is not None:
        out_file(args.out)
    if args.day:
        from .stages import simulate_day

        written = simulate_day(cfg, args.day, args.masses, seed=args.seed,
                               duration_s=args.duration)
        if not args.json:
            print("\n".join(map(str, written)))
    else:
        written = [simulate_experiment(cfg.experiments(), args.experiment, args.mass, args.out,
                                       duration_s=args.duration, seed=args.seed)]
        if not args.json:
            print(written[0])
    return _print_json({"recordings": [str(w) for w in written]}) if args.json else 0


def _inspect(args) -> int:
    from lowg.recording import read_recording

    cfg = _config(args)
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
        return _print_json(doc)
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
    return ExitStatus.DONE


def _identify(args) -> int:
    from lowg.identify.run import identify, write_outputs
    from lowg.recording import read_recording

    cfg = _config(args)
    recs = [read_recording(path, cfg.recording) for path in args.recordings]
    result, fit_data = identify(recs, cfg.rig, cfg.identify, cfg.simulator)
    path = write_outputs(result, fit_data, args.out)
    if args.json:
        return _print_json({"identified_json": str(path), **result.as_dict()})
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
    return ExitStatus.DONE


def _tune(args) -> int:
    from lowg.tune.export import file_sha256, write_gains
    from lowg.tune.parallel import Workers

    from .stages import tune

    cfg = _config(args)
    rig, identified = cfg.rig, None
    inputs = []
    if args.identified:
        path = Path(args.identified)
        identified, rig = _identified_rig(rig, path)
        inputs.append({"path": str(path), "sha256": file_sha256(path)})
    with TaskBar("tune", quiet=args.quiet or args.json) as bar, \
            Workers(args.jobs or cfg.tune.n_jobs, scheduler=args.scheduler) as workers:
        schedule = tune(cfg, rig, identified, workers=workers, progress=bar)
    doc = write_gains(schedule, args.out, rig=rig, controller=cfg.controller, run_id=None,
                      provenance={"inputs": inputs, "config": str(cfg.path),
                                  "config_sha256": file_sha256(cfg.path), "seed": cfg.tune.seed,
                                  "candidate": CANDIDATE})
    if args.json:
        return _print_json({"gains_json": str(args.out / "gains.json"), **doc})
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
    return ExitStatus.DONE


def _nightly(args) -> int:
    from .rigs import run_rigs

    nights = run_rigs(args.runs, logs=args.logs, config=_config_path(args), overrides=args.set,
                      rig=args.rig, quiet=args.quiet or args.json, accept_drift=args.accept_drift,
                      command=sys.argv, jobs=args.jobs, scheduler=args.scheduler,
                      at_once=args.rigs_at_once,
                      done=None if args.json else _rig_told)
    code = worst([n.code for n in nights])
    if args.json:
        _print_json({"exit_code": code, "rigs": [_rig_json(n) for n in nights]})
    return code


def _rig_json(night) -> dict:
    """One rig's night as --json prints it."""
    from .runs import read_run

    doc = {"rig_id": night.rig_id, "exit_code": night.code, "error": night.error,
           "note": night.note, "run": None, "report": None, "verdict": None}
    if night.run is not None:
        doc.update(run=str(night.run), report=str(night.run / "report.html"),
                   verdict=read_run(night.run / "run.json")["verdict"])
    return doc


def _rig_told(night) -> None:
    """One rig's night on the terminal: failures, parameters not identified, drift and
    review reasons, the report, then one verdict line (stdout; an error on stderr)."""
    from lowg.identify.result import read_identified

    from .runs import read_run, verdict_status

    if night.run is None:
        if night.error:
            print(f"lowg: error: rig {night.rig_id}: {night.error}", file=sys.stderr)
        print(f"{night.rig_id}: {night.note or f'ended in an error (exit {night.code})'}")
        return
    doc = read_run(night.run / "run.json")
    v = doc["verdict"]
    params = read_identified(night.run / "identify" / "identified.json").parameters
    for failure in v["failures"]:
        print(f"  FAILED {failure}")
    for line in v.get("reach", []):
        print(f"  reach {line}")
    for name in v["unidentified"]:
        note = params[name].note or "no reason given"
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
    from .rigs import rigs_history

    doc = rigs_history(args.runs, args.rig)
    if args.json:
        return _print_json(doc)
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
            flags += ["its run folder is gone (deleted?): the row is all that is left"] * (
                not row["folder_kept"])
            print(f"  {row['created_at']}  {row['run_id']}  {row['status']}; {', '.join(flags)}")
            print("    identified: " + (", ".join(f"{k} {v:.4g}" for k, v in
                                                    row["parameters"].items()) or "none"))
            print("    judged peaks (N): " + (", ".join(
                f"{k} {'-' if v is None else f'{v:.3g}'}" for k, v in row["metrics"].items()
                if not k.endswith("/stress")) or "none"))
    return ExitStatus.DONE


def _rollback(args) -> int:
    from .rigs import rollback

    rig_id, old, now = rollback(args.runs, args.rig)
    print(f"{rig_id}: rolled back; deployed again: the table of run {now} (that of {old} is "
          "kept beside it)")
    return ExitStatus.DONE


def _identified_rig(rig, path: Path):
    """The identified document in ``path`` and the rig with its values put in; a value the
    rig cannot have is one line naming the file (the config's range beside it)."""
    from lowg.identify.result import read_identified, rig_with

    identified = read_identified(path)
    try:
        return identified, rig_with(rig, identified)
    except ConfigError as exc:
        raise ConfigError(f"{path}: a value the rig cannot have: {exc}") from None


def _validate(args) -> int:
    from lowg.reports.validate import reach_lines

    from .nightly import write_validation
    from .stages import read_table, validate

    cfg = _config(args)
    identified, rig = _identified_rig(cfg.rig, Path(args.identified))
    doc, traces = validate(cfg, read_table(cfg, args.gains), rig, identified)
    write_validation(args.out, doc, traces)
    if args.json:
        _print_json({"validation_json": str(args.out / "validation.json"),
                     "passed": doc["passed"], "failures": doc["failures"]})
        return ExitStatus.DONE if doc["passed"] else ExitStatus.VALIDATION_FAILED
    for failure in doc["failures"]:
        print(f"  FAILED {failure}")
    for line in reach_lines(doc):
        print(f"  reach {line}")
    print(args.out / "validation.json", "passed" if doc["passed"] else "failed")
    return ExitStatus.DONE if doc["passed"] else ExitStatus.VALIDATION_FAILED


def _firmware(args) -> int:
    from lowg.tune.firmware import write_firmware
    from lowg.tune.table import read_gains

    cfg = _config(args)
    doc = read_gains(Path(args.gains))
    folder = write_firmware(doc, args.out, rig=cfg.rig, scenarios=cfg.scenarios,
                            simulator=cfg.simulator, sensors=cfg.sensors, seed=args.seed)
    if args.json:
        return _print_json({"folder": str(folder.path), "rig_id": doc["rig_id"],
                            "run_id": doc["run_id"], "content_sha256": doc["content_sha256"],
                            "rows": len(doc["rows"]), "vectors": len(folder.vectors),
                            "samples": folder.samples})
    print(f"{folder.path}: the table of rig {doc['rig_id']}, run {doc['run_id'] or 'none'} "
          f"({doc['content_sha256'][:12]}), {len(doc['rows'])} rows; {len(folder.vectors)} "
          f"golden vectors, {folder.samples} samples; check with: make -C {folder.path} test")
    return ExitStatus.DONE


def _report(args) -> int:
    from lowg.reports.html import ASSETS, render_report

    run = Path(args.run_dir)
    if not (run / "run.json").is_file():
        raise UsageError(f"{run}: not a run folder (no run.json)")
    assets = run.resolve().parent / ASSETS
    had = assets.exists()
    page = render_report(run, standalone=args.standalone)
    if not had and assets.exists():  # outside the run folder: say so
        print(f"lowg: note: wrote {assets}/, beside the run folder: the page's plotly.js, "
              "shared by the run folders there (--standalone: one page with it inside)",
              file=sys.stderr)
    if args.json:
        return _print_json({"report": str(page)})
    print(page)
    return ExitStatus.DONE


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


_folder, _path = _checked(out_folder), _checked(out_path)


class _Parser(argparse.ArgumentParser):
    """Usage mistakes as one line, like every other user mistake."""

    def error(self, message: str):
        print(f"lowg: error: {message}", file=sys.stderr)
        sys.exit(ExitStatus.BAD_INPUT)


# Each subcommand: its one-line help, a description and examples (``lowg CMD --help``).
COMMANDS = {
    "model": ("derived parameters and transfer functions for one load",
              "The rig's derived parameters at one load (springs, buffer constants, the "
              "effective drum inertia) and its transfer functions, from the config alone.",
              ["lowg model --mass 30", "lowg model --mass 50 --json | jq .buffer"]),
    "reproduce": ("the paper's figures beside ours, from simulation",
                  "Simulate the paper's cases and print each of its figures beside ours "
                  "(docs/model.md's table).", ["lowg reproduce", "lowg reproduce --json"]),
    "simulate": ("simulate rig experiments and write recordings",
                 "Simulated rig recordings (lowg-rig-log/1 MCAP), one experiment, or a whole "
                 "day of every experiment at each load.",
                 ["lowg simulate --experiment hold --mass 30 --out hold.mcap",
                  "lowg simulate --day day/ --masses 10,30,50",
                  "lowg simulate --day day/ --set friction.coulomb_pos_nm=2.5"]),
    "inspect": ("check a recording and say what it holds",
                "Read a recording as identification would: topics, rates, metadata, where "
                "the rig facts came from, CRCs checked, repairs and validity.",
                ["lowg inspect data/day/hold_30kg.mcap", "lowg inspect BAG/ --json | jq .topics",
                 "lowg inspect cut.mcap --salvage"]),
    "identify": ("friction, ripple and buffer from recordings",
                 "Identify friction, torque ripple, buffer and loop delay from a day's "
                 "recordings (per load and over the loads), each with its 95 % interval: "
                 "DIR/identified.json and the fit data beside it.",
                 ["lowg identify day/*.mcap --out ident/",
                  "lowg identify RUN/day/*.mcap --config RUN/config.toml --out ident/"]),
    "tune": ("RBF-PID gain schedule over load, exported",
             "Tune the RBF-PID gain schedule over the configured loads on the identified "
             "plant and export DIR/gains.json, gains.csv and gains.h (docs/tune.md).",
             ["lowg tune --identified RUN/identify/identified.json --out tuned/",
              "lowg tune --config RUN/config.toml --identified RUN/identify/identified.json "
              "--out tuned/ --jobs 2"]),
    "nightly": ("identify, tune, validate, report, deploy: each rig in RUNS/<rig_id>/",
                "The whole job, each rig in a new run folder RUNS/<rig_id>/<UTC time>-<hash>/: "
                "identify, tune, validate, report; the table deployed to "
                "RUNS/<rig_id>/deployed only when it passes validation and the review gates, "
                "else exit 1 (failed) or 4 (needs review) (docs/nightly.md). Without --logs "
                "it simulates a day first.",
                ["lowg nightly", "lowg nightly --logs /data/2026-12-14 --runs /srv/lowg/runs",
                 "lowg nightly --logs /data/2026-12-14 --config /etc/lowg/rigs/",
                 "lowg nightly --logs /data/2026-12-14 --accept-drift",
                 "LOWG_RUNS=/srv/lowg/runs lowg nightly -q --json"]),
    "history": ("the runs of each rig: verdict, deployed, identified values, judged peaks",
                "List each rig's finished runs from its history: time, status, deployed, "
                "drift accepted, rolled back, identified values and judged peaks; the run "
                "deployed now is marked.",
                ["lowg history", "lowg history --runs /srv/lowg/runs --rig B-7 --json"]),
    "rollback": ("deploy again the table deployed before the current one",
                 "Put back the table deployed before the current one, checked as a deploy "
                 "checks it, in one atomic swap, recorded in the history (docs/nightly.md).",
                 ["lowg rollback", "lowg rollback --runs /srv/lowg/runs --rig B-7"]),
    "validate": ("validate a gain table on the identified plant",
                 "Validate a complete gain table on the identified plant: every row in every "
                 "scenario, over the stress set and the identified intervals; exit 1 when it "
                 "fails.",
                 ["lowg validate --gains RUN/tune/gains.json --identified "
                  "RUN/identify/identified.json --out val/",
                  "lowg validate --config RUN/config.toml --gains RUN/tune/gains.json "
                  "--identified RUN/identify/identified.json --out val/ --json"]),
    "firmware": ("the C header, reference controller and golden vectors of a gain table",
                 "The controller's side of a gain table: gains.h, the C99 reference "
                 "controller, golden vectors and a Makefile (make -C DIR test checks them).",
                 ["lowg firmware --gains RUNS/deployed/gains.json --out fw/ && make -C fw test"]),
    "report": ("re-render a run folder's report, computing nothing",
               "Render RUN/report.html again from the run folder alone (plotly.js from the "
               "runs folder's assets/), or with --standalone RUN/report-standalone.html, one "
               "file with plotly.js inside, to mail.",
               ["lowg report runs/20261214T051500Z-1a2b3c4d",
                "lowg report runs/20261214T051500Z-1a2b3c4d --standalone"]),
}


def _common() -> argparse.ArgumentParser:
    """The options of every subcommand: -v/--verbose, -q/--quiet."""
    common = argparse.ArgumentParser(add_help=False)
    talk = common.add_mutually_exclusive_group()
    talk.add_argument("-v", "--verbose", action="store_true",
                      help="also the log of lowg's stages on stderr")
    talk.add_argument("-q", "--quiet", action="store_true",
                      help="no progress on the terminal: results, warnings and errors only")
    return common


def _configured(config_help: str | None = None) -> argparse.ArgumentParser:
    """The options of every subcommand that reads the rig config: --config, --set."""
    cfg = argparse.ArgumentParser(add_help=False)
    cfg.add_argument("--config", metavar="FILE",
                     help=config_help or f"rig config (default ${CONFIG_ENV}, else the packaged "
                     "data/rig.toml; a run's RUN/config.toml reruns a stage as it ran)")
    cfg.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                     help="override a config value, e.g. friction.coulomb_pos_nm=1.5 "
                          "(repeatable)")
    return cfg


def _json_flag() -> argparse.ArgumentParser:
    out = argparse.ArgumentParser(add_help=False)
    out.add_argument("--json", action="store_true", help="the results as one JSON document")
    return out


def runs_default() -> str:
    """The runs folder when --runs is not given: $LOWG_RUNS, else ``runs``."""
    return os.environ.get(RUNS_ENV) or "runs"


def _subcommand(sub, name: str, *, config: bool = True, json: bool = True,
                config_help: str | None = None):
    """A subparser with the common options, its description and examples."""
    help_line, description, examples = COMMANDS[name]
    parents = [_common(), *([_configured(config_help)] if config else []),
               *([_json_flag()] if json else [])]
    return sub.add_parser(name, help=help_line, description=textwrap.fill(description, 79),
                          parents=parents,
                          formatter_class=argparse.RawDescriptionHelpFormatter,
                          epilog="examples:\n" + "\n".join(f"  {x}" for x in examples))


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="lowg", description=__doc__,
                 epilog="lowg CMD --help: each command's options and examples; exit statuses: "
                        "docs/nightly.md")
    ap.add_argument("--version", action="version", version=f"lowg {version('lowg')}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="CMD")
    m = _subcommand(sub, "model")
    m.add_argument("--mass", type=float, required=True, help="load mass, kg")
    m.set_defaults(run=_model)
    _subcommand(sub, "reproduce").set_defaults(run=_reproduce)
    s = _subcommand(sub, "simulate")
    s.add_argument("--experiment", choices=list(DEFAULT_DURATIONS_S))
    s.add_argument("--mass", type=float, help="load mass, kg")
    s.add_argument("--duration", type=float, help="s (default per experiment)")
    s.add_argument("--seed", type=_seed, default=0)
    s.add_argument("--out", type=_path, help="the .mcap file to write (with --fleet: the folder)")
    s.add_argument("--day", type=_folder, metavar="DIR",
                   help="one recording per experiment and mass")
    s.add_argument("--fleet", type=_positive_int, metavar="N",
                   help="N rigs drawn around the configured one: their configs and days "
                   "(docs/nightly.md)")
    s.add_argument("--masses", type=_masses, default="10,30,50",
                   help="with --day: kg, comma-separated (with --fleet: each rig's load is "
                   "one of them)")
    s.set_defaults(run=_simulate)
    i = _subcommand(sub, "inspect")
    i.add_argument("file", help="an .mcap file or a rosbag2 folder")
    i.add_argument("--salvage", action="store_true", help="read the intact part of a cut file")
    i.set_defaults(run=_inspect)
    d = _subcommand(sub, "identify")
    d.add_argument("recordings", nargs="+", metavar="REC", help=".mcap files or rosbag2 folders")
    d.add_argument("--out", type=_folder, required=True, metavar="DIR")
    d.set_defaults(run=_identify)
    t = _subcommand(sub, "tune")
    t.add_argument("--identified", metavar="identified.json",
                   help="identified rig (default: the configured rig)")
    _workers_options(t, "[tune] n_jobs")
    t.add_argument("--out", type=_folder, required=True, metavar="DIR")
    t.set_defaults(run=_tune)
    n = _subcommand(sub, "nightly", config_help="rig config, or a folder of <rig_id>.toml, "
                    f"one per rig (default ${CONFIG_ENV}, else the packaged data/rig.toml)")
    n.add_argument("--logs", metavar="DIR", help="the day's recordings (default: simulate one)")
    n.add_argument("--runs", type=_folder, default=runs_default(), metavar="RUNS",
                   help=f"runs folders, one per rig (default ${RUNS_ENV}, else runs)")
    n.add_argument("--rig", metavar="ID", help="only this rig of the config folder")
    n.add_argument("--accept-drift", action="store_true",
                   help="deploy a table that passed validation but drifted from the history "
                        "(recorded as accepted)")
    _workers_options(n, "the largest [tune] n_jobs of the rigs' configs; the rigs share them")
    n.add_argument("--rigs-at-once", type=_positive_int, metavar="N",
                   help="rigs whose nights run side by side (default: as many as the workers)")
    n.set_defaults(run=_nightly)
    _store_parser(sub, "history", "this rig only (default every rig in RUNS)", _history)
    _store_parser(sub, "rollback", "the rig (needed when RUNS holds several)", _rollback)
    v = _subcommand(sub, "validate")
    v.add_argument("--gains", required=True, metavar="gains.json")
    v.add_argument("--identified", required=True, metavar="identified.json")
    v.add_argument("--out", type=_folder, required=True, metavar="DIR")
    v.set_defaults(run=_validate)
    f = _subcommand(sub, "firmware")
    f.add_argument("--gains", required=True, metavar="gains.json")
    f.add_argument("--out", type=_folder, required=True, metavar="DIR")
    f.add_argument("--seed", type=_seed, default=0, help="noise seed of the golden runs")
    f.set_defaults(run=_firmware)
    p = _subcommand(sub, "report", config=False)
    p.add_argument("run_dir", metavar="RUN")
    p.add_argument("--standalone", action="store_true",
                   help="RUN/report-standalone.html with plotly.js inside: one file to mail")
    p.set_defaults(run=_report)
    return ap


def _workers_options(p, jobs_default: str) -> None:
    """--jobs and --scheduler: where the tuning's tasks run."""
    p.add_argument("--jobs", type=_positive_int,
                   help=f"parallel worker processes (default {jobs_default})")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the tasks on this Dask cluster, e.g. tcp://10.0.0.5:8786")


def _store_parser(sub, name: str, rig_help: str, run) -> None:
    """A subcommand on the rigs' runs folders: --runs and --rig."""
    c = _subcommand(sub, name, config=False, json=name == "history")
    c.add_argument("--runs", default=runs_default(), metavar="RUNS",
                   help=f"runs folders, one per rig (default ${RUNS_ENV}, else runs)")
    c.add_argument("--rig", metavar="ID", help=rig_help)
    c.set_defaults(run=run)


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


def _sigterm_ends_the_workers() -> None:
    """SIGTERM ends lowg as the signal does (exit 143, its run left for the next night's
    recovery, as kill -9 leaves it) and, first, every process lowg started: the tuning's
    workers would otherwise sit idle until loky's timeout (over 70 s)."""
    def end(signum, frame) -> None:
        for child in psutil.Process().children(recursive=True):
            with contextlib.suppress(psutil.Error):
                child.kill()
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)

    signal.signal(signal.SIGTERM, end)


def _one_blas_thread() -> None:
    """numpy's and scipy's BLAS on one thread for the rest of the process. How many
    threads OpenBLAS takes changes its sums' order, so an identified value's last bits and,
    through the tuning's comparisons, the table would depend on the machine's thread
    settings (OPENBLAS_NUM_THREADS, which a Dask LocalCluster sets to 1 for its process);
    the workers' BLAS is on one thread already (tune.parallel), and the cores go to them and
    to the kernel's threads. Process-wide, set once: a fleet's rigs run in threads here."""
    threadpool_limits(1, user_api="blas")


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand. A LowgError becomes one line on stderr and its exit code (2 bad
    input, 3 internal failure, 74 cannot write, 75 runs folder busy); a write the file
    system refuses (full, read-only) one line and 74; SIGINT one line and 130; a closed
    stdout 141, silently; anything else is a bug: its traceback, then one line, and 3."""
    args = _parser().parse_args(argv)
    _one_blas_thread()
    _sigint_to_main_thread()
    _sigterm_ends_the_workers()
    if args.verbose:
        logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                            format="lowg: %(levelname)s %(name)s: %(message)s")
    try:
        code = args.run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at exit
        return code
    except BrokenPipeError:
        # The reader is gone (lowg inspect F | head): no traceback, and no second error
        # when Python flushes stdout at exit.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return ExitStatus.PIPE
    except LowgError as exc:
        print(f"lowg: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("lowg: interrupted", file=sys.stderr)
        return ExitStatus.INTERRUPTED
    except Exception as exc:
        if cannot_write(exc):  # a full disk, a read-only folder: the place, not lowg
            error = write_error(exc)
            print(f"lowg: error: {error}", file=sys.stderr)
            return error.exit_code
        # a bug: say so, and not with the exit status of a verdict
        traceback.print_exc()
        print(f"lowg: internal error (a bug in lowg): {type(exc).__name__}: {exc}",
              file=sys.stderr)
        return ExitStatus.INTERNAL


if __name__ == "__main__":
    sys.exit(main())
