"""The tuning stage: per load, the grid laid out on the loop's margins, the RBF start by the
colony, a screen on the nominal plant and the finalists scored over the stress set; then
a schedule over load. Parallel over loads and grid parts (:mod:`tune.parallel`).

Reproducible whatever the number of workers: every load gets its own generator, spawned
from the configured seed (``SeedSequence.spawn``), and its simulation seeds drawn from it.

The finalists' robust score (docs/tune.md): for each case c of the stress set
(``rig.stress``: the nominal plant, delay + 1 period, sensor lags doubled, friction and
damping at the ends of their spread, the ideal loop) and for the plants halfway to the
neighbouring rows (the candidate's own controller standing for the interpolated one),
J_c = J(paper's case) + J(0-3 Hz sweep) (tune.objective, N s; the nominal case over every
objective seed, the others over one seed each, in turn) + 100 N s for each validation
criterion (rig.criteria) a run breaks in the paper's case, the sweep or the step to m g; the
score is
mean_c J_c + max_c J_c. So the finalist that breaks the fewest criteria over the stress set
wins, the robust J deciding among equals. The screen: J(paper's case), nominal plant,
every objective seed.
"""

import contextlib
import dataclasses
import functools
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from lowg.core.fields import param, validate
from lowg.rig import (
    ConfigError,
    Controller,
    ControllerConfig,
    FeedForward,
    PIDGains,
    RBFNet,
    RigConfig,
    RigParams,
    ScenarioConfig,
)
from lowg.rig.controllers import HIDDEN, INPUTS
from lowg.rig.criteria import SCENARIOS, failures, union_failures
from lowg.rig.judge import BANDED, Judge, JudgeSettings, box_corners, frozen
from lowg.rig.margins import LoopModel, MarginLimits
from lowg.rig.sensors import SensorModel
from lowg.rig.simulator import SimSettings
from lowg.rig.stress import StressSettings, halfway_masses, stress_cases

from .export import table_header
from .families import FAMILIES, FAMILY, Family
from .grid import (
    GridPoint,
    box_columns,
    box_ends,
    box_of,
    finalists,
    fixed,
    row_box,
    score_candidates,
    shrunk,
)
from .objective import Objective
from .parallel import Progress, Task, TaskError, Workers
from .rbf_init import excitation, search_rbf_start
from .schedule import GainSchedule
from .table import (
    controller_columns,
    controller_of_row,
    row_units,
    tabled,
)

__all__ = ["TuneError", "TuneSettings", "tune_loads"]


TuneError = TaskError  # the tuning stage's failures: a task named by its load

log = logging.getLogger(__name__)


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
    step_s: float = param(lo=0.5, hi=1e4, unit="s")
    objective_seeds: int = param(lo=1, hi=100)
    smoothness: float = param(lo=0.0, hi=1e6)
    grid_kp_fraction: tuple[float, ...] = param(lo=0.0, lo_open=True, hi=1.0)
    grid_integral_corner_rad_s: tuple[float, ...] = param(lo=0.0, hi=1e5, unit="rad/s")
    grid_derivative_time_s: tuple[float, ...] = param(lo=0.0, hi=0.1, unit="s")
    grid_eta_p: tuple[float, ...] = param(lo=0.0, hi=1e6)
    grid_eta_i: tuple[float, ...] = param(lo=0.0, hi=1e6)
    grid_eta_d: tuple[float, ...] = param(lo=0.0, hi=1e6)
    grid_dead_zone_n: tuple[float, ...] = param(lo=0.0, hi=100.0, unit="N")
    families: tuple[str, ...]  # the controller families searched (tune.families.FAMILIES)
    grid_observer_kp_fraction: tuple[float, ...] = param(lo=0.0, lo_open=True, hi=1.0)
    grid_observer_rate_nm_per_sqrt_s: tuple[float, ...] = param(lo=0.0, lo_open=True,
                                                                hi=1e6, unit="N m/sqrt(s)")
    grid_observer_gain: tuple[float, ...] = param(lo=0.0, lo_open=True, hi=1.0)
    grid_observer_lead: tuple[float, ...] = param(lo=0.0, hi=100.0, unit="periods")
    observer_search: str  # "grid" (the axes' points) or "colony" (the ant colony in their span)
    observer_aco_ants: int = param(lo=2, hi=10**5)
    observer_aco_iterations: int = param(lo=1, hi=10**5)
    screen_keep: int = param(lo=1, hi=10**6)
    screen_first_keep: int = param(lo=1, hi=10**6)
    final_checks: int = param(lo=1, hi=10**4)
    check_realisations: int = param(lo=1, hi=10**4)
    task_candidates: int = param(lo=1, hi=10**6)

    def __post_init__(self) -> None:
        validate(self, "tune")
        for name in ("grid_kp_fraction", "grid_integral_corner_rad_s", "grid_derivative_time_s",
                     "grid_eta_p", "grid_eta_i", "grid_eta_d", "grid_dead_zone_n", "families",
                     "grid_observer_kp_fraction", "grid_observer_rate_nm_per_sqrt_s",
                     "grid_observer_gain", "grid_observer_lead"):
            if not getattr(self, name):
                raise ConfigError(f"[tune] {name} is empty")
        if self.screen_first_keep < self.screen_keep:
            raise ConfigError(f"[tune] screen_first_keep = {self.screen_first_keep} is below "
                              f"screen_keep = {self.screen_keep}: the finalists are chosen "
                              "among the candidates scored on every seed")
        if self.observer_search not in SEARCHES:
            raise ConfigError(f"[tune] observer_search = {self.observer_search!r} is not one of "
                              f"{', '.join(SEARCHES)}")
        unknown = [f for f in self.families if f not in FAMILIES]
        if unknown or len(set(self.families)) != len(self.families):
            raise ConfigError(f"[tune] families = {list(self.families)}: each of "
                              f"{', '.join(FAMILIES)} at most once")

    def axes(self) -> dict[str, tuple[float, ...]]:
        """The grid's axes (tune.grid.grid_points)."""
        return {"kp_fraction": self.grid_kp_fraction,
                "integral_corner_rad_s": self.grid_integral_corner_rad_s,
                "derivative_time_s": self.grid_derivative_time_s,
                "eta_p": self.grid_eta_p, "eta_i": self.grid_eta_i, "eta_d": self.grid_eta_d,
                "dead_zone_n": self.grid_dead_zone_n,
                "observer_kp_fraction": self.grid_observer_kp_fraction,
                "observer_rate_nm_per_sqrt_s": self.grid_observer_rate_nm_per_sqrt_s,
                "observer_gain": self.grid_observer_gain,
                "observer_lead": self.grid_observer_lead}


SEARCHES = ("grid", "colony")  # [tune] observer_search
FAILURE_PENALTY_N_S = 100.0  # per validation criterion a finalist breaks in a case


def units_of(family: str) -> dict[str, str]:
    """The table's schema of a family's row, the load aside."""
    return {k: u for k, u in row_units(family).items() if k != "mass_kg"}


UNITS = units_of(FAMILIES[0])  # the paper's family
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
    limits: MarginLimits
    judge: JudgeSettings
    seq: np.random.SeedSequence
    stress: tuple  # (name, plant) of each case the finalists are scored on
    family: str  # the controller family searched (tune.families.FAMILIES)
    sensors: SensorModel  # the noise the observer family's filters are designed for
    header: dict  # the table's keys but its rows (tune.export.table_header)
    points: tuple[GridPoint, ...] = ()  # the grid (after the first round)

    @property
    def kind(self) -> Family:
        return FAMILY[self.family]

    @property
    def name(self) -> str:
        part = self.kind.part
        return f"load {self.plant.mass_kg:g} kg" + (f", {part}" if part else "")

    def stress_plants(self) -> list[RigParams]:
        """The plants of the load's stress cases (its halfway loads aside)."""
        return [plant for case, plant in self.stress if _is_stress(case)]

    def colony_score(self, points: Sequence[GridPoint]) -> np.ndarray:
        """The first screen's J of fixed points (:func:`_screen`): the paper's case on the
        nominal plant, the first objective seed, N s."""
        _, seeds = self.draws()
        net = RBFNet.for_plant(self.plant, self.controller.sample_time_s)
        return self.case_score(self.plant, [p.controller(self.controller, net, self.ff)
                                            for p in points], seeds[1:2], ("paper",),
                               judged=False)[0]

    def draws(self) -> tuple[np.random.Generator, list[int]]:
        """The load's generator and its simulation seeds: excitation, then objective."""
        rng = np.random.default_rng(self.seq)
        return rng, [int(v) for v in rng.integers(0, 2**31, 1 + self.s.objective_seeds)]

    @property
    def ff(self) -> FeedForward:
        return FeedForward.from_motor(self.plant.motor)

    def screened(self, nets: Sequence[RBFNet]) -> list[tuple[int, int]]:
        """(point, net) of every screened candidate: each point with the first net, the
        adaptive ones with every net (a point that learns nothing ignores its net)."""
        return [(i, k) for k in range(len(nets)) for i, p in enumerate(self.points)
                if k == 0 or p.adaptive]

    def candidates(self, nets: Sequence[RBFNet], which: Sequence[tuple[int, int]]) -> list:
        return [self.points[i].controller(self.controller, nets[k], self.ff) for i, k in which]

    def objectives(self, seeds: Sequence[int], judged: bool, stress: bool = False
                   ) -> dict[str, Objective]:
        """The paper's validation case, the 0-3 Hz sweep and the step to m g by their
        validation names; ``judged``: with the criteria (the nominal ones, or the
        ``stress`` set's), counting what each run breaks."""
        sc, seeds = self.scenarios, tuple(seeds)
        c = self.judge.criteria_of(stress) if judged else None
        return {"paper": Objective(sc.paper_validation(self.s.validation_s), seeds,
                                   judged_as="paper", criteria=c),
                "sweep": Objective(sc.sweep(), seeds, judged_as="sweep", criteria=c),
                "step": Objective(sc.reference_step(self.s.step_s), seeds, from_arrival=True,
                                  judged_as="step", criteria=c)}

    def case_score(self, plant: RigParams, controllers: Sequence[Controller],
                   seeds: Sequence[int], scenarios: Sequence[str] = SCENARIOS, *,
                   judged: bool = True, stress: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Per controller on one plant: J of the paper's case and the sweep (N s) among
        ``scenarios``, and, ``judged``, how many criteria its runs break in them (the step
        to m g counts only so)."""
        j, broken = np.zeros(len(controllers)), np.zeros(len(controllers))
        objectives = self.objectives(seeds, judged, stress)
        for name in scenarios:
            r = score_candidates(plant, controllers, objectives[name], self.simulator)
            j += r["score"] if name != "step" else 0.0
            broken += r["failures"]
        return j, broken

    def robust_score(self, controllers: Sequence[Controller], seeds: Sequence[int]
                     ) -> dict[str, np.ndarray]:
        """Per controller: the score mean_c J_c + max_c J_c over the stress set (J_c with
        FAILURE_PENALTY_N_S per broken criterion), the nominal J, the worst J and the
        criteria broken over the set. The nominal case runs on every seed, the others on
        one each, in turn (the ripple's extremes, which set the peaks, differ by seed)."""
        j, broken = (np.array(x) for x in zip(*(
            self.case_score(plant, controllers,
                            seeds if name == "nominal" else seeds[k % len(seeds):][:1],
                            stress=_is_stress(name))
            for k, (name, plant) in enumerate(self.stress)), strict=True))
        penalised = j + FAILURE_PENALTY_N_S * broken
        return {"score": penalised.mean(axis=0) + penalised.max(axis=0), "nominal": j[0],
                "worst": j.max(axis=0), "broken": broken.sum(axis=0)}


def _is_halfway(case: str) -> bool:
    """Whether a case of the load's set is a load halfway to a neighbouring row (named
    "load <kg> kg"), where the candidate stands for the interpolated controller."""
    return case.startswith("load ")


def _is_stress(case: str) -> bool:
    """Whether a case of the load's set is the stress set's (judged with its wider band):
    not the nominal plant, nor a halfway load (nominal criteria)."""
    return case != "nominal" and not _is_halfway(case)


def _prepare(load: _Load) -> tuple[GridPoint, ...]:
    """The load's grid of its family on its nominal loop's margins (the observer family's
    may be empty: no observer of the axes keeps the margins)."""
    return tuple(load.kind.grid(LoopModel(load.plant, load.controller.sample_time_s), load))


def _colony_net(load: _Load) -> RBFNet:
    """The colony's start net: best identification of the load's closed-loop excitation."""
    rng, seeds = load.draws()
    du, y = excitation(load.plant, load.controller,
                       load.scenarios.paper_validation(load.s.excitation_s), load.simulator,
                       seeds[0])
    net, _ = search_rbf_start(load.plant, du, y, load.controller.rbf_pid,
                              n_ants=load.s.aco_ants, n_iter=load.s.aco_iterations, rng=rng)
    return net


def _screen(load: _Load, nets: Sequence[RBFNet], which: Sequence[tuple[int, int]],
            first: bool) -> np.ndarray:
    """Screening scores of some (point, net) candidates on the nominal plant in the paper's
    case: on the first objective seed (``first``), or the mean over the others."""
    _, seeds = load.draws()
    return load.case_score(load.plant, load.candidates(nets, which),
                           seeds[1:2] if first else seeds[2:], ("paper",), judged=False)[0]


def _screen_scores(run: Callable[[list[Task]], list], loads: Sequence[_Load],
                   nets: Sequence[Sequence[RBFNet]],
                   progress: Progress | None) -> list[np.ndarray]:
    """Each load's screen (:meth:`_Load.screened`), scored over every objective seed (one
    seed ranked PIDs of nearly equal merit by the noise: docs/tune.md): every candidate on
    the first seed, the best ``screen_first_keep`` of them on the others too, their mean
    over all the seeds; the rest keep +inf (out)."""
    which = [d.screened(n) for d, n in zip(loads, nets, strict=True)]
    firsts = _scored(run, loads, nets, which, True, progress)
    k = loads[0].s.objective_seeds  # one [tune] for all (a family with no points is gone)
    if k == 1:
        return firsts
    best = [finalists(f, d.s.screen_first_keep) for d, f in zip(loads, firsts, strict=True)]
    rest = _scored(run, loads, nets, [[w[i] for i in b] for w, b in zip(which, best,
                                                                           strict=True)],
                   False, progress)
    out = []
    for f, b, r in zip(firsts, best, rest, strict=True):
        mean = np.full_like(f, np.inf)
        mean[b] = (f[b] + (k - 1) * r) / k
        out.append(mean)
    return out


def _scored(run: Callable[[list[Task]], list], loads: Sequence[_Load],
            nets: Sequence[Sequence[RBFNet]],
            which: Sequence[Sequence[tuple[int, int]]], first: bool,
            progress: Progress | None) -> list[np.ndarray]:
    """:func:`_screen` of each load's ``which``, in tasks of ``task_candidates``."""
    tasks = []
    for d, n, w in zip(loads, nets, which, strict=True):
        parts = range(0, len(w), d.s.task_candidates)
        tasks.append([Task(f"{d.name}: grid part {k + 1}/{len(parts)}"
                           + ("" if first else ", the other seeds"), _screen,
                           (d, n, w[lo:lo + d.s.task_candidates], first))
                      for k, lo in enumerate(parts)])
    if progress is not None:
        progress.add(sum(map(len, tasks)))
    scores = run([t for ts in tasks for t in ts])
    cuts = np.cumsum([0] + [len(ts) for ts in tasks])
    return [np.concatenate(scores[cuts[i]:cuts[i + 1]]) for i in range(len(loads))]


@dataclass(frozen=True)
class _Verdict:
    """A candidate row as the validation's judge finds it (rig.judge): what its own
    controller breaks over the load's cases (nominal, stress, halfway loads), what it breaks
    with its learned gains pinned at a corner of its box, the judged cases where learning
    makes it worse than its frozen self (the frozen figure below the learning one's
    interval), and the band it holds on the nominal plant over its limit (inf: diverged, or
    a check stopped before it)."""

    failures: tuple[str, ...]
    corner_failures: tuple[str, ...]
    worse_than_frozen: tuple[str, ...]
    nominal_band: float = np.inf

    @property
    def passed(self) -> bool:
        return not (self.failures or self.corner_failures or self.worse_than_frozen)


def _verdict(load: _Load, tuned: Controller, *, stop: bool = True,
             judge: Judge | None = None) -> _Verdict:
    """How the validation will judge ``tuned`` (:func:`_tabled`) as this load's row (its
    own controller standing for the interpolated one at the halfway loads); ``stop``: at
    the first case that fails; ``judge``: the judge whose memo keeps the figures (a new
    one)."""
    judge = judge or Judge(load.judge, load.simulator)
    corners = box_corners(tuned, box_of(tuned.learning, load.controller.sample_time_s))
    ctrls = [tuned, frozen(tuned), *corners.values()] if corners else [tuned]
    fails, at_corners, worse, peaks = [], [], [], []
    limit = load.judge.criteria.peak_limit_n(load.plant.mass_kg, load.plant.weight_n)
    for case, plant in load.stress:
        stress, own = _is_stress(case), not _is_halfway(case)
        crit = load.judge.criteria_of(stress)
        scenarios, before = [], len(fails)
        for name in SCENARIOS:
            ms = judge.figures(plant, ctrls if own else [tuned], name, stress=stress)
            scenarios.append(ms[0])
            where = f"{case}, {name}"

            def broken(m, name=name, plant=plant, crit=crit):
                return failures(m, name, plant.mass_kg, plant.weight_n, crit)

            fails += [f"{where}: {f}" for f in broken(ms[0])]
            if case == "nominal" and name in BANDED:  # Judge.band_n's figures
                peaks.append(ms[0]["peak_error_n"])
            if len(ms) > 1:
                lo = ms[0]["ci95"]["peak_error_n"][0] if ms[0].get("ci95") else None
                if name != "step" and ms[1]["peak_error_n"] is not None and (
                        ms[0]["peak_error_n"] is None
                        or (lo is not None and lo > ms[1]["peak_error_n"])):
                    worse.append(where)
                at_corners += [f"{where}, {label}: {f}" for label, m in zip(
                    corners, ms[2:], strict=True) for f in broken(m)]
            if stop and (fails or at_corners or worse):
                return _Verdict(tuple(fails), tuple(at_corners), tuple(worse))
        if not stress and len(fails) == before:  # the scenarios together, each passing alone
            fails += [f"{case}: {f}" for f in union_failures(scenarios, load.judge.quantile)]
            if stop and fails:
                return _Verdict(tuple(fails), tuple(at_corners), tuple(worse))
    band = np.inf if None in peaks or len(peaks) < len(BANDED) else max(peaks) / limit
    return _Verdict(tuple(fails), tuple(at_corners), tuple(worse), band)


SHRINK = (0.5, 0.25)  # the box's fractions tried when a corner of it breaks a criterion


def _checked(load: _Load, point: GridPoint, net: RBFNet, judge: Judge | None = None
             ) -> tuple[GridPoint, _Verdict]:
    """``point`` as the validation judges it, made to pass where its learning is what
    fails: a box whose corner breaks a criterion shrunk toward the start, then the fixed
    PID it starts from. The first variant that passes and its verdict, or the point and
    its (first failing) verdict."""
    ts = load.controller.sample_time_s
    v = _verdict(load, _tabled_point(load, point, net), judge=judge)
    if v.passed or not point.adaptive:
        return point, v
    variants = [shrunk(point, f, ts) for f in SHRINK] if not (
        v.failures or v.worse_than_frozen) else []
    for variant in [*variants, fixed(point, ts)]:
        w = _verdict(load, _tabled_point(load, variant, net), judge=judge)
        if w.passed:
            return variant, w
    return point, v


@dataclass(frozen=True)
class _Finalists:
    """A load's finalists after the stress set: the candidates (point, net) by robust
    score, best first (every one the screen kept), and their robust scores."""

    which: tuple[tuple[int, int], ...]
    robust: dict

    def row(self, load: _Load, nets: Sequence[RBFNet], k: int,
            point: GridPoint | None = None) -> dict:
        """The table row of finalist ``k`` (its grid point, or ``point`` made of it)."""
        i, n = self.which[k]
        _, seeds = load.draws()
        return _row(load, point or load.points[i], nets[n], nets[0], self.robust, k, seeds)


def _finish(load: _Load, nets: Sequence[RBFNet], screened: np.ndarray
            ) -> tuple[dict, _Finalists]:
    """The finalists of the screen rescored over the stress set; the best one as the
    load's row (judged after the schedule's smoothing, :func:`_judged`), with its margins
    and the baselines' nominal scores beside it."""
    _, seeds = load.draws()
    which = load.screened(nets)
    chosen = [which[k] for k in finalists(screened, load.s.screen_keep)]
    robust = load.robust_score(load.candidates(nets, chosen), seeds[1:])
    order = np.argsort(robust["score"], kind="stable")
    kept = _Finalists(tuple(chosen[k] for k in order),
                      {key: v[order] for key, v in robust.items()})
    return kept.row(load, nets, 0), kept


def _judged(load: _Load, nets: Sequence[RBFNet], row: Mapping[str, float],
            kept: _Finalists) -> tuple[dict, bool, float, dict[str, dict]]:
    """The load's row as the validation will judge it, whether the judge passes it, its
    nominal band over the limit and the judge's memo (:meth:`Judge.figures`): ``row`` (the
    best finalist, as the schedule smoothed it) if the judge passes it; else the
    first ``final_checks`` finalists, best score first, each as it is, with its box shrunk
    or fixed (:func:`_checked`), the first that passes; else the one of them whose nominal
    band comes nearest to the limit (what the validation's "what the rig can reach" then
    reports)."""
    judge = Judge(load.judge, load.simulator)
    v = _verdict(load, _tabled(load, row), judge=judge)
    if v.passed:
        return dict(row), True, v.nominal_band, judge.memo
    first = kept.which[:load.s.final_checks]
    for k in range(len(first)):
        result = _finalist_judged(load, nets, kept, k, judge)
        if result[1]:
            return result
    bands = [_nominal_band(load, load.points[i], nets[n]) for i, n in first]
    best = int(np.argmin(bands))
    return kept.row(load, nets, best), False, bands[best], judge.memo


def _finalist_judged(load: _Load, nets: Sequence[RBFNet], kept: _Finalists, k: int,
                     judge: Judge | None = None) -> tuple[dict, bool, float, dict[str, dict]]:
    """Finalist ``k`` as :func:`_judged` judges each: its row (box shrunk or fixed where
    that passes), whether the judge passes it, its nominal band over the limit (inf where
    its check stopped) and the memo of ``judge`` (a new one)."""
    judge = judge or Judge(load.judge, load.simulator)
    i, n = kept.which[k]
    point, v = _checked(load, load.points[i], nets[n], judge)
    return kept.row(load, nets, k, point), v.passed, v.nominal_band, judge.memo


def _nearest_family(loads: Sequence[_Load], judged: Sequence[tuple[dict, bool, float, dict]],
                    families: Sequence[str]) -> str | None:
    """None where a family's rows pass at every load; else the family nearest to that
    (:func:`_standing`)."""
    failing, _, index = min(_standing(loads, judged, f, families)
                            for f in {d.family for d in loads})
    return None if failing == 0 else families[index]


def _standing(loads: Sequence[_Load], judged: Sequence[tuple[dict, bool, float, dict]],
              family: str, families: Sequence[str]) -> tuple[int, float, int]:
    """How near ``family``'s judged rows come to passing: the loads where they fail, their
    worst nominal band over its limit, and the family's place in ``families``."""
    mine = [j for d, j in zip(loads, judged, strict=True) if d.family == family]
    return (sum(not ok for _, ok, _, _ in mine), max(b for _, _, b, _ in mine),
            families.index(family))


def _walked(run: Callable[[list[Task]], list], loads: Sequence[_Load],
            nets: Sequence[Sequence[RBFNet]], kept: Sequence[_Finalists],
            judged: list[tuple[dict, bool, float, dict]], progress: Progress | None) -> list:
    """When no family's rows pass at every load, the family nearest to passing
    (:func:`_nearest_family`) has the rest of its finalists judged at the loads where it
    fails, one task each; at each such load the best-scored one that passes becomes the
    row. ``judged`` with those rows in place."""
    family = _nearest_family(loads, judged, loads[0].s.families)
    if family is None:
        return judged
    where = [(i, k) for i, d in enumerate(loads) if d.family == family and not judged[i][1]
             for k in range(d.s.final_checks, len(kept[i].which))]
    if progress is not None:
        progress.add(len(where))
    got = run([Task(f"{loads[i].name}: finalist {k + 1} judged", _finalist_judged,
                    (loads[i], nets[i], kept[i], k)) for i, k in where])
    out = list(judged)
    for (i, _), result in zip(where, got, strict=True):
        if result[1] and not out[i][1]:  # the first passing one in score order
            out[i] = result
    return out


def _nominal_band(load: _Load, point: GridPoint, net: RBFNet) -> float:
    """The band ``point`` holds on the nominal plant (:meth:`Judge.band_n`) over its
    limit (inf: diverged): how near the limit it comes."""
    plant = load.plant
    band = Judge(load.judge, load.simulator).band_n(
        plant, _tabled_point(load, point, net))
    limit = load.judge.criteria.peak_limit_n(plant.mass_kg, plant.weight_n)
    return np.inf if band is None else band / limit


def _tabled(load: _Load, row: Mapping[str, float]) -> Controller:
    """The controller of ``row`` as the table will hold it (each value as the table writes
    it, :func:`tune.table.tabled`, read back by :func:`tune.table.controller_of_row`): what
    the validation of the table runs, to the bit."""
    columns = controller_columns(load.header["controller"]["family"])
    return controller_of_row(load.header, {k: tabled(row[k]) for k in columns})


def _tabled_point(load: _Load, point: GridPoint, net: RBFNet) -> Controller:
    """The controller of ``point`` with ``net`` as the table would hold its row."""
    return _tabled(load, _controller_columns(load, point, net))


def _controller_columns(load: _Load, point: GridPoint, net: RBFNet) -> dict[str, float]:
    """The controller's columns of the row of ``point`` with ``net`` (its gains, learning
    and box, feed-forward, net and observer)."""
    gains, learning, ff = point.gains, point.learning, load.ff
    row = {"mass_kg": load.plant.mass_kg, "kp_v_per_nm": gains.kp_v_per_nm,
           "ki_v_per_nm_s": gains.ki_v_per_nm_s, "kd_v_s_per_nm": gains.kd_v_s_per_nm,
           "derivative_filter_s": gains.derivative_filter_s, "eta_p": learning.eta_p,
           "eta_i": learning.eta_i, "eta_d": learning.eta_d, "dead_zone_n": learning.dead_zone_n,
           **box_ends(learning, load.controller.sample_time_s),
           "ff_accel_v_s2_per_m": ff.accel_gain_v_s2_per_m,
           "ff_velocity_v_s_per_m": ff.velocity_gain_v_s_per_m}
    for j in range(HIDDEN):
        row |= {f"rbf_centre_{j}_{i}": float(net.centres[j, i]) for i in range(INPUTS)}
        row |= {f"rbf_width_{j}": float(net.widths[j]), f"rbf_weight_{j}": float(net.weights[j])}
    return row | (load.kind.row_of_part(point.observer) if point.observer is not None else {})


def _row(load: _Load, point: GridPoint, net: RBFNet, model_net: RBFNet, robust: dict,
         best: int, seeds: Sequence[int]) -> dict:
    """The table row of ``point`` with ``net``: its controller's columns, its margins,
    scores and the baselines' nominal scores."""
    ff, cfg = load.ff, load.controller
    base, _ = load.case_score(load.plant, [cfg.pid_controller(), cfg.pid_controller(ff),
                                           cfg.rbf_pid_controller(model_net, ff)], seeds[1:],
                              ("paper", "sweep"), judged=False)
    return {**_controller_columns(load, point, net),
            **box_columns(LoopModel(load.plant, cfg.sample_time_s), point.gains,
                          point.learning, point.observer),
            "score_n_s": float(robust["score"][best]),
            "score_nominal_n_s": float(robust["nominal"][best]),
            "score_worst_case_n_s": float(robust["worst"][best]),
            "criteria_broken": float(robust["broken"][best]),
            "score_pid_n_s": float(base[0]), "score_pid_ff_n_s": float(base[1]),
            "score_default_rbf_pid_n_s": float(base[2])}


def tune_loads(rig: RigConfig, controller: ControllerConfig, scenarios: ScenarioConfig,
               simulator: SimSettings, s: TuneSettings, limits: MarginLimits,
               stress: StressSettings, judge: JudgeSettings, *, sensors: SensorModel,
               relative_ci: Mapping[str, float] | None = None,
               workers: Workers | None = None, progress: Progress | None = None,
               loads_kg: Sequence[float] | None = None,
               memo: dict[str, dict] | None = None) -> GainSchedule:
    """Tune every load for each controller family of ``s.families`` and keep the family
    whose table the judge passes (:func:`_best_family`), in rounds of parallel tasks: the
    grid on the margins per load and family and the colony per load (the paper's family:
    the observer family's rows learn nothing, so its start net does not matter), the
    screen, the finalists over the stress set, the rows judged as the validation judges
    (the paper's family's smoothed over load first). ``relative_ci``: the identified
    intervals' relative half widths (friction, damping), widening the stress set's spreads;
    ``sensors``: the noise the observers are designed for; ``workers``: where the tasks
    run (default ``[tune] n_jobs`` processes here; a fleet's rigs share theirs); ``memo``:
    given, it gets the judge's figures of the kept family's rows (:meth:`Judge.figures`),
    which the validation of the same table then finds there instead of simulating them.

    A task that kills its worker or exceeds ``task_timeout_s`` ends the run with a
    :class:`TaskError` naming it (load and part).
    """
    masses = sorted(loads_kg if loads_kg is not None else s.loads_kg)
    judge = dataclasses.replace(judge, realisations=s.check_realisations)
    seqs = np.random.SeedSequence(s.seed).spawn(len(masses))

    def cases_of(i: int, family: str) -> tuple:
        plant = rig.at_mass(masses[i])
        return (*((c.name, c.plant) for c in stress_cases(
            plant, stress, relative_ci, model_error=FAMILY[family].model_based)),
                *((f"load {h:g} kg", rig.at_mass(h)) for h in halfway_masses(masses, i)))

    loads = [_Load(rig.at_mass(m), controller, scenarios, simulator, s, limits, judge, seqs[i],
                   cases_of(i, family), family, sensors, table_header(rig, controller, family))
             for family in s.families for i, m in enumerate(masses)]
    model_nets = {d.plant.mass_kg: RBFNet.for_plant(d.plant, controller.sample_time_s)
                  for d in loads}
    colony = [d for d in loads if d.kind.learns]
    if progress is not None:
        progress.add(3 * len(loads) + len(colony))
    with contextlib.ExitStack() as stack:
        if workers is None:
            workers = stack.enter_context(Workers(s.n_jobs))
        run = functools.partial(workers.run, timeout_s=s.task_timeout_s, progress=progress)
        out = run([Task(f"{d.name}: grid on the margins", _prepare, (d,)) for d in loads]
                          + [Task(f"{d.name}: RBF start by the ant colony", _colony_net, (d,))
                             for d in colony])
        colony_nets = {d.plant.mass_kg: net for d, net in zip(colony, out[len(loads):],
                                                              strict=True)}
        loads = [dataclasses.replace(d, points=p) for d, p in zip(loads, out[:len(loads)],
                                                                  strict=True)]
        empty = {d.family for d in loads if not d.points}  # no point keeps the margins
        if empty == set(s.families):
            raise ConfigError(f"[tune] no point of the grid of {', '.join(sorted(empty))} "
                              "keeps the [margins] limits at some load")
        loads = [d for d in loads if d.family not in empty]
        nets = [(model_nets[d.plant.mass_kg],) if not d.kind.learns
                else (model_nets[d.plant.mass_kg], colony_nets[d.plant.mass_kg]) for d in loads]
        scores = _screen_scores(run, loads, nets, progress)
        rows, kept = zip(*run([
            Task(f"{d.name}: finalists over the stress set", _finish, (d, nets[i], scores[i]))
            for i, d in enumerate(loads)]), strict=True)
        rows = list(rows)
        paper = [i for i, d in enumerate(loads) if d.kind.learns]
        if paper:  # the paper's family's schedule (the one that learns) smoothed over load
            smoothed = GainSchedule.from_rows([rows[i] for i in paper], UNITS, SMOOTHED,
                                              s.smoothness)
            if _schedule_keeps_margins(rig, controller, limits, smoothed):
                for i in paper:
                    rows[i] = _reboxed(rig, controller, limits, smoothed, loads[i].plant.mass_kg)
        # Each row as the validation will judge it (the smoothing moved them).
        judged = run([Task(f"{d.name}: the row judged as the validation judges",
                                   _judged, (d, nets[i], rows[i], kept[i]))
                              for i, d in enumerate(loads)])
        judged = _walked(run, loads, nets, kept, judged, progress)
    for f in dict.fromkeys(d.family for d in loads):  # lowg -v: why the family won
        log.info("%s: %s", f, ", ".join(
            f"{d.plant.mass_kg:g} kg {'passes' if ok else 'fails'} ({band:.3f} of its limit)"
            for d, (_, ok, band, _) in zip(loads, judged, strict=True) if d.family == f))
    family = _best_family(loads, judged, s.families)
    mine = [j for d, j in zip(loads, judged, strict=True) if d.family == family]
    if memo is not None:
        for *_, figures in mine:
            memo.update(figures)
    return GainSchedule.from_rows([row for row, *_ in mine], units_of(family), {}, 0.0)


def _best_family(loads: Sequence[_Load], judged: Sequence[tuple[dict, bool, float, dict]],
                 families: Sequence[str]) -> str:
    """The family whose rows the judge passes at every load, the one whose worst nominal
    band over its limit is the narrowest among those (or among all when none passes),
    the first of ``families`` on a tie."""
    def key(family: str) -> tuple[bool, float, int]:
        failing, band, index = _standing(loads, judged, family, families)
        return failing > 0, band, index

    return min({d.family for d in loads}, key=key)


def _start_gains(row: Mapping[str, float]) -> PIDGains:
    return PIDGains(**{f.name: row[f.name] for f in dataclasses.fields(PIDGains)})


def _schedule_keeps_margins(rig: RigConfig, controller: ControllerConfig,
                            limits: MarginLimits, schedule: GainSchedule) -> bool:
    """Whether the schedule's starting PID keeps the margin limits at its loads and halfway
    between them."""
    m = schedule.masses_kg
    return all(LoopModel(rig.at_mass(float(x)), controller.sample_time_s).margins(
        _start_gains(schedule.at(float(x)))).meets(limits)
        for x in np.union1d(m, (m[1:] + m[:-1]) / 2))


def _reboxed(rig: RigConfig, controller: ControllerConfig, limits: MarginLimits,
             schedule: GainSchedule, mass_kg: float) -> dict:
    """A smoothed row with its learned gains' box and margins derived again around its
    (moved) starting PID."""
    row = {"mass_kg": float(mass_kg), **schedule.at(float(mass_kg))}
    learning = dataclasses.replace(controller.rbf_pid, eta_p=row["eta_p"], eta_i=row["eta_i"],
                                   eta_d=row["eta_d"])
    model = LoopModel(rig.at_mass(float(mass_kg)), controller.sample_time_s)
    return row | row_box(model, _start_gains(row), learning, limits)
