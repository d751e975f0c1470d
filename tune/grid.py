"""The grid over the RBF-PID's starting gains, learning rates and dead zone, laid out on
the stability margins of the loop as configured (:mod:`rig.margins`).

Starting PIDs are placed relative to the margin boundary, so that the grid fits any rig:
for each integral corner w_i = k_i/k_p (rad/s) and derivative time tau_d = k_d/k_p (s) of
the axes, k_p,lim is the largest k_p whose loop keeps every margin limit; the grid's k_p
are fractions of it (``kp_fraction``). Every starting PID the grid holds keeps the margins
by construction; none outside them is simulated.

Each learned gain is confined to a box in which the margins hold (:func:`learned_bounds`):
per gain, the widest range around its start that keeps the limits with the other gains at
their start, then shrunk toward the start until every corner of the box keeps them too.

Learning rates may be 0: a candidate that learns nothing is the PID it starts from (its
start net and dead zone then change nothing, so it is one point, not one per net and
dead zone), and it competes on the same footing.

The observer family's points (:func:`observer_points`): fixed PIDs at fractions of the same
k_p,lim with a disturbance observer (rig.observer) designed on the load's model for each
noise intensity, its compensation's gain and lead from the axes; only those whose loop,
compensation included, keeps every margin limit.
"""

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from lowg.core.errors import ConfigError
from lowg.rig import Controller, ControllerConfig, FeedForward, LearningSettings, PIDGains, RBFNet
from lowg.rig.margins import LoopModel, MarginLimits
from lowg.rig.observer import ObserverMatrices, ObserverSettings, design
from lowg.rig.params import RigParams
from lowg.rig.sensors import SensorModel
from lowg.rig.simulator import SimSettings

from .aco import aco_minimize
from .objective import Objective

__all__ = ["GridPoint", "box_columns", "box_ends", "box_of", "finalists", "fixed", "grid_points",
           "learned_bounds", "learned_ranges", "margin_limited_kp", "observer_colony_points",
           "observer_points",
           "row_box", "score_candidates", "shrunk", "with_box", "worst_margins"]

LEARNED = ("kp", "ki", "kd")  # the gains, in the order of the rates eta_p, eta_i, eta_d
_SEARCH_STEPS = 14  # bisection steps: 1/16000 of the searched range


@dataclass(frozen=True)
class GridPoint:
    """A starting PID with its learning settings (rates, dead zone, the box of the learned
    gains, in the kernel's incremental units) and whether the start net matters; with a
    disturbance observer's compensation in the observer family."""

    gains: PIDGains
    learning: LearningSettings
    observer: ObserverMatrices | None = None

    @property
    def adaptive(self) -> bool:
        ls = self.learning
        return ls.eta_p > 0 or ls.eta_i > 0 or ls.eta_d > 0

    def controller(self, config: ControllerConfig, net: RBFNet,
                   ff: FeedForward | None) -> Controller:
        tuned = dataclasses.replace(config, pid=self.gains).rbf_pid_controller(
            net, ff, self.learning)
        return dataclasses.replace(tuned, observer=self.observer)


def _pid(kp: float, corner_rad_s: float, derivative_time_s: float, filter_s: float) -> PIDGains:
    return PIDGains(kp, corner_rad_s * kp, derivative_time_s * kp, filter_s)


def _meets(model: LoopModel, gains: Sequence[PIDGains], limits: MarginLimits) -> np.ndarray:
    return np.array([m.meets(limits) for m in model.margins_of(gains)])


def margin_limited_kp(model: LoopModel, corners_rad_s: Sequence[float],
                      derivative_times_s: Sequence[float], limits: MarginLimits,
                      filter_s: float = 0.0, hi: float = 1e3) -> np.ndarray:
    """k_p,lim, V/(N m), of each (corner, derivative time) pair: the largest k_p that keeps
    the margin limits (bisection from 1e-3 up to ``hi``); NaN where not even 1e-3 does."""
    wi, td = np.asarray(corners_rad_s, float), np.asarray(derivative_times_s, float)
    lo, up = np.full(len(wi), 1e-3), np.full(len(wi), hi)

    def ok(kp):
        return _meets(model, [_pid(k, w, t, filter_s) for k, w, t in zip(kp, wi, td,
                                                                           strict=True)],
                      limits)

    feasible = ok(lo)
    for _ in range(2 * _SEARCH_STEPS):  # geometric: k_p spans decades
        mid = np.sqrt(lo * up)
        good = ok(mid)
        lo, up = np.where(good, mid, lo), np.where(good, up, mid)
    return np.where(feasible, lo, np.nan)


def _with(gains: PIDGains, values: Mapping[str, float]) -> PIDGains:
    names = {"kp": "kp_v_per_nm", "ki": "ki_v_per_nm_s", "kd": "kd_v_s_per_nm"}
    return dataclasses.replace(gains, **{names[k]: v for k, v in values.items()})


def _start(gains: PIDGains) -> dict[str, float]:
    return {"kp": gains.kp_v_per_nm, "ki": gains.ki_v_per_nm_s, "kd": gains.kd_v_s_per_nm}


def learned_ranges(model: LoopModel, starts: Sequence[PIDGains], limits: MarginLimits,
                   cap: float) -> np.ndarray:
    """(start, gain, end) -> the widest range of each gain around its start, from 0 to
    ``cap`` times the start (a gain starting at 0: up to the derivative time 1 ms times
    k_p), that keeps the limits with the other gains at their start; continuous units.
    Every start's six bisections (gain, end) advance together, one batch of margins a
    step."""
    start = np.array([[_start(x)[name] for name in LEARNED] for x in starts])  # (start, gain)
    kp = np.array([x.kp_v_per_nm for x in starts])[:, None]
    far = np.stack([np.zeros_like(start), np.where(start > 0, cap * start, 1e-3 * kp)],
                   axis=-1)  # (start, gain, end)
    near, out_ = np.repeat(start[:, :, None], 2, axis=-1), far.copy()

    def ok(values: np.ndarray) -> np.ndarray:
        return _meets(model, [_with(x, {name: v}) for x, row in zip(starts, values, strict=True)
                              for name, ends in zip(LEARNED, row, strict=True) for v in ends],
                      limits).reshape(values.shape)

    reach = ok(far)
    for _ in range(_SEARCH_STEPS):
        mid = 0.5 * (near + out_)
        good = ok(mid)
        near, out_ = np.where(good, mid, near), np.where(good, out_, mid)
    return np.where(reach, far, near)


def learned_bounds(model: LoopModel, gains: PIDGains, learned: Sequence[bool],
                   ranges: np.ndarray, limits: MarginLimits) -> dict[str, tuple[float, float]]:
    """The box (lo, hi) of each gain, continuous units, in which the loop keeps the margin
    limits: the learned gains' ``ranges`` (:func:`learned_ranges`, each with the others at
    their start) shrunk toward the start until every corner of the box keeps the limits too.
    Gains that do not learn: (start, start). ``gains`` must keep the limits."""
    return learned_boxes(model, [(gains, learned, ranges)], limits)[0]


def learned_boxes(model: LoopModel, items: Sequence[tuple[PIDGains, Sequence[bool], np.ndarray]],
                  limits: MarginLimits) -> list[dict[str, tuple[float, float]]]:
    """:func:`learned_bounds` of each (gains, learned, ranges) of ``items``, their
    bisections advancing together (one batch of margins a step)."""
    starts = [_start(g) for g, _, _ in items]
    names = [[n for n, on in zip(LEARNED, learned, strict=True) if on] for _, learned, _ in items]
    lo_hi = [{n: tuple(ranges[LEARNED.index(n)]) for n in ns}
             for (_, _, ranges), ns in zip(items, names, strict=True)]

    def corners(k: int, t: float) -> list[PIDGains]:
        gains, start, ns, box = items[k][0], starts[k], names[k], lo_hi[k]
        return [_with(gains, {n: start[n] + t * (box[n][side] - start[n])
                              for n, side in zip(ns, sides, strict=True)})
                for sides in itertools.product((0, 1), repeat=len(ns))]

    def meet(ks: Sequence[int], ts: Sequence[float]) -> list[bool]:
        """Whether every corner of item k's box at t keeps the limits, for each (k, t)."""
        each = [corners(k, t) for k, t in zip(ks, ts, strict=True)]
        good = iter(_meets(model, [g for c in each for g in c], limits))
        return [all([next(good) for _ in c]) for c in each]

    t = np.ones(len(items))
    several = [k for k, ns in enumerate(names) if len(ns) > 1]
    shrink = [k for k, fits in zip(several, meet(several, [1.0] * len(several)), strict=True)
              if not fits]
    near, out = np.zeros(len(shrink)), np.ones(len(shrink))
    for _ in range(_SEARCH_STEPS if shrink else 0):
        mid = 0.5 * (near + out)
        good = np.array(meet(shrink, mid))
        near, out = np.where(good, mid, near), np.where(good, out, mid)
    t[shrink] = near
    return [{n: (start[n] + tk * (box[n][0] - start[n]), start[n] + tk * (box[n][1] - start[n]))
             if n in ns else (start[n], start[n]) for n in LEARNED}
            for start, ns, box, tk in zip(starts, names, lo_hi, t.tolist(), strict=True)]


def worst_margins(model: LoopModel, gains: PIDGains, learning: LearningSettings,
                  sample_time_s: float, observer: ObserverMatrices | None = None):
    """The smallest margins over the corners of the learned gains' box (the start's own
    where nothing learns), with ``observer``'s compensation if given: gain, phase, delay
    margin and the largest M_s."""
    box = box_of(learning, sample_time_s)
    points = [_with(gains, dict(zip(LEARNED, values, strict=True)))
              for values in itertools.product(*(sorted(set(box[n])) for n in LEARNED))]
    ms = model.margins_of(points, observer)
    return {"gain_margin": min(m.gain_margin for m in ms),
            "phase_margin_deg": min(m.phase_margin_deg for m in ms),
            "delay_margin_periods": min(m.delay_margin_periods for m in ms),
            "sensitivity_peak": max(m.sensitivity_peak for m in ms),
            "stable": all(m.stable for m in ms)}


MARGIN_KEYS = ("gain_margin", "phase_margin_deg", "delay_margin_periods", "sensitivity_peak")


def row_box(model: LoopModel, gains: PIDGains, learning: LearningSettings,
            limits: MarginLimits) -> dict[str, float]:
    """The columns of a table row that follow from its starting PID and which gains learn:
    the learned gains' box (continuous units) on this loop's margins, the start's margins
    and the worst over the box."""
    learned = [rate > 0 for rate in (learning.eta_p, learning.eta_i, learning.eta_d)]
    ranges = learned_ranges(model, [gains], limits, cap=4.0)[0]
    box = learned_bounds(model, gains, learned, ranges, limits)
    return box_columns(model, gains, with_box(learning, box, model.sample_time_s))


def box_columns(model: LoopModel, gains: PIDGains, learning: LearningSettings,
                observer: ObserverMatrices | None = None) -> dict[str, float]:
    """The columns of a table row for the box ``learning`` holds (continuous units), the
    start's margins and the worst over the box (``observer``'s compensation in the loop)."""
    start = model.margins(gains, observer)
    worst = worst_margins(model, gains, learning, model.sample_time_s, observer)
    return {**box_ends(learning, model.sample_time_s),
            **{k: float(getattr(start, k)) for k in MARGIN_KEYS},
            **{f"worst_{k}": float(worst[k]) for k in MARGIN_KEYS}}


def box_ends(learning: LearningSettings, sample_time_s: float) -> dict[str, float]:
    """The columns of a table row for the box ``learning`` holds: each learned gain's
    least and greatest value, continuous units."""
    box = box_of(learning, sample_time_s)
    return {"kp_min_v_per_nm": box["kp"][0], "kp_max_v_per_nm": box["kp"][1],
            "ki_min_v_per_nm_s": box["ki"][0], "ki_max_v_per_nm_s": box["ki"][1],
            "kd_min_v_s_per_nm": box["kd"][0], "kd_max_v_s_per_nm": box["kd"][1]}


def shrunk(point: GridPoint, fraction: float, sample_time_s: float) -> GridPoint:
    """``point`` with its learned gains' box shrunk toward the start: each end at
    ``fraction`` of its distance from the start."""
    start = _start(point.gains)
    box = {n: tuple(start[n] + fraction * (end - start[n]) for end in ends)
           for n, ends in box_of(point.learning, sample_time_s).items()}
    return dataclasses.replace(point, learning=with_box(point.learning, box, sample_time_s))


def fixed(point: GridPoint, sample_time_s: float) -> GridPoint:
    """``point`` learning nothing: its starting PID (with feed-forward), its box the start
    itself; a fixed row."""
    point = shrunk(point, 0.0, sample_time_s)
    return dataclasses.replace(point, learning=dataclasses.replace(
        point.learning, eta_p=0.0, eta_i=0.0, eta_d=0.0))


def box_of(learning: LearningSettings, sample_time_s: float) -> dict[str, tuple[float, float]]:
    """The learned gains' box of the learning settings, in continuous units."""
    ts = sample_time_s
    return {"kp": (learning.kp_min, learning.kp_max),
            "ki": (learning.ki_min / ts, learning.ki_max / ts),
            "kd": (learning.kd_min * ts, learning.kd_max * ts)}


def with_box(learning: LearningSettings, box: Mapping[str, tuple[float, float]],
             sample_time_s: float) -> LearningSettings:
    """``learning`` with the learned gains' ``box`` (continuous units, by "kp", "ki", "kd")
    in the kernel's incremental units."""
    return _learning_with_box(learning, {}, box, sample_time_s)


def _learning_with_box(base: LearningSettings, rates: Mapping[str, float],
                       box: Mapping[str, tuple[float, float]],
                       sample_time_s: float) -> LearningSettings:
    ts = sample_time_s
    return dataclasses.replace(
        base, **rates, kp_min=box["kp"][0], kp_max=box["kp"][1],
        ki_min=box["ki"][0] * ts, ki_max=box["ki"][1] * ts,
        kd_min=box["kd"][0] / ts, kd_max=box["kd"][1] / ts)


def _margin_starts(model: LoopModel, config: ControllerConfig,
                   axes: Mapping[str, Sequence[float]], limits: MarginLimits,
                   fractions: Sequence[float]) -> list[PIDGains]:
    """Starting PIDs at ``fractions`` of k_p,lim for each integral corner and derivative
    time of the axes (none for a pair no k_p holds)."""
    filter_s = config.pid.derivative_filter_s
    pairs = list(itertools.product(axes["integral_corner_rad_s"], axes["derivative_time_s"]))
    kp_lim = margin_limited_kp(model, [p[0] for p in pairs], [p[1] for p in pairs], limits,
                               filter_s)
    return [_pid(frac * lim, wi, td, filter_s) for (wi, td), lim in zip(pairs, kp_lim,
                                                                      strict=True)
            if math.isfinite(lim) for frac in fractions]


def grid_points(model: LoopModel, config: ControllerConfig, axes: Mapping[str, Sequence[float]],
                limits: MarginLimits) -> list[GridPoint]:
    """The grid's points for one plant: starting PIDs at fractions of k_p,lim for each
    integral corner and derivative time, each with every learning pattern of the rate
    axes (``eta_p``, ``eta_i``, ``eta_d``) and, where k_i learns, every dead zone. A
    ConfigError when no corner and derivative time of the axes keeps the margins."""
    ts = config.sample_time_s
    starts = _margin_starts(model, config, axes, limits, axes["kp_fraction"])
    if not starts:
        raise ConfigError("[tune] grid: no integral corner and derivative time of the grid "
                          "keeps the [margins] limits at any k_p")
    patterns = []
    for ep, ei, ed in itertools.product(axes["eta_p"], axes["eta_i"], axes["eta_d"]):
        zones = axes["dead_zone_n"] if ei > 0 else axes["dead_zone_n"][:1]
        patterns += [{"eta_p": ep, "eta_i": ei, "eta_d": ed, "dead_zone_n": dz}
                     for dz in zones]
    ranges = learned_ranges(model, starts, limits, cap=4.0)
    learned_of = [tuple(rates[f"eta_{n[1]}"] > 0 for n in LEARNED) for rates in patterns]
    kinds = list(dict.fromkeys(learned_of))
    boxes = learned_boxes(model, [(gains, learned, rng) for gains, rng in zip(starts, ranges,
                                                                              strict=True)
                                  for learned in kinds], limits)
    return [GridPoint(gains, _learning_with_box(config.rbf_pid, rates,
                                                boxes[i * len(kinds) + kinds.index(learned)], ts))
            for i, gains in enumerate(starts)
            for rates, learned in zip(patterns, learned_of, strict=True)]


def observer_points(model: LoopModel, plant: RigParams, config: ControllerConfig,
                    axes: Mapping[str, Sequence[float]], limits: MarginLimits,
                    sensors: SensorModel, others: Sequence[RigParams] = ()) -> list[GridPoint]:
    """The observer family's points for one plant: fixed PIDs at ``observer_kp_fraction``
    of k_p,lim (the PID alone's) for each integral corner and derivative time, each with
    the observer of every noise intensity, gain and lead of the axes; those whose loop keeps
    the margin limits and is stable on each of the ``others`` plants (the stress set's:
    the observer keeps its model of ``plant`` where the plant is another, and a model that
    leads where the sensor does not lag, or the like, can turn the loop unstable)."""
    ts = config.sample_time_s
    starts = _margin_starts(model, config, axes, limits, axes["observer_kp_fraction"])
    stressed = [LoopModel(p, ts) for p in others]
    points = []
    for rate in axes["observer_rate_nm_per_sqrt_s"]:
        filt = design(plant, ts, ObserverSettings(rate, 0.0, 0.0), sensors)
        for gain, lead in itertools.product(axes["observer_gain"], axes["observer_lead"]):
            ob = dataclasses.replace(filt, gain=gain, current_lead=lead)
            for gains in starts:
                if model.margins(gains, ob).meets(limits) and all(
                        m.stable(gains, ob) for m in stressed):
                    points.append(GridPoint(gains, _fixed_learning(config, gains), ob))
    return points


def _fixed_learning(config: ControllerConfig, gains: PIDGains) -> LearningSettings:
    """Learning nothing: every rate zero, the box the start itself."""
    return _learning_with_box(config.rbf_pid, {"eta_p": 0.0, "eta_i": 0.0, "eta_d": 0.0},
                              {n: (v, v) for n, v in _start(gains).items()},
                              config.sample_time_s)


def score_candidates(plant: RigParams, controllers: Sequence[Controller], objective: Objective,
                     settings: SimSettings, *, batch: int = 256) -> dict[str, np.ndarray]:
    """The objective's scores of every candidate, simulated in batches of ``batch``."""
    parts = [objective.evaluate(plant, controllers[i:i + batch], settings)
             for i in range(0, len(controllers), batch)]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def finalists(scores: np.ndarray, keep: int) -> np.ndarray:
    """Indices of the ``keep`` lowest scores, lowest first (ties in index order)."""
    return np.argsort(scores, kind="stable")[:keep]


# The colony's coordinates over the observer family's parameters: the axis of [tune] whose
# span bounds each, and whether it is searched on a log scale (it spans decades).
COLONY_AXES = (("observer_kp_fraction", False), ("integral_corner_rad_s", True),
               ("derivative_time_s", False), ("observer_rate_nm_per_sqrt_s", True),
               ("observer_gain", False), ("observer_lead", False))


def observer_colony_points(model: LoopModel, plant: RigParams, config: ControllerConfig,
                           axes: Mapping[str, Sequence[float]], limits: MarginLimits,
                           sensors: SensorModel, others: Sequence[RigParams],
                           score: Callable[[list[GridPoint]], np.ndarray], *, n_ants: int,
                           n_iter: int, rng: np.random.Generator) -> list[GridPoint]:
    """The observer family's points by the paper's ant colony (tune.aco) over its
    continuous parameters, within the span of the grid's axes (:data:`COLONY_AXES`; an axis
    of one value is held there): k_p's fraction of k_p,lim, the integral corner, the
    derivative time, the noise intensity, the compensation's gain and lead. An ant whose
    loop breaks a margin limit or is unstable on one of the ``others`` plants (as
    :func:`observer_points`) scores inf and costs no simulation; the others ``score``
    (a batch of points -> the screen's J, N s). The best ``n_ants`` distinct points the
    colony found, best first."""
    ts, filter_s = config.sample_time_s, config.pid.derivative_filter_s
    spans = {name: (min(axes[name]), max(axes[name]), log and min(axes[name]) > 0)
             for name, log in COLONY_AXES}
    free = [name for name, (lo, hi, _) in spans.items() if hi > lo]
    bounds = [tuple(math.log(v) if spans[n][2] else v for v in spans[n][:2]) for n in free]
    stressed = [LoopModel(p, ts) for p in others]
    filters: dict[float, ObserverMatrices] = {}
    found: dict[tuple, tuple[float, GridPoint]] = {}

    def points_of(x: np.ndarray) -> list[GridPoint | None]:
        values = {n: np.full(len(x), spans[n][0]) for n in spans}
        for k, n in enumerate(free):
            values[n] = np.exp(x[:, k]) if spans[n][2] else x[:, k]
        kp_lim = margin_limited_kp(model, values["integral_corner_rad_s"],
                                   values["derivative_time_s"], limits, filter_s)
        out = []
        for i, lim in enumerate(kp_lim):
            v = {n: float(values[n][i]) for n in spans}
            if not math.isfinite(lim):
                out.append(None)
                continue
            gains = _pid(v["observer_kp_fraction"] * lim, v["integral_corner_rad_s"],
                         v["derivative_time_s"], filter_s)
            rate = v["observer_rate_nm_per_sqrt_s"]
            if rate not in filters:
                filters[rate] = design(plant, ts, ObserverSettings(rate, 0.0, 0.0), sensors)
            ob = dataclasses.replace(filters[rate], gain=v["observer_gain"],
                                     current_lead=v["observer_lead"])
            ok = model.margins(gains, ob).meets(limits) and all(
                m.stable(gains, ob) for m in stressed)
            out.append(GridPoint(gains, _fixed_learning(config, gains), ob) if ok else None)
        return out

    def fitness(x: np.ndarray) -> np.ndarray:
        points = points_of(x)
        kept = [i for i, p in enumerate(points) if p is not None]
        j = np.full(len(x), np.inf)
        if kept:
            j[kept] = score([points[i] for i in kept])
        for i in kept:
            found.setdefault(tuple(x[i]), (float(j[i]), points[i]))
        return j

    aco_minimize(fitness, bounds, n_ants=n_ants, n_iter=n_iter, vectorized=True, rng=rng)
    ranked = sorted(found.values(), key=lambda vp: vp[0])
    return [p for v, p in ranked[:n_ants] if math.isfinite(v)]
