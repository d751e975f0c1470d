"""Grid search: candidates built from named axes, scored in batches, the best picked."""

import numpy as np
import pytest

from rig import ConfigError, FeedForward, RBFNet
from tune.grid import grid_candidates, grid_search
from tune.objective import Objective


def test_grid_points_become_controllers(cfg):
    p = cfg.rig.at_mass(30.0)
    net = RBFNet.for_plant(p, cfg.controller.sample_time_s)
    points, ctrls = grid_candidates(cfg.controller, net, None,
                                    {"kp_v_per_nm": [4.0, 6.0], "eta_i": [0.0, 20.0, 40.0]})
    assert len(points) == len(ctrls) == 6
    assert points[5] == {"kp_v_per_nm": 6.0, "eta_i": 40.0}
    assert ctrls[5].gains.kp_v_per_nm == 6.0
    assert ctrls[5].learning.eta_i == 40.0
    assert ctrls[5].gains.ki_v_per_nm_s == cfg.controller.pid.ki_v_per_nm_s
    with pytest.raises(ConfigError, match="grid axis 'kq'"):
        grid_candidates(cfg.controller, net, None, {"kq": [1.0]})


def test_grid_search_batches_agree_and_the_best_is_the_minimum(cfg):
    # Scores do not depend on the batch size (bit for bit); the best point is the argmin.
    p = cfg.rig.at_mass(30.0)
    net = RBFNet.for_plant(p, cfg.controller.sample_time_s)
    obj = Objective(cfg.scenarios.paper_validation(4.0), seeds=(0, 1))
    axes = {"kp_v_per_nm": [3.0, 5.0, 8.0], "eta_p": [0.0, 100.0], "dead_zone_n": [0.3]}
    one = grid_search(p, cfg.controller, net, FeedForward.from_motor(p.motor), axes, obj,
                      cfg.simulator, batch=6)
    small = grid_search(p, cfg.controller, net, FeedForward.from_motor(p.motor), axes, obj,
                        cfg.simulator, batch=4)
    np.testing.assert_array_equal(one.scores["score"], small.scores["score"])
    assert one.best == int(np.argmin(one.scores["score"]))
    assert one.best_point == one.points[one.best]
    assert len(one.points) == 6
