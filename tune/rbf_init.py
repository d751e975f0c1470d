"""RBF starting parameters by the ant colony (section 4.2.3): the paper's fitness, the RBF
identifier's error |y_out - y_m,out| run online over a closed-loop excitation of the load's
plant, with the search box scaled to the load's operating point.

Bounds (readings in docs/tune.md): Δu centres -30..30 V and widths 0.1..20 as printed; y
centres r m g +- 20 N m (the printed 10..50 N m spans 40 N m at the top of the 10-50 kg
range); weights +- 2 r m g (the printed +-2 in units of the holding torque: six neurons
with weights of +-2 N m cannot output 49 N m).
"""

import numpy as np

from lowg.rig import FeedForward, LearningSettings, RBFNet, RigParams, Scenario, simulate
from lowg.rig.controllers import HIDDEN, INPUTS, ControllerConfig
from lowg.rig.kernel import LAUNCH, rbf_identification_error
from lowg.rig.simulator import SimSettings

from .aco import AcoResult, aco_minimize

__all__ = ["excitation", "rbf_bounds", "rbf_fitness", "search_rbf_start"]


def excitation(plant: RigParams, controller: ControllerConfig, scenario: Scenario,
               settings: SimSettings, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(du, y) of the load's closed loop under PID with feed-forward: the voltage steps,
    V, and the measured sling torque, N m."""
    ctrl = controller.pid_controller(FeedForward.from_motor(plant.motor))
    r = simulate(plant, ctrl, scenario, seed, signals=["voltage_v", "tension_n"],
                 settings=settings)
    u = r["voltage_v"][0]
    return np.diff(u, prepend=u[0]), plant.motor.drum_radius_m * r["tension_n"][0]


def rbf_bounds(plant: RigParams) -> list[tuple[float, float]]:
    """The search box of the 30 parameters (centres row by row, widths, weights)."""
    y0 = plant.weight_n * plant.motor.drum_radius_m
    centre = [(-30.0, 30.0), (y0 - 20.0, y0 + 20.0), (y0 - 20.0, y0 + 20.0)]
    return centre * HIDDEN + [(0.1, 20.0)] * HIDDEN + [(-2 * y0, 2 * y0)] * HIDDEN


def rbf_fitness(vectors: np.ndarray, du: np.ndarray, y: np.ndarray,
                learning: LearningSettings) -> np.ndarray:
    """Mean identification error of each start (rows of 30), N m."""
    v = np.atleast_2d(vectors)
    n = HIDDEN * INPUTS
    err = np.empty(len(v))
    with LAUNCH:
        rbf_identification_error(np.ascontiguousarray(v[:, :n].reshape(-1, HIDDEN, INPUTS)),
                                 np.ascontiguousarray(v[:, n:n + HIDDEN]),
                                 np.ascontiguousarray(v[:, n + HIDDEN:]), du, y,
                                 learning.rbf_learning_rate, learning.rbf_momentum,
                                 learning.min_width, err)
    return err


def search_rbf_start(plant: RigParams, du: np.ndarray, y: np.ndarray,
                     learning: LearningSettings, *, n_ants: int = 50, n_iter: int = 10,
                     rng=None) -> tuple[RBFNet, AcoResult]:
    """The paper's search: the best start net for this plant's excitation."""
    res = aco_minimize(lambda v: rbf_fitness(v, du, y, learning), rbf_bounds(plant),
                       n_ants=n_ants, n_iter=n_iter, vectorized=True, rng=rng)
    return RBFNet.from_vector(res.x), res
