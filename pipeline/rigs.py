"""Several rigs in one night: a lab's rig configs, the day's recordings grouped by the rig
they are of, and each rig's night in a runs folder of its own, ``RUNS/<rig_id>/`` (its run
folders, lock, history and deployed table), so that no night can touch another rig's table.

``--config`` names one rig config (a file) or a folder of them, one ``<rig_id>.toml`` per
rig whose ``[rig] rig_id`` is its name. A recording is of the rig its own facts name (the
``rig`` record of a lowg-rig-log/1 file; for a rosbag2, the rig_info topic or
``[recording.defaults]`` as that rig's config maps them). With one config every recording
must be of its rig: one of another rig is refused (exit 2) before anything is written (a
file's rig is read from its MCAP summary where that tells, else by a scan). With
a folder, each rig runs on its own recordings, in the order of the rig
ids, side by side (:func:`run_rigs`); each rig's result depends on its config and
recordings alone (alone, one after another or side by side, on loky or Dask: the same
table). A rig with recordings but no config is skipped and named.
"""

import logging
import queue
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from lowg.core.errors import ConfigError, ExitStatus, LowgError, cannot_write, write_error
from lowg.core.ids import is_rig_id
from lowg.recording import RawRead, RecordingError, read_topics, summary_metadata
from lowg.recording.identity import rig_facts
from lowg.reports.fleet import fleet_rows, write_fleet_page
from lowg.tune.parallel import Workers

from .config import LowgConfig, load_config
from .nightly import day_recordings, run_nightly
from .outputs import out_folder
from .progress import FleetBar, above_bars, warn
from .runs import StoreError, deployed_run, open_runs, read_history, store_rig

__all__ = ["RigNight", "fleet_page", "rig_configs", "rig_of", "rig_stores", "rigs_history",
           "rollback", "run_rigs"]

log = logging.getLogger(__name__)

_LOCK = "nightly.lock"  # every runs folder a nightly or rollback opened has it
_POLL_S = 0.25  # how often the main thread, waiting for the rigs, looks for Ctrl-C


@dataclass(frozen=True)
class RigNight:
    """One rig's part of a night: its exit status and run folder, or the error that ended
    it, or why it did not run (``note``)."""

    rig_id: str
    code: int
    run: Path | None = None
    error: str | None = None
    note: str | None = None


def rig_configs(config: str | Path | None, overrides: Sequence[str] = ()
                ) -> tuple[dict[str, LowgConfig], bool]:
    """The rigs' configs by rig id, and whether ``config`` was a folder of them (a file, or
    None for data/rig.toml: its one rig)."""
    path = None if config is None else Path(config)
    if path is None or not path.is_dir():
        cfg = load_config(path, overrides)
        return {cfg.rig.rig_id: cfg}, False
    files = sorted(p for p in path.iterdir() if p.suffix == ".toml" and p.is_file()
                   and not p.name.startswith("."))
    if not files:
        raise ConfigError(f"{path}: a folder of rig configs without a <rig_id>.toml in it")
    configs = {}
    for file in files:
        cfg = load_config(file, overrides)
        if cfg.rig.rig_id != file.stem:
            raise ConfigError(f"{file}: [rig] rig_id = {cfg.rig.rig_id!r} is not the file's "
                              "name (a config folder holds one <rig_id>.toml per rig)")
        configs[file.stem] = cfg
    return configs, True


def rig_of(recording: Path, cfg: LowgConfig) -> str:
    """The rig id a recording names, as ``cfg``'s mapping reads its facts (no signal is
    decoded); a LowgError naming the file when it names none or cannot be read.

    From the MCAP summary's metadata index where that tells (a ``rig`` record, or no
    rig_info topic to read: the defaults), a time constant in the file's size; else a scan
    of the file (said in verbose mode)."""
    rec = cfg.recording
    metadata = summary_metadata(recording, rec.max_chunk_bytes)
    if metadata is not None and ("rig" in metadata or rec.rig_info is None):
        raw = RawRead(recording, {}, metadata, {}, 0, 0, None)
    else:
        log.info("%s: %s, its rig read by a scan of the file", recording,
                 "no MCAP summary with a metadata index" if metadata is None
                 else f"no 'rig' record, rig_info topic {rec.rig_info.topic}")
        raw = read_topics(recording, {}, rig_info=rec.rig_info,
                          max_chunk_bytes=rec.max_chunk_bytes)
    return rig_facts(raw, rec)[0]["rig_id"]


def _group(paths: Sequence[Path], configs: dict[str, LowgConfig]
           ) -> tuple[dict[str, list[Path]], list[tuple[Path, str]]]:
    """The recordings by the rig id they name (a rig's own config reading its id), and
    those whose rig cannot be told, with why."""
    by_rig: dict[str, list[Path]] = {}
    unknown = []
    for path in paths:
        named, errors = {}, []
        for rig_id, cfg in configs.items():
            try:
                named[rig_id] = rig_of(path, cfg)
            except LowgError as exc:
                errors.append(str(exc))
        mine = [rig_id for rig_id, other in named.items() if other == rig_id]
        if len(mine) > 1:
            unknown.append((path, f"rigs {' and '.join(mine)} each read it as theirs (their "
                                  "[recording] rig_info or defaults)"))
        elif mine or named:
            by_rig.setdefault(mine[0] if mine else next(iter(named.values())), []).append(path)
        else:
            unknown.append((path, errors[0]))
    return by_rig, unknown


def _refuse_old_layout(runs_dir: Path) -> None:
    """A runs folder of one rig as lowg wrote it before rig ids: its controller reads
    RUNS/deployed, which no night would update any more."""
    if (runs_dir / "history.sqlite").is_file() or (runs_dir / "deployed").is_symlink():
        raise StoreError(f"{runs_dir}: a runs folder of one rig as lowg wrote it before rig ids "
                         f"(RUNS/deployed, RUNS/history.sqlite); each rig's runs now live in "
                         f"{runs_dir}/<rig_id>/: move them there and point its controller at "
                         f"{runs_dir}/<rig_id>/deployed (docs/nightly.md)")


def run_rigs(runs_dir: str | Path, *, logs: str | Path | None = None,
             config: str | Path | None = None, overrides: Sequence[str] = (),
             rig: str | None = None, quiet: bool = True, accept_drift: bool = False,
             command: Sequence[str] = (), jobs: int | None = None,
             scheduler: str | None = None, at_once: int | None = None,
             done: Callable[[RigNight], None] | None = None
             ) -> list[RigNight]:
    """The night of every configured rig (``rig``: that one only), each in
    ``RUNS/<rig_id>/``; ``done`` is called with each rig's result as it ends. The rigs'
    tuning runs on one set of workers: ``jobs`` processes (default the largest ``[tune]
    n_jobs`` of the configs) or the Dask cluster at ``scheduler``; with several rigs, up to
    ``at_once`` of their nights (default: as many as the workers) run side by side
    (:func:`_side_by_side`), one after another when there is one worker. With
    one config, its errors raise (nothing written when the command line, config or the
    day's rig ids show them); with a folder, a rig's LowgError ends that rig only."""
    configs, several = rig_configs(config, overrides)
    if rig is not None:
        if rig not in configs:
            raise ConfigError(f"--rig {rig}: no config of that rig (rigs configured: "
                              f"{', '.join(configs)})")
        configs = {rig: configs[rig]}
    runs_dir = out_folder(runs_dir)
    _refuse_old_layout(runs_dir)
    by_rig: dict[str, list[Path]] = {}
    if logs is not None:
        logs = Path(logs)
        paths = day_recordings(logs)
        by_rig, unknown = _group(paths, configs)
        if not several:
            (mine, cfg), = configs.items()
            foreign = next(((p, r) for r, ps in by_rig.items() for p in ps if r != mine), None)
            if foreign:
                raise RecordingError(f"{foreign[0]}: a recording of rig {foreign[1]}, not of rig "
                                     f"{mine} ({cfg.path} [rig] rig_id); a folder of several rigs' "
                                     "recordings needs --config a folder of <rig_id>.toml")
        else:
            for path, why in unknown:
                warn(f"{path}: left out of every rig's night: its rig cannot be told ({why})")
    nights = [RigNight(r, 0, note=f"skipped: {len(ps)} recording(s) ("
                                  f"{', '.join(p.name for p in ps)}) and no config {r}.toml "
                                  f"in {config}")
              for r, ps in sorted(by_rig.items()) if r not in configs and rig is None]
    for night in nights:
        warn(f"rig {night.rig_id}: {night.note}")
        if done:
            done(night)

    def ended(night: RigNight) -> None:
        nights.append(night)
        fleet_page(runs_dir, nights)
        if done:
            with above_bars():
                done(night)

    to_run = []
    for rig_id, cfg in configs.items():
        if several and logs is not None and rig_id not in by_rig:
            ended(RigNight(rig_id, 0, note=f"not run: no recording of this rig in {logs}"))
        else:
            to_run.append(cfg)
    n_jobs = jobs or max(cfg.tune.n_jobs for cfg in configs.values())
    with Workers(n_jobs, scheduler=scheduler) as workers, \
            FleetBar(len(to_run), quiet=quiet or not several) as fleet:
        at_once = min(len(to_run), 1 if workers.in_process else at_once or workers.n_jobs)
        bar_lines = queue.SimpleQueue()  # each rig at work draws its bar on a line of its own
        for k in range(at_once):
            bar_lines.put(k + several)  # below the fleet's

        def others_at_work() -> bool:  # a line taken beside this rig's: another rig at work
            return bar_lines.qsize() < at_once - 1

        def one(cfg: LowgConfig) -> RigNight:
            line = bar_lines.get()
            try:
                return _one(runs_dir / cfg.rig.rig_id, cfg, several, logs=logs,
                            overrides=overrides,
                            recordings=by_rig.get(cfg.rig.rig_id) if several else None,
                            quiet=quiet, accept_drift=accept_drift, command=command,
                            workers=workers, bar_line=line, offload=others_at_work)
            finally:
                bar_lines.put(line)

        def on_end(night: RigNight) -> None:
            fleet.rig_ended(night.rig_id)
            ended(night)

        _drain(_side_by_side(to_run, one, workers, at_once) if at_once > 1
               else map(one, to_run), on_end)
    return nights


def _drain(nights: Iterator[RigNight], on_end: Callable[[RigNight], None]) -> None:
    """Each rig's night to ``on_end`` as it ends, in this (the main) thread. Whatever ends
    the loop here, a Ctrl-C while one rig's end is handled among them, closes ``nights``
    (:func:`_side_by_side`'s), which ends the other rigs' nights as a Ctrl-C in its wait
    does; else their threads would run on to their ends (and deploy) before it is raised."""
    try:
        for night in nights:
            on_end(night)
    finally:
        close = getattr(nights, "close", None)  # a generator's; one rig at a time: none
        if close is not None:
            close()


def _side_by_side(configs: Sequence[LowgConfig], one: Callable[[LowgConfig], RigNight],
                  workers: Workers, at_once: int) -> Iterator[RigNight]:
    """Each rig's night (``one``) in a thread of this process, ``at_once`` at a time, as
    each ends. Their tasks share the workers (in the order submitted: one rig's round
    queues behind another's), their identification and validation among them while
    another rig is at work (``one`` offloads them; the last rig at work runs its own in its
    thread, the kernel threaded over this process's cores); what is left in a rig's
    thread (reading, the store, the report) is small. Ctrl-C (KeyboardInterrupt here, in
    the main thread) or an error that is not one rig's ends every rig's night at its next
    stage or task, each run closed as Ctrl-C closes one night's, then is raised."""
    with ThreadPoolExecutor(max_workers=at_once, thread_name_prefix="lowg-rig") as pool:
        running = set()
        try:  # from the first submit: a Ctrl-C may come before the second
            for cfg in configs:
                running.add(pool.submit(one, cfg))
            while running:
                ended, running = wait(running, timeout=_POLL_S, return_when=FIRST_COMPLETED)
                for future in ended:
                    yield future.result()
        except BaseException:
            workers.cancel()
            for future in running:
                future.cancel()
            wait(running)
            raise


def _one(store: Path, cfg: LowgConfig, several: bool, **night) -> RigNight:
    """One rig's night; with several rigs, its LowgError is its result, not the night's."""
    try:
        code, run = run_nightly(store, config=cfg.path, **night)
    except LowgError as exc:
        if not several:
            raise
        return RigNight(cfg.rig.rig_id, exc.exit_code, error=str(exc))
    return RigNight(cfg.rig.rig_id, code, run)


def rigs_history(runs_dir: str | Path, rig: str | None = None) -> dict[str, list[dict]]:
    """Every rig's history in RUNS (``rig``: that one's), oldest first, each row marked
    ``deployed_now`` (its table the deployed one) and ``folder_kept`` (its run folder still
    there): what ``lowg history --json`` prints and the fleet page shows. A folder that
    serves another rig (copied by hand: :func:`pipeline.runs.store_rig`) has no history of
    this one's."""
    doc = {}
    for rig_id, store in rig_stores(runs_dir, rig).items():
        named = store_rig(store)
        if named is not None and named[0] != rig_id:
            doc[rig_id] = []
            continue
        now = deployed_run(store)
        doc[rig_id] = [{**row, "deployed_now": row["run_id"] == now,
                        "folder_kept": (store / row["run_id"]).is_dir()}
                       for row in read_history(store)]
    return doc


_TONIGHT = {ExitStatus.DONE: "deployed", ExitStatus.VALIDATION_FAILED: "validation failed",
            ExitStatus.NEEDS_REVIEW: "needs review"}  # a busy rig's night has its error line


def _tonight(night: RigNight) -> str:
    """A rig's night in a few words, for the fleet page."""
    if night.note:
        return night.note
    if night.error:
        return f"error (exit {int(night.code)}): {night.error}"
    return _TONIGHT.get(night.code, f"exit {int(night.code)}")


def fleet_page(runs_dir: Path, nights: Sequence[RigNight]) -> None:
    """RUNS/index.html rewritten for tonight's ``nights`` so far; a page the file system
    refuses is a warning, not the night's failure (the rigs' stores are written)."""
    now = datetime.now(UTC)
    rows = fleet_rows(rigs_history(runs_dir), {n.rig_id: _tonight(n) for n in nights}, now)
    try:
        write_fleet_page(runs_dir, rows, now)
    except OSError as exc:
        if not cannot_write(exc):
            raise
        warn(f"{write_error(exc)} (the fleet page; every rig's night stands)")


def rig_stores(runs_dir: str | Path, rig: str | None = None) -> dict[str, Path]:
    """The rigs' runs folders in RUNS by rig id (``rig``: that one, which must exist)."""
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise StoreError(f"{runs_dir}: no such runs folder")
    _refuse_old_layout(runs_dir)
    stores = {p.name: p for p in sorted(runs_dir.iterdir())
              if p.is_dir() and is_rig_id(p.name) and (p / _LOCK).exists()}
    if rig is None:
        return stores
    if rig not in stores:
        raise StoreError(f"{runs_dir / rig}: no runs of rig {rig} (rigs with runs here: "
                         f"{', '.join(stores) or 'none'})")
    return {rig: stores[rig]}


def rollback(runs_dir: str | Path, rig: str | None = None) -> tuple[str, str, str]:
    """Roll back the deployed table of one rig (``rig``, or the only rig with runs in RUNS),
    under its runs folder's lock, after its recovery (each finding a warning line): (rig
    id, the run rolled back from, the run whose table is deployed now)."""
    stores = rig_stores(runs_dir, rig)
    if len(stores) != 1:
        raise StoreError(f"{runs_dir}: holds the runs of rigs {', '.join(stores) or 'none'}: "
                         "name one with --rig")
    (rig_id, store), = stores.items()
    with open_runs(store, rig_id, command="rollback") as runs:
        for line in runs.recovered:
            warn(line)
        old, now = runs.rollback()
    return rig_id, old, now
