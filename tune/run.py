"""The tuning stage: per load, the RBF start by the colony and a grid over the RBF-PID,
then a schedule over load; parallel over loads with joblib.

Reproducible whatever the number of workers: every load gets its own generator, spawned
from the configured seed (``SeedSequence.spawn``), and its simulation seeds drawn from it.
"""

import multiprocessing
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import joblib
import numpy as np
from joblib.externals.loky.process_executor import TerminatedWorkerError

from rig import ControllerConfig, FeedForward, RBFNet, RigConfig, RigParams, ScenarioConfig
from rig._fields import param, validate
from rig.controllers import HIDDEN, INPUTS
from rig.errors import LowgError
from rig.simulator import SimSettings

from .grid import grid_candidates, grid_search
from .objective import Objective
from .rbf_init import excitation, search_rbf_start
from .schedule import GainSchedule

__all__ = ["TuneError", "TuneSettings", "tune_loads"]


class TuneError(LowgError, RuntimeError):
    """A tuning task failed (names the load)."""

    exit_code = 1


@dataclass(frozen=True)
class TuneSettings:
    """The [tune] table."""

    loads_kg: tuple[float, ...] = param(lo=0.0, lo_open=True, hi=100.0, unit="kg")
    seed: int = param(lo=0, hi=2**63)
    n_jobs: int = param(lo=1, hi=1024)
    task_timeout_s: float = param(lo=1.0, hi=1e6, unit="s")
    aco_ants: int = param(lo=2, hi=10**5)
    aco_iterations: int = param(lo=1, hi=10**5)
    excitation_s: float = param(lo=0.5, hi=1e4, unit="s")
    validation_s: float = param(lo=3.5, hi=1e4, unit="s")
    objective_seeds: int = param(lo=1, hi=100)
    smoothness: float = param(lo=0.0, hi=1e6)
    grid_kp_v_per_nm: tuple[float, ...] = param(lo=0.0, hi=1e4, unit="V/(N m)")
    grid_ki_v_per_nm_s: tuple[float, ...] = param(lo=0.0, hi=1e6, unit="V/(N m s)")
    grid_eta_p: tuple[float, ...] = param(lo=0.0, hi=1e6)
    grid_eta_i: tuple[float, ...] = param(lo=0.0, hi=1e6)
    grid_eta_d: tuple[float, ...] = param(lo=0.0, hi=1e6)
    grid_dead_zone_n: tuple[float, ...] = param(lo=0.0, hi=100.0, unit="N")

    def __post_init__(self) -> None:
        validate(self, "tune")

    def axes(self) -> dict[str, tuple[float, ...]]:
        """The grid's axes by controller field."""
        return {"kp_v_per_nm": self.grid_kp_v_per_nm, "ki_v_per_nm_s": self.grid_ki_v_per_nm_s,
                "eta_p": self.grid_eta_p, "eta_i": self.grid_eta_i, "eta_d": self.grid_eta_d,
                "dead_zone_n": self.grid_dead_zone_n}


UNITS = {"kp_v_per_nm": "V/(N m)", "ki_v_per_nm_s": "V/(N m s)", "kd_v_s_per_nm": "V s/(N m)",
         "derivative_filter_s": "s", "eta_p": "1", "eta_i": "1", "eta_d": "1",
         "dead_zone_n": "N", "ff_accel_v_s2_per_m": "V s^2/m", "ff_velocity_v_s_per_m": "V s/m",
         **{f"rbf_centre_{j}_{i}": ("V" if i == 0 else "N m") for j in range(HIDDEN)
            for i in range(INPUTS)},
         **{f"rbf_width_{j}": "1" for j in range(HIDDEN)},
         **{f"rbf_weight_{j}": "N m" for j in range(HIDDEN)},
         "score_n_s": "N s", "score_pid_n_s": "N s", "score_pid_ff_n_s": "N s",
         "score_default_rbf_pid_n_s": "N s"}
SMOOTHED = {"kp_v_per_nm": {"lower": 0.0}, "ki_v_per_nm_s": {"lower": 0.0},
            "kd_v_s_per_nm": {"lower": 0.0}}


def _tune_load(plant: RigParams, controller: ControllerConfig, scenarios: ScenarioConfig,
               simulator: SimSettings, s: TuneSettings, seq: np.random.SeedSequence) -> dict:
    """One load: the colony's start net and the model-based one, each through the grid."""
    rng = np.random.default_rng(seq)
    sim_seeds = [int(v) for v in rng.integers(0, 2**31, 1 + s.objective_seeds)]
    ff = FeedForward.from_motor(plant.motor)
    du, y = excitation(plant, controller, scenarios.paper_validation(s.excitation_s),
                       simulator, sim_seeds[0])
    colony_net, _ = search_rbf_start(plant, du, y, controller.rbf_pid, n_ants=s.aco_ants,
                                     n_iter=s.aco_iterations, rng=rng)
    model_net = RBFNet.for_plant(plant, controller.sample_time_s)
    objective = Objective(scenarios.paper_validation(s.validation_s), tuple(sim_seeds[1:]))
    best = None
    for net in (colony_net, model_net):
        g = grid_search(plant, controller, net, ff, s.axes(), objective, simulator)
        if best is None or g.scores["score"][g.best] < best[0]:
            best = (float(g.scores["score"][g.best]), g.best_point, net)
    score, point, net = best
    base = objective.evaluate(plant, [controller.pid_controller(), controller.pid_controller(ff),
                                      controller.rbf_pid_controller(model_net, ff)], simulator)
    _, (chosen,) = grid_candidates(controller, net, ff, {k: [v] for k, v in point.items()})
    gains, learning = chosen.gains, chosen.learning
    row = {"mass_kg": plant.mass_kg, "kp_v_per_nm": gains.kp_v_per_nm,
           "ki_v_per_nm_s": gains.ki_v_per_nm_s, "kd_v_s_per_nm": gains.kd_v_s_per_nm,
           "derivative_filter_s": gains.derivative_filter_s, "eta_p": learning.eta_p,
           "eta_i": learning.eta_i, "eta_d": learning.eta_d, "dead_zone_n": learning.dead_zone_n,
           "ff_accel_v_s2_per_m": ff.accel_gain_v_s2_per_m,
           "ff_velocity_v_s_per_m": ff.velocity_gain_v_s_per_m,
           "score_n_s": score, "score_pid_n_s": float(base["score"][0]),
           "score_pid_ff_n_s": float(base["score"][1]),
           "score_default_rbf_pid_n_s": float(base["score"][2])}
    for j in range(HIDDEN):
        row |= {f"rbf_centre_{j}_{i}": float(net.centres[j, i]) for i in range(INPUTS)}
        row |= {f"rbf_width_{j}": float(net.widths[j]), f"rbf_weight_{j}": float(net.weights[j])}
    return row


def _task(marks: Path, plant: RigParams, *args) -> dict:
    """One load's task, leaving a mark when it starts and when it is done, so that a task
    that kills its worker or runs out of time can be named."""
    (marks / f"{plant.mass_kg:g}.started").touch()
    row = _tune_load(plant, *args)
    (marks / f"{plant.mass_kg:g}.done").touch()
    return row


def tune_loads(rig: RigConfig, controller: ControllerConfig, scenarios: ScenarioConfig,
               simulator: SimSettings, s: TuneSettings, *, n_jobs: int | None = None,
               loads_kg: Sequence[float] | None = None) -> GainSchedule:
    """Tune every load (in parallel over loads) and smooth the schedule.

    A task that kills its worker or exceeds ``task_timeout_s`` ends the run with a
    :class:`TuneError` naming the loads whose tasks had started and not finished (or, if
    none had started, all the unfinished ones).
    """
    loads = sorted(loads_kg if loads_kg is not None else s.loads_kg)
    plants = [rig.at_mass(m) for m in loads]
    seqs = np.random.SeedSequence(s.seed).spawn(len(loads))
    jobs = n_jobs if n_jobs is not None else s.n_jobs
    with tempfile.TemporaryDirectory(prefix="lowg-tune-") as tmp:
        marks = Path(tmp)
        try:
            # One job runs in this process; the time limit guards the worker processes.
            rows = joblib.Parallel(n_jobs=jobs,
                                   timeout=s.task_timeout_s if jobs != 1 else None)(
                joblib.delayed(_task)(marks, p, controller, scenarios, simulator, s, q)
                for p, q in zip(plants, seqs, strict=True))
        except (TerminatedWorkerError, TimeoutError, multiprocessing.TimeoutError) as exc:
            unfinished = [m for m in loads if not (marks / f"{m:g}.done").exists()]
            started = [m for m in unfinished if (marks / f"{m:g}.started").exists()]
            named = ", ".join(f"{m:g} kg" for m in (started or unfinished))
            what = ("killed its worker" if isinstance(exc, TerminatedWorkerError)
                    else f"ran past task_timeout_s = {s.task_timeout_s:g} s")
            waiting = "" if started else " (before any task had started)"
            raise TuneError(f"the tuning task of the load {named} {what}{waiting}") from None
    return GainSchedule.from_rows(rows, UNITS, SMOOTHED, s.smoothness)
