"""The tuning objective on controllers whose ranking the physics fixes."""

import dataclasses

import numpy as np
import pytest

from rig import FeedForward, FrictionParams, RippleParams
from tune.objective import Objective


def test_objective_ranks_and_penalises(cfg):
    # 30 kg, no friction or ripple, the 0.1 m/s^2 step at 3 s: PID alone keeps the closed-
    # form 0.81 N error (IAE over the last 3 s at least 0.81 x 3 x 0.9 N s), feed-forward
    # removes it, and a PID with k_p = 1000 diverges and scores the penalty.
    p = cfg.rig.at_mass(30.0).replace(friction=FrictionParams.none(), ripple=RippleParams.none())
    obj = Objective(cfg.scenarios.accel_step(6.0), seeds=(0, 1))
    wild = dataclasses.replace(cfg.controller, pid=dataclasses.replace(cfg.controller.pid,
                                                                       kp_v_per_nm=1000.0))
    res = obj.evaluate(p, [cfg.controller.pid_controller(),
                           cfg.controller.pid_controller(FeedForward.from_motor(p.motor)),
                           wild.pid_controller()], cfg.simulator)
    assert res["iae_n_s"][0] >= 0.81 * 3.0 * 0.9
    assert res["iae_n_s"][1] < 0.05 * res["iae_n_s"][0]
    np.testing.assert_array_equal(res["diverged"], [0, 0, 2])
    assert res["score"][2] == pytest.approx(obj.divergence_penalty)
    assert res["score"][1] < res["score"][0] < res["score"][2]
