"""Grid search over the RBF-PID's starting gains, learning rates and dead zone.

Each axis names a field of the PID gains (``kp_v_per_nm``, ``ki_v_per_nm_s``,
``kd_v_s_per_nm``, ``derivative_filter_s``) or of the learning settings (``eta_p``,
``eta_i``, ``eta_d``, ``dead_zone_n``, ...); the grid is their product, scored by an
:class:`~tune.objective.Objective` in batches of the compiled simulator. Learning rates may
be 0: a candidate that learns nothing is the PID it starts from, and may well win.

Points whose starting PID leaves too little stability margin (sensitivity peak of the
linear loop over a limit) are not simulated. The search has two rounds (docs/tune.md):
every other point is screened on one noise seed, and the best few (``finalists``) are
scored again on all the objective's seeds.
"""

import dataclasses
import itertools
from collections.abc import Mapping, Sequence

import numpy as np

from rig import Controller, ControllerConfig, FeedForward, PIDGains, RBFNet, RigParams
from rig.errors import ConfigError
from rig.linear import sensitivity_peak
from rig.simulator import SimSettings

from .objective import Objective

__all__ = ["finalists", "grid_candidates", "margin_kp_bound", "score_candidates",
           "stable_points"]

_GAINS = {f.name for f in dataclasses.fields(PIDGains)}


def grid_candidates(config: ControllerConfig, net: RBFNet, ff: FeedForward | None,
                    axes: Mapping[str, Sequence[float]], indices: Sequence[int] | None = None
                    ) -> tuple[list[dict], list[Controller]]:
    """The grid's points (those at ``indices`` of the product order, or all) and their
    RBF-PID controllers."""
    learning_fields = {f.name for f in dataclasses.fields(type(config.rbf_pid))}
    unknown = [a for a in axes if a not in _GAINS | learning_fields]
    if unknown:
        raise ConfigError(f"grid axis {unknown[0]!r} is neither a PID gain nor a learning "
                          "setting")
    names = list(axes)
    points, controllers = [], []
    grid = list(itertools.product(*(axes[n] for n in names)))
    for values in (grid if indices is None else (grid[i] for i in indices)):
        point = dict(zip(names, map(float, values), strict=True))
        gains = dataclasses.replace(config.pid, **{k: v for k, v in point.items() if k in _GAINS})
        learning = dataclasses.replace(config.rbf_pid, **{k: v for k, v in point.items()
                                                          if k in learning_fields})
        points.append(point)
        controllers.append(dataclasses.replace(config, pid=gains).rbf_pid_controller(
            net, ff, learning))
    return points, controllers


def stable_points(plant: RigParams, config: ControllerConfig,
                  axes: Mapping[str, Sequence[float]], max_sensitivity_peak: float) -> list[int]:
    """Indices of the grid points whose starting PID gains keep the sensitivity peak M_s
    of the linear loop (:func:`rig.linear.sensitivity_peak`) at or below the limit."""
    names = [n for n in axes if n in _GAINS]
    peaks = {}
    keep = []
    for i, values in enumerate(itertools.product(*axes.values())):
        key = tuple(float(v) for n, v in zip(axes, values, strict=True) if n in _GAINS)
        if key not in peaks:
            gains = dataclasses.replace(config.pid, **dict(zip(names, key, strict=True)))
            peaks[key] = sensitivity_peak(plant, gains, config.sample_time_s)
        if peaks[key] <= max_sensitivity_peak:
            keep.append(i)
    return keep


def margin_kp_bound(plant: RigParams, gains: PIDGains, sample_time_s: float,
                    max_sensitivity_peak: float, hi: float = 1e3) -> float:
    """The largest k_p, V/(N m), that keeps M_s within the limit at these k_i and k_d (from
    ``gains.kp_v_per_nm``, which must keep it, up to ``hi``): the learned k_p's bound."""
    lo = gains.kp_v_per_nm
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        ok = sensitivity_peak(plant, dataclasses.replace(gains, kp_v_per_nm=mid),
                              sample_time_s) <= max_sensitivity_peak
        lo, hi = (mid, hi) if ok else (lo, mid)
    return lo


def score_candidates(plant: RigParams, controllers: Sequence[Controller], objective: Objective,
                     settings: SimSettings, *, batch: int = 256) -> dict[str, np.ndarray]:
    """The objective's scores of every candidate, simulated in batches of ``batch``."""
    parts = [objective.evaluate(plant, controllers[i:i + batch], settings)
             for i in range(0, len(controllers), batch)]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def finalists(scores: np.ndarray, keep: int) -> np.ndarray:
    """Indices of the ``keep`` lowest scores, lowest first (ties in index order)."""
    return np.argsort(scores, kind="stable")[:keep]
