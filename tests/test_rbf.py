"""The RBF identifier (section 4.2.1) and the RBF-PID with its dead zone (4.2.4)."""

import dataclasses

import numpy as np
import pytest

from lowg.rig import RBFNet, paper, rbf_step, simulate


def _net(rng):
    return RBFNet(rng.normal(0, 1, (6, 3)) + np.array([0, 10, 10]), rng.uniform(0.5, 3, 6),
                  rng.normal(0, 2, 6))


def _ym(net, x):
    h = np.exp(-np.sum((x - net.centres) ** 2, axis=1) / (2 * net.widths**2))
    return float(net.weights @ h), h


def test_rbf_step_is_gradient_descent_with_momentum():
    # Section 4.2.1: w += eta e h + alpha dw_prev, b += eta e w h |X-C|^2/b^3 + ...,
    # c += eta e w h (x - c)/b^2 + ...; checked against the closed forms on random nets.
    rng = np.random.default_rng(0)
    for _ in range(5):
        net = _net(rng)
        x = rng.normal(0, 1, 3) + np.array([0, 10, 10])
        y = 7.0
        c, b, w = net.centres.copy(), net.widths.copy(), net.weights.copy()
        c1, b1, w1 = c - 0.01, b - 0.02, w + 0.03
        ym, jac = rbf_step(x, y, c, b, w, c1.copy(), b1.copy(), w1.copy(), 0.2, 0.05, 1e-3,
                           np.empty(12))
        ym_ref, h = _ym(net, x)
        err = y - ym_ref
        assert ym == pytest.approx(ym_ref, rel=1e-12)
        d2 = np.sum((x - net.centres) ** 2, axis=1)
        w_ref = net.weights + 0.2 * err * h + 0.05 * (net.weights - w1)
        g = err * net.weights * h
        b_ref = net.widths + 0.2 * g * d2 / net.widths**3 + 0.05 * (net.widths - b1)
        c_ref = (net.centres + 0.2 * (g / net.widths**2)[:, None] * (x - net.centres)
                 + 0.05 * (net.centres - c1))
        np.testing.assert_allclose(w, w_ref, rtol=1e-12)
        np.testing.assert_allclose(b, np.maximum(b_ref, 1e-3), rtol=1e-12)
        np.testing.assert_allclose(c, c_ref, rtol=1e-12)
        # The Jacobian estimate is d y_m / d x_1 of the updated net at the old h.
        jac_ref = np.sum(w * h * (c[:, 0] - x[0]) / b**2)
        assert jac == pytest.approx(jac_ref, rel=1e-12)


def test_jacobian_is_the_derivative_of_the_net():
    # With learning off the Jacobian is exactly d y_m / d du: central difference, 1e-6.
    rng = np.random.default_rng(1)
    net = _net(rng)
    x = np.array([0.3, 10.2, 9.9])
    args = (net.centres.copy(), net.widths.copy(), net.weights.copy())
    _, jac = rbf_step(x, 0.0, *args, net.centres.copy(), net.widths.copy(), net.weights.copy(),
                      0.0, 0.0, 1e-3, np.empty(12))
    dx = 1e-6
    step = np.array([dx, 0.0, 0.0])
    num = (_ym(net, x + step)[0] - _ym(net, x - step)[0]) / (2 * dx)
    assert jac == pytest.approx(num, rel=1e-6)


@pytest.mark.parametrize(("torque", "slope"), [(49.0, 0.114), (9.8, 0.05), (30.0, 0.3)])
def test_slope_matched_net(torque, slope):
    # The model-based start outputs the holding torque with the plant's slope at rest.
    net = RBFNet.slope_matched(torque, slope)
    x = np.array([0.0, torque, torque])
    ym, jac = rbf_step(x, torque, net.centres.copy(), net.widths.copy(), net.weights.copy(),
                       net.centres.copy(), net.widths.copy(), net.weights.copy(), 0.0, 0.0,
                       1e-3, np.empty(12))
    assert ym == pytest.approx(torque, rel=1e-9)
    assert jac == pytest.approx(slope, rel=1e-9)
    np.testing.assert_array_equal(RBFNet.from_vector(net.as_vector()).centres, net.centres)


def test_rbf_pid_without_dead_zone_ki_runs_away(setup):
    # Fig. 30: only k_i learning, no dead zone, k_i grows under ripple. Measured (6 seeds,
    # 50 kg, friction and ripple, model-based start): k_i at 8 s is over 10 times its start
    # in every seed; whether the loop diverges is reported in docs/model.md.
    g = paper.rbf_pid_ki_growth(setup, dead_zone=False, only_ki=True, duration_s=8.5)
    ki0 = setup.controller.pid.ki_v_per_nm_s
    ki8 = np.array(g["ki_at_8s"])
    diverged = np.isfinite(g["diverged_at_s"])
    assert np.all(diverged | (ki8 > 10 * ki0))


def test_rbf_pid_with_dead_zone_stays_bounded(setup):
    # Fig. 31: only k_i learning (eta_p = eta_d = 0, as the figure shows it), with the dead
    # zone (literal reading): neither k_i nor the tension run away. Judged as a share of 64
    # noise seeds, not "never" on a few: one run that flips with the last bit of a BLAS
    # kernel must not decide it. Measured (docs/model.md): none of 64 diverges, peaks
    # 1.19 to 1.87 N, k_i at most 437 to 658 V/(N m s), and at 8 s k_i is back at k_i0 in
    # most runs (the literal zone returns it there at every quiet sample).
    seeds = tuple(range(64))
    g = paper.rbf_pid_ki_growth(setup, dead_zone=True, only_ki=True, seeds=seeds)
    bounded = ~np.isfinite(g["diverged_at_s"])
    assert bounded.sum() >= 0.95 * len(seeds)
    assert np.max(np.array(g["peak_error_n"])[bounded]) < 10.0
    ki0 = setup.controller.pid.ki_v_per_nm_s
    assert np.median(g["ki_at_8s"]) == pytest.approx(ki0, rel=0.1)
    # Against Fig. 30 (no dead zone): there k_i is over 10 times its start at 8 s.
    assert np.percentile(g["ki_at_8s"], 95) < 10 * ki0


def test_learning_is_held_in_the_static_stage(setup):
    # No gain moves before the disturbance (static stage, section 4.2.4); the identifier
    # itself learns from the start.
    p = setup.plant(50.0)
    learning = dataclasses.replace(setup.controller.rbf_pid, dead_zone_n=0.0)
    ctrl = setup.controller.rbf_pid_controller(setup.default_net(p), None, learning)

    r = simulate(p, ctrl, setup.scenarios.accel_step(3.5), 0,
                 signals=["kp_v_per_nm", "ki_v_per_nm_s", "kd_v_s_per_nm", "rbf_output_nm"],
                 settings=setup.simulator)
    before = r.time_s < setup.scenarios.step_time_s
    for name, start in (("kp_v_per_nm", 5.0), ("ki_v_per_nm_s", 30.0), ("kd_v_s_per_nm", 0.002)):
        np.testing.assert_allclose(r[name][0, before], start, rtol=1e-12)
        assert np.nanmax(np.abs(r[name][0, ~before] - start)) > 0
