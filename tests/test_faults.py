"""The fault-injection suite (issue 15, "Must show" 1): kill -9 and SIGINT at each step of a
nightly, concurrent nightlies, damaged runs folders, and the bad input of issue 15 item 6.
Every case ends with one line and its documented exit status (docs/nightly.md), no
traceback, and a following nightly that succeeds on a consistent runs folder. Damaged
recordings: tests/test_recording_errors.py.

Kills are driven by the nightly's own hook: LOWG_KILL_AT=<step>[:<signal>] makes it send
itself the signal (default SIGKILL) when it reaches the step (pipeline/runs.py).
"""

import contextlib
import html
import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from contextlib import closing
from pathlib import Path

import numpy as np
import psutil
import pytest
from checks import one_line, proc_stat

from lowg.pipeline.nightly import run_nightly
from lowg.pipeline.runs import (
    KILL_ENV,
    MARK,
    TABLE_FILES,
    deployment_mark,
    history_row,
    read_history,
    read_run,
)
from lowg.reports.html import ASSETS

pytestmark = pytest.mark.slow  # end to end (scripts/test -m 'not slow': the quick loop)

RIG = "cao2023-sim"  # the default config's rig: its runs folder is RUNS/cao2023-sim


@pytest.fixture(scope="module")
def base(tmp_path_factory, tiny):
    """The runs folder of the default rig after one passed, deployed nightly on a simulated
    day; its day."""
    runs = tmp_path_factory.mktemp("base") / "runs" / RIG
    code, run = run_nightly(runs, overrides=tiny)
    assert code == 0
    return runs, run / "day"


@pytest.fixture
def runs(base, tmp_path) -> Path:
    """A copy of the base runs folder, RUNS/cao2023-sim, for one case to damage."""
    shutil.copytree(base[0], tmp_path / "runs" / RIG, symlinks=True)
    return tmp_path / "runs" / RIG


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _start(*args: str, kill_at: str | None = None, sigint_ignored: bool = False
           ) -> tuple[subprocess.Popen, list]:
    """``lowg ARGS`` in a process group of its own, its output into files: the workers of a
    killed nightly (orphans until loky's idle timeout) hold no pipe of ours open, and
    :func:`_wait` ends them with it. ``sigint_ignored``: started with SIGINT ignored, as a
    non-interactive shell starts a background job (``nohup lowg nightly &`` in a script)."""
    env = {**os.environ, KILL_ENV: kill_at} if kill_at else None
    files = [tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")]
    proc = subprocess.Popen([sys.executable, "-m", "lowg", *args], stdout=files[0],
                            stderr=files[1], env=env, start_new_session=True,
                            preexec_fn=_ignore_sigint if sigint_ignored else None)
    return proc, files


def _wait(started: tuple[subprocess.Popen, list]) -> subprocess.CompletedProcess:
    """The exit status and output of a process from :func:`_start`, once it has ended."""
    proc, files = started
    code = proc.wait(timeout=900)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    texts = []
    for fh in files:
        fh.seek(0)
        texts.append(fh.read())
        fh.close()
    return subprocess.CompletedProcess(proc.args, code, *texts)


def _lowg(*args: str, kill_at: str | None = None, sigint_ignored: bool = False
          ) -> subprocess.CompletedProcess:
    return _wait(_start(*args, kill_at=kill_at, sigint_ignored=sigint_ignored))


def _nightly(runs: Path, logs: Path | None, tiny: list[str]) -> list[str]:
    """``lowg nightly`` of the default rig, whose runs folder is ``runs`` (RUNS/<rig_id>)."""
    sets = [a for s in tiny for a in ("--set", s)]
    return ["nightly", "--runs", str(runs.parent), "--quiet", *sets,
            *(("--logs", str(logs)) if logs else ())]



def _tree_bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _finished(runs: Path) -> list[Path]:
    return sorted(p for p in runs.iterdir() if p.is_dir() and not p.is_symlink()
                  and not p.suffix and not p.name.startswith("deployed") and p.name != ASSETS)


def _night(runs: Path, logs: Path, tiny: list[str], capsys) -> tuple[Path, list[str]]:
    """The following nightly, in this process: it passes; its warnings (one line each)."""
    capsys.readouterr()
    code, night = run_nightly(runs, logs=logs, overrides=tiny)
    assert code == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return night, err.splitlines()


def _consistent(runs: Path) -> None:
    """What is recorded is what happened: one history row per finished run folder, equal to
    what its files say; the deployed table whole, a passed run's, recorded as deployed;
    nothing half-done left; every finished run has its report."""
    assert not list(runs.glob("*.partial"))
    assert not list(runs.glob(".deployed-*"))
    with closing(sqlite3.connect(runs / "history.sqlite")) as con:
        assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    history = {h["run_id"]: h for h in read_history(runs)}
    finished = _finished(runs)
    assert sorted(history) == [f.name for f in finished]
    for folder in finished:
        assert history[folder.name] == history_row(folder)
        assert (folder / "report.html").is_file()
    target = runs / os.readlink(runs / "deployed")
    source = runs / target.name.removeprefix("deployed-")
    verdict = read_run(source / "run.json")["verdict"]
    assert verdict["passed"]
    assert verdict["deployed"]
    deployed = _tree_bytes(target)
    mark = json.loads(deployed.pop(MARK))
    assert deployed == {n: (source / "tune" / n).read_bytes() for n in TABLE_FILES}
    assert mark == deployment_mark(read_run(source / "run.json"),
                                   json.loads(deployed["gains.json"]))
    tables = list(runs.glob("deployed-*"))
    assert target in tables
    assert len(tables) <= 2  # the deployed table and the one before it


# -- kill -9 and SIGINT at each step --------------------------------------------------------

# What the next nightly finds after a kill at each step, and says (one line each).
KILLED = {
    "simulate": "a nightly killed at work (log.txt says how far it got), kept as",
    "identify": "a nightly killed at work (log.txt says how far it got), kept as",
    "tune": "a nightly killed at work (log.txt says how far it got), kept as",
    "validate": "a nightly killed at work (log.txt says how far it got), kept as",
    "finished": "missing from the history (killed before it was recorded): recorded now",
    "copied": "a table copied by a killed deploy and never deployed, removed",
    "linked": "its deployment was not recorded (killed while deploying): recorded now",
    "recorded": "its deployment was not recorded (killed while deploying): recorded now",
    "report": "no report.html (killed before rendering it): rendered now",
}
COMMITTED = ("finished", "copied", "linked", "recorded", "report")  # killed after the rename


@pytest.mark.parametrize("step", list(KILLED))
def test_kill_9_at_each_step_and_the_next_night_succeeds(runs, base, tiny, capsys, step):
    before = _tree_bytes(runs / "deployed")
    n_runs = len(read_history(runs))
    logs = None if step == "simulate" else base[1]
    done = _lowg(*_nightly(runs, logs, tiny), kill_at=step)
    assert done.returncode == -signal.SIGKILL
    assert "Traceback" not in done.stderr
    # Right after the kill: the deployed table is whole (the one before, or the table of a
    # finished run that passed), the history intact.
    now = _tree_bytes(runs / "deployed")
    if now != before:
        source = runs / os.readlink(runs / "deployed").removeprefix("deployed-")
        assert read_run(source / "run.json")["verdict"]["passed"]
        assert {k: v for k, v in now.items() if k != MARK} == _tree_bytes(source / "tune")
    assert len(read_history(runs)) in (n_runs, n_runs + 1)
    night, warnings = _night(runs, base[1], tiny, capsys)
    assert any(KILLED[step] in w for w in warnings), warnings
    assert all(w.startswith("lowg: warning: ") for w in warnings)
    _consistent(runs)
    assert len(read_history(runs)) == n_runs + 1 + (step in COMMITTED)
    assert os.readlink(runs / "deployed") == f"deployed-{night.name}"
    failed = list(runs.glob("*.failed"))
    assert len(failed) == (step not in COMMITTED)
    if failed:  # the killed run's log says where it stopped
        assert (failed[0] / "log.txt").read_text().splitlines()[-1].startswith("killed: found")


@pytest.mark.parametrize("step", ["tune", "recorded"])
def test_sigint_is_one_line_exit_130_and_leaves_nothing_half_done(runs, base, tiny, capsys,
                                                                  step):
    # At "tune" the run stops and is kept as .failed with the reason in its log; at
    # "recorded", inside the commit, SIGINT waits for the commit to end: the run is
    # deployed and recorded, and only its report is missing (the next night renders it).
    before = _tree_bytes(runs / "deployed")
    n_runs = len(read_history(runs))
    done = _lowg(*_nightly(runs, base[1], tiny), kill_at=f"{step}:INT")
    one_line(done, 130, "lowg: interrupted")
    assert not list(runs.glob("*.partial"))
    if step == "tune":
        assert _tree_bytes(runs / "deployed") == before
        assert len(read_history(runs)) == n_runs
        (failed,) = runs.glob("*.failed")
        assert (failed / "log.txt").read_text().splitlines()[-1].endswith(
            "ERROR interrupted (SIGINT)")
    else:
        latest = read_history(runs)[-1]
        assert latest["deployed"]
        assert read_run(runs / latest["run_id"] / "run.json")["verdict"]["deployed"]
        assert os.readlink(runs / "deployed") == f"deployed-{latest['run_id']}"
        assert not (runs / latest["run_id"] / "report.html").exists()
    _, warnings = _night(runs, base[1], tiny, capsys)
    if step == "recorded":
        assert any("no report.html (killed before rendering it)" in w for w in warnings)
    _consistent(runs)


def _tuning_on_two_workers(runs: Path, base, tiny: list[str], *, sigint_ignored: bool = False
                           ) -> tuple[subprocess.Popen, list]:
    """A nightly (:func:`_start`) whose tuning runs on two worker processes, once its log
    says the tuning has started and its process group holds the two workers (loky's)."""
    slow = [*tiny, "tune.n_jobs=2", "tune.aco_ants=20", "tune.aco_iterations=4"]
    started = _start(*_nightly(runs, base[1], slow), sigint_ignored=sigint_ignored)
    deadline = time.monotonic() + 300
    while not (any("tune: started" in p.read_text() for p in runs.glob("*.partial/log.txt"))
               and sum("LokyProcess" in c for c in _group(started[0].pid)) >= 2):
        assert started[0].poll() is None
        assert time.monotonic() < deadline, _group(started[0].pid)
        time.sleep(0.05)
    return started


def test_ctrl_c_during_the_tuning_ends_the_workers_too(runs, base, tiny, capsys):
    # Ctrl-C as a terminal sends it: SIGINT to the whole process group, while the tuning's
    # two worker processes run; one line, 130, no process left, the next night succeeds.
    started = _tuning_on_two_workers(runs, base, tiny)
    os.killpg(started[0].pid, signal.SIGINT)
    started[0].wait(timeout=120)
    deadline = time.monotonic() + 60
    while _group(started[0].pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = _group(started[0].pid)  # the workers end with it, not loky's idle timeout later
    one_line(_wait(started), 130, "lowg: interrupted")
    assert not left
    (failed,) = runs.glob("*.failed")
    assert (failed / "log.txt").read_text().rstrip().endswith("ERROR interrupted (SIGINT)")
    _night(runs, base[1], tiny, capsys)
    _consistent(runs)


def _loky_workers(pid: int) -> list[psutil.Process]:
    return [p for p in psutil.Process(pid).children(recursive=True)
            if "LokyProcess" in " ".join(p.cmdline())]


def test_a_lowg_started_with_sigint_ignored_keeps_ignoring_it(runs, base, tiny):
    # docs/nightly.md, status 130: `nohup lowg nightly &` in a script starts lowg with SIGINT
    # ignored; a Ctrl-C on the script's terminal (SIGINT to the whole process group, the
    # tuning's workers too) ends neither lowg nor its workers: the night runs on and deploys.
    n_runs = len(read_history(runs))
    started = _tuning_on_two_workers(runs, base, tiny, sigint_ignored=True)
    workers = _loky_workers(started[0].pid)
    os.killpg(started[0].pid, signal.SIGINT)
    time.sleep(2.0)  # the tuning has about 4 s left here; a SIGINT taken ends lowg (130)
    assert started[0].poll() is None  # still at work, its workers too
    assert len(workers) >= 2
    assert all(w.is_running() and w.status() != psutil.STATUS_ZOMBIE for w in workers)
    done = _wait(started)
    assert done.returncode == 0, done.stderr
    assert "interrupted" not in done.stderr
    history = read_history(runs)
    assert len(history) == n_runs + 1
    assert history[-1]["deployed"]
    assert "interrupted" not in (runs / history[-1]["run_id"] / "log.txt").read_text()
    _consistent(runs)


def test_a_lowg_started_with_sigint_ignored_ignores_it_in_the_commit_too(runs, base, tiny):
    # The same promise inside the commit, where SIGINT is held until the commit ends (the
    # hook sends it at "recorded"): ignored, the night ends as if none had come (0, and the
    # report rendered), not with 130 after the commit.
    done = _lowg(*_nightly(runs, base[1], tiny), kill_at="recorded:INT", sigint_ignored=True)
    assert done.returncode == 0, done.stderr
    latest = read_history(runs)[-1]
    assert (runs / latest["run_id"] / "report.html").is_file()
    _consistent(runs)


def _group(pgid: int) -> list[str]:
    """The command lines of the processes still in process group ``pgid``."""
    out = []
    for proc in Path("/proc").glob("[0-9]*"):
        fields = proc_stat(proc.name)
        if fields and int(fields[2]) == pgid and fields[0] != "Z":
            with contextlib.suppress(OSError):
                out.append((proc / "cmdline").read_bytes().replace(b"\0", b" ").decode())
    return out


def _stopped(pid: int) -> bool:
    return proc_stat(pid)[:1] == ["T"]


def _held_at_validation(runs: Path, base, tiny: list[str]) -> tuple[subprocess.Popen, list]:
    """A nightly (:func:`_start`) holding the runs folder's lock, stopped by the hook at its
    validation (SIGCONT lets it go on)."""
    started = _start(*_nightly(runs, base[1], tiny), kill_at="validate:STOP")
    deadline = time.monotonic() + 300
    while not _stopped(started[0].pid):
        assert started[0].poll() is None
        assert time.monotonic() < deadline
        time.sleep(0.1)
    return started


def test_two_nightlies_at_once_one_runs_the_other_is_refused(runs, base, tiny):
    # Issue 15, item 3 / issue 11: the first holds the runs folder (stopped at its
    # validation by the hook); the second exits 75 with one line and leaves nothing; the
    # first then finishes and is the only new run.
    n_runs = len(read_history(runs))
    first = _held_at_validation(runs, base, tiny)
    pid = first[0].pid
    try:
        names = sorted(p.name for p in runs.iterdir())
        second = _lowg(*_nightly(runs, base[1], tiny))
        one_line(second, 75, f"lowg: error: {runs}: another lowg is at work on this runs "
                              f"folder (lowg nightly, pid {pid} on ")
        assert second.stderr.rstrip().endswith("try again when it has ended")
        assert sorted(p.name for p in runs.iterdir()) == names
    finally:
        os.kill(pid, signal.SIGCONT)
        done = _wait(first)
    assert done.returncode == 0, done.stderr
    _consistent(runs)
    assert len(read_history(runs)) == n_runs + 1


def _store(runs: Path) -> dict[str, bytes | str]:
    """Every file of a runs folder by relative path (its bytes) and every link (its target),
    links not followed."""
    out: dict[str, bytes | str] = {}
    for folder, dirs, files in os.walk(runs):
        for name in dirs + files:
            path = Path(folder) / name
            key = str(path.relative_to(runs))
            if path.is_symlink():
                out[key] = os.readlink(path)
            elif path.is_file():
                out[key] = path.read_bytes()
    return out


def test_a_rollback_while_a_nightly_runs_is_refused_busy_and_changes_nothing(runs, base, tiny):
    # docs/nightly.md, status 75 (a nightly holds the lock; here stopped at its validation
    # by the hook): lowg rollback is one line, exit 75, and leaves the store byte for byte
    # (the nightly's .partial is not "recovered" under it, the lock's holder line is kept).
    # Once the nightly has ended, the same rollback runs: the lock was all that stopped it.
    first = _held_at_validation(runs, base, tiny)
    pid = first[0].pid
    try:
        before = _store(runs)
        assert len(list(runs.glob("*.partial"))) == 1  # the nightly's work folder
        refused = _lowg("rollback", "--runs", str(runs.parent))
        one_line(refused, 75, f"lowg: error: {runs}: another lowg is at work on this runs "
                              f"folder (lowg nightly, pid {pid} on ")
        assert refused.stderr.rstrip().endswith("try again when it has ended")
        assert refused.stdout == ""
        assert _store(runs) == before
    finally:
        os.kill(pid, signal.SIGCONT)
        done = _wait(first)
    assert done.returncode == 0, done.stderr
    was = _finished(runs)[0]  # the base's run, whose table tonight's replaced
    again = _lowg("rollback", "--runs", str(runs.parent))
    assert again.returncode == 0, again.stderr
    assert os.readlink(runs / "deployed") == f"deployed-{was.name}"
    _consistent(runs)


# -- a damaged runs folder ------------------------------------------------------------------

def _random_history(runs: Path) -> None:
    (runs / "history.sqlite").write_bytes(np.random.default_rng(15).bytes(12288))


def _truncated_table(runs: Path) -> None:
    path = runs / "deployed" / "gains.json"
    path.write_bytes(path.read_bytes()[:1000])


def _edited_table(runs: Path) -> None:
    path = runs / "deployed" / "gains.json"
    doc = json.loads(path.read_text())
    doc["rows"][0]["kp_v_per_nm"] = 40.0
    path.write_text(json.dumps(doc))


def _folder_for_link(runs: Path) -> None:
    target = runs / os.readlink(runs / "deployed")
    (runs / "deployed").unlink()
    shutil.copytree(target, runs / "deployed")


def _dangling_link(runs: Path) -> None:
    shutil.rmtree(runs / os.readlink(runs / "deployed"))


def _damaged_run_and_history(runs: Path) -> None:
    (run,) = _finished(runs)
    (run / "run.json").write_text((run / "run.json").read_text()[:200])
    _random_history(runs)


DAMAGED = {  # damage: what the night says (a regular expression over its warnings)
    "history of random bytes": (_random_history, r"history\.sqlite: damaged \(file is not a "
                                r"database\): moved to history\.sqlite\.damaged-\d{8}T\d{6}Z, "
                                r"the history rebuilt from the run folders \(1 recorded\)"),
    "history deleted": (lambda runs: (runs / "history.sqlite").unlink(),
                        r"history\.sqlite: missing, the history rebuilt from the run folders "
                        r"\(1 recorded\)"),
    "deployed table truncated": (_truncated_table, r"deployed/gains\.json: cannot be read as "
                                 r"JSON .*: the deployed table is damaged; the controller keeps"),
    "deployed table hand-edited": (_edited_table, r"deployed/gains\.json: content_sha256 does "
                                   r"not match the table's content .*: the deployed table is "
                                   r"damaged"),
    "deployed a real folder": (_folder_for_link, r"deployed is a folder, not the link lowg "
                               r"deploys(.|\n)*deployed was not the link lowg deploys: moved to "
                               r"deployed\.replaced-\d{8}T\d{6}Z and replaced by tonight's "
                               r"table"),
    "deployed link dangling": (_dangling_link, r"deployed points to deployed-\S+, which does "
                               r"not exist: no table is deployed until a night passes"),
    "a run folder and the history damaged": (_damaged_run_and_history, r"run\.json: cannot be "
                                             r"read as JSON .*: the run folder cannot be "
                                             r"recorded, moved to \S+\.damaged"),
}


@pytest.mark.parametrize("case", list(DAMAGED))
def test_a_damaged_runs_folder_is_named_and_never_blocks_a_night(runs, base, tiny, capsys,
                                                                   case):
    # Issue 15, item 4: the damaged piece is named in one line and moved aside (the
    # deployed table only when a passing night replaces it); the night passes and deploys,
    # and the night after it finds nothing to say.
    damage, said = DAMAGED[case]
    damage(runs)
    night, warnings = _night(runs, base[1], tiny, capsys)
    assert re.search(said, "\n".join(warnings)), warnings
    recovered = json.loads((night / "run.json").read_text())["recovered"]
    assert recovered == [w.removeprefix("lowg: warning: ") for w in warnings]
    assert html.escape(recovered[0]) in (night / "report.html").read_text()
    _consistent(runs)
    if "table" in case:
        context = json.loads((night / "context.json").read_text())
        assert context["deployed_before"] is None  # the damaged table is not compared
    assert _night(runs, base[1], tiny, capsys)[1] == []
    _consistent(runs)


# -- bad input: one line, exit 2 ------------------------------------------------------------

def _truncate(path: Path) -> Path:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return path


def _run_copy(tmp: Path, runs: Path, name: str) -> tuple[Path, Path]:
    """A copy of the base run folder with ``name`` in it truncated."""
    (run,) = _finished(runs)
    copy = tmp / run.name
    shutil.copytree(run, copy)
    return copy, _truncate(copy / name)


def _gains(tmp: Path, runs: Path, change) -> list[str]:
    (run,) = _finished(runs)
    doc = json.loads((run / "tune" / "gains.json").read_text())
    change(doc)
    (tmp / "gains.json").write_text(json.dumps(doc))
    return ["validate", "--gains", str(tmp / "gains.json"), "--identified",
            str(run / "identify" / "identified.json"), "--out", str(tmp / "validated")]


def _bad_input(tmp: Path, runs: Path, case: str) -> tuple[list[str], str]:
    """The command line of a bad-input case and the start of its error line."""
    afile = tmp / "afile"
    afile.write_text("not a folder")
    (run,) = _finished(runs)
    rec = str(run / "day" / "hold_30kg.mcap")
    night = ["nightly", "--runs", str(tmp / "new_runs"), "--quiet", "--set"]
    if case == "config a folder":
        return ["model", "--mass", "30", "--config", str(tmp)], f"{tmp}: is a folder"
    if case == "config a binary file":
        (tmp / "rig.toml").write_bytes(np.random.default_rng(6).bytes(300))
        return (["model", "--mass", "30", "--config", str(tmp / "rig.toml")],
                f"{tmp / 'rig.toml'}: not a TOML text file")
    outs = {"simulate": ["simulate", "--experiment", "hold", "--mass", "30", "--out"],
            "identify": ["identify", rec, "--out"], "nightly": ["nightly", "--runs"],
            "validate": _gains(tmp, runs, lambda d: None)[:-1],
            "firmware": ["firmware", "--gains", str(run / "tune" / "gains.json"), "--out"]}
    for command, args in outs.items():
        if case == f"{command} output under a file":
            return ([*args, str(afile / "out")],
                    f"argument --{args[-1][2:]}: {afile / 'out'}: cannot be written, {afile} is "
                    "a file, not a folder")
    if case == "nightly --logs a missing folder":
        return ([*night[:-1], "--logs", str(tmp / "nowhere")],
                f"{tmp / 'nowhere'}: no such folder of recordings")
    if case == "simulate --out a folder":
        return ([*outs["simulate"], str(tmp)], f"{tmp}: is a folder, not a file to write")
    if case == "simulate --masses 30,abc":
        return (["simulate", "--day", str(tmp / "day"), "--masses", "30,abc"],
                "argument --masses: '30,abc' is not comma-separated masses in kg")
    for command, out in (("simulate", tmp / "x.mcap"), ("firmware", tmp / "fw")):
        if case == f"{command} --seed -1":
            return ([*outs[command], str(out), "--seed", "-1"],
                    "argument --seed: '-1' is not a whole number of at least 0")
    sets = {"no loads": ("tune.loads_kg=[]", "[tune] loads_kg = [] needs at least two loads"),
            "no signals": ("recording.signals=[]", "[recording] signals is empty: map at least "
                                                   "the required signals"),
            "a load twice": ("tune.loads_kg=[30,30]", "[tune] loads_kg = [30, 30] has 30 kg "
                                                      "twice"),
            "the largest load left out": ("tune.loads_kg=[10,40]", "[tune] loads_kg = [10, 40] "
                                          "ends at 40 kg, below [validate] max_load_kg = 50 kg"),
            "no robustness check": ("validate.monte_carlo_n=0", "[validate] monte_carlo_n = 0 "
                                                                "is outside 16..100000"),
            "a lax pass rate": ("validate.min_pass_rate=0.5", "[validate] min_pass_rate = 0.5 "
                                                              "is outside 0.9..1"),
            "a bad value": ("friction.coulomb_pos_nm=-1", "[friction] coulomb_pos_nm = -1.0 is "
                                                          "outside 0..1000 N m")}
    if case == "--set: not TABLE.KEY=VALUE":
        return [*night, "tune"], "--set 'tune' is not TABLE.KEY=VALUE"
    if case.startswith("--set: "):
        item, message = sets[case.removeprefix("--set: ")]
        return [*night, item], f"--set {item}: {message}"  # the override named, not the file
    if case == "a gains row missing a key":
        return (_gains(tmp, runs, lambda d: d["rows"][1].pop("eta_i")),
                f"{tmp / 'gains.json'}: rows[1] has no eta_i")
    if case == "gains without rows":
        return (_gains(tmp, runs, lambda d: d.pop("rows")), f"{tmp / 'gains.json'}: has no rows")
    name = case.removeprefix("report on a truncated ")
    inside = {"traces.npz": "validate/traces.npz", "validation.json": "validate/validation.json"}
    copy, path = _run_copy(tmp, runs, inside.get(name, name))
    what = "cannot be read as validation traces" if name == "traces.npz" else \
        "cannot be read as JSON"
    return ["report", str(copy)], f"{path}: {what}"


BAD_INPUT = ["config a folder", "config a binary file", "simulate output under a file",
             "identify output under a file", "validate output under a file",
             "nightly output under a file", "firmware output under a file",
             "nightly --logs a missing folder",
             "simulate --out a folder", "simulate --masses 30,abc",
             "simulate --seed -1", "firmware --seed -1", "--set: not TABLE.KEY=VALUE",
             "--set: no loads",
             "--set: no signals", "--set: a load twice",
             "--set: the largest load left out", "--set: no robustness check",
             "--set: a lax pass rate", "--set: a bad value", "a gains row missing a key",
             "gains without rows", "report on a truncated run.json",
             "report on a truncated validation.json", "report on a truncated context.json",
             "report on a truncated traces.npz"]


@pytest.mark.parametrize("case", BAD_INPUT)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(base, tmp_path, case):
    args, message = _bad_input(tmp_path, base[0], case)
    before = sorted(tmp_path.rglob("*"))
    done = _lowg(*args)
    one_line(done, 2, f"lowg: error: {message}")
    assert sorted(tmp_path.rglob("*")) == before  # nothing written, not even a runs folder


def test_a_bad_input_night_is_kept_with_its_error_and_the_next_night_succeeds(runs, base,
                                                                            tiny, capsys,
                                                                            tmp_path):
    # Issue 15, item 9: the error is the last line of the kept log.txt.
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "broken.mcap").write_bytes(b"\x89MCAP0\r\n cut")
    done = _lowg(*_nightly(runs, logs, tiny))
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    error = done.stderr.splitlines()[-1]
    assert error.startswith(f"lowg: error: {logs}: none of the 1 recordings can be read")
    assert done.stderr.splitlines()[:-1] == [  # the warning of the recording left out
        f"lowg: warning: {logs / 'broken.mcap'}: left out: " + error.split("(first: ")[1][:-1]]
    (failed,) = runs.glob("*.failed")
    assert (failed / "log.txt").read_text().splitlines()[-1].endswith(
        error.removeprefix("lowg: error: "))
    assert _night(runs, base[1], tiny, capsys)[1] == []
    _consistent(runs)


def test_a_task_past_its_time_limit_is_an_internal_failure_exit_3(runs, base, tiny, capsys):
    # A colony far too large for task_timeout_s = 1 s: the task is named, exit 3 (not 1,
    # "validation failed"); the next night succeeds.
    slow = [*tiny, "tune.n_jobs=2", "tune.task_timeout_s=1", "tune.aco_ants=400",
            "tune.aco_iterations=100", "tune.excitation_s=60"]
    done = _lowg(*_nightly(runs, base[1], slow))
    one_line(done, 3, "lowg: error: the task ")
    assert "load 10 kg: RBF start by the ant colony" in done.stderr
    assert "ran past task_timeout_s = 1 s" in done.stderr
    _night(runs, base[1], tiny, capsys)
    _consistent(runs)


# -- hostile and unlucky input (issue 23; the rest in tests/test_hostile.py) ------------------

def test_a_users_files_in_the_runs_folder_are_kept_and_block_no_night(runs, base, tiny,
                                                                      capsys):
    # Items 3 and 4: only lowg's own <stamp>-<pid>.partial folders, deployed-<run id>/
    # folders and .deployed-<run id>.tmp leftovers are lowg's business.
    mine = {"notes.partial": b"mine", "deployed-20261221.tar.gz": b"an archive",
            ".deployed-notes": b"mine", "deployed-backup-before-upgrade/notes.txt": b"mine"}
    for name, data in mine.items():
        (runs / name).parent.mkdir(exist_ok=True)
        (runs / name).write_bytes(data)
    for _ in range(2):  # a passing night deploys (and removes old tables), then another
        assert _night(runs, base[1], tiny, capsys)[1] == []
    assert {name: (runs / name).read_bytes() for name in mine} == mine
    for name in mine:
        (runs / name).unlink()
    (runs / "deployed-backup-before-upgrade").rmdir()
    _consistent(runs)


def test_a_deployed_link_pointed_by_hand_keeps_its_table(runs, base, tiny, capsys):
    # Item 4: `deployed` re-pointed with an absolute path: the next passing night keeps
    # that table beside its own (compared by resolved path), as it keeps the one before.
    link = runs / "deployed"
    target = (runs / os.readlink(link)).resolve()
    link.unlink()
    link.symlink_to(target)
    night, _ = _night(runs, base[1], tiny, capsys)
    assert target.is_dir()
    assert os.readlink(link) == f"deployed-{night.name}"
    _consistent(runs)


def test_a_huge_integer_in_the_deployed_table_is_named_and_the_night_goes_on(runs, base, tiny,
                                                                              capsys, tmp_path):
    # Item 2: 10**400 is JSON, not a double: the deployed table named as damaged (kept as
    # the controller has it until a passing night replaces it), the night deploys; lowg
    # firmware on such a table, and lowg validate on such an identified value: one line.
    gains = runs / "deployed" / "gains.json"
    doc = json.loads(gains.read_text())
    doc["rows"][0]["kp_v_per_nm"] = 10**400
    gains.write_text(json.dumps(doc))
    copy = tmp_path / "gains.json"
    shutil.copy(gains, copy)
    night, warnings = _night(runs, base[1], tiny, capsys)
    assert any("rows[0].kp_v_per_nm 1000" in w and "the deployed table is damaged" in w
               for w in warnings), warnings
    assert all(len(w) < 400 for w in warnings)
    _consistent(runs)
    done = _lowg("firmware", "--gains", str(copy), "--out", str(tmp_path / "fw"))
    one_line(done, 2, f"lowg: error: {copy}: rows[0].kp_v_per_nm 1000")
    ident = json.loads((night / "identify" / "identified.json").read_text())
    name = next(iter(ident["parameters"]))
    ident["parameters"][name]["value"] = 10**400
    (tmp_path / "identified.json").write_text(json.dumps(ident))
    done = _lowg("validate", "--gains", str(night / "tune" / "gains.json"), "--identified",
                 str(tmp_path / "identified.json"), "--out", str(tmp_path / "validated"))
    one_line(done, 2, f"lowg: error: {tmp_path / 'identified.json'}: ")
    assert not (tmp_path / "fw").exists()
    assert not (tmp_path / "validated").exists()


def test_an_identified_model_of_200000_harmonics_is_refused_at_once(runs, tmp_path):
    # Item 11: 200 000 ripple harmonics kept lowg validate busy past 300 s; orders 1..1000.
    (run,) = _finished(runs)
    doc = json.loads((run / "identify" / "identified.json").read_text())
    doc["ripple_harmonics"] = [{"order": 1 + k % 24, "amplitude_nm": 0.01, "phase_rad": 0.0}
                               for k in range(200_000)]
    identified = tmp_path / "identified.json"
    identified.write_text(json.dumps(doc))
    t0 = time.perf_counter()
    done = _lowg("validate", "--gains", str(run / "tune" / "gains.json"), "--identified",
                 str(identified), "--out", str(tmp_path / "validated"))
    assert time.perf_counter() - t0 < 10.0
    one_line(done, 2, f"lowg: error: {identified}: ripple_harmonics holds 200000 harmonics, "
                       "more than orders 1..1000 give")
    assert not (tmp_path / "validated").exists()


def test_sigterm_during_the_tuning_ends_the_workers_and_the_next_night_recovers(runs, base,
                                                                                tiny, capsys):
    # Issue 23 item 12: SIGTERM to lowg alone (a service manager's stop) left the loky
    # workers idle for over 70 s; they end with it, the status is 143 (128 + 15), and the
    # next night closes the run as a killed one and passes.
    started = _tuning_on_two_workers(runs, base, tiny)
    workers = psutil.Process(started[0].pid).children(recursive=True)
    assert workers  # the tuning's worker processes are running
    os.kill(started[0].pid, signal.SIGTERM)
    assert started[0].wait(timeout=60) == -signal.SIGTERM
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive
    _wait(started)
    _, warnings = _night(runs, base[1], tiny, capsys)
    assert any("a nightly killed at work" in w for w in warnings)
    _consistent(runs)


def test_a_linked_history_is_not_written_through(runs, base, tiny, capsys, tmp_path):
    # Issue 23 item 9 (in part): history.sqlite a link to a file elsewhere was followed and
    # written; the link is moved aside, what it points to is left byte for byte, the
    # history rebuilt from the run folders.
    elsewhere = tmp_path / "elsewhere.sqlite"
    shutil.copy(runs / "history.sqlite", elsewhere)
    before = elsewhere.read_bytes()
    (runs / "history.sqlite").unlink()
    (runs / "history.sqlite").symlink_to(elsewhere)
    _, warnings = _night(runs, base[1], tiny, capsys)
    assert any(w.startswith(f"lowg: warning: {runs / 'history.sqlite'}: a link (to ") and
               "the history rebuilt from the run folders (1 recorded)" in w for w in warnings)
    assert elsewhere.read_bytes() == before
    assert not (runs / "history.sqlite").is_symlink()
    (link,) = runs.glob("history.sqlite.link-*")
    link.unlink()
    _consistent(runs)


def test_an_identified_value_the_rig_cannot_have_names_its_file(runs, tmp_path):
    # Issue 23 item 10 (in part): "[loop] delay_periods = 1e+308 is outside 0..10" did not
    # say that identified.json held it.
    (run,) = _finished(runs)
    doc = json.loads((run / "identify" / "identified.json").read_text())
    doc["parameters"]["loop.delay_periods"]["value"] = 1e308
    doc["parameters"]["loop.delay_periods"]["ci95"] = None
    identified = tmp_path / "identified.json"
    identified.write_text(json.dumps(doc))
    done = _lowg("validate", "--gains", str(run / "tune" / "gains.json"), "--identified",
                 str(identified), "--out", str(tmp_path / "validated"))
    one_line(done, 2, f"lowg: error: {identified}: a value the rig cannot have: [loop] "
                       "delay_periods = 1e+308 is outside 0..10")
    assert not (tmp_path / "validated").exists()


# -- a full disk, a read-only store (issue 23 item 8) ----------------------------------------

def _namespaces() -> bool:
    try:
        return subprocess.run(["unshare", "-rm", "true"], capture_output=True,
                              timeout=30).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


needs_namespaces = pytest.mark.skipif(not _namespaces(), reason="no user namespaces here "
                                      "(unshare -rm): no tmpfs or read-only mount to test on")


def _lowg_in(setup: str, *args: str, after: str = "true") -> subprocess.CompletedProcess:
    """``lowg ARGS`` after the shell commands ``setup``, then ``after``, in a user and mount
    namespace of its own (unshare -rm), where ``setup`` may mount a tmpfs or a read-only
    bind that nothing outside sees; lowg's exit status and output."""
    script = f'{setup} || exit 99; "$@"; code=$?; {after}; exit $code'
    done = subprocess.run(["unshare", "-rm", "sh", "-c", script, "sh", sys.executable, "-m",
                           "lowg", *args], capture_output=True, text=True, timeout=900)
    assert done.returncode != 99, done.stderr
    return done


@needs_namespaces
def test_a_read_only_runs_folder_is_one_line_exit_74_for_nightly_and_rollback(runs, base, tiny,
                                                                              capsys):
    before = _tree_bytes(runs / "deployed")
    ro = f'mount --bind "{runs}" "{runs}" && mount -o remount,bind,ro "{runs}"'
    for args in (_nightly(runs, base[1], tiny), ["rollback", "--runs", str(runs.parent)]):
        one_line(_lowg_in(ro, *args), 74, f"lowg: error: {runs / 'nightly.lock'}: cannot write "
                 "(Read-only file system); the deployed table unchanged")
    assert _tree_bytes(runs / "deployed") == before
    _night(runs, base[1], tiny, capsys)
    _consistent(runs)


@needs_namespaces
def test_a_full_disk_is_one_line_exit_74_and_nothing_deployed(runs, base, tiny, capsys,
                                                              tmp_path):
    # The runs folder on a tmpfs filled to its last byte: the night stops at its first
    # write, says which and that nothing was deployed; with the space back (the folder
    # copied out), the next night succeeds.
    before = _tree_bytes(runs / "deployed")
    disk, out = tmp_path / "disk", tmp_path / "out"
    disk.mkdir()
    out.mkdir()
    fill = (f'mount -t tmpfs -o size=96m tmpfs "{disk}" && cp -a "{runs}" "{disk}/" && '
            f'{{ dd if=/dev/zero of="{disk}/filler" bs=1M 2>/dev/null; true; }}')
    done = _lowg_in(fill, *_nightly(disk / RIG, base[1], tiny),
                    after=f'rm "{disk}/filler"; cp -a "{disk}/{RIG}" "{out}/"')
    one_line(done, 74, "lowg: error: ")
    assert re.fullmatch(rf"lowg: error: {re.escape(str(disk))}/\S+: cannot write \(No space "
                        r"left on device\); the deployed table unchanged\n", done.stderr)
    assert _tree_bytes(out / RIG / "deployed") == before
    _night(out / RIG, base[1], tiny, capsys)
    _consistent(out / RIG)


def test_a_file_too_large_at_the_report_says_the_table_was_deployed(runs, base, tiny, capsys):
    # The report's first write of the runs folder's plotly.js (4.8 MB) beyond a 3 MiB file
    # size limit (EFBIG, as a quota would refuse it): after the deploy and its record, so
    # the line says the table is deployed; the next night renders the missing report.
    shutil.rmtree(runs / ASSETS)

    def limited() -> None:
        import resource
        resource.setrlimit(resource.RLIMIT_FSIZE, (3 << 20, 3 << 20))

    started = subprocess.run([sys.executable, "-m", "lowg", *_nightly(runs, base[1], tiny)],
                             capture_output=True, text=True, timeout=900, preexec_fn=limited)
    history = read_history(runs)
    one_line(started, 74, f"lowg: error: {runs / ASSETS}/plotly-")
    assert started.stderr.endswith(f": cannot write (File too large); the table of run "
                                   f"{history[-1]['run_id']} deployed\n")
    assert history[-1]["deployed"]
    assert os.readlink(runs / "deployed") == f"deployed-{history[-1]['run_id']}"
    _, warnings = _night(runs, base[1], tiny, capsys)
    assert any("no report.html" in w for w in warnings), warnings
    _consistent(runs)


@needs_namespaces
def test_a_read_only_history_is_named_and_the_next_night_records_the_deploy(runs, base, tiny,
                                                                            capsys):
    # SQLite's "attempt to write a readonly database" (its "database or disk is full"
    # alike) after the link's swap: one line, exit 74, the deployed run named; the next
    # night completes the record.
    db = runs / "history.sqlite"
    done = _lowg_in(f'mount --bind "{db}" "{db}" && mount -o remount,bind,ro "{db}"',
                    *_nightly(runs, base[1], tiny))
    one_line(done, 74, f"lowg: error: {db}: cannot write (attempt to write a readonly "
                       "database); the table of run ")
    deployed = os.readlink(runs / "deployed").removeprefix("deployed-")
    assert done.stderr.endswith(f"the table of run {deployed} deployed\n")
    assert deployed not in {h["run_id"] for h in read_history(runs)}
    _, warnings = _night(runs, base[1], tiny, capsys)
    assert any(deployed in w and "recorded now" in w for w in warnings), warnings
    _consistent(runs)


def test_lowg_report_says_when_it_writes_beside_the_run_folder(runs, tmp_path):
    # Issue 23 item 10 (the last part): lowg report RUN wrote RUN/../assets/ without a word.
    (run,) = _finished(runs)
    alone = tmp_path / "alone" / run.name
    shutil.copytree(run, alone)
    done = _lowg("report", str(alone))
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(alone / "report.html")
    assert done.stderr == (f"lowg: note: wrote {alone.parent / ASSETS}/, beside the run "
                           "folder: the page's plotly.js, shared by the run folders there "
                           "(--standalone: one page with it inside)\n")
    again = _lowg("report", str(alone))  # there now: nothing to say
    assert (again.returncode, again.stderr) == (0, "")


def test_rollback_to_a_kept_table_whose_run_folder_was_deleted(runs, base, tiny, capsys):
    # Issue 23 item 9: the table deployed before is kept for a rollback, but a rollback
    # needed its run folder too; now the kept table's own mark vouches for it (checked:
    # whole, this rig's and run's, passed). lowg history flags the row left without its
    # folder.
    (first,) = _finished(runs)
    kept = _tree_bytes(runs / f"deployed-{first.name}")
    second, _ = _night(runs, base[1], tiny, capsys)
    shutil.rmtree(first)
    done = _lowg("rollback", "--runs", str(runs.parent))
    assert done.returncode == 0, done.stderr
    assert f"deployed again: the table of run {first.name}" in done.stdout
    assert os.readlink(runs / "deployed") == f"deployed-{first.name}"
    assert _tree_bytes(runs / "deployed") == kept
    listed = _lowg("history", "--runs", str(runs.parent), "--json")
    rows = {r["run_id"]: r for r in json.loads(listed.stdout)[RIG]}
    assert (rows[first.name]["folder_kept"], rows[second.name]["folder_kept"]) == (False, True)
    assert "its run folder is gone" in _lowg("history", "--runs", str(runs.parent)).stdout
    # A third night deploys (the first run's table kept beside it, as the one it
    # replaced); that kept table's mark edited: a rollback to it is refused, the deployed
    # table unchanged.
    _night(runs, base[1], tiny, capsys)
    mark = runs / f"deployed-{first.name}" / MARK
    doc = json.loads(mark.read_text())
    doc["verdict"]["passed"] = False
    mark.write_text(json.dumps(doc))
    before = os.readlink(runs / "deployed")
    done = _lowg("rollback", "--runs", str(runs.parent))
    one_line(done, 2, f"lowg: error: {mark}: does not say that {first.name} let this table "
                      "through (its run folder is gone: the mark is all there is)")
    assert os.readlink(runs / "deployed") == before
