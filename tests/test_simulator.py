"""The closed-loop simulator against the paper (sections 3.3-4.1), closed forms and an
independent discrete-time implementation of the linear loop."""

import dataclasses

import numpy as np
import pytest
import scipy.signal

from lowg.rig import (
    BufferOverride,
    ConfigError,
    FeedForward,
    FrictionParams,
    Harmonic,
    LoopParams,
    RippleParams,
    SimulationError,
    drum_state_space,
    paper,
    simulate,
    tf_torque_over_voltage_minimal,
)
from lowg.rig.scenarios import Scenario, ScenarioConfig


def test_pid_reference_step_fig11(setup):
    # Section 3.3, Fig. 11: peak about 540 N, stable within 1.5 s, zero steady error.
    # Accepted: peak 535..545 N, inside 2 % of 490 N within 1.5 s, |steady error| < 0.01 N.
    step = paper.reference_step(setup)
    assert 535.0 <= step["peak_n"] <= 545.0
    assert step["settle_2pct_s"] <= 1.5
    assert abs(step["steady_error_n"]) < 0.01


@pytest.mark.parametrize("loop", [LoopParams.ideal(), LoopParams(1.0, 0.001, 0.0, np.inf),
                                  LoopParams(2.0, 0.002, 0.0, np.inf),
                                  LoopParams(3.0, 0.0, 0.0, np.inf)])
def test_pid_step_matches_independent_discrete_loop(cfg, loop):
    # The kernel (exact ZOH, 4 substeps, the sensor lag as a state, the delay as a shift of
    # the held voltage) against scipy's ZOH discretisation of the minimal T_L/U transfer
    # function in series with the force sensor's lag 1/(T s + 1), its input delayed by
    # whole periods, closed by the same incremental PID: what the controller saw equal to
    # 1e-6 N.
    p = cfg.rig.at_mass(50.0).replace(friction=FrictionParams.none(), ripple=RippleParams.none(),
                                      loop=loop)
    ctrl = dataclasses.replace(cfg.controller, pid=dataclasses.replace(
        cfg.controller.pid, kd_v_s_per_nm=0.0)).pid_controller()
    ts = ctrl.sample_time_s
    r = simulate(p, ctrl, cfg.scenarios.reference_step(1.0), signals=["tension_measured_n"],
                 settings=cfg.simulator)
    tf = tf_torque_over_voltage_minimal(p)
    lag = loop.force_sensor_lag_s
    den = np.polymul(tf.den, [lag, 1.0]) if lag else tf.den
    ad, bd, cd, _, _ = scipy.signal.cont2discrete(scipy.signal.tf2ss(tf.num, den), ts)
    kp, ki, _ = ctrl.gains.incremental(ts)
    x, u, e1 = np.zeros((ad.shape[0], 1)), 0.0, 0.0
    held = [0.0] * round(loop.delay_periods)  # computed, not yet applied
    radius = p.motor.drum_radius_m
    forces = []
    for _ in range(len(r.time_s)):
        force = (cd @ x).item() / radius
        forces.append(force)
        e = radius * (p.weight_n - force)
        u += kp * (e - e1) + ki * e
        e1 = e
        held.append(u)
        x = ad @ x + bd * held.pop(0)
    np.testing.assert_allclose(r["tension_measured_n"][0], forces, atol=1e-6)


@pytest.mark.parametrize("delay", [1.25, 0.37, 1.8125])
def test_a_fractional_delay_switches_the_held_voltage_inside_the_period(cfg, delay):
    # On a plant step (1.25) and inside one (0.37, 1.8125 periods: the step split in two):
    # the kernel's plant steps against the sampled loop of rig.margins (Phi, B1, B2 of the
    # delay's two parts in one period), closed by the same PI: equal to 1e-6 N.
    from lowg.rig.margins import LoopModel

    loop = LoopParams(delay, 0.0, 0.0, np.inf)
    p = cfg.rig.at_mass(30.0).replace(friction=FrictionParams.none(), ripple=RippleParams.none(),
                                      loop=loop)
    gains = dataclasses.replace(cfg.controller.pid, kd_v_s_per_nm=0.0)
    ctrl = dataclasses.replace(cfg.controller, pid=gains).pid_controller()
    r = simulate(p, ctrl, cfg.scenarios.reference_step(1.0), settings=cfg.simulator)
    m = LoopModel(p, ctrl.sample_time_s)
    kp, ki, _ = gains.incremental(ctrl.sample_time_s)
    n = int(delay)
    x, u, e1 = np.zeros(len(m.c)), 0.0, 0.0
    applied = [0.0] * (n + 2)  # u(k - n - 1) .. u(k)
    forces = []
    for _ in range(len(r.time_s)):
        force = m.c @ x
        forces.append(force)
        e = p.motor.drum_radius_m * (p.weight_n - force)
        u += kp * (e - e1) + ki * e
        e1 = e
        applied = [*applied[1:], u]
        x = m.phi @ x + m.b1 * applied[0] + m.b2 * applied[1]  # u(k - n - 1), u(k - n)
    np.testing.assert_allclose(r["tension_n"][0], forces, atol=1e-6)


@pytest.mark.parametrize(("mass", "back_emf", "ki", "accel"), [
    (50.0, 2.43, 30.0, 0.1), (10.0, 2.43, 30.0, 0.1), (30.0, 1.5, 45.0, -0.05),
    (80.0, 3.2, 20.0, 0.08)])
def test_pid_steady_error_under_accel_step_closed_form(cfg, mass, back_emf, ki, accel):
    # Section 3.6: with PID alone the voltage must ramp at K_e a / r, so the integral
    # leaves e = K_e a / (k_i r) N m of torque error: F error = -K_e a/(k_i r^2).
    # 0.81 N at the paper's values (paper: "about 0.8 N"); tolerance 2 %. The paper's
    # loop: no delay, ideal sensors, no drive limit (80 kg would need 79 V).
    p = cfg.rig.at_mass(mass)
    p = p.replace(friction=FrictionParams.none(), ripple=RippleParams.none(),
                  motor=dataclasses.replace(p.motor, back_emf_v_s_per_rad=back_emf),
                  loop=LoopParams.ideal())
    gains = dataclasses.replace(cfg.controller.pid, ki_v_per_nm_s=ki)
    ctrl = dataclasses.replace(cfg.controller, pid=gains).pid_controller()
    r = simulate(p, ctrl, cfg.scenarios.accel_step(10.0, accel_m_s2=accel), settings=cfg.simulator)
    expected = -back_emf * accel / (ki * p.motor.drum_radius_m**2)
    assert r.tension_error_n[0, -1] == pytest.approx(expected, rel=0.02)


def test_pid_steady_error_paper_value(setup):
    # Fig. 17: about 0.8 N; ours 0.81 N +- 2 %.
    assert abs(paper.accel_step_error(setup, feedforward=False)["steady_error_n"]) == (
        pytest.approx(0.81, rel=0.02))


def test_feedforward_removes_the_steady_error(setup):
    # Section 4.1, Figs. 22-23: with G_H the error stays within 0.01 N after the step
    # (past the unavoidable buffer-inertia jump, 0.5 s on) and over the 0-3 Hz sweep.
    ff = paper.accel_step_error(setup, feedforward=True)
    assert ff["after_jump_n"] <= 0.01
    assert abs(ff["steady_error_n"]) <= 0.01
    assert paper.sweep_error(setup, feedforward=True) <= 0.01
    # ... where PID alone is off by the 0.8 N of the acceleration and more over the sweep.
    assert paper.sweep_error(setup, feedforward=False) > 0.5


def _linear_ripple_std(cfg, p, seconds=200.0, seed=0):
    """Tension std of the sliding drum's linear closed loop (scipy ZOH, incremental PID)
    driven by held ripple alone: an implementation independent of the kernel."""
    ts = cfg.controller.sample_time_s
    a, b, c, d = drum_state_space(p, stuck=False)
    ad, bd, *_ = scipy.signal.cont2discrete((a, b, c[None, :], d[None, :]), ts)
    kp, ki, kd = cfg.controller.pid.incremental(ts)
    hold = round(p.ripple.sample_time_s / ts)
    n = round(seconds / ts)
    tau = np.repeat(np.random.default_rng(seed).standard_normal(n // hold + 1)
                    * p.ripple.std_nm, hold)[:n]
    x, u, e1, e2 = np.zeros(5), 0.0, 0.0, 0.0
    radius = p.motor.drum_radius_m
    out = np.empty(n)
    for k in range(n):
        out[k] = c @ x + d[2] * (tau[k] + tau[max(k - 1, 0)]) / 2  # mean of both sides
        e = -radius * out[k]
        u += kp * (e - e1) + ki * e + kd * (e - 2 * e1 + e2)
        e2, e1 = e1, e
        x = ad @ x + bd[:, 0] * u + bd[:, 2] * tau[k]
    return out.std()


def test_ripple_reaches_tension_only_while_the_drum_turns(cfg, setup):
    # Section 3.5: "about 0.3 N more fluctuation"; accepted 0.25..0.32 N std at 1 kHz at
    # constant speeds of the friction sweep. Also: it is what an independent linear loop
    # gives for held ripple of std 0.245 N m (within 5 %), and exactly nothing reaches the
    # tension while friction holds the drum.
    rip = paper.ripple_effect(setup)
    assert 0.25 <= rip["std_turning_n"] <= 0.32
    assert rip["stuck_while_turning"] == 0.0
    assert rip["std_turning_n"] == pytest.approx(_linear_ripple_std(cfg, setup.plant(50.0)),
                                                 rel=0.05)
    assert rip["held_stuck"] == 1.0
    assert rip["held_effect_n"] == 0.0


def test_ripple_variance_follows_the_band_limited_convention(cfg):
    # variance = power / T_s: the held noise has std sqrt(3e-4/0.005) = 0.245 N m.
    p = cfg.rig.at_mass(50.0)
    r = simulate(p, cfg.controller.pid_controller(), cfg.scenarios.hold(200.0), seeds=3,
                 signals=["ripple_nm"], settings=cfg.simulator)
    assert r["ripple_nm"][0].std() == pytest.approx(p.ripple.std_nm, rel=0.03)
    assert p.ripple.std_nm == pytest.approx(0.2449, rel=1e-3)


@pytest.mark.parametrize(("coulomb_pos", "coulomb_neg", "viscous"), [
    (2.0, 2.0, 0.05), (0.5, 0.4, 0.01), (5.0, 3.6, 0.2), (1.2, 1.56, 0.1)])
def test_sliding_friction_closed_form(cfg, coulomb_pos, coulomb_neg, viscous):
    # At constant load speed v the drum turns at v/r and the motor carries
    # K_T i = r m g + sign(v) F_c,dir + B v/r (rod at rest): checked on the friction sweep
    # 2.5 s after each ramp, over a spread of true friction values, to 1e-4 N m.
    p = cfg.rig.at_mass(40.0).replace(
        friction=FrictionParams(coulomb_pos, coulomb_neg, viscous), ripple=RippleParams.none())
    sc = cfg.scenarios.friction_sweep(40.0)
    r = simulate(p, cfg.controller.pid_controller(), sc, settings=cfg.simulator)
    v, acc = r["load_velocity_m_s"][0], r["load_accel_m_s2"][0]
    last_change = np.maximum.accumulate(np.where(acc != 0, np.arange(len(acc)), 0))
    settled = (np.arange(len(acc)) - last_change > 2500) & (np.abs(v) > 0.01)
    radius, kt = p.motor.drum_radius_m, p.motor.torque_constant_n_m_per_a
    omega = v[settled] / radius
    coulomb = np.where(omega > 0, coulomb_pos, -coulomb_neg)
    expected = radius * p.weight_n + coulomb + viscous * omega
    np.testing.assert_allclose(kt * r["current_a"][0, settled], expected, rtol=0, atol=1e-4)
    omega_sim = r["drum_velocity_rad_s"][0, settled]
    np.testing.assert_allclose(omega_sim, omega, rtol=1e-4)
    np.testing.assert_allclose(r["friction_nm"][0, settled], -(coulomb + viscous * omega_sim),
                               rtol=1e-12)
    assert r["drum_stuck"][0, settled].max() == 0.0


@pytest.mark.parametrize("fraction", [-0.99, 0.0, 0.6, 0.99])
def test_drum_stays_stuck_below_static_friction(cfg, fraction):
    # Equilibrium with the drum stuck carrying a preload below the static friction: with
    # no disturbance the drum never moves and friction carries exactly the preload.
    p = cfg.rig.at_mass(20.0).replace(ripple=RippleParams.none())
    preload = fraction * p.friction.coulomb_pos_nm
    sc = dataclasses.replace(cfg.scenarios.hold(2.0), friction_preload_nm=preload)
    r = simulate(p, cfg.controller.pid_controller(), sc, settings=cfg.simulator)
    assert r["drum_stuck"][0].min() == 1.0
    np.testing.assert_allclose(r["friction_nm"][0], -preload, atol=1e-9)
    np.testing.assert_allclose(r["tension_n"][0], p.weight_n, atol=1e-9)


def test_preload_beyond_static_friction_is_rejected(cfg):
    p = cfg.rig.at_mass(20.0)
    sc = cfg.scenarios.accel_step(preload_nm=2.5)
    message = r"preload 2\.5 N m exceeds the static friction 2 N m"
    with pytest.raises(SimulationError, match=message):
        simulate(p, cfg.controller.pid_controller(), sc, settings=cfg.simulator)


@pytest.mark.parametrize(("jh", "eta", "kh"), [(0.154, 3.846, 68.92), (0.05, 0.5, 30.0),
                                               (0.4, 15.0, 150.0)])
def test_braked_drum_tension_is_the_buffer_alone(cfg, jh, eta, kh):
    # Drum braked: F = T_p - (J_h a + eta_h v + K_h y)/l_a exactly (eq. 13 with
    # theta = -y/l_a), for any buffer constants; the chirp of the buffer excitation. The
    # acceleration is held per plant step (its value and slope at the period's middle), so a
    # sample sees the mean of the last step's before it and the first step's after it.
    rig = dataclasses.replace(cfg.rig, buffer_override=BufferOverride(jh, eta, kh, 30.0))
    p = rig.at_mass(30.0)
    sc = cfg.scenarios.buffer_excitation(10.0)
    r = simulate(p, cfg.controller.open_loop(), sc, settings=cfg.simulator)
    v, y = (r[s][0] for s in ("load_velocity_m_s", "load_position_m"))
    ts, n_sub = cfg.controller.sample_time_s, cfg.simulator.plant_substeps
    mid = r.time_s + 0.5 * ts
    a_mid, jerk = sc.load_accel(mid, np.random.default_rng(0)), sc.load_jerk(mid)
    first = a_mid + (0.5 / n_sub - 0.5) * ts * jerk  # the first plant step of each period
    last = a_mid + (0.5 - 0.5 / n_sub) * ts * jerk
    a_sample = 0.5 * (first + np.concatenate([first[:1], last[:-1]]))
    expected = p.weight_n - (jh * a_sample + eta * v + kh * y) / p.rod_length_m
    np.testing.assert_allclose(r["tension_n"][0], expected, atol=1e-9)
    assert r["drum_velocity_rad_s"][0].max() == 0.0
    assert np.abs(r["rod_angle_rad"][0]).max() < np.radians(10)  # within the rod's +-10 deg


def test_halving_the_plant_step_moves_the_friction_peak_less_than_10mN(cfg):
    # Issue 2, item 8: case 4 with friction (equilibrium, 0.1 m/s^2 step at 3 s, PID).
    p = cfg.rig.at_mass(50.0).replace(ripple=RippleParams.none())
    sc = cfg.scenarios.accel_step()
    peaks = []
    for substeps in (cfg.simulator.plant_substeps, 2 * cfg.simulator.plant_substeps):
        r = simulate(p, cfg.controller.pid_controller(), sc,
                     settings=dataclasses.replace(cfg.simulator, plant_substeps=substeps))
        peaks.append(np.abs(r.tension_error_n[0]).max())
    assert abs(peaks[0] - peaks[1]) < 0.01


def test_friction_response_is_mirror_symmetric(setup):
    # Symmetric Coulomb friction: load rising with preload +x mirrors load falling with
    # preload -x exactly (the model is odd about the equilibrium).
    up = paper.accel_step_error(setup, feedforward=False, friction=True, preload_nm=0.7)
    down = paper.accel_step_error(setup, feedforward=False, friction=True, preload_nm=-0.7,
                                  accel_m_s2=-0.1)
    assert up["peak_n"] == pytest.approx(down["peak_n"], rel=1e-9)
    assert up["steady_error_n"] == pytest.approx(-down["steady_error_n"], rel=1e-9)
    # A preload against the motion delays breakaway: a larger deviation.
    against = paper.accel_step_error(setup, feedforward=False, friction=True, preload_nm=-0.7)
    assert against["peak_n"] > up["peak_n"] + 0.5


def _rbf_controllers(cfg, setup, p, n):
    ff = FeedForward.from_motor(p.motor)
    base = setup.default_net(p)
    out = []
    for j in range(n):
        net = type(base)(base.centres + 0.1 * j, base.widths * (1 + 0.05 * j), base.weights)
        out.append(cfg.controller.rbf_pid_controller(net, ff))
    return out


def test_batch_equals_single_runs_and_seeds(cfg, setup):
    # Issue 2, item 9: a batch of N candidates is exactly the N single runs; the same
    # seed gives identical traces, another seed different ones.
    plants = [cfg.rig.at_mass(m) for m in (10.0, 30.0, 50.0)]
    p = plants[2].replace(ripple=dataclasses.replace(
        plants[2].ripple, harmonics=(Harmonic(6, 0.1, 0.3),)))
    plants = [*plants, p]
    ctrls = [cfg.controller.pid_controller(), *_rbf_controllers(cfg, setup, plants[1], 3)]
    sc = cfg.scenarios.paper_validation(4.0)
    seeds = [4, 5, 6, 7]
    batch = simulate(plants, ctrls, sc, seeds, settings=cfg.simulator)
    for j in range(4):
        single = simulate(plants[j], ctrls[j], sc, seeds[j], settings=cfg.simulator)
        for name, trace in batch.traces.items():
            np.testing.assert_array_equal(trace[j], single[name][0], err_msg=name)
    again = simulate(plants, ctrls, sc, seeds, settings=cfg.simulator)
    np.testing.assert_array_equal(again["tension_n"], batch["tension_n"])
    other = simulate(plants, ctrls, sc, [s + 100 for s in seeds], settings=cfg.simulator)
    assert np.all(np.nanmax(np.abs(other["tension_n"] - batch["tension_n"]), axis=1) > 0.05)


def test_a_row_that_learns_nothing_applies_the_same_without_its_identifier(cfg, setup):
    # The kernel runs a fixed RBF-PID row's identifier only where its output is recorded
    # (every gain step is 0 e J x = 0): what it applies is the same to the bit either way,
    # and a learning row's identifier still moves its gains.
    plant = cfg.rig.at_mass(30.0)
    learning = cfg.controller.rbf_pid
    fixed = dataclasses.replace(learning, eta_p=0.0, eta_i=0.0, eta_d=0.0)
    net = setup.default_net(plant)
    ff = FeedForward.from_motor(plant.motor)
    ctrls = [cfg.controller.rbf_pid_controller(net, ff, ls) for ls in (fixed, learning)]
    sc = cfg.scenarios.paper_validation(4.0)
    kept = ["tension_n", "voltage_v", "kp_v_per_nm", "kd_v_s_per_nm"]
    quiet = simulate(plant, ctrls, sc, 3, signals=kept, settings=cfg.simulator)
    heard = simulate(plant, ctrls, sc, 3, signals=[*kept, "rbf_output_nm"],
                     settings=cfg.simulator)
    for name in kept:
        np.testing.assert_array_equal(quiet[name], heard[name], err_msg=name)
    assert np.ptp(heard["rbf_output_nm"][0]) > 0.1  # the fixed row's identifier ran here
    assert np.ptp(quiet["kp_v_per_nm"][0]) == 0.0
    learned = quiet["kp_v_per_nm"][1]
    assert np.nanmax(learned) > np.nanmin(learned)  # the learning row's gains moved


def test_sensors_do_not_change_the_ripple_draw(cfg):
    # Independent streams: switching the sensor model on keeps the ripple realisation (the
    # sensors without lag, so that what the controller reads is the tension plus noise).
    p = cfg.rig.at_mass(50.0)
    p = p.replace(loop=p.loop.replace(force_sensor_lag_s=0.0))
    sc = cfg.scenarios.friction_sweep(20.0)
    a = simulate(p, cfg.controller.pid_controller(), sc, 9, signals=["ripple_nm", "tension_n"],
                 settings=cfg.simulator)
    b = simulate(p, cfg.controller.pid_controller(), sc, 9, sensors=cfg.sensors,
                 signals=["ripple_nm", "tension_n", "tension_measured_n"], settings=cfg.simulator)
    stuck_free = a["ripple_nm"][0] != 0
    assert stuck_free.any()
    np.testing.assert_array_equal(a["ripple_nm"], b["ripple_nm"])
    noise = b["tension_measured_n"][0] - b["tension_n"][0]
    assert noise.std() == pytest.approx(cfg.sensors.force_noise_std_n, rel=0.05)


def test_harmonic_ripple_is_angle_locked(cfg):
    # A harmonic of order k: ripple = A sin(k theta_d + phi) at the recorded drum angle.
    h = Harmonic(order=6, amplitude_nm=0.2, phase_rad=0.4)
    p = cfg.rig.at_mass(30.0)
    p = p.replace(ripple=RippleParams(0.0, 0.005, (h,)))
    r = simulate(p, cfg.controller.pid_controller(), cfg.scenarios.friction_sweep(30.0),
                 settings=cfg.simulator)
    theta = r["drum_angle_rad"][0]
    np.testing.assert_allclose(r["ripple_nm"][0], 0.2 * np.sin(6 * theta + 0.4), atol=1e-12)


def test_unknown_scenario_and_signal_are_clear_errors(cfg):
    with pytest.raises(ConfigError, match="unknown scenario 'jump'"):
        ScenarioConfig().by_name("jump")
    with pytest.raises(SimulationError, match="unknown signal 'tension'"):
        simulate(cfg.rig.at_mass(10.0), cfg.controller.pid_controller(),
                 Scenario("s", 0.1), signals=["tension"], settings=cfg.simulator)
