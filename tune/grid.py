"""Grid search over the RBF-PID's starting gains, learning rates and dead zone.

Each axis names a field of the PID gains (``kp_v_per_nm``, ``ki_v_per_nm_s``,
``kd_v_s_per_nm``, ``derivative_filter_s``) or of the learning settings (``eta_p``,
``eta_i``, ``eta_d``, ``dead_zone_n``, ...); the grid is their product, scored by an
:class:`~tune.objective.Objective` in batches of the compiled simulator. Learning rates may
be 0: a candidate that learns nothing is the PID it starts from, and may well win.
"""

import dataclasses
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rig import Controller, ControllerConfig, FeedForward, PIDGains, RBFNet, RigParams
from rig.errors import ConfigError
from rig.simulator import SimSettings

from .objective import Objective

__all__ = ["GridResult", "grid_candidates", "grid_search"]

_GAINS = {f.name for f in dataclasses.fields(PIDGains)}


@dataclass(frozen=True, eq=False)
class GridResult:
    """Every grid point with its scores; the best one."""

    points: list[dict[str, float]]
    scores: dict[str, np.ndarray]
    best: int

    @property
    def best_point(self) -> dict[str, float]:
        return self.points[self.best]


def grid_candidates(config: ControllerConfig, net: RBFNet, ff: FeedForward | None,
                    axes: Mapping[str, Sequence[float]]) -> tuple[list[dict], list[Controller]]:
    """The grid's points and their RBF-PID controllers."""
    learning_fields = {f.name for f in dataclasses.fields(type(config.rbf_pid))}
    unknown = [a for a in axes if a not in _GAINS | learning_fields]
    if unknown:
        raise ConfigError(f"grid axis {unknown[0]!r} is neither a PID gain nor a learning "
                          "setting")
    names = list(axes)
    points, controllers = [], []
    for values in itertools.product(*(axes[n] for n in names)):
        point = dict(zip(names, map(float, values), strict=True))
        gains = dataclasses.replace(config.pid, **{k: v for k, v in point.items() if k in _GAINS})
        learning = dataclasses.replace(config.rbf_pid, **{k: v for k, v in point.items()
                                                          if k in learning_fields})
        points.append(point)
        controllers.append(dataclasses.replace(config, pid=gains).rbf_pid_controller(
            net, ff, learning))
    return points, controllers


def grid_search(plant: RigParams, config: ControllerConfig, net: RBFNet,
                ff: FeedForward | None, axes: Mapping[str, Sequence[float]],
                objective: Objective, settings: SimSettings, *,
                batch: int = 256) -> GridResult:
    """Score every grid point (in batches of ``batch`` candidates) and pick the best."""
    points, controllers = grid_candidates(config, net, ff, axes)
    parts = [objective.evaluate(plant, controllers[i:i + batch], settings)
             for i in range(0, len(controllers), batch)]
    scores = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return GridResult(points, scores, int(np.argmin(scores["score"])))
