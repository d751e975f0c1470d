"""The tuning stage: per load, the RBF start by the colony and a grid over the RBF-PID,
then a schedule over load; parallel over loads and grid parts (:mod:`tune.parallel`).

Reproducible whatever the number of workers: every load gets its own generator, spawned
from the configured seed (``SeedSequence.spawn``), and its simulation seeds drawn from it.
"""

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rig import (
    ConfigError,
    ControllerConfig,
    FeedForward,
    PIDGains,
    RBFNet,
    RigConfig,
    RigParams,
    ScenarioConfig,
)
from rig._fields import param, validate
from rig.controllers import HIDDEN, INPUTS
from rig.linear import sensitivity_peak
from rig.simulator import SimSettings

from .grid import (
    finalists,
    grid_candidates,
    margin_kp_bound,
    score_candidates,
    stable_points,
)
from .objective import Objective
from .parallel import Progress, Task, TaskError, Workers
from .rbf_init import excitation, search_rbf_start
from .schedule import GainSchedule

__all__ = ["TuneError", "TuneSettings", "tune_loads"]


TuneError = TaskError  # the tuning stage's failures: a task named by its load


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
    max_sensitivity_peak: float = param(lo=1.0, hi=100.0)
    grid_kp_v_per_nm: tuple[float, ...] = param(lo=0.0, hi=1e4, unit="V/(N m)")
    grid_ki_v_per_nm_s: tuple[float, ...] = param(lo=0.0, hi=1e6, unit="V/(N m s)")
    grid_kd_v_s_per_nm: tuple[float, ...] = param(lo=0.0, hi=100.0, unit="V s/(N m)")
    grid_eta_p: tuple[float, ...] = param(lo=0.0, hi=1e6)
    grid_eta_i: tuple[float, ...] = param(lo=0.0, hi=1e6)
    grid_eta_d: tuple[float, ...] = param(lo=0.0, hi=1e6)
    grid_dead_zone_n: tuple[float, ...] = param(lo=0.0, hi=100.0, unit="N")
    screen_keep: int = param(lo=1, hi=10**6)
    task_candidates: int = param(lo=1, hi=10**6)

    def __post_init__(self) -> None:
        validate(self, "tune")

    def axes(self) -> dict[str, tuple[float, ...]]:
        """The grid's axes by controller field."""
        return {"kp_v_per_nm": self.grid_kp_v_per_nm, "ki_v_per_nm_s": self.grid_ki_v_per_nm_s,
                "kd_v_s_per_nm": self.grid_kd_v_s_per_nm,
                "eta_p": self.grid_eta_p, "eta_i": self.grid_eta_i, "eta_d": self.grid_eta_d,
                "dead_zone_n": self.grid_dead_zone_n}


UNITS = {"kp_v_per_nm": "V/(N m)", "ki_v_per_nm_s": "V/(N m s)", "kd_v_s_per_nm": "V s/(N m)",
         "derivative_filter_s": "s", "eta_p": "1", "eta_i": "1", "eta_d": "1",
         "dead_zone_n": "N", "kp_max_v_per_nm": "V/(N m)", "kd_max_v_s_per_nm": "V s/(N m)",
         "ff_accel_v_s2_per_m": "V s^2/m", "ff_velocity_v_s_per_m": "V s/m",
         **{f"rbf_centre_{j}_{i}": ("V" if i == 0 else "N m") for j in range(HIDDEN)
            for i in range(INPUTS)},
         **{f"rbf_width_{j}": "1" for j in range(HIDDEN)},
         **{f"rbf_weight_{j}": "N m" for j in range(HIDDEN)},
         "score_n_s": "N s", "score_pid_n_s": "N s", "score_pid_ff_n_s": "N s",
         "score_default_rbf_pid_n_s": "N s"}
SMOOTHED = {"kp_v_per_nm": {"lower": 0.0}, "ki_v_per_nm_s": {"lower": 0.0},
            "kd_v_s_per_nm": {"lower": 0.0}}


@dataclass(frozen=True)
class _Load:
    """One load's inputs, the same in whichever worker its tasks run."""

    plant: RigParams
    controller: ControllerConfig
    scenarios: ScenarioConfig
    simulator: SimSettings
    s: TuneSettings
    seq: np.random.SeedSequence
    points: tuple[int, ...]  # the grid points with stability margin (product order)
    kp_bounds: dict[tuple[float, float], float]  # (k_i, k_d) -> the learned k_p's bound

    @property
    def name(self) -> str:
        return f"load {self.plant.mass_kg:g} kg"

    def draws(self) -> tuple[np.random.Generator, list[int]]:
        """The load's generator and its simulation seeds: excitation, then objective."""
        rng = np.random.default_rng(self.seq)
        return rng, [int(v) for v in rng.integers(0, 2**31, 1 + self.s.objective_seeds)]

    @property
    def ff(self) -> FeedForward:
        return FeedForward.from_motor(self.plant.motor)

    def candidates(self, net: RBFNet, lo: int, hi: int) -> list:
        """RBF-PID controllers of the load's grid points lo..hi-1 with this start net, the
        learned gains bounded to the margin: k_p up to its bound, k_d up to its start."""
        ts = self.controller.sample_time_s
        return [dataclasses.replace(c, learning=dataclasses.replace(
                    c.learning, kp_max=self.kp_bounds[_gain_key(c.gains)],
                    kd_max=c.gains.kd_v_s_per_nm / ts))
                for c in grid_candidates(self.controller, net, self.ff, self.s.axes(),
                                         self.points[lo:hi])[1]]

    def objective(self, seeds: Sequence[int]) -> Objective:
        """The screen's objective: the paper's validation case."""
        return Objective(self.scenarios.paper_validation(self.s.validation_s), tuple(seeds))

    def final_score(self, controllers: Sequence, seeds: Sequence[int]) -> np.ndarray:
        """The finalists' score, N s: the paper's case plus the 0-3 Hz sweep (learning tuned
        on the first alone can run away in the second)."""
        sweep = Objective(self.scenarios.sweep(), tuple(seeds))
        return sum(score_candidates(self.plant, controllers, o, self.simulator)["score"]
                   for o in (self.objective(seeds), sweep))


def _gain_key(g: PIDGains) -> tuple[float, float]:
    return (g.ki_v_per_nm_s, g.kd_v_s_per_nm)


def _kp_bounds(plant: RigParams, controller: ControllerConfig, s: TuneSettings,
               points: Sequence[int]) -> dict[tuple[float, float], float]:
    """The learned k_p's bound of each (k_i, k_d) among the points, from the smallest k_p
    of the stable points that have it."""
    start = {}
    for c in grid_candidates(controller, RBFNet.for_plant(plant, controller.sample_time_s),
                             None, s.axes(), points)[1]:
        key = _gain_key(c.gains)
        if key not in start or c.gains.kp_v_per_nm < start[key].kp_v_per_nm:
            start[key] = c.gains
    return {k: margin_kp_bound(plant, g, controller.sample_time_s, s.max_sensitivity_peak)
            for k, g in start.items()}


def _colony_net(load: _Load) -> RBFNet:
    """The colony's start net: best identification of the load's closed-loop excitation."""
    rng, seeds = load.draws()
    du, y = excitation(load.plant, load.controller,
                       load.scenarios.paper_validation(load.s.excitation_s), load.simulator,
                       seeds[0])
    net, _ = search_rbf_start(load.plant, du, y, load.controller.rbf_pid,
                              n_ants=load.s.aco_ants, n_iter=load.s.aco_iterations, rng=rng)
    return net


def _screen(load: _Load, net: RBFNet, lo: int, hi: int) -> np.ndarray:
    """Screening scores of grid points lo..hi-1 with this start net (first objective seed)."""
    _, seeds = load.draws()
    return score_candidates(load.plant, load.candidates(net, lo, hi),
                            load.objective(seeds[1:2]),
                            load.simulator)["score"]


def _finish(load: _Load, nets: Sequence[RBFNet], screened: np.ndarray) -> dict:
    """The finalists of the screen (nets x points) rescored on every objective seed and on
    the sweep, the best one as the load's row, with the baselines' scores beside it."""
    _, seeds = load.draws()
    n_points = screened.shape[1]
    chosen = finalists(screened.ravel(), load.s.screen_keep)
    final = [load.candidates(nets[k // n_points], k % n_points, k % n_points + 1)[0]
             for k in chosen]
    score = load.final_score(final, seeds[1:])
    best = int(np.argmin(score))
    net = nets[chosen[best] // n_points]
    ctrl = final[best]
    ff, cfg = load.ff, load.controller
    base = {"score": load.final_score([cfg.pid_controller(), cfg.pid_controller(ff),
                                       cfg.rbf_pid_controller(nets[-1], ff)], seeds[1:])}
    gains, learning = ctrl.gains, ctrl.learning
    row = {"mass_kg": load.plant.mass_kg, "kp_v_per_nm": gains.kp_v_per_nm,
           "ki_v_per_nm_s": gains.ki_v_per_nm_s, "kd_v_s_per_nm": gains.kd_v_s_per_nm,
           "derivative_filter_s": gains.derivative_filter_s, "eta_p": learning.eta_p,
           "eta_i": learning.eta_i, "eta_d": learning.eta_d, "dead_zone_n": learning.dead_zone_n,
           "kp_max_v_per_nm": learning.kp_max,
           "kd_max_v_s_per_nm": learning.kd_max * cfg.sample_time_s,
           "ff_accel_v_s2_per_m": ff.accel_gain_v_s2_per_m,
           "ff_velocity_v_s_per_m": ff.velocity_gain_v_s_per_m,
           "score_n_s": float(score[best]), "score_pid_n_s": float(base["score"][0]),
           "score_pid_ff_n_s": float(base["score"][1]),
           "score_default_rbf_pid_n_s": float(base["score"][2])}
    for j in range(HIDDEN):
        row |= {f"rbf_centre_{j}_{i}": float(net.centres[j, i]) for i in range(INPUTS)}
        row |= {f"rbf_width_{j}": float(net.widths[j]), f"rbf_weight_{j}": float(net.weights[j])}
    return row


def _screen_tasks(load: _Load, net: RBFNet, which: str) -> list[Task]:
    n = len(load.points)
    parts = range(0, n, load.s.task_candidates)
    return [Task(f"{load.name}: grid part {k + 1}/{len(parts)}, {which} start net", _screen,
                 (load, net, lo, min(n, lo + load.s.task_candidates)))
            for k, lo in enumerate(parts)]


def tune_loads(rig: RigConfig, controller: ControllerConfig, scenarios: ScenarioConfig,
               simulator: SimSettings, s: TuneSettings, *, n_jobs: int | None = None,
               scheduler: str | None = None, progress: Progress | None = None,
               loads_kg: Sequence[float] | None = None) -> GainSchedule:
    """Tune every load and smooth the schedule, in three rounds of parallel tasks: the
    colony per load (beside the screen of the model-based start net), the screen of the
    colony's net, then the finalists per load.

    A task that kills its worker or exceeds ``task_timeout_s`` ends the run with a
    :class:`TaskError` naming it (load and part).
    """
    masses = sorted(loads_kg if loads_kg is not None else s.loads_kg)
    loads = []
    for m, seq in zip(masses, np.random.SeedSequence(s.seed).spawn(len(masses)), strict=True):
        plant = rig.at_mass(m)
        points = stable_points(plant, controller, s.axes(), s.max_sensitivity_peak)
        if not points:
            raise ConfigError(f"[tune] grid: no point keeps the sensitivity peak at "
                              f"{m:g} kg within max_sensitivity_peak = "
                              f"{s.max_sensitivity_peak:g}")
        loads.append(_Load(plant, controller, scenarios, simulator, s, seq, tuple(points),
                           _kp_bounds(plant, controller, s, points)))
    model_nets = [RBFNet.for_plant(d.plant, controller.sample_time_s) for d in loads]
    first = [Task(f"{d.name}: RBF start by the ant colony", _colony_net, (d,)) for d in loads]
    model_screen = [_screen_tasks(d, net, "model-based") for d, net in zip(loads, model_nets,
                                                                             strict=True)]
    if progress is not None:
        progress.add(2 * len(loads) + 2 * sum(map(len, model_screen)))
    with Workers(n_jobs if n_jobs is not None else s.n_jobs, s.task_timeout_s,
                 scheduler=scheduler, progress=progress) as workers:
        out = workers.run(first + [t for ts in model_screen for t in ts])
        colony_nets, model_scores = out[:len(loads)], out[len(loads):]
        colony_scores = workers.run([t for d, net in zip(loads, colony_nets, strict=True)
                                     for t in _screen_tasks(d, net, "colony")])
        cuts = np.cumsum([0] + [len(ts) for ts in model_screen])
        rows = workers.run([
            Task(f"{d.name}: finalists", _finish, (d, (colony_nets[i], model_nets[i]), np.stack([
                np.concatenate(scores[cuts[i]:cuts[i + 1]])
                for scores in (colony_scores, model_scores)])))
            for i, d in enumerate(loads)])
    schedule = GainSchedule.from_rows(rows, UNITS, SMOOTHED, s.smoothness)
    if _worst_sensitivity_peak(rig, controller, schedule) > s.max_sensitivity_peak:
        schedule = GainSchedule.from_rows(rows, UNITS, SMOOTHED, 0.0)
    return schedule


def _worst_sensitivity_peak(rig: RigConfig, controller: ControllerConfig,
                            schedule: GainSchedule) -> float:
    """The largest M_s of the schedule's starting PID at its loads and halfway between."""
    m = schedule.masses_kg
    masses = np.union1d(m, (m[1:] + m[:-1]) / 2)
    fields = [f.name for f in dataclasses.fields(PIDGains)]
    return max(sensitivity_peak(rig.at_mass(float(x)), PIDGains(
        **{k: v for k, v in schedule.at(float(x)).items() if k in fields}),
        controller.sample_time_s) for x in masses)
