"""The nightly job: identify, tune, validate, report and deploy, a chain of stages in one
run folder of the runs store (:mod:`pipeline.runs`: the lock, the history, deployment and
the recovery of what killed or damaged runs left).

The run works in ``RUNS/<stamp>-<pid>.partial/``; complete, it is committed (renamed to its
id, its table deployed if it passed, its history row recorded); then its report is
rendered. A run that ends in an error writes the error into its log.txt and is kept as
``.failed``. Returns 0 passed and deployed, 1 validation failed; errors raise (exit
statuses in docs/nightly.md).
"""

import hashlib
import json
import logging
import platform
import sys
import time
from contextlib import contextmanager
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path

import numpy as np

from identify.result import describe_plant, read_identified, relative_half_widths, rig_with
from identify.run import IdentifyError, identify, write_outputs
from reports.validate import validate_gains
from rig.atomic import atomic_write
from rig.errors import LowgError
from rig.experiments import DEFAULT_DURATIONS_S, EPOCH_NS, simulate_experiment
from rig.jsonio import write_json
from rig.recording import content_sha256, find_recordings, read_recording
from tune.export import file_sha256, write_gains
from tune.run import tune_loads
from tune.table import read_gains

from .config import LowgConfig, load_config
from .progress import Bar
from .runs import RUN_FORMAT, Runs, identified_values, judged_peaks, kill_point, open_runs

__all__ = ["run_nightly", "write_validation"]

_PACKAGES = ("lowg", "numpy", "scipy", "numba", "cvxpy", "joblib", "pandas", "mcap",
             "plotly", "distributed")


def write_validation(out: Path, doc: dict, traces: dict) -> None:
    """DIR/validation.json and DIR/traces.npz, each atomic."""
    write_json(out / "validation.json", doc)
    with atomic_write(out / "traces.npz") as fh:
        np.savez_compressed(fh, **traces)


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
    """Timings of the stages, each logged and shown on the terminal; each stage's start is a
    kill point of the fault-injection suite."""

    def __init__(self, log: logging.Logger, quiet: bool) -> None:
        self.log, self.quiet, self.seconds = log, quiet, {}

    @contextmanager
    def stage(self, name: str):
        kill_point(name)
        t0 = time.perf_counter()
        self.log.info("%s: started", name)
        yield
        self.seconds[name] = {"seconds": round(time.perf_counter() - t0, 3)}
        self.log.info("%s: %.1f s", name, self.seconds[name]["seconds"])
        if not self.quiet:
            print(f"lowg nightly: {name} {self.seconds[name]['seconds']:.1f} s", flush=True)


def _warn(log: logging.Logger, line: str) -> None:
    """A warning in the log and on the terminal (stderr), one line."""
    log.warning("%s", line)
    print(f"lowg: warning: {line}", file=sys.stderr, flush=True)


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
            inputs.append({"path": str(path), "sha256": content_sha256(path), "read": True,
                           "used": True})
        except LowgError as exc:
            _warn(log, f"{path}: left out: {exc}")
            inputs.append({"path": str(path), "read": False, "used": False, "error": str(exc)})
    if not recs:
        raise LowgError(f"{logs}: none of the {len(paths)} recordings can be read "
                        f"(first: {inputs[0]['error']})")
    return recs, inputs


def _identify_day(cfg: LowgConfig, recs: list, inputs: list[dict], log: logging.Logger):
    """Identification of the day's recordings; one whose content contradicts its experiment
    (a hold whose drum turns) is named and left out, as an unreadable one is."""
    while True:
        try:
            return identify(recs, cfg.rig, cfg.identify, cfg.simulator)
        except IdentifyError as exc:
            if exc.path is None:
                raise
            _warn(log, f"{exc.path}: left out: {exc}")
            recs = [r for r in recs if r.path != exc.path]
            for entry in inputs:
                if entry["path"] == str(exc.path):
                    entry.update(used=False, error=str(exc))
            if not recs:
                raise LowgError(f"no recording of the day can be used (last: {exc})") from None


def _context(cfg: LowgConfig, runs: Runs, work: Path, now: dict, plants: list[dict],
             log: logging.Logger) -> list[dict]:
    """Write context.json, what the report shows beside tonight's run (``now``: its
    history entry; ``plants``: each row's plant, ``identify.result.describe_plant``);
    return the drift flags."""
    history = runs.history()
    drift = _drift(now["parameters"], history, cfg.nightly.drift_fraction,
                   cfg.nightly.drift_runs)
    last_passed = next((h for h in reversed(history) if h["passed"]), None)
    previous = (runs.path / last_passed["folder"] / "identify" / "identified.json"
                if last_passed else None)
    past = [{**{k: h[k] for k in now if k != "ci95"},
             "ci95": _intervals(_earlier(runs.path / h["folder"] / "identify" /
                                         "identified.json", read_identified, log))}
            for h in history]
    write_json(work / "context.json", {
        "history": [*past, now],
        "previous_identified": _earlier(previous, read_identified, log),
        "deployed_before": runs.deployed_table,
        "drift": drift, "plants": plants})
    return drift


def _intervals(identified: dict | None) -> dict[str, list[float]]:
    """The 95 % intervals of the identified values (none of a run whose file is gone)."""
    return {k: v["ci95"] for k, v in (identified or {"parameters": {}})["parameters"].items()
            if v.get("identified") and v.get("ci95")}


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
    """The whole job; returns (exit code, run folder). Bad input raises LowgError, before
    any computation where it can be seen then (config, runs folder, outputs)."""
    cfg = load_config(config, overrides)
    if logs is not None and not Path(logs).is_dir():
        raise LowgError(f"{logs}: no such folder of recordings")
    with open_runs(runs_dir) as runs:
        created = datetime.now(UTC)
        work = runs.begin(created.strftime("%Y%m%dT%H%M%SZ"))
        log = _logger(work / "log.txt")
        try:
            for line in runs.recovered:
                _warn(log, line)
            return _night(cfg, runs, work, log, created, logs, list(overrides), quiet)
        except BaseException as exc:
            if isinstance(exc, LowgError):
                log.error("%s", exc)
            elif isinstance(exc, KeyboardInterrupt):
                log.error("interrupted (SIGINT)")
            else:
                log.exception("internal error")
            if work.exists():  # not yet committed
                runs.fail(work)
            raise
        finally:
            for h in list(log.handlers):
                h.close()
                log.removeHandler(h)


def _night(cfg: LowgConfig, runs: Runs, work: Path, log: logging.Logger, created: datetime,
           logs: Path | None, overrides: list[str], quiet: bool) -> tuple[int, Path]:
    """The stages, in the work folder, then the commit and the report."""
    from reports.html import render_report

    stages = _Stages(log, quiet)
    if logs is None:
        with stages.stage("simulate"):
            _simulate_day(cfg, work / "day")
    day = Path(logs) if logs is not None else work / "day"
    with stages.stage("identify"):
        recs, inputs = _read_day(cfg, day, log)
        result, fit_data = _identify_day(cfg, recs, inputs, log)
        write_outputs(result, fit_data, work / "identify")
    identified = read_identified(work / "identify" / "identified.json")
    config_sha = file_sha256(cfg.path)
    digest = hashlib.sha256(json.dumps([config_sha, overrides, cfg.tune.seed,
                                        [i.get("sha256") for i in inputs]]).encode())
    run_id = runs.run_id(created.strftime("%Y%m%dT%H%M%SZ"), digest.hexdigest()[:8])
    for entry in inputs:  # a simulated day moves with the folder: name it where it will be
        if Path(entry["path"]).is_relative_to(work):
            entry["path"] = str(runs.path / run_id / Path(entry["path"]).relative_to(work))
    rig = rig_with(cfg.rig, identified)
    with stages.stage("tune"), Bar("tune", quiet=quiet) as bar:
        schedule = tune_loads(rig, cfg.controller, cfg.scenarios, cfg.simulator, cfg.tune,
                              cfg.margins, cfg.stress, cfg.validate.criteria(),
                              relative_ci=relative_half_widths(identified), progress=bar)
        write_gains(schedule, work / "tune", rig=rig, controller=cfg.controller, run_id=run_id,
                    provenance={"inputs": [i for i in inputs if i["used"]],
                                "config": str(cfg.path), "config_sha256": config_sha,
                                "seed": cfg.tune.seed})
    with stages.stage("validate"):
        gains = read_gains(work / "tune" / "gains.json", loads_kg=cfg.tune.loads_kg,
                           sample_time_s=cfg.controller.sample_time_s)
        validation, traces = validate_gains(gains, rig, identified, cfg.controller,
                                            cfg.scenarios, cfg.simulator, cfg.validate,
                                            cfg.margins, cfg.stress)
        write_validation(work / "validate", validation, traces)
    passed = bool(validation["passed"])
    now = {"run_id": run_id, "created_at": created.isoformat(), "passed": passed,
           "parameters": identified_values(identified), "metrics": judged_peaks(validation),
           "ci95": _intervals(identified)}
    plants = [{"mass_kg": row["mass_kg"],
               "parameters": describe_plant(rig, identified, row["mass_kg"])}
              for row in gains["rows"]]
    drift = _context(cfg, runs, work, now, plants, log)
    run = {"format": RUN_FORMAT, "run_id": run_id, "created_at": created.isoformat(),
           "logs": str(logs) if logs is not None else None, "inputs": inputs,
           "config": str(cfg.path), "config_sha256": config_sha, "overrides": overrides,
           "seed": cfg.tune.seed,
           "versions": {"python": platform.python_version(),
                        **{p: version(p) for p in _PACKAGES}},
           "stages": stages.seconds,
           "recovered": runs.recovered,  # the same list: what the deploy adds shows too
           "verdict": {"passed": passed, "deployed": False,  # until it is (Runs.commit)
                       "failures": validation["failures"],
                       "unidentified": sorted(k for k, v in identified["parameters"].items()
                                              if not v.get("identified")),
                       "drift": [f"{d['parameter']} {d['value']:.4g} is "
                                 f"{d['change_fraction']:.0%} off the median "
                                 f"{d['reference']:.4g} of past runs" for d in drift]}}
    write_json(work / "run.json", run)
    log.info("verdict: %s", "passed" if passed else "failed: " + "; ".join(
        validation["failures"]))
    told = len(runs.recovered)
    final = runs.commit(work, run)
    for line in runs.recovered[told:]:
        _warn(log, line)
    with stages.stage("report"):
        render_report(final)
    run["stages"] = stages.seconds
    write_json(final / "run.json", run)
    return (0 if passed else 1), final
