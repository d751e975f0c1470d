"""The linearised rig (section 3.2): transfer functions and the drum state-space model.

Small rod angles, drum sliding (friction other than viscous left out). With
Z(s) = r^2 (J_h s^2 + eta_h s + K_h) / l_a, the sling torque T_L = r F over voltage is

    T_L/U = K_T Z / ((L s + R)(J s^2 + Z) + K_T K_e s)            (minimal, third order)

The paper prints it with the common factor (L s + R) in numerator and denominator
(its equation 24, the "quartic form"); both are given here, normalised so the leading
denominator coefficient is 1 as in the printed G0(s).
"""

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .params import RigParams

__all__ = [
    "N_STATES",
    "TransferFunction",
    "discretise",
    "drum_state_space",
    "loop_state_space",
    "one_sample_slope_nm_per_v",
    "tf_buffer",
    "tf_torque_over_voltage",
    "tf_torque_over_voltage_minimal",
]

# State of the drum model: armature current, drum speed, drum angle, load height, load speed.
STATE = ("current_a", "drum_velocity_rad_s", "drum_angle_rad", "load_position_m",
         "load_velocity_m_s")
# The loop's plant adds the force sensor's reading minus T_p (N) and the accelerometer's
# reading (m/s^2), each a first-order lag (rig.loop).
N_STATES = 7
FORCE_SENSOR, ACCEL_SENSOR = 5, 6
# Inputs, held over a step: voltage, load acceleration, the other drum torques.
INPUT = ("voltage_v", "load_accel_m_s2", "drum_torque_nm")


@dataclass(frozen=True, eq=False)
class TransferFunction:
    """num(s)/den(s), coefficients highest power first."""

    num: np.ndarray
    den: np.ndarray

    def to_scipy(self):
        """The same as a :class:`scipy.signal.TransferFunction`."""
        import scipy.signal  # 1 s to import: only where it is used

        return scipy.signal.TransferFunction(self.num, self.den)

    def as_dict(self) -> dict[str, list[float]]:
        """``{"num": [...], "den": [...]}`` for JSON."""
        return {"num": self.num.tolist(), "den": self.den.tolist()}

    def dc_gain(self) -> float:
        """num(0)/den(0)."""
        return float(self.num[-1] / self.den[-1])


def _normalised(num: np.ndarray, den: np.ndarray) -> TransferFunction:
    return TransferFunction(np.asarray(num) / den[0], np.asarray(den) / den[0])


def tf_torque_over_voltage_minimal(p: RigParams) -> TransferFunction:
    """T_L(s)/U(s), N m/V, third order (the common factor L s + R cancelled)."""
    m = p.motor
    r, la = m.drum_radius_m, p.rod_length_m
    z = r * r * np.array([p.buffer_inertia_kg_m, p.buffer_damping_n_s_per_rad,
                          p.buffer_stiffness_n_per_rad])  # l_a Z(s)
    electrical = np.array([m.inductance_h, m.resistance_ohm])
    mech = np.polyadd(la * np.array([m.inertia_kg_m2, 0.0, 0.0]), z)
    back_emf = la * m.torque_constant_n_m_per_a * m.back_emf_v_s_per_rad
    den = np.polyadd(np.polymul(electrical, mech), back_emf * np.array([1.0, 0.0]))
    return _normalised(m.torque_constant_n_m_per_a * z, den)


def tf_torque_over_voltage(p: RigParams) -> TransferFunction:
    """T_L(s)/U(s) in the printed fourth-order form: the minimal one times (s + R/L)/(s + R/L)."""
    minimal = tf_torque_over_voltage_minimal(p)
    factor = np.array([1.0, p.motor.resistance_ohm / p.motor.inductance_h])
    return TransferFunction(np.polymul(minimal.num, factor), np.polymul(minimal.den, factor))


def tf_buffer(p: RigParams) -> TransferFunction:
    """Delta T(s) / y_d''(s) with the drum held: -(J_h s^2 + eta_h s + K_h)/(l_a s^2), N s^2/m."""
    num = -np.array([p.buffer_inertia_kg_m, p.buffer_damping_n_s_per_rad,
                     p.buffer_stiffness_n_per_rad]) / p.rod_length_m
    return TransferFunction(num, np.array([1.0, 0.0, 0.0]))


def drum_state_space(p: RigParams, *, stuck: bool) -> tuple[np.ndarray, ...]:
    """Continuous (A, B, C, D): x' = A x + B u and F - T_p = C x + D u; x = STATE, u = INPUT.

    Sliding (viscous friction in A; Coulomb, ripple and -r T_p enter as drum torque tau):
        L i'     = U - R i - K_e w
        J_eff w' = K_T i - (B + r^2 eta_h/l_a) w - (r^2 K_h/l_a) th_d + (r K_h/l_a) y
                   + (r eta_h/l_a) v + (r J_h/l_a) a + tau
        th_d' = w,  y' = v,  v' = a
    Tension, from the rod angle th = (r th_d - y)/l_a (section 3.2):
        F - T_p = J_h th'' + eta_h th' + K_h th,  th'' = (r w' - a)/l_a
    Stuck, the drum rows are zero and w = w' = 0.
    """
    m = p.motor
    r, la = m.drum_radius_m, p.rod_length_m
    jh, eh, kh = p.buffer_inertia_kg_m, p.buffer_damping_n_s_per_rad, p.buffer_stiffness_n_per_rad
    jeff = p.effective_inertia_kg_m2
    a = np.zeros((5, 5))
    b = np.zeros((5, 3))
    a[0, 0] = -m.resistance_ohm / m.inductance_h
    b[0, 0] = 1.0 / m.inductance_h
    a[3, 4] = 1.0
    b[4, 1] = 1.0
    if not stuck:
        a[0, 1] = -m.back_emf_v_s_per_rad / m.inductance_h
        a[1] = np.array([m.torque_constant_n_m_per_a, -(p.friction.viscous_nm_s_per_rad
                         + r * r * eh / la), -r * r * kh / la, r * kh / la, r * eh / la]) / jeff
        b[1, 1:] = np.array([r * jh / la, 1.0]) / jeff
        a[2, 1] = 1.0
    c = (r * jh / la) * a[1] + np.array([0.0, r * eh / la, r * kh / la, -kh / la, -eh / la])
    d = (r * jh / la) * b[1] + np.array([0.0, -jh / la, 0.0])
    return a, b, c, d


def discretise(a: np.ndarray, b: np.ndarray, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: x(k+1) = Ad x(k) + Bd u(k)."""
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = a, b
    e = scipy.linalg.expm(block * step_s)
    return e[:n, :n], e[:n, n:]


def one_sample_slope_nm_per_v(p: RigParams, sample_time_s: float) -> float:
    """d T_L(k+1) / d U(k) of the sliding drum, N m/V: what the RBF Jacobian estimates."""
    a, b, c, _ = drum_state_space(p, stuck=False)
    _, bd = discretise(a, b, sample_time_s)
    return float(p.motor.drum_radius_m * c @ bd[:, 0])


def loop_state_space(p: RigParams, *, stuck: bool) -> tuple[np.ndarray, ...]:
    """Continuous (A, B, c, d, c_m) of plant ``p`` with its sensors.

    State: the drum model's five, then the two sensor states; inputs [U, a, tau] as in
    :func:`rig.linear.drum_state_space`. ``F - T_p = c x + d u`` is the true tension (with
    feedthrough of the held inputs), ``F_m - T_p = c_m x`` the force sensor's reading where
    it lags (``c_m`` is None for an ideal sensor: the reading is the tension). An ideal
    sensor's state row is zero.
    """
    a5, b5, c5, d5 = drum_state_space(p, stuck=stuck)
    a = np.zeros((N_STATES, N_STATES))
    b = np.zeros((N_STATES, 3))
    a[:5, :5], b[:5] = a5, b5
    c = np.concatenate([c5, [0.0, 0.0]])
    tf, ta = p.loop.force_sensor_lag_s, p.loop.accel_sensor_lag_s
    c_m = None
    if tf > 0:
        a[FORCE_SENSOR] = c / tf
        a[FORCE_SENSOR, FORCE_SENSOR] = -1.0 / tf
        b[FORCE_SENSOR] = d5 / tf
        c_m = np.zeros(N_STATES)
        c_m[FORCE_SENSOR] = 1.0
    if ta > 0:
        a[ACCEL_SENSOR, ACCEL_SENSOR] = -1.0 / ta
        b[ACCEL_SENSOR, 1] = 1.0 / ta
    return a, b, c, d5, c_m
