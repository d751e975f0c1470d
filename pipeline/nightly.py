"""The nightly job: identify, tune, validate, report and export, in one run folder.

The run works in ``RUNS/<id>.partial/`` and renames it to ``RUNS/<id>/`` when everything
is written; a killed run leaves only a ``.partial`` folder. The deployed table is
``RUNS/deployed``, a symlink to ``RUNS/deployed-<id>/``, swapped in one rename and only
when validation passed; then the run's row goes into ``RUNS/history.sqlite`` (one
transaction). Exit codes: 0 passed and deployed, 1 validation failed, 2 bad input.
"""

import hashlib
import json
import logging
import os
import platform
import shutil
import sqlite3
import time
from contextlib import closing, contextmanager
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path

import numpy as np

from identify.result import read_identified, relative_half_widths, rig_with
from identify.run import identify, write_outputs
from reports.validate import validate_gains
from rig.atomic import atomic_write
from rig.errors import LowgError
from rig.experiments import DEFAULT_DURATIONS_S, EPOCH_NS, simulate_experiment
from rig.jsonio import read_json, write_json
from rig.recording import content_sha256, find_recordings, read_recording
from tune.export import file_sha256, write_gains
from tune.run import tune_loads

from .config import LowgConfig, load_config
from .progress import Bar

__all__ = ["RUN_FORMAT", "load_history", "run_nightly", "write_validation"]

RUN_FORMAT = "lowg-run/1"
_PACKAGES = ("lowg", "numpy", "scipy", "numba", "cvxpy", "joblib", "pandas", "mcap",
             "plotly", "distributed")
_SCHEMA = ("CREATE TABLE IF NOT EXISTS runs (run_id TEXT PRIMARY KEY, created_at TEXT NOT "
           "NULL, passed INTEGER NOT NULL, deployed INTEGER NOT NULL, folder TEXT NOT NULL, "
           "parameters TEXT NOT NULL, metrics TEXT NOT NULL)")


def write_validation(out: Path, doc: dict, traces: dict) -> None:
    """DIR/validation.json and DIR/traces.npz, each atomic."""
    write_json(out / "validation.json", doc)
    with atomic_write(out / "traces.npz") as fh:
        np.savez_compressed(fh, **traces)


def load_history(runs_dir: Path) -> list[dict]:
    """Every finished run, oldest first: run_id, created_at, passed, deployed, folder,
    parameters (identified values) and metrics (the judged cases' peaks, N)."""
    db = Path(runs_dir) / "history.sqlite"
    if not db.exists():
        return []
    with closing(sqlite3.connect(db)) as con:
        con.execute(_SCHEMA)
        rows = con.execute("SELECT run_id, created_at, passed, deployed, folder, parameters, "
                           "metrics FROM runs ORDER BY created_at, run_id").fetchall()
    return [{"run_id": r[0], "created_at": r[1], "passed": bool(r[2]), "deployed": bool(r[3]),
             "folder": r[4], "parameters": json.loads(r[5]), "metrics": json.loads(r[6])}
            for r in rows]


def _record(runs_dir: Path, run: dict, parameters: dict, metrics: dict) -> None:
    with closing(sqlite3.connect(runs_dir / "history.sqlite")) as con, con:  # one transaction
        con.execute(_SCHEMA)
        con.execute("INSERT INTO runs VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (run["run_id"], run["created_at"], int(run["verdict"]["passed"]),
                     int(run["verdict"]["deployed"]), run["run_id"],
                     json.dumps(parameters, allow_nan=False), json.dumps(metrics, allow_nan=False)))


def _deploy(runs_dir: Path, tune_dir: Path, run_id: str) -> None:
    """Copy the table to deployed-<id>/, then swap the ``deployed`` symlink in one rename;
    the table deployed before stays beside it, older ones are removed."""
    target = runs_dir / f"deployed-{run_id}"
    tmp_dir = runs_dir / f".deployed-{run_id}.tmp"
    shutil.rmtree(tmp_dir, ignore_errors=True)
    tmp_dir.mkdir()
    for name in ("gains.json", "gains.csv", "gains.h"):
        shutil.copy2(tune_dir / name, tmp_dir / name)
        with (tmp_dir / name).open("rb") as fh:
            os.fsync(fh.fileno())
    os.replace(tmp_dir, target)
    link = runs_dir / "deployed"
    before = os.readlink(link) if link.is_symlink() else None
    tmp_link = runs_dir / f".deployed-{run_id}.link"
    tmp_link.unlink(missing_ok=True)
    tmp_link.symlink_to(target.name)
    os.replace(tmp_link, link)
    for old in runs_dir.glob("deployed-*"):
        if old.name not in (target.name, before):
            shutil.rmtree(old, ignore_errors=True)


def _drift(params: dict, history: list[dict], fraction: float, n_runs: int) -> list[dict]:
    """Friction and damping values off the median of the last passed runs by more than
    ``fraction`` of it."""
    past = [h["parameters"] for h in history if h["passed"]][-n_runs:]
    out = []
    for name, value in params.items():
        if ("friction" not in name and "damping" not in name) or not past:
            continue
        ref_values = [p[name] for p in past if name in p]
        if not ref_values:
            continue
        ref = float(np.median(ref_values))
        change = abs(value - ref) / abs(ref) if ref else float("inf")
        if change > fraction:
            out.append({"parameter": name, "value": value, "reference": ref,
                        "change_fraction": change, "threshold": fraction})
    return out


def _earlier(path: Path | None, read, log: logging.Logger):
    """An earlier run's document for the report's comparisons, or None: a missing or damaged
    one is logged and left out, never a reason for tonight's run to fail."""
    if path is None or not path.exists():
        return None
    try:
        return read(path)
    except LowgError as exc:
        log.warning("left out of the comparison: %s", exc)
        return None


class _Stages:
    """Timings of the stages, each logged and shown on the terminal."""

    def __init__(self, log: logging.Logger, quiet: bool) -> None:
        self.log, self.quiet, self.seconds = log, quiet, {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        self.log.info("%s: started", name)
        yield
        self.seconds[name] = {"seconds": round(time.perf_counter() - t0, 3)}
        self.log.info("%s: %.1f s", name, self.seconds[name]["seconds"])
        if not self.quiet:
            print(f"lowg nightly: {name} {self.seconds[name]['seconds']:.1f} s", flush=True)


def _simulate_day(cfg: LowgConfig, day: Path) -> None:
    setup = cfg.experiments()
    masses = cfg.nightly.simulated_masses_kg
    for k, (mass, experiment) in enumerate((m, e) for m in masses for e in DEFAULT_DURATIONS_S):
        simulate_experiment(setup, experiment, mass, day / f"{experiment}_{mass:g}kg.mcap",
                            seed=cfg.nightly.simulated_seed + k,
                            start_ns=EPOCH_NS + k * 3600 * 10**9)


def _read_day(cfg: LowgConfig, logs: Path, log: logging.Logger) -> tuple[list, list[dict]]:
    """The readable recordings of a day and what each input was: a recording that cannot
    be read is named and left out."""
    if not logs.is_dir():
        raise LowgError(f"{logs}: no such folder of recordings")
    paths, others = find_recordings(logs)
    for other in others:
        log.warning("%s: not a recording (.mcap file or rosbag2 folder): ignored", other)
    if not paths:
        raise LowgError(f"{logs}: no recording in the folder (.mcap files, rosbag2 folders)")
    recs, inputs = [], []
    for path in paths:
        try:
            recs.append(read_recording(path, cfg.recording))
            inputs.append({"path": str(path), "sha256": content_sha256(path), "read": True})
        except LowgError as exc:
            log.warning("%s: left out: %s", path, exc)
            inputs.append({"path": str(path), "read": False, "error": str(exc)})
    if not recs:
        raise LowgError(f"{logs}: none of the {len(paths)} recordings can be read "
                        f"(first: {inputs[0]['error']})")
    return recs, inputs


def _logger(path: Path) -> logging.Logger:
    log = logging.getLogger(f"lowg.nightly.{path.parent.name}")
    log.setLevel(logging.INFO)
    log.propagate = False
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    return log


def run_nightly(runs_dir: Path, *, logs: Path | None = None, config: Path | None = None,
                overrides: list[str] = (), quiet: bool = True) -> tuple[int, Path]:
    """The whole job; returns (exit code, run folder). Bad input raises LowgError."""
    from reports.html import render_report

    cfg = load_config(config, overrides)
    runs_dir = Path(runs_dir)
    runs_dir.mkdir(parents=True, exist_ok=True)
    created = datetime.now(UTC)
    stamp = created.strftime("%Y%m%dT%H%M%SZ")
    work = runs_dir / f"{stamp}-{os.getpid()}.partial"
    work.mkdir()
    log = _logger(work / "log.txt")
    stages = _Stages(log, quiet)
    try:
        if logs is None:
            with stages.stage("simulate"):
                _simulate_day(cfg, work / "day")
        day = Path(logs) if logs is not None else work / "day"
        with stages.stage("identify"):
            recs, inputs = _read_day(cfg, day, log)
            result, fit_data = identify(recs, cfg.rig, cfg.identify)
            write_outputs(result, fit_data, work / "identify")
        identified = read_identified(work / "identify" / "identified.json")
        config_sha = file_sha256(cfg.path)
        digest = hashlib.sha256(json.dumps([config_sha, overrides, cfg.tune.seed,
                                            [i.get("sha256") for i in inputs]]).encode())
        run_id = f"{stamp}-{digest.hexdigest()[:8]}"
        rig = rig_with(cfg.rig, identified)
        with stages.stage("tune"), Bar("tune", quiet=quiet) as bar:
            schedule = tune_loads(rig, cfg.controller, cfg.scenarios, cfg.simulator, cfg.tune,
                                  cfg.margins, cfg.stress, cfg.validate.criteria(),
                                  relative_ci=relative_half_widths(identified), progress=bar)
            gains = write_gains(schedule, work / "tune", rig=rig, controller=cfg.controller,
                                run_id=run_id,
                                provenance={"inputs": [i for i in inputs if i["read"]],
                                            "config": str(cfg.path),
                                            "config_sha256": config_sha,
                                            "seed": cfg.tune.seed})
        with stages.stage("validate"):
            validation, traces = validate_gains(gains, rig, identified, cfg.controller,
                                                cfg.scenarios, cfg.simulator, cfg.validate,
                                                cfg.margins, cfg.stress)
            write_validation(work / "validate", validation, traces)
        history = load_history(runs_dir)
        params = {k: v["value"] for k, v in identified["parameters"].items()
                  if v.get("identified")}
        drift = _drift(params, history, cfg.nightly.drift_fraction, cfg.nightly.drift_runs)
        last_passed = next((h for h in reversed(history) if h["passed"]), None)
        previous = (runs_dir / last_passed["folder"] / "identify" / "identified.json"
                    if last_passed else None)
        now = {"run_id": run_id, "created_at": created.isoformat(), "passed":
               validation["passed"], "parameters": params}
        write_json(work / "context.json", {
            "history": [{k: h[k] for k in ("run_id", "created_at", "passed", "parameters")}
                        for h in history] + [now],
            "previous_identified": _earlier(previous, read_identified, log),
            "deployed_before": _earlier(runs_dir / "deployed" / "gains.json", read_json, log),
            "drift": drift})
        passed = bool(validation["passed"])
        run = {"format": RUN_FORMAT, "run_id": run_id, "created_at": created.isoformat(),
               "logs": str(logs) if logs is not None else None, "inputs": inputs,
               "config": str(cfg.path), "config_sha256": config_sha, "overrides": overrides,
               "seed": cfg.tune.seed,
               "versions": {"python": platform.python_version(),
                            **{p: version(p) for p in _PACKAGES}},
               "stages": stages.seconds,
               "verdict": {"passed": passed, "deployed": passed,
                           "failures": validation["failures"],
                           "unidentified": sorted(k for k, v in
                                                  identified["parameters"].items()
                                                  if not v.get("identified")),
                           "drift": [f"{d['parameter']} {d['value']:.4g} is "
                                     f"{d['change_fraction']:.0%} off the median "
                                     f"{d['reference']:.4g} of past runs" for d in drift]}}
        write_json(work / "run.json", run)
        with stages.stage("report"):
            render_report(work)
        run["stages"] = stages.seconds
        write_json(work / "run.json", run)
        log.info("verdict: %s", "passed" if passed else "failed: " + "; ".join(
            validation["failures"]))
        final = runs_dir / run_id
        os.replace(work, final)
        if passed:
            _deploy(runs_dir, final / "tune", run_id)
        metrics = {f"{c['mass_kg']:g}kg/{c['scenario']}": c["metrics"]["peak_error_n"]
                   for c in validation["cases"] if c["judged"]}
        _record(runs_dir, run, params, metrics)
        return (0 if passed else 1), final
    finally:
        for h in list(log.handlers):
            h.close()
            log.removeHandler(h)
