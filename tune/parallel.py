"""Named tasks run in parallel with joblib: worker processes on this machine (loky), or a
Dask distributed cluster through joblib's dask backend.

Every task has a time limit. A task that kills its worker ends the run at once on loky
(``TerminatedWorkerError``); on Dask the scheduler retries it on other workers and joblib's
dask backend would then wait forever, so the limit is what ends the run there. Either way
the error names the task that had started and not finished, from a mark each task leaves
when it starts (in a folder of this machine: on a remote cluster, where workers cannot see
it, every unfinished task is named).

Each task runs its compiled kernels on ``cores // n_jobs`` threads (all cores in this
process for one job, one per task on Dask), so that workers do not compete for cores.
Results do not depend on the thread count: candidates are simulated independently.
"""

import contextlib
import logging
import multiprocessing
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import joblib
import numba
from joblib.externals.loky.process_executor import TerminatedWorkerError

from lowg.rig.errors import ExitStatus, LowgError

__all__ = ["Progress", "Task", "TaskError", "Workers"]

log = logging.getLogger(__name__)


class TaskError(LowgError, RuntimeError):
    """A task killed its worker or ran past its time limit (names the task)."""

    exit_code = ExitStatus.INTERNAL


@dataclass(frozen=True)
class Task:
    """A named call, e.g. ``Task("load 10 kg: grid part 2/7", f, (x,))``."""

    name: str
    fn: Callable[..., Any]
    args: tuple = ()


class Progress(Protocol):
    """What a progress display is told: tasks to come (by the caller), each one done (by
    :meth:`Workers.run`)."""

    def add(self, n: int) -> None: ...

    def done(self, name: str) -> None: ...


def _marked(marks: str, i: int, threads: int, fn: Callable, args: tuple
            ) -> tuple[int, Any, float]:
    """Run task i on ``threads`` kernel threads, leaving a mark when it starts; its result
    and its time (s)."""
    if os.path.isdir(marks):
        Path(marks, f"{i}.started").touch()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    t0 = time.perf_counter()
    value = fn(*args)
    return i, value, time.perf_counter() - t0


class Workers:
    """Where tasks run: ``n_jobs`` processes here, or the Dask cluster at ``scheduler``
    (``tcp://host:port``; ``n_jobs`` is then the cluster's worker count)."""

    def __init__(self, n_jobs: int, timeout_s: float, *, scheduler: str | None = None,
                 progress: Progress | None = None) -> None:
        self.n_jobs, self.timeout_s = n_jobs, timeout_s
        self.scheduler, self.progress = scheduler, progress
        self._client = None

    def __enter__(self) -> "Workers":
        if self.scheduler is not None:
            from distributed import Client

            try:
                self._client = Client(self.scheduler, timeout="10s")
            except (OSError, ValueError, TypeError) as exc:
                raise LowgError(f"cannot reach the Dask scheduler at {self.scheduler!r}: "
                                f"{exc}") from None
            self.n_jobs = max(1, sum(w["nthreads"] for w in
                                     self._client.scheduler_info()["workers"].values()))
        return self

    def __exit__(self, *exc) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    @contextlib.contextmanager
    def _backend(self) -> Iterator[None]:
        if self._client is None:
            yield
        else:
            with joblib.parallel_config(backend="dask"):
                yield

    def run(self, tasks: Sequence[Task]) -> list:
        """Each task's result, in task order; a :class:`TaskError` naming the task that
        killed its worker or ran past the limit."""
        in_process = self.n_jobs == 1 and self._client is None
        cores = os.cpu_count() or 1
        threads = cores if in_process else 1 if self._client else max(1, cores // self.n_jobs)
        results: dict[int, Any] = {}
        seconds = [0.0] * len(tasks)
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="lowg-tasks-") as marks:
            calls = (joblib.delayed(_marked)(marks, i, threads, t.fn, t.args)
                     for i, t in enumerate(tasks))
            try:
                with self._backend():
                    # One job runs in this process, where no limit can stop a task.
                    run = joblib.Parallel(n_jobs=-1 if self._client else self.n_jobs,
                                          timeout=None if in_process else self.timeout_s,
                                          return_as="generator_unordered")
                    for i, value, seconds[i] in run(calls):
                        results[i] = value
                        if self.progress is not None:
                            self.progress.done(tasks[i].name)
            except (TerminatedWorkerError, TimeoutError, multiprocessing.TimeoutError) as exc:
                raise self._error(tasks, results, Path(marks), exc) from None
        if tasks:  # lowg -v: where the time goes
            slowest = max(range(len(tasks)), key=seconds.__getitem__)
            log.info("%d tasks in %.1f s on %d workers (%.1f s of work; the slowest %s, "
                     "%.1f s)", len(tasks), time.perf_counter() - t0, self.n_jobs,
                     sum(seconds), tasks[slowest].name, seconds[slowest])
        return [results[i] for i in range(len(tasks))]

    def _error(self, tasks: Sequence[Task], results: dict, marks: Path,
               exc: Exception) -> TaskError:
        unfinished = [i for i in range(len(tasks)) if i not in results]
        started = [i for i in unfinished if (marks / f"{i}.started").exists()]
        named = "; ".join(tasks[i].name for i in (started or unfinished))
        if isinstance(exc, TerminatedWorkerError):
            what = "killed its worker"
        elif self._client is not None:
            what = f"killed its worker or ran past task_timeout_s = {self.timeout_s:g} s"
        else:
            what = f"ran past task_timeout_s = {self.timeout_s:g} s"
        waiting = "" if started else " (no unfinished task had started)"
        return TaskError(f"the task {named} {what}{waiting}")
