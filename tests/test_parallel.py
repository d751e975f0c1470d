"""Parallel tasks: results in order, a task that kills its worker named, a progress bar
only on a terminal."""

import io
import os
import re
import signal
import socket
import subprocess
import sys
import time

import pytest
from checks import proc_stat

from lowg.core.errors import UsageError
from lowg.pipeline.progress import FleetBar, TaskBar
from lowg.tune.parallel import Task, TaskError, Workers


def _tasks(crash_at: int | None = None) -> list[Task]:
    # os._exit is a real crash: the worker process ends with no result and no traceback.
    return [Task(f"load {10 * (k + 1)} kg: part {k + 1}/6", os._exit, (3,)) if k == crash_at
            else Task(f"load {10 * (k + 1)} kg: part {k + 1}/6", pow, (k, 2))
            for k in range(6)]


@pytest.mark.parametrize("jobs", [1, 2])
def test_results_come_back_in_task_order(jobs):
    assert Workers(jobs).run(_tasks(), timeout_s=60.0) == [k * k for k in range(6)]


def test_a_task_that_kills_its_worker_is_named():
    # Issue 5, item 5: the run ends at once with the task's name, not a hang.
    with pytest.raises(TaskError, match=r"the task .*load 40 kg: part 4/6.* killed its worker"):
        Workers(2).run(_tasks(crash_at=3), timeout_s=60.0)


@pytest.mark.slow
def test_on_dask_a_task_that_kills_its_worker_is_named_by_the_time_limit(dask_cluster):
    # Dask retries the task on other workers until it gives up (KilledWorker), or the time
    # limit ends it first: either way one line naming the task.
    with Workers(1, scheduler=dask_cluster.scheduler_address) as workers:
        assert workers.n_jobs == 2  # a generous limit: the workers' first tasks import lowg
        assert workers.run(_tasks(), timeout_s=60.0) == [k * k for k in range(6)]
    with Workers(1, scheduler=dask_cluster.scheduler_address) as workers, \
            pytest.raises(TaskError, match=r"load 20 kg: part 2/6.* killed its worker or ran "
                                           r"past task_timeout_s = 3 s"):
        workers.run(_tasks(crash_at=1), timeout_s=3.0)


@pytest.mark.slow  # Dask tries to connect until its 10 s timeout
def test_an_unreachable_scheduler_is_one_clear_error():
    with socket.socket() as s:  # a port nothing listens on: one the system just gave back
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(Exception, match=rf"^--scheduler tcp://127.0.0.1:{port}: cannot reach "
                                        r"the Dask scheduler there \(") as info, \
            Workers(1, scheduler=f"tcp://127.0.0.1:{port}"):
        pass
    assert info.type is UsageError


def _draw(quiet: bool, stream) -> None:
    with TaskBar("tune", quiet=quiet, stream=stream) as bar:
        bar.add(4)
        bar.done("load 10 kg: part 1/6")


@pytest.mark.parametrize("quiet", [False, True])
def test_the_progress_bar_draws_on_a_terminal_unless_quiet(quiet):
    master, slave = os.openpty()
    with os.fdopen(slave, "w") as tty:
        _draw(quiet, tty)
        tty.write("end")
    drawn = b""
    while not drawn.endswith(b"end"):  # a pty hands over what it holds, maybe not all
        drawn += os.read(master, 4096)
    drawn = drawn.decode()
    os.close(master)
    bar = "tune:  25%|█████" in drawn and "1/4" in drawn and "load 10 kg: part 1/6" in drawn
    assert bar is not quiet
    pipe = io.StringIO()
    _draw(quiet, pipe)
    assert pipe.getvalue() == ""


@pytest.mark.parametrize("quiet", [False, True])
def test_a_fleet_says_its_rigs_done_and_the_time_left_off_a_terminal(quiet, capsys):
    # Issue 25, item 3: off a terminal (pytest's capture), a line per rig ended with the
    # fleet's count and the time left at the rate so far; none with --quiet.
    with FleetBar(3, quiet=quiet) as fleet:
        for rig_id in ("B-7", "C-2"):
            time.sleep(0.2)
            fleet.rig_ended(rig_id)
    lines = capsys.readouterr().out.splitlines()
    if quiet:
        assert lines == []
        return
    assert [line.split(",")[0] for line in lines] == [
        "lowg nightly: 1/3 rigs done (B-7 last)", "lowg nightly: 2/3 rigs done (C-2 last)"]
    spent, left = (float(x) for x in re.findall(r"([\d.]+) s", lines[1]))
    assert spent >= 0.4
    assert left == pytest.approx(spent / 2, abs=0.1)  # one rig to go at the rate of two


def test_the_workers_end_with_a_process_killed_with_9(tmp_path):
    # kill -9 leaves no handler to run: each worker watches its parent and ends with it,
    # not after loky's idle timeout (minutes of a cron job's pipe held open).
    script = tmp_path / "night.py"
    script.write_text(
        "import os, signal\n"
        "from lowg.tune.parallel import Task, Workers\n"
        "pids = Workers(2).run([Task(f't{k}', os.getpid) for k in range(8)], timeout_s=60)\n"
        "print(*sorted(set(pids)), flush=True)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n")
    done = subprocess.run([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                          timeout=300)
    assert done.returncode == -signal.SIGKILL
    workers = [int(p) for p in done.stdout.split()]
    assert workers
    deadline = time.monotonic() + 60
    while any(map(_running, workers)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in workers if _running(p)]


def _running(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (an orphan's reaper may be slow)."""
    return proc_stat(pid)[:1] not in ([], ["Z"])

