"""The stages an analyst reruns and the nightly chains, one definition each: a simulated
day, the tuning and the validation, from the config as loaded (docs/architecture.md). The
command line (``lowg simulate --day``, ``lowg tune``, ``lowg validate``) and the nightly
call these; what each adds around them (a run folder and its log, a candidate's
provenance, the lines on the terminal) stays with it.
"""

from collections.abc import Sequence
from pathlib import Path

from lowg.identify.result import IdentifiedRig, relative_half_widths
from lowg.reports.validate import validate_gains
from lowg.rig import RigConfig
from lowg.rig.experiments import DEFAULT_DURATIONS_S, EPOCH_NS, simulate_experiment
from lowg.tune.parallel import Progress, Workers
from lowg.tune.run import tune_loads
from lowg.tune.schedule import GainSchedule
from lowg.tune.table import read_gains

from .config import LowgConfig

__all__ = ["read_table", "simulate_day", "tune", "validate"]


def simulate_day(cfg: LowgConfig, day: Path, masses_kg: Sequence[float], *, seed: int,
                 duration_s: float | None = None) -> list[Path]:
    """A simulated day of the configured rig in ``day``: every experiment at each of
    ``masses_kg`` (``<experiment>_<mass>kg.mcap``, each its default length or
    ``duration_s``), the k-th recording from seed + k and starting an hour after the one
    before."""
    setup = cfg.experiments()
    order = [(m, e) for m in masses_kg for e in DEFAULT_DURATIONS_S]
    return [simulate_experiment(setup, e, m, day / f"{e}_{m:g}kg.mcap", duration_s=duration_s,
                                seed=seed + k, start_ns=EPOCH_NS + k * 3600 * 10**9)
            for k, (m, e) in enumerate(order)]


def tune(cfg: LowgConfig, rig: RigConfig, identified: IdentifiedRig | None, *, workers: Workers,
         progress: Progress | None = None, memo: dict | None = None) -> GainSchedule:
    """The gain schedule of ``rig`` (the configured rig, with ``identified``'s values where
    there are some: its stress set widened by their intervals), the tasks on ``workers``;
    ``memo`` gets the judged rows' figures (:func:`tune.run.tune_loads`)."""
    return tune_loads(rig, cfg.controller, cfg.scenarios, cfg.simulator, cfg.tune, cfg.margins,
                      cfg.stress, cfg.validate.judge(cfg.scenarios, cfg.sensors),
                      sensors=cfg.sensors, relative_ci=relative_half_widths(identified),
                      workers=workers, progress=progress, memo=memo)


def read_table(cfg: LowgConfig, path: Path) -> dict:
    """The gain table at ``path``, checked complete and made for the configured loads and
    control period (a GainsError naming the file and the key otherwise)."""
    return read_gains(path, loads_kg=cfg.tune.loads_kg,
                      sample_time_s=cfg.controller.sample_time_s)


def validate(cfg: LowgConfig, gains: dict, rig: RigConfig, identified: IdentifiedRig | None,
             memo: dict | None = None) -> tuple[dict, dict]:
    """The validation document of ``gains`` on ``rig`` and its traces
    (:func:`reports.validate.validate_gains`; ``memo``: the tuner's judged figures)."""
    return validate_gains(gains, rig, identified, cfg.controller, cfg.scenarios, cfg.simulator,
                          cfg.validate, cfg.margins, cfg.stress, cfg.sensors, memo)
