"""Named tasks run in parallel: in this process, on worker processes of this machine (loky,
the process pool joblib runs on), or on a Dask distributed cluster (its futures executor).

One :class:`Workers` may serve several threads at once: a fleet's rigs each run their
tuning's rounds on the same workers (:mod:`pipeline.rigs`), each :meth:`Workers.run`
submitting its tasks to the one executor and waiting for its own. Its process pool is its
own (started at its first task, ended with it): no worker outlives a night. A pool inside a pool
never arises: a task is a pure computation, never a rig's night.

Every task has a time limit. A task that kills its worker ends its run at once with a
:class:`TaskError`; so does a task that runs past the limit, counted from when it started
(a mark each task leaves in a folder of this machine; on a remote cluster, where workers
cannot see it, from the run's last finished task). The error names the tasks that had
started and not finished. The process pool is then replaced: on a shared pool the tasks of
other runs that were on it end with the same error (a worker's death is a bug, shown as
such wherever it reached).

Each task runs its compiled kernels on ``cores // n_jobs`` threads (all cores in this
process for one job, one per task on Dask), so that workers do not compete for cores.
Results do not depend on the thread count: candidates are simulated independently.
"""

import concurrent.futures
import logging
import os
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import BrokenExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numba
from joblib.externals.loky import ProcessPoolExecutor
from joblib.externals.loky.process_executor import ShutdownExecutorError

from lowg.core.errors import ExitStatus, LowgError, UsageError

__all__ = ["Progress", "Task", "TaskError", "Workers"]

log = logging.getLogger(__name__)

_POLL_S = 0.25  # how often a waiting run looks at the clock and for a cancelled night
_IDLE_S = 300  # idle loky workers end after this (joblib's own default)
# A worker's thread pools, each sized to its share of the cores (as joblib's loky backend
# sizes them): numpy's BLAS, OpenMP and the kernel's numba threads.
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS",
                "NUMBA_NUM_THREADS")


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


def _marked(marks: str | None, i: int, threads: int, fn: Callable, args: tuple
            ) -> tuple[Any, float]:
    """Run task i on ``threads`` kernel threads, leaving a mark when it starts; its result
    and its time (s)."""
    if marks is not None and os.path.isdir(marks):
        Path(marks, f"{i}.started").touch()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    t0 = time.perf_counter()
    value = fn(*args)
    return value, time.perf_counter() - t0


def _die_with(parent_pid: int) -> None:
    """A worker's initializer: the worker ends when the process that started it does, even
    killed with -9 (it polls its parent id; an orphan is adopted by another process). Else
    an idle worker would wait out its idle timeout, holding its parent's stdout and stderr
    open (a cron job's pipe, a test's capture) that long."""
    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="lowg-parent-watch", daemon=True).start()


class Workers:
    """Where tasks run: ``n_jobs`` processes here (one: this process), or the Dask cluster
    at ``scheduler`` (``tcp://host:port``; ``n_jobs`` is then the cluster's thread count).
    :meth:`cancel` (from any thread) ends every run waiting on them with
    KeyboardInterrupt, as Ctrl-C ends one night."""

    def __init__(self, n_jobs: int, *, scheduler: str | None = None) -> None:
        self.n_jobs, self.scheduler = n_jobs, scheduler
        self._client = self._pool = None
        self._cancelled, self._lock = threading.Event(), threading.Lock()

    def __enter__(self) -> "Workers":
        if self.scheduler is not None:
            from distributed import Client

            try:
                self._client = Client(self.scheduler, timeout="10s")
            except (OSError, ValueError, TypeError) as exc:
                raise UsageError(f"--scheduler {self.scheduler}: cannot reach the Dask "
                                 f"scheduler there ({exc})") from None
            self.n_jobs = max(1, sum(w["nthreads"] for w in
                                     self._client.scheduler_info()["workers"].values()))
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        # Its workers end with these Workers: idle after a run, they are let exit (a
        # killed worker leaves its registration of the pool's semaphores with loky's
        # resource tracker, which then warns of "leaked semlock objects" on the user's
        # terminal, joblib/loky#369); after an error they may be busy, and are killed.
        self._end_pool(kill=exc_type is not None)

    @property
    def _worker_died(self) -> tuple[type[BaseException], ...]:
        """What a future raises when its worker died (or was killed): loky's broken or
        shut-down pool; Dask's KilledWorker, once the scheduler gave up retrying it."""
        if self._client is not None:
            from distributed import KilledWorker

            return (KilledWorker,)
        return (BrokenExecutor, ShutdownExecutorError)

    @property
    def in_process(self) -> bool:
        """Whether tasks run in the calling thread (one job, no cluster)."""
        return self.n_jobs == 1 and self._client is None

    def cancel(self) -> None:
        """End every run on these workers: waiting runs raise KeyboardInterrupt, the
        process pool's workers are killed."""
        self._cancelled.set()
        self._end_pool()

    def check(self) -> None:
        """KeyboardInterrupt once :meth:`cancel` was called (a night's stages ask here)."""
        if self._cancelled.is_set():
            raise KeyboardInterrupt

    def run(self, tasks: Sequence[Task], *, timeout_s: float,
            progress: Progress | None = None) -> list:
        """Each task's result, in task order; a :class:`TaskError` naming the task that
        killed its worker or ran past ``timeout_s`` (no limit in this process, where
        nothing could stop a task)."""
        cores = os.cpu_count() or 1
        t0 = time.perf_counter()
        if self.in_process:
            timed = []
            for task in tasks:
                self.check()
                timed.append(_marked(None, 0, cores, task.fn, task.args))
                if progress is not None:
                    progress.done(task.name)
        else:
            timed = self._pooled(tasks, timeout_s, progress,
                                 1 if self._client else max(1, cores // self.n_jobs))
        if tasks:  # lowg -v: where the time goes
            slowest = max(range(len(tasks)), key=lambda i: timed[i][1])
            log.info("%d tasks in %.1f s on %d workers (%.1f s of work; the slowest %s, "
                     "%.1f s)", len(tasks), time.perf_counter() - t0, self.n_jobs,
                     sum(s for _, s in timed), tasks[slowest].name, timed[slowest][1])
        return [value for value, _ in timed]

    def _executor(self, threads: int) -> concurrent.futures.Executor:
        if self._client is not None:
            return self._client.get_executor()
        with self._lock:  # a fleet's threads ask at once; a broken pool is replaced
            pool = self._pool
            if pool is None or pool._flags.broken or pool._flags.shutdown:
                self._pool = ProcessPoolExecutor(
                    max_workers=self.n_jobs, timeout=_IDLE_S,
                    env={v: str(threads) for v in _THREAD_VARS},
                    initializer=_die_with, initargs=(os.getpid(),))
            return self._pool

    def _pooled(self, tasks: Sequence[Task], timeout_s: float, progress: Progress | None,
                threads: int) -> list[tuple[Any, float]]:
        results: dict[int, tuple[Any, float]] = {}
        with tempfile.TemporaryDirectory(prefix="lowg-tasks-") as marks:
            executor = self._executor(threads)
            pending = {executor.submit(_marked, marks, i, threads, t.fn, t.args): i
                       for i, t in enumerate(tasks)}
            last = time.monotonic()
            try:
                while pending:
                    done, _ = concurrent.futures.wait(pending, timeout=_POLL_S,
                                                      return_when="FIRST_COMPLETED")
                    for future in done:
                        i = pending.pop(future)
                        try:
                            results[i] = future.result()
                        except self._worker_died as exc:
                            self.check()  # a cancelled night's workers were killed
                            raise self._error(tasks, [i, *pending.values()], Path(marks),
                                              exc, timeout_s) from None
                        last = time.monotonic()
                        if progress is not None:
                            progress.done(tasks[i].name)
                    self.check()
                    late = self._late(pending.values(), Path(marks), last, timeout_s)
                    if late:  # Dask's are cancelled below, with the rest
                        self._end_pool()
                        raise self._error(tasks, late, Path(marks), TimeoutError(), timeout_s)
            finally:
                for future in pending:
                    future.cancel()
        return [results[i] for i in range(len(tasks))]

    def _late(self, unfinished, marks: Path, last: float, timeout_s: float) -> list[int]:
        """The tasks past their limit: since their mark, or without marks (a remote
        cluster) since the run's last finished task."""
        now, wall = time.monotonic(), time.time()
        marked = {i: (marks / f"{i}.started") for i in unfinished}
        started = {i: p.stat().st_mtime for i, p in marked.items() if p.exists()}
        if started:
            return [i for i, t in started.items() if wall - t > timeout_s]
        return list(unfinished) if now - last > timeout_s and self._client else []

    def _end_pool(self, *, kill: bool = True) -> None:
        """End this machine's workers, if any (the next task starts new ones): ``kill``
        them, or let them exit; either way wait until the pool's manager thread has
        released its queues' semaphores (else, under load, the interpreter may exit first,
        as a night does right after a task past its limit, and loky's resource tracker
        warns of leaked ones on the user's terminal)."""
        with self._lock:
            if self._pool is not None:
                self._pool.shutdown(wait=True, kill_workers=kill)
                self._pool = None

    def _error(self, tasks: Sequence[Task], unfinished, marks: Path, exc: Exception,
               timeout_s: float) -> TaskError:
        unfinished = sorted(unfinished)
        started = [i for i in unfinished if (marks / f"{i}.started").exists()]
        named = "; ".join(tasks[i].name for i in (started or unfinished))
        if isinstance(exc, TimeoutError) and self._client is None:
            what = f"ran past task_timeout_s = {timeout_s:g} s"
        elif self._client is not None:
            what = f"killed its worker or ran past task_timeout_s = {timeout_s:g} s"
        else:
            what = "killed its worker"
        waiting = "" if started else " (no unfinished task had started)"
        return TaskError(f"the task {named} {what}{waiting}")
