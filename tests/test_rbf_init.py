"""The RBF starting-parameter search: the paper's fitness and the ant colony on it."""

import numpy as np
import pytest

from lowg.rig import RBFNet, rbf_step
from lowg.tune.rbf_init import excitation, rbf_bounds, rbf_fitness, search_rbf_start


@pytest.fixture(scope="module")
def trajectory(cfg):
    p = cfg.rig.at_mass(30.0)
    return p, excitation(p, cfg.controller, cfg.scenarios.paper_validation(5.0), cfg.simulator, 0)


def test_fitness_is_the_online_identification_error(cfg, trajectory):
    # The batched kernel equals the RBF step run in Python over the same trajectory.
    p, (du, y) = trajectory
    learning = cfg.controller.rbf_pid
    net = RBFNet.for_plant(p, cfg.controller.sample_time_s)
    c, b, w = net.centres.copy(), net.widths.copy(), net.weights.copy()
    c1, b1, w1, h = c.copy(), b.copy(), w.copy(), np.empty(12)
    x, total = np.array([0.0, y[0], y[0]]), 0.0
    for k in range(1, 1000):
        ym, _ = rbf_step(x, y[k], c, b, w, c1, b1, w1, learning.rbf_learning_rate,
                         learning.rbf_momentum, learning.min_width, h)
        total += abs(y[k] - ym)
        x = np.array([du[k], y[k], y[k - 1]])
    fit = rbf_fitness(net.as_vector(), du[:1000], y[:1000], learning)
    assert fit[0] == pytest.approx(total / 999, rel=1e-12)


def test_the_colony_beats_random_starts_and_improves_with_budget(cfg, trajectory):
    # Within the scaled box: the paper's budget (50 ants, 10 iterations) finds a start
    # better than 9 in 10 random ones; ten times the budget does better still.
    p, (du, y) = trajectory
    learning = cfg.controller.rbf_pid
    lo, hi = np.array(rbf_bounds(p)).T
    random = rbf_fitness(lo + np.random.default_rng(1).random((200, 30)) * (hi - lo), du, y,
                         learning)
    _, short = search_rbf_start(p, du, y, learning, rng=0)
    _, long = search_rbf_start(p, du, y, learning, n_iter=100, rng=0)
    assert short.fun < np.quantile(random, 0.1)
    assert long.fun < short.fun
    assert short.nfev == 550
