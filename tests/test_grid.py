"""Grid search: candidates built from named axes, scored in batches, finalists picked."""

import dataclasses

import numpy as np
import pytest

from rig import ConfigError, FeedForward, RBFNet
from rig.linear import sensitivity_peak
from tune.grid import finalists, grid_candidates, score_candidates, stable_points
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


def test_some_points_of_the_grid_are_the_same_points_of_the_whole(cfg):
    net = RBFNet.for_plant(cfg.rig.at_mass(30.0), cfg.controller.sample_time_s)
    axes = {"kp_v_per_nm": [4.0, 6.0, 9.0], "eta_i": [0.0, 20.0], "eta_p": [0.0, 1.0]}
    points, ctrls = grid_candidates(cfg.controller, net, None, axes)
    some = [5, 6, 11, 2]
    part_points, part_ctrls = grid_candidates(cfg.controller, net, None, axes, some)
    assert part_points == [points[i] for i in some]
    assert [c.gains for c in part_ctrls] == [ctrls[i].gains for i in some]
    assert [c.learning for c in part_ctrls] == [ctrls[i].learning for i in some]


def test_stable_points_keep_the_margin(cfg):
    # kp 12 V/(N m) with the paper's derivative is unstable (M_s infinite); without it, the
    # limit passes between 6 and 8 (M_s 1.8 and 2.3 at 30 kg): the filter is the margin's.
    p = cfg.rig.at_mass(30.0)
    axes = {"kp_v_per_nm": [3.0, 6.0, 8.0, 12.0], "kd_v_s_per_nm": [0.0, 0.002],
            "eta_i": [0.0, 5.0]}
    keep = stable_points(p, cfg.controller, axes, 2.0)
    points, _ = grid_candidates(cfg.controller, RBFNet.for_plant(p, 0.001), None, axes)
    assert {(points[i]["kp_v_per_nm"], points[i]["kd_v_s_per_nm"]) for i in keep} == {
        (3.0, 0.0), (6.0, 0.0), (3.0, 0.002)}
    assert len(keep) == 6  # both eta_i values of each
    for i in range(len(points)):
        gains = dataclasses.replace(cfg.controller.pid, kp_v_per_nm=points[i]["kp_v_per_nm"],
                                    kd_v_s_per_nm=points[i]["kd_v_s_per_nm"])
        assert (sensitivity_peak(p, gains, 0.001) <= 2.0) == (i in keep)


def test_scores_do_not_depend_on_the_batch(cfg):
    # Bit for bit: a candidate's score is its own, whatever it is simulated beside.
    p = cfg.rig.at_mass(30.0)
    net = RBFNet.for_plant(p, cfg.controller.sample_time_s)
    obj = Objective(cfg.scenarios.paper_validation(4.0), seeds=(0, 1))
    axes = {"kp_v_per_nm": [3.0, 5.0, 8.0], "eta_p": [0.0, 100.0], "dead_zone_n": [0.3]}
    _, ctrls = grid_candidates(cfg.controller, net, FeedForward.from_motor(p.motor), axes)
    whole = score_candidates(p, ctrls, obj, cfg.simulator, batch=6)
    small = score_candidates(p, ctrls, obj, cfg.simulator, batch=4)
    for key in whole:
        np.testing.assert_array_equal(whole[key], small[key])
    assert len(whole["score"]) == 6
    assert np.ptp(whole["score"]) > 0.01  # the grid's points do differ


def test_finalists_are_the_lowest_scores_lowest_first():
    scores = np.array([3.0, 1.0, 2.0, 1.0, 0.5, 9.0])
    np.testing.assert_array_equal(finalists(scores, 3), [4, 1, 3])
    np.testing.assert_array_equal(finalists(scores, 10), [4, 1, 3, 2, 0, 5])
