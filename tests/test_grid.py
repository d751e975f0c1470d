"""The grid on the loop's margins: starting PIDs at the margin boundary, learned gains boxed
where the margins hold, candidates scored in batches, finalists picked."""

import itertools

import numpy as np
import pytest

from lowg.rig import ConfigError, FeedForward, PIDGains, RBFNet
from lowg.rig.margins import LoopModel
from lowg.tune.grid import (
    box_of,
    finalists,
    grid_points,
    learned_bounds,
    learned_ranges,
    margin_limited_kp,
    observer_colony_points,
    score_candidates,
)
from lowg.tune.objective import Objective

AXES = {"kp_fraction": (0.5, 1.0), "integral_corner_rad_s": (50.0, 200.0),
        "derivative_time_s": (0.0, 0.00015), "eta_p": (0.0, 30.0), "eta_i": (0.0, 5.0),
        "eta_d": (0.0,), "dead_zone_n": (0.3, 0.5)}


@pytest.fixture(scope="module")
def model(cfg):
    return LoopModel(cfg.rig.at_mass(30.0), cfg.controller.sample_time_s)


def test_the_margin_limited_kp_sits_on_the_margin_boundary(cfg, model):
    # k_p,lim keeps every limit; 2 % more breaks one. Over integral corners and derivative
    # times; a corner no k_p can hold (k_i/k_p = 20 000 rad/s) is NaN.
    corners, tds = [30.0, 100.0, 300.0, 20000.0], [0.0, 0.0002, 0.0, 0.0]
    lim = margin_limited_kp(model, corners, tds, cfg.margins)
    assert np.isnan(lim[-1])
    for kp, wi, td in zip(lim[:-1], corners, tds, strict=False):
        assert model.margins(PIDGains(kp, wi * kp, td * kp)).meets(cfg.margins)
        k = 1.02 * kp
        assert not model.margins(PIDGains(k, wi * k, td * k)).meets(cfg.margins)


@pytest.mark.parametrize("learned", [(True, False, False), (True, True, False),
                                     (True, True, True), (False, True, True)])
def test_every_corner_of_the_learned_gains_box_keeps_the_margins(cfg, model, learned):
    # The box's corners keep the limits; a gain that does not learn stays at its start; a
    # learned gain gets room to move (the start is inside the margins, not on them).
    start = PIDGains(2.0, 300.0, 0.0003)
    ranges = learned_ranges(model, [start], cfg.margins, cap=4.0)[0]
    box = learned_bounds(model, start, learned, ranges, cfg.margins)
    values = {"kp": 2.0, "ki": 300.0, "kd": 0.0003}
    for name, on in zip(("kp", "ki", "kd"), learned, strict=True):
        lo, hi = box[name]
        assert lo <= values[name] <= hi
        assert (hi - lo > 0.05 * values[name]) == on
    for kp, ki, kd in itertools.product(*(sorted(set(box[n])) for n in ("kp", "ki", "kd"))):
        assert model.margins(PIDGains(kp, ki, kd)).meets(cfg.margins), (kp, ki, kd)


def test_grid_points_keep_the_margins_and_learn_only_where_the_rates_say(cfg, model):
    points = grid_points(model, cfg.controller, AXES, cfg.margins)
    # 2 fractions x 2 corners x 2 derivative times; learning patterns: (eta_p, eta_i) in
    # 4 combinations, the dead zone only where k_i learns: 1 + 1 + 2 + 2 = 6.
    assert len(points) == 8 * 6
    ts = cfg.controller.sample_time_s
    for p in points:
        assert model.margins(p.gains).meets(cfg.margins)
        box = box_of(p.learning, ts)
        fixed = [name for name, rate in zip(("kp", "ki", "kd"), (p.learning.eta_p,
                 p.learning.eta_i, p.learning.eta_d), strict=True) if rate == 0]
        start = {"kp": p.gains.kp_v_per_nm, "ki": p.gains.ki_v_per_nm_s,
                 "kd": p.gains.kd_v_s_per_nm}
        for name in fixed:
            assert box[name] == pytest.approx((start[name], start[name]))
        assert p.adaptive == (len(fixed) < 3)
    assert sum(not p.adaptive for p in points) == 8  # one fixed PID per start


def test_a_grid_no_corner_of_which_keeps_the_margins_is_an_error(cfg, model):
    with pytest.raises(ConfigError, match=r"\[tune\] grid: no integral corner"):
        grid_points(model, cfg.controller, AXES | {"integral_corner_rad_s": (20000.0,)},
                    cfg.margins)


def test_scores_do_not_depend_on_the_batch(cfg, model):
    # Bit for bit: a candidate's score is its own, whatever it is simulated beside.
    p = cfg.rig.at_mass(30.0)
    net = RBFNet.for_plant(p, cfg.controller.sample_time_s)
    obj = Objective(cfg.scenarios.paper_validation(4.0), seeds=(0, 1))
    ctrls = [q.controller(cfg.controller, net, FeedForward.from_motor(p.motor))
             for q in grid_points(model, cfg.controller, AXES, cfg.margins)[:6]]
    whole = score_candidates(p, ctrls, obj, cfg.simulator, batch=6)
    small = score_candidates(p, ctrls, obj, cfg.simulator, batch=4)
    for key in whole:
        np.testing.assert_array_equal(whole[key], small[key])
    assert len(whole["score"]) == 6
    assert np.ptp(whole["score"]) > 0.001  # the grid's points do differ


def test_finalists_are_the_lowest_scores_lowest_first():
    scores = np.array([3.0, 1.0, 2.0, 1.0, 0.5, 9.0])
    np.testing.assert_array_equal(finalists(scores, 3), [4, 1, 3])
    np.testing.assert_array_equal(finalists(scores, 10), [4, 1, 3, 2, 0, 5])


def test_the_observer_colony_finds_a_continuous_optimum_within_the_margins(cfg, model):
    # Issue 22, item 2: the ant colony over the observer family's continuous parameters, in
    # the span of the grid's axes. On a score with a known minimum between the grid's
    # values (k_dob 0.45, c_L 1.3 periods; the grid has 0.3/0.6 and 0/2/4) the colony comes
    # within 0.05 and 0.3 of it, where the grid's best is 0.15 and 0.7 off; every point it
    # returns keeps the margin limits and is stable on the other plant (the ideal loop).
    plant = cfg.rig.at_mass(30.0)
    ideal = plant.replace(loop=plant.loop.replace(delay_periods=0.0, force_sensor_lag_s=0.0,
                                                  accel_sensor_lag_s=0.0))
    axes = {"observer_kp_fraction": (0.25, 0.5), "integral_corner_rad_s": (100.0,),
            "derivative_time_s": (0.0,), "observer_rate_nm_per_sqrt_s": (10.0,),
            "observer_gain": (0.3, 0.6), "observer_lead": (0.0, 2.0, 4.0)}

    def score(points):
        return np.array([abs(p.observer.gain - 0.45) + abs(p.observer.current_lead - 1.3) / 4
                         for p in points])

    points = observer_colony_points(model, plant, cfg.controller, axes, cfg.margins,
                                    cfg.sensors, [ideal], score, n_ants=8, n_iter=6,
                                    rng=np.random.default_rng(3))
    assert 0 < len(points) <= 8
    values = score(points)
    assert np.all(np.diff(values) >= 0)
    best = points[0].observer
    assert abs(best.gain - 0.45) < 0.05, best
    assert abs(best.current_lead - 1.3) < 0.3, best
    grid_best = min(abs(g - 0.45) + abs(c - 1.3) / 4 for g in (0.3, 0.6) for c in (0, 2, 4))
    assert values[0] < grid_best / 2
    other = LoopModel(ideal, cfg.controller.sample_time_s)
    for p in points:
        assert 0.25 * 0.999 <= p.gains.kp_v_per_nm / margin_limited_kp(
            model, [100.0], [0.0], cfg.margins)[0] <= 0.5 * 1.001
        assert model.margins(p.gains, p.observer).meets(cfg.margins)
        assert other.stable(p.gains, p.observer)
        assert p.learning.eta_p == p.learning.eta_i == p.learning.eta_d == 0.0
    again = observer_colony_points(model, plant, cfg.controller, axes, cfg.margins,
                                   cfg.sensors, [ideal], score, n_ants=8, n_iter=6,
                                   rng=np.random.default_rng(3))
    assert [p.observer.gain for p in again] == [p.observer.gain for p in points]
