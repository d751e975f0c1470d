"""The nightly job: identify, tune, validate, report and deploy, a chain of stages in one
run folder of the runs store (:mod:`pipeline.runs`: the lock, the history, deployment and
the recovery of what killed or damaged runs left).

One rig's night in that rig's runs folder (``RUNS/<rig_id>/``, chosen by
:mod:`pipeline.rigs`, which runs every rig of a night). The run works in
``<stamp>-<pid>.partial/``; complete, it is committed (renamed to its id, its table
deployed if it passed validation and the review gates of :mod:`pipeline.review`, its
history row recorded); then its report is rendered. A run that ends in an error writes the
error into its log.txt and is kept as ``.failed``. Returns 0 deployed, 1 validation
failed, 4 needs review; errors raise (exit statuses in docs/nightly.md).
"""

import functools
import hashlib
import json
import logging
import platform
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack, contextmanager, suppress
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np

from lowg.core.atomic import atomic_write
from lowg.core.errors import LowgError, cannot_write, write_error
from lowg.core.jsonio import write_json
from lowg.identify.result import IdentifiedRig, describe_plant, read_identified, rig_with
from lowg.identify.run import IdentifyError, identify, write_outputs
from lowg.recording import RecordingError, content_sha256, find_recordings, read_recording
from lowg.reports.validate import reach_lines
from lowg.tune.export import file_sha256, write_gains
from lowg.tune.parallel import Task, Workers

from . import stages
from .config import LowgConfig, load_config
from .progress import TaskBar, say, warn
from .review import drift, drift_line, identified_values, model_check_failures
from .runs import EXIT_STATUS, RUN_FORMAT, Runs, judged_peaks, kill_point, open_runs

__all__ = ["day_recordings", "run_nightly", "write_validation"]

_PACKAGES = ("lowg", "numpy", "scipy", "numba", "cvxpy", "joblib", "pandas", "mcap",
             "plotly", "distributed")


def write_validation(out: Path, doc: dict, traces: dict) -> None:
    """DIR/validation.json and DIR/traces.npz, each atomic."""
    write_json(out / "validation.json", doc)
    with atomic_write(out / "traces.npz") as fh:
        np.savez_compressed(fh, **traces)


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


@dataclass(frozen=True)
class _Request:
    """What a night was asked to do: the day (``logs``, None: simulate one; ``recordings``:
    those of the folder that are this rig's, None: all), the ``--set`` overrides, whether
    drift is accepted, the command line, and whether to show progress."""

    logs: Path | None
    recordings: tuple[Path, ...] | None
    overrides: tuple[str, ...]
    accept_drift: bool
    command: tuple[str, ...]
    quiet: bool


class _Stages:
    """Timings of the stages, each logged and shown on the terminal; each stage's start is a
    kill point of the fault-injection suite, and where a cancelled fleet night ends this
    rig's (``check``: :meth:`tune.parallel.Workers.check`)."""

    def __init__(self, log: logging.Logger, quiet: bool, rig_id: str,
                 check: Callable[[], None]) -> None:
        self.log, self.quiet, self.seconds, self.rig_id = log, quiet, {}, rig_id
        self.check = check

    @contextmanager
    def stage(self, name: str):
        self.check()
        kill_point(name)
        t0 = time.perf_counter()
        self.log.info("%s: started", name)
        yield
        self.seconds[name] = {"seconds": round(time.perf_counter() - t0, 3)}
        self.log.info("%s: %.1f s", name, self.seconds[name]["seconds"])
        say(f"lowg nightly {self.rig_id}: {name} {self.seconds[name]['seconds']:.1f} s",
            quiet=self.quiet)


def _warn(log: logging.Logger, line: str) -> None:
    """A warning in the log and on the terminal (stderr), one line."""
    log.warning("%s", line)
    warn(line)


def day_recordings(logs: Path, log: logging.Logger | None = None) -> list[Path]:
    """The recordings of a day's folder (other entries ignored, and logged to ``log``); a
    LowgError when it is no folder or holds no recording."""
    if not logs.is_dir():
        raise RecordingError(f"{logs}: no such folder of recordings")
    paths, others = find_recordings(logs)
    if log is not None:
        for other in others:
            log.warning("%s: not a recording (.mcap file or rosbag2 folder): ignored", other)
    if not paths:
        raise RecordingError(f"{logs}: no recording in the folder (.mcap files, rosbag2 folders)")
    return paths


def _read_day(cfg: LowgConfig, logs: Path, paths: Sequence[Path], log: logging.Logger
              ) -> tuple[list, list[dict]]:
    """The readable recordings of a day and what each input was: a recording that cannot
    be read is named and left out."""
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
        raise RecordingError(f"{logs}: none of the {len(paths)} recordings can be read "
                             f"(first: {inputs[0]['error']})")
    return recs, inputs


def _left_out(inputs: list[dict], path: Path | str, why: str, log: logging.Logger) -> None:
    """Name a recording left out (terminal and log) and say why in its input entry."""
    _warn(log, f"{path}: left out: {why}")
    for entry in inputs:
        if entry["path"] == str(path):
            entry.update(used=False, error=why)


def _identify_day(cfg: LowgConfig, recs: list, inputs: list[dict], log: logging.Logger,
                  compute: Callable[[Task], Any]):
    """Identification of the day's recordings (``compute``d); one whose content contradicts
    its experiment (a hold whose drum turns) is named and left out, as an unreadable one
    is, and so is a recording given twice."""
    while True:
        try:
            result, fit_data = compute(Task(f"{cfg.rig.rig_id}: identify", identify,
                                            (recs, cfg.rig, cfg.identify, cfg.simulator)))
            break
        except IdentifyError as exc:
            if exc.path is None:
                raise
            _left_out(inputs, exc.path, str(exc), log)
            recs = [r for r in recs if r.path != exc.path]
            if not recs:
                raise RecordingError(f"no recording of the day can be used (last: {exc})") from None
    for dup in result.diagnostics["duplicates"]:
        _left_out(inputs, dup["recording"], f"{dup['why']} as {dup['same_as']}", log)
    return result, fit_data


def _context(cfg: LowgConfig, runs: Runs, work: Path, now: dict, identified: IdentifiedRig,
             plants: list[dict], log: logging.Logger) -> list[dict]:
    """Write context.json, what the report shows beside tonight's run (``now``: its
    history entry; ``plants``: each row's plant, ``identify.result.describe_plant``);
    return the drift flags of the review gates."""
    history = runs.history()
    flags = drift(identified, history, cfg.nightly.drift_fraction, cfg.nightly.drift_runs,
                  cfg.identify.ripple.min_amplitude_nm)
    last_passed = next((h for h in reversed(history) if h["passed"]), None)
    previous = (runs.path / last_passed["folder"] / "identify" / "identified.json"
                if last_passed else None)
    past = [{**{k: h[k] for k in now if k != "ci95"},
             "ci95": _intervals(_earlier(runs.path / h["folder"] / "identify" /
                                         "identified.json", read_identified, log))}
            for h in history]
    before = _earlier(previous, read_identified, log)
    write_json(work / "context.json", {
        "history": [*past, now],
        "previous_identified": None if before is None else before.as_dict(),
        "deployed_before": runs.deployed_table,
        "drift": flags, "plants": plants})
    return flags


def _seeds(doc: dict, prefix: str = "") -> dict[str, int]:
    """Every seed of a config document, by dotted key (``seed`` or ``*_seed``)."""
    out = {}
    for key, value in doc.items():
        if isinstance(value, dict):
            out |= _seeds(value, f"{prefix}{key}.")
        elif key == "seed" or key.endswith("_seed"):
            out[prefix + key] = value
    return out


@functools.cache
def _source_revision() -> dict | None:
    """The git commit lowg runs from when it is installed from a checkout (and whether the
    checkout has changes beside it); None otherwise."""
    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return None
    try:
        def git(*args: str) -> str:
            return subprocess.run(["git", "-C", str(root), *args], capture_output=True,
                                  text=True, timeout=30, check=True).stdout.strip()

        return {"checkout": str(root), "commit": git("rev-parse", "HEAD"),
                "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}
    except (OSError, subprocess.SubprocessError):
        return None


def _provenance(cfg: LowgConfig, work: Path, req: _Request) -> dict:
    """run.json's account of where the run came from; writes the resolved config beside it
    as config.toml (``--config RUN/config.toml`` reruns a stage with exactly this config)."""
    text = cfg.write(work / "config.toml")
    seeds = _seeds(cfg.document)
    if req.logs is not None:  # the demo day's seed seeds nothing on a recorded day
        seeds.pop("nightly.simulated_seed", None)
    return {"config": str(cfg.path), "config_sha256": file_sha256(cfg.path),
            "config_resolved": {"toml": text,
                                "sha256": hashlib.sha256(text.encode()).hexdigest()},
            "overrides": list(req.overrides),
            "command_line": list(req.command), "host": socket.gethostname(),
            "versions": {"python": platform.python_version(),
                         **{p: version(p) for p in _PACKAGES}},
            "source_revision": _source_revision(), "seed": cfg.tune.seed, "seeds": seeds}


def _intervals(identified: IdentifiedRig | None) -> dict[str, list[float]]:
    """The 95 % intervals of the identified values (none of a run whose file is gone)."""
    return {} if identified is None else {k: list(e.ci95) for k, e in
                                          identified.parameters.items()
                                          if e.identified and e.ci95}


class _LogFile(logging.FileHandler):
    """The run's log.txt. A line the disk refuses is lost, not a traceback on the terminal:
    the error that follows names the write and what the night had done."""

    def handleError(self, record: logging.LogRecord) -> None:
        if not cannot_write(sys.exc_info()[1]):
            super().handleError(record)


def _logger(path: Path) -> logging.Logger:
    """The logger of the run whose log.txt is ``path``, one of its own: its rig's runs
    folder and work folder name it (a fleet's rigs start runs side by side in one process,
    with the same stamp and pid)."""
    log = logging.getLogger(f"lowg.nightly.{path.parent.parent.name}.{path.parent.name}")
    log.setLevel(logging.INFO)
    log.propagate = False
    handler = _LogFile(path)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    return log


def run_nightly(runs_dir: Path, *, logs: Path | None = None,
                recordings: Sequence[Path] | None = None, config: Path | None = None,
                overrides: Sequence[str] = (), quiet: bool = True, accept_drift: bool = False,
                command: Sequence[str] = (), workers: Workers | None = None,
                bar_line: int | None = 0, offload: Callable[[], bool] | None = None
                ) -> tuple[int, Path]:
    """One rig's whole job in its runs folder ``runs_dir``; returns (exit code, run folder).
    ``recordings``: those of ``logs`` to use (default all); ``accept_drift``: deploy a table
    the drift gate stopped; ``command``: the command line, for run.json; ``workers``: where
    the tuning's tasks run (default ``[tune] n_jobs`` processes here), shared by a fleet's
    rigs; ``bar_line``: the line of the tuning's progress bar among the bars on the
    terminal (None: no bar; none when ``quiet``); ``offload``: asked at the identification
    and the validation, whether to run it as a task on the workers (a fleet's rigs side by
    side: their threads here then hold neither the GIL nor a core; the same results,
    computed there); None: here. Bad input raises
    LowgError, before any computation where it can be seen then (config, runs folder)."""
    cfg = load_config(config, overrides)
    if logs is not None and not Path(logs).is_dir():
        raise RecordingError(f"{logs}: no such folder of recordings")
    req = _Request(None if logs is None else Path(logs),
                   None if recordings is None else tuple(recordings), tuple(overrides),
                   accept_drift, tuple(command), quiet)
    with open_runs(runs_dir, cfg.rig.rig_id) as runs:
        created = datetime.now(UTC)
        work = runs.begin(created.strftime("%Y%m%dT%H%M%SZ"))
        log = _logger(work / "log.txt")
        try:
            for line in runs.recovered:
                _warn(log, line)
            with ExitStack() as stack:
                if workers is None:
                    workers = stack.enter_context(Workers(cfg.tune.n_jobs))
                return _night(cfg, runs, work, log, created, req, workers, bar_line,
                              offload)
        except BaseException as exc:
            if isinstance(exc, LowgError):
                log.error("%s", exc)
            elif cannot_write(exc):  # open_runs names it with what the night had done
                log.error("%s", write_error(exc, runs.done))
            elif isinstance(exc, KeyboardInterrupt):
                log.error("interrupted (SIGINT)")
            else:
                log.exception("internal error")
            if work.exists():  # not yet committed; on a read-only store the next night
                with suppress(OSError):  # closes it
                    runs.fail(work)
            raise
        finally:
            for h in list(log.handlers):
                with suppress(OSError):  # its last lines on a full disk: lost, not raised
                    h.close()
                log.removeHandler(h)


def _identify_stage(cfg: LowgConfig, work: Path, req: _Request, log: logging.Logger,
                    compute: Callable[[Task], Any]
                    ) -> tuple[dict, list[dict]]:
    """identify/ of the day's recordings: (identified.json, what each input was)."""
    day = req.logs if req.logs is not None else work / "day"
    paths = req.recordings if req.recordings is not None else day_recordings(day, log)
    recs, inputs = _read_day(cfg, day, paths, log)
    result, fit_data = _identify_day(cfg, recs, inputs, log, compute)
    write_outputs(result, fit_data, work / "identify")
    return read_identified(work / "identify" / "identified.json"), inputs


def _verdict(validation: dict, identified: IdentifiedRig, flags: list[dict],
             accept_drift: bool) -> dict:
    """run.json's verdict: validation first, then the review gates (drift, accepted or
    not, and the identified model's check)."""
    check = model_check_failures(identified)
    lines = [drift_line(d) for d in flags]
    accepted = bool(flags) and accept_drift
    review = [*([] if accepted else lines), *check]
    status = ("validation failed" if not validation["passed"] else
              "needs review" if review else "passed")
    return {"status": status, "passed": bool(validation["passed"]),
            "deployed": False,  # until it is (Runs.commit)
            "failures": validation["failures"], "reach": reach_lines(validation),
            "unidentified": sorted(k for k, e in identified.parameters.items()
                                   if not e.identified),
            "drift": lines, "accepted_drift": accepted, "review": review}


def _night(cfg: LowgConfig, runs: Runs, work: Path, log: logging.Logger, created: datetime,
           req: _Request, workers: Workers, bar_line: int | None,
           offload: Callable[[], bool] | None
           ) -> tuple[int, Path]:
    """The stages, in the work folder, then the commit and the report."""
    from lowg.reports.html import render_report

    clock = _Stages(log, req.quiet, cfg.rig.rig_id, workers.check)

    def compute(task: Task) -> Any:  # identification and validation: here, or a worker's
        if offload is None or not offload():
            return task.fn(*task.args)
        return workers.run([task], timeout_s=cfg.tune.task_timeout_s)[0]

    if req.logs is None:
        with clock.stage("simulate"):
            stages.simulate_day(cfg, work / "day", cfg.nightly.simulated_masses_kg,
                                 seed=cfg.nightly.simulated_seed)
    with clock.stage("identify"):
        identified, inputs = _identify_stage(cfg, work, req, log, compute)
    config_sha = file_sha256(cfg.path)
    digest = hashlib.sha256(json.dumps([config_sha, list(req.overrides), cfg.tune.seed,
                                        [i.get("sha256") for i in inputs]]).encode())
    run_id = runs.run_id(created.strftime("%Y%m%dT%H%M%SZ"), digest.hexdigest()[:8])
    for entry in inputs:  # a simulated day moves with the folder: name it where it will be
        if Path(entry["path"]).is_relative_to(work):
            entry["path"] = str(runs.path / run_id / Path(entry["path"]).relative_to(work))
    rig = rig_with(cfg.rig, identified)
    judged: dict[str, dict] = {}  # the tuner's judged figures, for the validation
    with clock.stage("tune"), TaskBar(f"{cfg.rig.rig_id} tune", position=bar_line or 0,
                                       quiet=req.quiet or bar_line is None) as progress:
        schedule = stages.tune(cfg, rig, identified, workers=workers, progress=progress,
                                memo=judged)
        write_gains(schedule, work / "tune", rig=rig, controller=cfg.controller, run_id=run_id,
                    provenance={"inputs": [i for i in inputs if i["used"]],
                                "config": str(cfg.path), "config_sha256": config_sha,
                                "seed": cfg.tune.seed})
    with clock.stage("validate"):
        gains = stages.read_table(cfg, work / "tune" / "gains.json")
        validation, traces = compute(Task(f"{cfg.rig.rig_id}: validate", stages.validate,
                                          (cfg, gains, rig, identified, judged)))
        write_validation(work / "validate", validation, traces)
    now = {"run_id": run_id, "created_at": created.isoformat(),
           "passed": bool(validation["passed"]), "parameters": identified_values(identified),
           "metrics": judged_peaks(validation), "ci95": _intervals(identified)}
    plants = [{"mass_kg": row["mass_kg"],
               "parameters": describe_plant(rig, identified, row["mass_kg"])}
              for row in gains["rows"]]
    flags = _context(cfg, runs, work, now, identified, plants, log)
    verdict = _verdict(validation, identified, flags, req.accept_drift)
    run = {"format": RUN_FORMAT, "run_id": run_id, "rig_id": cfg.rig.rig_id,
           "created_at": created.isoformat(),
           "logs": str(req.logs) if req.logs is not None else None, "inputs": inputs,
           **_provenance(cfg, work, req),
           "table": {"content_sha256": gains["content_sha256"]},  # what was validated
           "stages": clock.seconds,
           "recovered": runs.recovered,  # the same list: what the deploy adds shows too
           "verdict": verdict}
    write_json(work / "run.json", run)
    log.info("verdict: %s", "; ".join([verdict["status"], *validation["failures"],
                                       *verdict["review"]]))
    told = len(runs.recovered)
    final = runs.commit(work, run)
    for line in runs.recovered[told:]:
        _warn(log, line)
    with clock.stage("report"):
        render_report(final)
    run["stages"] = clock.seconds
    write_json(final / "run.json", run)
    return EXIT_STATUS[verdict["status"]], final
