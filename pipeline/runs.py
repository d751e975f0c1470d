"""The runs folder as a store: run folders, the history, the deployed table and the lock.

```
RUNS/
  nightly.lock                  held (flock) by the nightly at work; the file stays
  history.sqlite                one row per finished run
  deployed -> deployed-<id>/    the table the controller loads, a symlink swapped in one rename
  deployed-<id>/                the deployed table (gains.json, .csv, .h and deployed.json,
                                the mark of its validation) and the one before it
  <id>/                         finished run folders
  <stamp>-<pid>.partial/        the run at work
  <stamp>-<pid>.failed/         a run that ended with an error or was killed; log.txt says why
```

:func:`open_runs` takes the lock (a second nightly gets :class:`RunsBusyError`; a lock of a
killed run goes with its process) and recovers what killed or damaged runs left, each named
in one line in :attr:`Runs.recovered`: leftovers of a killed deploy removed, a killed run's
``.partial`` closed as ``.failed``, a damaged history moved aside and rebuilt from the run
folders, finished runs missing from the history recorded, the deployed run's record
completed (and that of a rollback killed before it was recorded), a damaged deployed table
named. Whatever a run folder holds, its history row is made from it (:func:`history_row`),
so the two cannot disagree. A store serves one rig: it deploys only tables of that rig.

:meth:`Runs.rollback` puts the table deployed before the current one back (checked as a
deployment is) in one rename of the link, and marks the run rolled back from.
"""

import contextlib
import fcntl
import itertools
import json
import os
import re
import shutil
import signal
import socket
import sqlite3
from collections.abc import Iterator
from contextlib import closing
from datetime import UTC, datetime
from pathlib import Path

from lowg.core.atomic import writing
from lowg.core.errors import (
    DocumentError,
    ExitStatus,
    LowgError,
    WriteError,
    cannot_write,
    shown,
    write_error,
)
from lowg.core.ids import is_run_id
from lowg.core.jsonio import read_json, write_json
from lowg.identify.result import read_identified
from lowg.reports.validate import FORMATS_READ as VALIDATION_FORMATS
from lowg.tune.table import read_gains

from .outputs import out_folder
from .review import harmonic_amplitudes, identified_values, load_values

__all__ = ["DEPLOYED_FORMAT", "EXIT_STATUS", "KILL_ENV", "MARK", "RUN_FORMAT", "TABLE_FILES",
           "Runs", "RunsBusyError", "StoreError", "deployed_run", "deployment_mark", "history_row",
           "judged_peaks", "kill_point", "open_runs", "read_history", "read_run", "store_rig",
           "verdict_status"]

RUN_FORMAT = "lowg-run/1"
DEPLOYED_FORMAT = "lowg-deployed/1"
KILL_ENV = "LOWG_KILL_AT"  # fault injection: the step at which the nightly kills itself
TABLE_FILES = ("gains.json", "gains.csv", "gains.h")
MARK = "deployed.json"  # beside a deployed table: the run and verdict that let it through
# A run's verdict and its exit status: passed (deployed), validation failed, needs review
# (passed validation, stopped by a review gate).
EXIT_STATUS = {"passed": ExitStatus.DONE, "validation failed": ExitStatus.VALIDATION_FAILED,
               "needs review": ExitStatus.NEEDS_REVIEW}
_WORK = re.compile(r"\d{8}T\d{6}Z-\d+(-\d+)?\.partial")  # a nightly's work folder
# SQLite's primary result codes of a write the file system refused.
_SQLITE_CANNOT_WRITE = frozenset({sqlite3.SQLITE_READONLY, sqlite3.SQLITE_IOERR,
                                  sqlite3.SQLITE_FULL, sqlite3.SQLITE_CANTOPEN})
_SCHEMA_VERSION = 2  # PRAGMA user_version of history.sqlite; another is rebuilt from the runs
_SCHEMA = ("CREATE TABLE IF NOT EXISTS runs (run_id TEXT PRIMARY KEY, created_at TEXT NOT "
           "NULL, passed INTEGER NOT NULL, deployed INTEGER NOT NULL, status TEXT NOT NULL, "
           "accepted_drift INTEGER NOT NULL, rolled_back TEXT NOT NULL, folder TEXT NOT NULL, "
           "parameters TEXT NOT NULL, loads TEXT NOT NULL, harmonics TEXT NOT NULL, "
           "metrics TEXT NOT NULL)")
_COLUMNS = ("run_id", "created_at", "passed", "deployed", "status", "accepted_drift",
            "rolled_back", "folder", "parameters", "loads", "harmonics", "metrics")
_FLAGS = ("passed", "deployed", "accepted_drift")  # stored as 0/1
_JSON = ("rolled_back", "parameters", "loads", "harmonics", "metrics")  # stored as JSON text
_OBJECTS = ("parameters", "loads", "metrics")  # JSON objects; rolled_back, harmonics: or null


class StoreError(LowgError):
    """A runs folder cannot do what is asked: another rig's, a deployment the history does
    not record or whose files are not the table's, nothing to roll back to (exit 2)."""


class RunsBusyError(StoreError, RuntimeError):
    """Another nightly holds the runs folder (exit 75, EX_TEMPFAIL: try again later)."""

    exit_code = ExitStatus.BUSY


def kill_point(step: str) -> None:
    """The fault-injection suite's hook (tests/test_faults.py): when the environment
    variable LOWG_KILL_AT is ``step`` (or ``step:SIGNAL``, e.g. ``tune:INT``), this process
    sends itself SIGKILL (or that signal) here; a no-op otherwise."""
    want, _, name = os.environ.get(KILL_ENV, "").partition(":")
    if want == step:
        os.kill(os.getpid(), getattr(signal, f"SIG{name or 'KILL'}"))


def read_run(path: Path) -> dict:
    """A run folder's run.json (lowg-run/1), checked; a DocumentError naming file and key."""
    doc = read_json(path)
    if not isinstance(doc, dict) or doc.get("format") != RUN_FORMAT:
        raise DocumentError(f"{path}: not a {RUN_FORMAT} file")
    verdict = doc.get("verdict")
    if not (isinstance(verdict, dict) and all(isinstance(verdict.get(k), bool)
                                              for k in ("passed", "deployed"))):
        raise DocumentError(f"{path}: verdict has no true/false passed and deployed")
    if verdict.get("status", "passed") not in EXIT_STATUS:
        raise DocumentError(f"{path}: verdict.status {verdict['status']!r} is not one of "
                            f"{', '.join(EXIT_STATUS)}")
    if not isinstance(verdict.get("rolled_back", {}), dict | None):
        raise DocumentError(f"{path}: verdict.rolled_back is not an object or null")
    if not isinstance(doc.get("created_at"), str):
        raise DocumentError(f"{path}: created_at is not a time")
    return doc


def verdict_status(verdict: dict) -> str:
    """A verdict's status; a run.json written before the review gates: from ``passed``."""
    return verdict.get("status") or ("passed" if verdict["passed"] else "validation failed")


def judged_peaks(validation: dict) -> dict[str, float | None]:
    """The judged cases' peak errors, N, of a validation document: on the nominal plant by
    ``<mass>kg/<scenario>`` (a load between rows too), and the worst over the stress set by
    ``<mass>kg/<scenario>/stress``."""
    peaks: dict[str, float | None] = {}
    for c in (c for c in validation["cases"] if c["judged"]):
        key, peak = f"{c['mass_kg']:g}kg/{c['scenario']}", c["metrics"]["peak_error_n"]
        if c.get("stress", "nominal") in ("nominal", "halfway"):
            peaks[key] = peak
        else:
            worst = peaks.get(f"{key}/stress")
            peaks[f"{key}/stress"] = peak if worst is None or peak is None else max(worst, peak)
    return peaks


def _judged_peaks(path: Path) -> dict[str, float | None]:
    """:func:`judged_peaks` of a validation.json file."""
    doc = read_json(path)
    try:
        if doc["format"] not in VALIDATION_FORMATS:
            raise TypeError
        return judged_peaks(doc)
    except (KeyError, TypeError, ValueError):
        raise DocumentError(f"{path}: not a {' or '.join(VALIDATION_FORMATS)} file with judged "
                            "cases") from None


def history_row(folder: Path, *, deployed: bool | None = None) -> dict:
    """The history row of a finished run folder, made from its files alone (``deployed``:
    what run.json says unless given)."""
    run = read_run(folder / "run.json")
    identified = read_identified(folder / "identify" / "identified.json")
    verdict = run["verdict"]
    return {"run_id": folder.name, "created_at": run["created_at"],
            "passed": verdict["passed"],
            "deployed": verdict["deployed"] if deployed is None else deployed,
            "status": verdict_status(verdict),
            "accepted_drift": bool(verdict.get("accepted_drift", False)),
            "rolled_back": verdict.get("rolled_back"), "folder": folder.name,
            "parameters": identified_values(identified), "loads": load_values(identified),
            "harmonics": harmonic_amplitudes(identified),
            "metrics": _judged_peaks(folder / "validate" / "validation.json")}


def _row_problem(row: dict) -> str | None:
    if row["status"] not in EXIT_STATUS:
        return f"status {row['status']!r} of {row['run_id']}"
    bad = [k for k in _OBJECTS if not isinstance(row[k], dict)]
    bad += [k for k in ("rolled_back", "harmonics") if not isinstance(row[k], dict | None)]
    return f"{bad[0]} of {row['run_id']} is not an object" if bad else None


def read_history(runs_dir: Path) -> list[dict]:
    """Every recorded run, oldest first (the keys of :func:`history_row`), read without
    writing (``lowg history`` takes no lock); a LowgError naming the file if the history is
    damaged or of another schema."""
    db = Path(runs_dir) / "history.sqlite"
    if not db.exists():
        return []
    try:
        with closing(sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro", uri=True)) as con:
            if con.execute("PRAGMA quick_check").fetchone() != ("ok",):
                raise sqlite3.DatabaseError("integrity check failed")
            schema = con.execute("PRAGMA user_version").fetchone()[0]
            if schema != _SCHEMA_VERSION:
                raise sqlite3.DatabaseError(f"schema version {schema}, this lowg reads "
                                            f"{_SCHEMA_VERSION}")
            rows = con.execute(f"SELECT {', '.join(_COLUMNS)} FROM runs ORDER BY created_at, "
                               "run_id").fetchall()
        out = [{k: (json.loads(v) if k in _JSON else bool(v) if k in _FLAGS else v)
                for k, v in zip(_COLUMNS, r, strict=True)} for r in rows]
    except (sqlite3.Error, ValueError, TypeError) as exc:
        raise DocumentError(f"{db}: damaged ({exc})") from None
    problem = next(filter(None, map(_row_problem, out)), None)
    if problem:
        raise DocumentError(f"{db}: damaged ({problem})")
    return out


def _rig_named(path: Path) -> str | None:
    """The rig_id a JSON file of the store names; None if it names none or is unreadable."""
    try:
        doc = read_json(path)
    except LowgError:
        return None
    return doc.get("rig_id") if isinstance(doc, dict) else None


def store_rig(runs_dir: Path) -> tuple[str, str] | None:
    """The rig a runs folder serves, as its deployed table, or else its newest run, names
    it (read as they are: damage is the recovery's to name), with where that was read;
    None for a folder that names no rig yet."""
    runs_dir = Path(runs_dir)
    said = [(runs_dir / "deployed" / "gains.json", "its deployed table")] + [
        (f / "run.json", f"its run {f.name}") for f in reversed(_finished(runs_dir))]
    for path, what in said:
        rig = _rig_named(path)
        if rig is not None:
            return rig, what
    return None


def _finished(runs_dir: Path) -> list[Path]:
    """The finished run folders of a runs folder, oldest first."""
    return sorted(p for p in runs_dir.iterdir() if p.is_dir() and is_run_id(p.name))


def deployed_run(runs_dir: Path) -> str | None:
    """The run whose table ``RUNS/deployed`` points to (None if it is not such a link)."""
    link = Path(runs_dir) / "deployed"
    return os.readlink(link).removeprefix("deployed-") if link.is_symlink() else None


def deployment_mark(run: dict, table: dict) -> dict:
    """deployed.json of a table let through by ``run`` (made from the run's files alone, so
    that a copy made again for a rollback is the same bytes)."""
    verdict = run["verdict"]
    return {"format": DEPLOYED_FORMAT, "rig_id": table["rig_id"], "run_id": run["run_id"],
            "content_sha256": table["content_sha256"], "run_created_at": run["created_at"],
            "verdict": {"status": verdict_status(verdict), "passed": verdict["passed"],
                        "accepted_drift": bool(verdict.get("accepted_drift", False)),
                        "drift": verdict.get("drift", []) if verdict.get("accepted_drift")
                        else []}}


class Runs:
    """An open, locked runs folder of one rig (from :func:`open_runs`)."""

    def __init__(self, path: Path, rig_id: str) -> None:
        self.path, self.rig_id = path, rig_id
        self.recovered: list[str] = []  # what was found and done on opening, one line each
        self.deployed_table: dict | None = None  # the deployed gains.json, when intact
        self.done = "the deployed table unchanged"  # what this night changed so far: an
        # error that stops it says so (a full disk after the link's swap, say)
        self._now = datetime.now(UTC)
        self._stamp = self._now.strftime("%Y%m%dT%H%M%SZ")

    @property
    def link(self) -> Path:
        return self.path / "deployed"

    def history(self) -> list[dict]:
        """The recorded runs, oldest first."""
        return read_history(self.path)

    # -- a run's life: begin, fail or commit ------------------------------------------

    def begin(self, stamp: str) -> Path:
        """A new work folder ``<stamp>-<pid>.partial``."""
        name = self._free(f"{stamp}-{os.getpid()}", (".partial", ".failed"))
        work = self.path / f"{name}.partial"
        work.mkdir()
        return work

    def fail(self, work: Path) -> Path:
        """Close a work folder that ended in an error as ``.failed`` (its log says why)."""
        failed = work.with_suffix(".failed")
        os.replace(work, failed)
        return failed

    def run_id(self, stamp: str, digest: str) -> str:
        """``<stamp>-<digest>``, with ``-2``, ``-3``... if a run already has it."""
        return self._free(f"{stamp}-{digest}", ("",), taken={h["run_id"]
                                                              for h in self.history()})

    def commit(self, work: Path, run: dict) -> Path:
        """Rename the complete work folder to its run id, deploy its table if its verdict
        is ``passed`` (validation and review gates), record its history row, then mark
        run.json deployed; SIGINT waits until the end. Each step is one rename or one
        transaction; a kill between them is completed by the next :func:`open_runs`."""
        with _sigint_deferred():
            final = self.path / run["run_id"]
            os.replace(work, final)
            self.done = f"run {final.name} kept, the deployed table unchanged"
            kill_point("finished")
            deploy = run["verdict"]["status"] == "passed"
            if deploy:
                self._deploy(final)
            self._record(history_row(final, deployed=deploy))
            kill_point("recorded")
            if deploy:
                run["verdict"]["deployed"] = True
                write_json(final / "run.json", run)
        return final

    def rollback(self) -> tuple[str, str]:
        """Put back the table deployed before the current one (the last deployed run not
        rolled back before it), checked as a deployment is, in one rename of the link; mark
        the current run rolled back in its run.json and the history. Returns (the run rolled
        back from, the run whose table is deployed now); SIGINT waits until the end."""
        current = self._deployed_run()
        if current is None or not self.link.exists():
            raise StoreError(f"{self.link}: no table deployed by lowg here, nothing to roll "
                             "back")
        chain = self._deployed_chain()
        if current not in chain:
            raise StoreError(f"{self.link} points to the table of {current}, which the history "
                             "does not record as deployed")
        before = chain[:chain.index(current)]
        if not before:
            raise StoreError(f"{self.path}: no table was deployed before that of {current}: "
                             "nothing to roll back to")
        run = read_run(self.path / current / "run.json")
        target = self._table_of(before[-1])
        with _sigint_deferred():
            self._swap_link(target)
            kill_point("rolled-back")
            self._mark_rolled_back(current, run, before[-1])
        return current, before[-1]

    # -- the steps -------------------------------------------------------------------

    def _free(self, stem: str, suffixes: tuple[str, ...], taken: set[str] = frozenset()) -> str:
        """``stem``, or ``stem-2``, ``stem-3``...: the first name no entry (with any of the
        suffixes) and nothing in ``taken`` has."""
        names = (stem if n == 1 else f"{stem}-{n}" for n in itertools.count(1))
        return next(name for name in names if name not in taken and not any(
            os.path.lexists(self.path / (name + s)) for s in suffixes))

    def _checked_table(self, folder: Path, run: dict) -> dict:
        """The gain table in ``folder`` if it may be deployed for ``run``: read by the one
        reader (complete, its content_sha256 matching), of this store's rig and of that run,
        the table the run validated, gains.csv and gains.h of the same content; a LowgError
        naming the file otherwise."""
        table = read_gains(folder / "gains.json")
        validated = run.get("table", {}).get("content_sha256", table["content_sha256"])
        for key, want, what in (("rig_id", self.rig_id, "the rig of this runs folder"),
                                ("run_id", run["run_id"], "its run's"),
                                ("content_sha256", validated, "the table its run validated")):
            if table[key] != want:
                raise StoreError(f"{folder / 'gains.json'}: {key} {table[key]!r} is not "
                                 f"{want!r}, {what}")
        for name in TABLE_FILES[1:]:
            if table["content_sha256"] not in (folder / name).read_text(errors="replace"):
                raise StoreError(f"{folder / name}: not made from the table's gains.json "
                                 f"(content_sha256 {table['content_sha256'][:12]}... absent)")
        return table

    def _table_of(self, run_id: str) -> Path:
        """``deployed-<run_id>/`` checked, made again from the run folder when a later
        deploy removed it (the same bytes: copies of tune/ and a mark made from run.json);
        a kept one whose run folder was deleted, on its own mark (:meth:`_kept_table`)."""
        target = self.path / f"deployed-{run_id}"
        if not (self.path / run_id).exists() and target.is_dir():
            return self._kept_table(target, run_id)
        run = read_run(self.path / run_id / "run.json")
        if target.is_dir():
            table = self._checked_table(target, run)
            if read_json(target / MARK) != deployment_mark(run, table):
                raise StoreError(f"{target / MARK}: does not say that {run_id} let this table "
                                 "through")
            return target
        return self._copy_table(self.path / run_id)

    def _kept_table(self, target: Path, run_id: str) -> Path:
        """A kept ``deployed-<run_id>/`` whose run folder is gone, checked on what it holds:
        its table whole and of this rig and run, its mark saying that run passed and let
        this table through (the mark was made from run.json when it was deployed)."""
        mark = read_json(target / MARK)
        ok = isinstance(mark, dict) and isinstance(mark.get("verdict"), dict)
        table = self._checked_table(target, {"run_id": run_id, "table": {
            "content_sha256": mark.get("content_sha256") if ok else None}})
        if not (ok and mark.get("format") == DEPLOYED_FORMAT and mark.get("run_id") == run_id
                and mark.get("rig_id") == self.rig_id and mark["verdict"].get("passed") is True
                and mark.get("content_sha256") == table["content_sha256"]):
            raise StoreError(f"{target / MARK}: does not say that {run_id} let this table "
                             "through (its run folder is gone: the mark is all there is)")
        return target

    def _copy_table(self, folder: Path) -> Path:
        """Copy a finished run's checked table, with its deployed.json, to deployed-<id>/
        (through a temporary folder and one rename)."""
        run = read_run(folder / "run.json")
        table = self._checked_table(folder / "tune", run)
        target = self.path / f"deployed-{folder.name}"
        tmp_dir = self.path / f".deployed-{folder.name}.tmp"
        tmp_dir.mkdir()
        for name in TABLE_FILES:
            with writing(target / name):
                shutil.copy2(folder / "tune" / name, tmp_dir / name)
                with (tmp_dir / name).open("rb") as fh:
                    os.fsync(fh.fileno())
        write_json(tmp_dir / MARK, deployment_mark(run, table))
        os.replace(tmp_dir, target)
        return target

    def _swap_link(self, target: Path) -> str | None:
        """Point ``deployed`` at ``target`` in one rename; what it pointed to before."""
        before = os.readlink(self.link) if self.link.is_symlink() else None
        if os.path.lexists(self.link) and before is None:  # a folder or file put there
            aside = self.path / self._free(f"deployed.replaced-{self._stamp}", ("",))
            os.replace(self.link, aside)
            self.recovered.append(f"{self.link} was not the link lowg deploys: moved to "
                                  f"{aside.name} and replaced by tonight's table")
        tmp_link = self.path / f".{target.name}.link"
        tmp_link.symlink_to(target.name)
        os.replace(tmp_link, self.link)
        self.done = f"the table of run {target.name.removeprefix('deployed-')} deployed"
        return before

    def _deploy(self, folder: Path) -> None:
        """Copy the table to deployed-<id>/, then swap the ``deployed`` symlink in one
        rename; the table deployed before stays beside it, older ones are removed."""
        target = self._copy_table(folder)
        kill_point("copied")
        before = self._swap_link(target)
        kill_point("linked")
        keep = {target.resolve()} | ({(self.path / before).resolve()} if before else set())
        for old in self._tables():
            if old.resolve() not in keep:
                shutil.rmtree(old)

    def _tables(self) -> list[Path]:
        """The deployed-<run id>/ folders lowg made: real folders named for a run id (a
        user's ``deployed-backup/``, a file or a link of that name are not lowg's)."""
        return sorted(p for p in self.path.glob("deployed-*") if p.is_dir()
                      and not p.is_symlink() and is_run_id(p.name.removeprefix("deployed-")))

    def _mark_rolled_back(self, run_id: str, run: dict, to: str) -> None:
        run["verdict"]["rolled_back"] = {"at": self._now.isoformat(), "to": to}
        write_json(self.path / run_id / "run.json", run)
        self._record(history_row(self.path / run_id))

    def _record(self, row: dict) -> None:
        """The run's row into history.sqlite; a WriteError naming it if the disk refuses
        (SQLite's "database or disk is full", a read-only file system)."""
        db = self.path / "history.sqlite"
        try:
            with closing(sqlite3.connect(db)) as con, con:
                con.execute(_SCHEMA)
                con.execute(f"PRAGMA user_version = {_SCHEMA_VERSION}")
                con.execute(f"INSERT OR REPLACE INTO runs VALUES "
                            f"({', '.join('?' * len(_COLUMNS))})",
                            [json.dumps(row[k], allow_nan=False) if k in _JSON else
                             int(row[k]) if k in _FLAGS else row[k] for k in _COLUMNS])
        except sqlite3.OperationalError as exc:
            if exc.sqlite_errorcode & 0xFF not in _SQLITE_CANNOT_WRITE:
                raise
            raise WriteError(f"{db}: cannot write ({exc}); {self.done}") from None

    # -- recovery on opening ---------------------------------------------------------

    def _refuse_another_rig(self) -> None:
        """A runs folder serves one rig (:func:`store_rig`): this one."""
        named = store_rig(self.path)
        if named is not None and named[0] != self.rig_id:
            raise StoreError(f"{self.path}: the runs folder of rig {named[0]} ({named[1]}), not "
                             f"of rig {self.rig_id}: a runs folder serves one rig")

    def _recover(self) -> None:
        self._remove_deploy_leftovers()
        self._close_killed_runs()
        recorded, rebuild = self._checked_history()
        deployed_run = self._deployed_run()
        n = sum(self._reconcile(folder, recorded.get(folder.name), folder.name == deployed_run,
                                quiet=rebuild is not None)
                for folder in self._finished()
                if folder.name not in recorded or folder.name == deployed_run)
        if rebuild is not None:
            self.recovered.append(f"{rebuild}, the history rebuilt from the run folders "
                                  f"({n} recorded)")
        self._complete_rollback(deployed_run)
        self._check_deployed_table()
        never = {f"deployed-{h['run_id']}" for h in self.history() if not h["deployed"]}
        for old in self._tables():  # of a run recorded as not deployed
            if old.name in never and old.name != f"deployed-{deployed_run}":
                shutil.rmtree(old)
                self.recovered.append(f"{old}: a table copied by a killed deploy and never "
                                      "deployed, removed")
        self._render_missing_reports()

    def _finished(self) -> list[Path]:
        return _finished(self.path)

    def _remove_deploy_leftovers(self) -> None:
        """The temporary folder and link of a killed deploy (.deployed-<run id>.tmp,
        .deployed-<run id>.link); nothing else of that prefix."""
        for p in sorted(self.path.glob(".deployed-*")):
            stem, _, kind = p.name.removeprefix(".deployed-").rpartition(".")
            if kind not in ("tmp", "link") or not is_run_id(stem):
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            self.recovered.append(f"{p}: left by a killed deploy, removed")

    def _close_killed_runs(self) -> None:
        """Every work folder a killed nightly left (``<stamp>-<pid>.partial``: lowg's own;
        a user's ``notes.partial`` is not)."""
        for work in sorted(p for p in self.path.glob("*.partial")
                           if p.is_dir() and not p.is_symlink() and _WORK.fullmatch(p.name)):
            with (work / "log.txt").open("a") as fh:
                fh.write(f"killed: found unfinished by the nightly of {self._stamp}\n")
            self.recovered.append(f"{work}: a nightly killed at work (log.txt says how far it "
                                  f"got), kept as {self.fail(work).name}")

    def _checked_history(self) -> tuple[dict[str, dict], str | None]:
        """The recorded runs by id, and why the history must be rebuilt (None: it need not):
        damaged (then moved aside), a link (the link moved aside), or missing beside
        finished run folders."""
        db = self.path / "history.sqlite"
        if db.is_symlink():  # not lowg's file: writing through it would write elsewhere
            aside = self._free(f"history.sqlite.link-{self._stamp}", ("",))
            target = os.readlink(db)
            os.replace(db, self.path / aside)
            return {}, (f"{db}: a link (to {shown(target)}), not the file lowg keeps: the link "
                        f"moved to {aside}, what it points to left as it is")
        try:
            if not db.exists() and self._finished():
                return {}, f"{db}: missing"
            return {h["run_id"]: h for h in self.history()}, None
        except LowgError as exc:
            aside = self._free(f"history.sqlite.damaged-{self._stamp}", ("", "-journal"))
            for suffix in ("", "-journal"):
                if (self.path / f"history.sqlite{suffix}").exists():
                    os.replace(self.path / f"history.sqlite{suffix}", self.path / (aside + suffix))
            return {}, f"{exc}: moved to {aside}"

    def _deployed_run(self) -> str | None:
        return deployed_run(self.path)

    def _deployed_chain(self) -> list[str]:
        """The runs whose tables were deployed and not rolled back, oldest first."""
        return [h["run_id"] for h in self.history() if h["deployed"] and not h["rolled_back"]]

    def _reconcile(self, folder: Path, row: dict | None, is_deployed: bool, *,
                   quiet: bool) -> bool:
        """Record a finished run the history lacks, and complete the record (history row
        and run.json) of the run whose table is deployed; a folder that cannot be read is
        moved aside. Whether a row was recorded; ``quiet``: no line for it (a rebuild)."""
        try:
            found = history_row(folder, deployed=True if is_deployed else None)
            run = read_run(folder / "run.json")
            if is_deployed and not run["verdict"]["deployed"]:
                run["verdict"]["deployed"] = True
                write_json(folder / "run.json", run)
                row = None  # the run was killed while deploying: complete its row too
        except LowgError as exc:
            aside = self.path / self._free(f"{folder.name}.damaged", ("",))
            os.replace(folder, aside)
            self.recovered.append(f"{exc}: the run folder cannot be recorded, moved to "
                                  f"{aside.name}")
            return False
        if row is not None and row["deployed"] == found["deployed"]:
            return False
        self._record(found)
        if not quiet:
            self.recovered.append(f"{folder}: " + (
                "its deployment was not recorded (killed while deploying): recorded now"
                if is_deployed else
                "missing from the history (killed before it was recorded): recorded now"))
        return True

    def _complete_rollback(self, deployed_run: str | None) -> None:
        """The record follows the link: deployed runs after the one it points to, not marked
        rolled back, were rolled back by a rollback killed before it recorded it."""
        chain = self._deployed_chain()
        if deployed_run not in chain or not self.link.exists():
            return
        for later in chain[chain.index(deployed_run) + 1:]:
            try:
                self._mark_rolled_back(later, read_run(self.path / later / "run.json"),
                                       deployed_run)
            except LowgError as exc:
                self.recovered.append(f"{exc}: its rollback to {deployed_run} cannot be "
                                      "recorded")
                continue
            self.recovered.append(f"{self.path / later}: rolled back to {deployed_run} by a "
                                  "rollback killed before it was recorded: recorded now")

    def _render_missing_reports(self) -> None:
        """The report of a finished run killed before rendering it."""
        from lowg.reports.html import render_report

        for folder in (p for p in self._finished() if not (p / "report.html").exists()):
            try:
                render_report(folder)
            except LowgError as exc:
                self.recovered.append(f"{folder}: no report.html and it cannot be rendered "
                                      f"({exc})")
                continue
            self.recovered.append(f"{folder}: no report.html (killed before rendering it): "
                                  "rendered now")

    def _check_deployed_table(self) -> None:
        link = self.link
        if not os.path.lexists(link):
            return
        if not link.is_symlink():
            self.recovered.append(f"{link} is a {'folder' if link.is_dir() else 'file'}, not "
                                  "the link lowg deploys: the controller keeps it until a "
                                  "passing night's table replaces it")
            return
        if not link.exists():
            self.recovered.append(f"{link} points to {os.readlink(link)}, which does not "
                                  "exist: no table is deployed until a night passes")
            return
        try:
            self.deployed_table = read_gains(link / "gains.json")
        except LowgError as exc:
            self.recovered.append(f"{exc}: the deployed table is damaged; the controller keeps "
                                  "it until a passing night's table replaces it; left out of "
                                  "the comparison")


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold SIGINT (Ctrl-C) until the block has run, then raise KeyboardInterrupt; a lowg
    started with SIGINT ignored (``nohup lowg nightly &``) keeps ignoring it here too."""
    caught = []
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        yield
        return
    try:
        previous = signal.signal(signal.SIGINT, lambda *_: caught.append(True))
    except ValueError:  # not the main thread: nothing to defer
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


@contextlib.contextmanager
def _locked(path: Path, command: str) -> Iterator[None]:
    """Hold ``path`` with flock for the block: released when the block ends or the process
    dies, so a killed run never blocks the next; its line says who holds it (``lowg
    COMMAND``, pid, host, since when)."""
    with writing(path):
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "starting"
            raise RunsBusyError(f"{path.parent}: another lowg is at work on this runs folder "
                                f"({holder}); try again when it has ended") from None
        with writing(path):
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"lowg {command}, pid {os.getpid()} on {socket.gethostname()} since "
                          f"{datetime.now(UTC):%Y-%m-%dT%H:%M:%SZ}\n".encode(), 0)
        yield
    finally:
        os.close(fd)


@contextlib.contextmanager
def open_runs(path: str | Path, rig_id: str, *, command: str = "nightly") -> Iterator[Runs]:
    """The runs folder of rig ``rig_id`` at ``path`` (made if absent), locked and recovered,
    for one nightly or rollback (``command``, named in the lock's line). A write the file
    system refuses, there or in the block (a full disk, a read-only store), ends it with a
    WriteError naming the file and what the night had changed (:attr:`Runs.done`)."""
    path = out_folder(path)
    runs = Runs(path, rig_id)
    try:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            if cannot_write(exc):
                raise
            raise StoreError(f"{path}: cannot be made ({exc.strerror})") from None
        with _locked(path / "nightly.lock", command):
            runs._refuse_another_rig()
            runs._recover()
            yield runs
    except OSError as exc:
        if not cannot_write(exc):
            raise
        raise write_error(exc, runs.done) from None
