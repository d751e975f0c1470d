"""Transfer functions against sections 3.1 and 4.3, and the state-space model behind the kernel."""


import numpy as np
import pytest
import scipy.signal

from lowg.rig import (
    discretise,
    drum_state_space,
    one_sample_slope_nm_per_v,
    tf_buffer,
    tf_torque_over_voltage,
    tf_torque_over_voltage_minimal,
)


def test_buffer_transfer_function_50kg(cfg):
    # Eq. (15): Delta T / y'' = -(1.18 s^2 + 29.58 s + 530.1)/s^2; within 0.5 %.
    tf = tf_buffer(cfg.rig.at_mass(50.0))
    np.testing.assert_allclose(-tf.num, [1.18, 29.58, 530.1], rtol=5e-3)
    np.testing.assert_array_equal(tf.den, [1.0, 0.0, 0.0])


G0_NUM = [143.9061, 73551.0, 1789200.0, 20443000.0]  # section 4.3, 10 kg, as printed
G0_DEN = [1.0, 979.4, 272120.0, 15769000.0, 15769000.0]


def test_g0_10kg_as_printed(cfg):
    # Section 4.3: numerator and the first four denominator coefficients within 0.5 %.
    tf = tf_torque_over_voltage(cfg.rig.at_mass(10.0))
    np.testing.assert_allclose(tf.num, G0_NUM, rtol=5e-3)
    np.testing.assert_allclose(tf.den[:4], G0_DEN[:4], rtol=5e-3)


def test_g0_last_coefficient_is_a_copying_slip(cfg):
    # The printed s^0 coefficient repeats the printed s^1 one. The model gives
    # (R/L) * R r^2 K_h / (L (l_a J + r^2 J_h)), which is also what makes the DC gain
    # K_T/R (the printed numerator's DC gain over the printed s^0 is 1.296, not 1.292).
    p = cfg.rig.at_mass(10.0)
    m = p.motor
    r, la = m.drum_radius_m, p.rod_length_m
    a1 = m.inductance_h * (la * m.inertia_kg_m2 + r * r * p.buffer_inertia_kg_m)
    closed_form = (m.resistance_ohm / m.inductance_h) * (
        m.resistance_ohm * r * r * p.buffer_stiffness_n_per_rad / a1)
    tf = tf_torque_over_voltage(p)
    assert tf.den[-1] == pytest.approx(closed_form, rel=1e-12)
    assert G0_DEN[-1] == G0_DEN[-2]
    assert tf.den[-1] == pytest.approx(tf.den[-2], rel=5e-3)  # close, so a slip is plausible
    assert tf.dc_gain() == pytest.approx(m.torque_constant_n_m_per_a / m.resistance_ohm, rel=1e-12)


@pytest.mark.parametrize("mass", [10.0, 30.0, 50.0, 100.0])
def test_quartic_is_minimal_times_electrical_factor(cfg, mass):
    p = cfg.rig.at_mass(mass)
    quartic, minimal = tf_torque_over_voltage(p), tf_torque_over_voltage_minimal(p)
    factor = [1.0, p.motor.resistance_ohm / p.motor.inductance_h]
    np.testing.assert_allclose(quartic.num, np.polymul(minimal.num, factor), rtol=1e-12)
    np.testing.assert_allclose(quartic.den, np.polymul(minimal.den, factor), rtol=1e-12)


def test_state_space_matches_transfer_function(cfg):
    # The simulator's drum model (sliding, no load motion) has the transfer function
    # T_L/U = r (C (sI - A)^-1 B_u): compare frequency responses at 0.1..1000 rad/s.
    p = cfg.rig.at_mass(50.0).replace(friction=type(cfg.rig.friction).none())
    a, b, c, _ = drum_state_space(p, stuck=False)
    w = np.logspace(-1, 3, 40)
    tf = tf_torque_over_voltage_minimal(p)
    _, h_tf = scipy.signal.freqs(tf.num, tf.den, w)
    h_ss = np.array([p.motor.drum_radius_m * c @ np.linalg.solve(1j * wk * np.eye(5) - a, b[:, 0])
                     for wk in w])
    np.testing.assert_allclose(h_ss, h_tf, rtol=1e-9)


def test_one_sample_slope(cfg):
    # The plant's one-sample slope d T_L(k+1)/d U(k) at 1 kHz is about 0.11 N m/V
    # (paper-notes), and equals the first Markov parameter of the ZOH-discretised TF
    # (which, as the paper's, has no friction: compared without).
    p = cfg.rig.at_mass(50.0).replace(friction=type(cfg.rig.friction).none())
    slope = one_sample_slope_nm_per_v(p, 1e-3)
    tf = tf_torque_over_voltage_minimal(p)
    ss = scipy.signal.StateSpace(*scipy.signal.tf2ss(tf.num, tf.den))
    _, bd = discretise(ss.A, ss.B, 1e-3)
    markov = (ss.C @ bd).item() + ss.D.item()
    assert slope == pytest.approx(markov, rel=1e-6)
    assert slope == pytest.approx(0.11, abs=0.01)
