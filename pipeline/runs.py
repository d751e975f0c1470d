"""The runs folder as a store: run folders, the history, the deployed table and the lock.

```
RUNS/
  nightly.lock                  held (flock) by the nightly at work; the file stays
  history.sqlite                one row per finished run
  deployed -> deployed-<id>/    the table the controller loads, a symlink swapped in one rename
  deployed-<id>/                the deployed table and the one before it (for a rollback)
  <id>/                         finished run folders
  <stamp>-<pid>.partial/        the run at work
  <stamp>-<pid>.failed/         a run that ended with an error or was killed; log.txt says why
```

:func:`open_runs` takes the lock (a second nightly gets :class:`RunsBusyError`; a lock of a
killed run goes with its process) and recovers what killed or damaged runs left, each named
in one line in :attr:`Runs.recovered`: leftovers of a killed deploy removed, a killed run's
``.partial`` closed as ``.failed``, a damaged history moved aside and rebuilt from the run
folders, finished runs missing from the history recorded, the deployed run's record
completed, a damaged deployed table named. Whatever a run folder holds, its history row is
made from it (:func:`history_row`), so the two cannot disagree.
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

from identify.result import read_identified
from reports.validate import FORMAT as VALIDATION_FORMAT
from rig.errors import LowgError
from rig.jsonio import read_json, write_json
from tune.table import read_gains

from .outputs import out_folder

__all__ = ["KILL_ENV", "RUN_FORMAT", "TABLE_FILES", "Runs", "RunsBusyError", "history_row",
           "identified_values", "judged_peaks", "kill_point", "open_runs", "read_history",
           "read_run"]

RUN_FORMAT = "lowg-run/1"
# validation.json as lowg writes it, and as runs before the loop model did (the cases alike)
VALIDATION_FORMATS = ("lowg-validation/1", VALIDATION_FORMAT)
KILL_ENV = "LOWG_KILL_AT"  # fault injection: the step at which the nightly kills itself
TABLE_FILES = ("gains.json", "gains.csv", "gains.h")
_RUN_ID = re.compile(r"\d{8}T\d{6}Z-[0-9a-f]{8}(-\d+)?")
_SCHEMA = ("CREATE TABLE IF NOT EXISTS runs (run_id TEXT PRIMARY KEY, created_at TEXT NOT "
           "NULL, passed INTEGER NOT NULL, deployed INTEGER NOT NULL, folder TEXT NOT NULL, "
           "parameters TEXT NOT NULL, metrics TEXT NOT NULL)")


class RunsBusyError(LowgError, RuntimeError):
    """Another nightly holds the runs folder (exit 75, EX_TEMPFAIL: try again later)."""

    exit_code = 75


def kill_point(step: str) -> None:
    """The fault-injection suite's hook (tests/test_faults.py): when the environment
    variable LOWG_KILL_AT is ``step`` (or ``step:SIGNAL``, e.g. ``tune:INT``), this process
    sends itself SIGKILL (or that signal) here; a no-op otherwise."""
    want, _, name = os.environ.get(KILL_ENV, "").partition(":")
    if want == step:
        os.kill(os.getpid(), getattr(signal, f"SIG{name or 'KILL'}"))


def read_run(path: Path) -> dict:
    """A run folder's run.json (lowg-run/1), checked; a LowgError naming file and key."""
    doc = read_json(path)
    if not isinstance(doc, dict) or doc.get("format") != RUN_FORMAT:
        raise LowgError(f"{path}: not a {RUN_FORMAT} file")
    verdict = doc.get("verdict")
    if not (isinstance(verdict, dict) and all(isinstance(verdict.get(k), bool)
                                              for k in ("passed", "deployed"))):
        raise LowgError(f"{path}: verdict has no true/false passed and deployed")
    if not isinstance(doc.get("created_at"), str):
        raise LowgError(f"{path}: created_at is not a time")
    return doc


def identified_values(identified: dict) -> dict[str, float]:
    """The values a lowg-identified document identified, by parameter name."""
    return {k: v["value"] for k, v in identified["parameters"].items() if v.get("identified")}


def judged_peaks(validation: dict) -> dict[str, float | None]:
    """The judged nominal cases' peak errors, N, by ``<mass>kg/<scenario>``, of a validation
    document (the stress set's are its own cases: they do not overwrite the nominal ones)."""
    return {f"{c['mass_kg']:g}kg/{c['scenario']}": c["metrics"]["peak_error_n"]
            for c in validation["cases"]
            if c["judged"] and c.get("stress", "nominal") == "nominal"}


def _judged_peaks(path: Path) -> dict[str, float | None]:
    """:func:`judged_peaks` of a validation.json file."""
    doc = read_json(path)
    try:
        if doc["format"] not in VALIDATION_FORMATS:
            raise TypeError
        return judged_peaks(doc)
    except (KeyError, TypeError, ValueError):
        raise LowgError(f"{path}: not a {VALIDATION_FORMAT} file with judged cases") from None


def history_row(folder: Path, *, deployed: bool | None = None) -> dict:
    """The history row of a finished run folder, made from its files alone (``deployed``:
    what run.json says unless given)."""
    run = read_run(folder / "run.json")
    return {"run_id": folder.name, "created_at": run["created_at"],
            "passed": run["verdict"]["passed"],
            "deployed": run["verdict"]["deployed"] if deployed is None else deployed,
            "folder": folder.name,
            "parameters": identified_values(read_identified(folder / "identify" /
                                                            "identified.json")),
            "metrics": _judged_peaks(folder / "validate" / "validation.json")}


def read_history(runs_dir: Path) -> list[dict]:
    """Every recorded run, oldest first (the keys of :func:`history_row`); a LowgError
    naming the file if the history is damaged."""
    db = Path(runs_dir) / "history.sqlite"
    if not db.exists():
        return []
    try:
        with closing(sqlite3.connect(db)) as con:
            if con.execute("PRAGMA quick_check").fetchone() != ("ok",):
                raise sqlite3.DatabaseError("integrity check failed")
            con.execute(_SCHEMA)
            rows = con.execute("SELECT run_id, created_at, passed, deployed, folder, "
                               "parameters, metrics FROM runs ORDER BY created_at, run_id"
                               ).fetchall()
            out = [{"run_id": r[0], "created_at": r[1], "passed": bool(r[2]),
                    "deployed": bool(r[3]), "folder": r[4], "parameters": json.loads(r[5]),
                    "metrics": json.loads(r[6])} for r in rows]
    except (sqlite3.Error, ValueError, TypeError) as exc:
        raise LowgError(f"{db}: damaged ({exc})") from None
    if not all(isinstance(h["parameters"], dict) and isinstance(h["metrics"], dict)
               for h in out):
        raise LowgError(f"{db}: damaged (parameters or metrics not an object)")
    return out


class Runs:
    """An open, locked runs folder (from :func:`open_runs`)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.recovered: list[str] = []  # what was found and done on opening, one line each
        self.deployed_table: dict | None = None  # the deployed gains.json, when intact
        self._stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")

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
        """Rename the complete work folder to its run id, deploy its table if it passed,
        record its history row, then mark run.json deployed; SIGINT waits until the end.
        Each step is one rename or one transaction; a kill between them is completed by
        the next :func:`open_runs`."""
        with _sigint_deferred():
            final = self.path / run["run_id"]
            os.replace(work, final)
            kill_point("finished")
            passed = run["verdict"]["passed"]
            if passed:
                self._deploy(final)
            self._record(history_row(final, deployed=passed))
            kill_point("recorded")
            if passed:
                run["verdict"]["deployed"] = True
                write_json(final / "run.json", run)
        return final

    # -- the steps -------------------------------------------------------------------

    def _free(self, stem: str, suffixes: tuple[str, ...], taken: set[str] = frozenset()) -> str:
        """``stem``, or ``stem-2``, ``stem-3``...: the first name no entry (with any of the
        suffixes) and nothing in ``taken`` has."""
        names = (stem if n == 1 else f"{stem}-{n}" for n in itertools.count(1))
        return next(name for name in names if name not in taken and not any(
            os.path.lexists(self.path / (name + s)) for s in suffixes))

    def _deploy(self, folder: Path) -> None:
        """Copy the table to deployed-<id>/, then swap the ``deployed`` symlink in one
        rename; the table deployed before stays beside it, older ones are removed."""
        target = self.path / f"deployed-{folder.name}"
        tmp_dir = self.path / f".deployed-{folder.name}.tmp"
        tmp_dir.mkdir()
        for name in TABLE_FILES:
            shutil.copy2(folder / "tune" / name, tmp_dir / name)
            with (tmp_dir / name).open("rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp_dir, target)
        kill_point("copied")
        before = os.readlink(self.link) if self.link.is_symlink() else None
        if os.path.lexists(self.link) and before is None:  # a folder or file put there
            aside = self.path / self._free(f"deployed.replaced-{self._stamp}", ("",))
            os.replace(self.link, aside)
            self.recovered.append(f"{self.link} was not the link lowg deploys: moved to "
                                  f"{aside.name} and replaced by tonight's table")
        tmp_link = self.path / f".deployed-{folder.name}.link"
        tmp_link.symlink_to(target.name)
        os.replace(tmp_link, self.link)
        kill_point("linked")
        for old in self.path.glob("deployed-*"):
            if old.name not in (target.name, before):
                shutil.rmtree(old)

    def _record(self, row: dict) -> None:
        with closing(sqlite3.connect(self.path / "history.sqlite")) as con, con:
            con.execute(_SCHEMA)
            con.execute("INSERT OR REPLACE INTO runs VALUES (?, ?, ?, ?, ?, ?, ?)",
                        (row["run_id"], row["created_at"], int(row["passed"]),
                         int(row["deployed"]), row["folder"],
                         json.dumps(row["parameters"], allow_nan=False),
                         json.dumps(row["metrics"], allow_nan=False)))

    # -- recovery on opening ---------------------------------------------------------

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
        self._check_deployed_table()
        never = {f"deployed-{h['run_id']}" for h in self.history() if not h["deployed"]}
        for old in sorted(self.path.glob("deployed-*")):  # of a run recorded as not deployed
            if old.name in never and old.name != f"deployed-{deployed_run}":
                shutil.rmtree(old)
                self.recovered.append(f"{old}: a table copied by a killed deploy and never "
                                      "deployed, removed")
        self._render_missing_reports()

    def _finished(self) -> list[Path]:
        return sorted(p for p in self.path.iterdir() if p.is_dir() and _RUN_ID.fullmatch(p.name))

    def _remove_deploy_leftovers(self) -> None:
        for p in sorted(self.path.glob(".deployed-*")):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            self.recovered.append(f"{p}: left by a killed deploy, removed")

    def _close_killed_runs(self) -> None:
        for work in sorted(self.path.glob("*.partial")):
            with (work / "log.txt").open("a") as fh:
                fh.write(f"killed: found unfinished by the nightly of {self._stamp}\n")
            self.recovered.append(f"{work}: a nightly killed at work (log.txt says how far it "
                                  f"got), kept as {self.fail(work).name}")

    def _checked_history(self) -> tuple[dict[str, dict], str | None]:
        """The recorded runs by id, and why the history must be rebuilt (None: it need not):
        damaged (then moved aside), or missing beside finished run folders."""
        db = self.path / "history.sqlite"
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
        """The run whose table ``deployed`` points to (None if it is not such a link)."""
        if not self.link.is_symlink():
            return None
        return os.readlink(self.link).removeprefix("deployed-")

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

    def _render_missing_reports(self) -> None:
        """The report of a finished run killed before rendering it."""
        from reports.html import render_report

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
    """Hold SIGINT (Ctrl-C) until the block has run, then raise KeyboardInterrupt."""
    caught = []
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
def _locked(path: Path) -> Iterator[None]:
    """Hold ``path`` with flock for the block: released when the block ends or the process
    dies, so a killed run never blocks the next."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "starting"
            raise RunsBusyError(f"{path.parent}: another nightly is running on this runs "
                                f"folder ({holder}); try again when it has ended") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since "
                      f"{datetime.now(UTC):%Y-%m-%dT%H:%M:%SZ}\n".encode(), 0)
        yield
    finally:
        os.close(fd)


@contextlib.contextmanager
def open_runs(path: str | Path) -> Iterator[Runs]:
    """The runs folder at ``path`` (made if absent), locked and recovered, for one nightly."""
    path = out_folder(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LowgError(f"{path}: cannot be made ({exc.strerror})") from None
    with _locked(path / "nightly.lock"):
        runs = Runs(path)
        runs._recover()
        yield runs
