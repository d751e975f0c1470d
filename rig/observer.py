"""A disturbance observer on the identified model: a steady-state Kalman filter that
estimates the lumped drum torque d (friction, ripple, model error) from the tension, the
motor current and the drum angle, and a partial cancellation of it in the voltage.

The observer's model is the loop's linear plant (:func:`rig.linear.loop_state_space`, the
drum sliding) as the controller believes it: its drum's five states (current, drum speed and
angle, load height and speed), the force sensor's lag state where the sensor lags, and d as
a random walk. Per control period T_s, from the sample t_k to t_{k+1},

    z(k+1) = A z(k) + b_old u(k-n-1) + b_new u(k-n) + b_a a_m(k) + b_tau (-r F_ref(k))

with the loop's delay n + f periods (the voltage computed n + 1 periods earlier held for
the first f of the period, then the one of n periods earlier: exact zero-order-hold steps,
as the margins model the loop), a_m the measured load acceleration held over the period and
the known drum torque -r F_ref (the linear model is about the tension F_ref: the setpoint
is the tension the rod holds at its reference angle). The voltages are the controller's own,
kept for the delay. The measurements are

    y = [F_m - F_ref, i, theta] = C z + D [a_m, -r F_ref]

(D non-zero for a force sensor without lag: the tension feeds through the held inputs),
with the drum angle counted from its value at the first sample. The observer starts at rest
where the first sample says, z(0) = Z0 [F_m - F_ref, i, F_ref]: the drum and load still,
the rod at the angle the measured tension holds, d the torque that balances the drum there.
The filter's gain K is the steady-state Kalman gain of the current estimate (the Riccati
equation solved offline, here: the table carries A, the b's, C, D, K and Z0 only):

    z(k|k) = z(k|k-1) + K (y(k) - C z(k|k-1) - D w(k)),   z(k+1|k) = A z(k|k) + ...

Noise model: d a random walk of intensity ``disturbance_rate_nm_per_sqrt_s`` (the tuned
knob: higher follows the ripple faster, and lets the sensors' noise through), the load
acceleration's input noise, and the measurements' noise from the rig's sensors.

The compensation, partial (``gain`` < 1: a full cancellation fights the delay), with a lead
on the current's rise through the winding (``current_lead``):

    tau_c(k) = -gain d(k|k),   dU(k) = (R/K_T) (tau_c(k) + current_lead (tau_c(k) - tau_c(k-1)))

added to the PID's and the feed-forward's voltage, outside the PID's integrator.
"""

import math
from dataclasses import dataclass

import numba
import numpy as np
import scipy.linalg

from lowg.core.errors import ConfigError
from lowg.core.fields import param, validate

from .linear import FORCE_SENSOR, discretise, loop_state_space
from .params import RigParams
from .sensors import SensorModel

__all__ = ["COLUMNS", "N_MEASURED", "N_OBSERVER", "ObserverMatrices", "ObserverSettings",
           "compensate", "correct", "design", "from_columns", "predict", "start",
           "to_columns", "whole_delay_periods"]

N_OBSERVER = 7  # drum states (5), the force sensor's lag, the disturbance d
N_MEASURED = 3  # tension minus reference, current, drum angle
DISTURBANCE = N_OBSERVER - 1
# Floors of the measurement noise the filter assumes, so that an ideal sensor still makes
# a well-posed Riccati equation: N, A, rad.
_NOISE_FLOOR = (1e-3, 1e-4, 1e-6)


@dataclass(frozen=True)
class ObserverSettings:
    """What is tuned of the observer: the disturbance's random-walk intensity, the share of
    it cancelled and the current lead."""

    disturbance_rate_nm_per_sqrt_s: float = param(lo=0.0, lo_open=True, hi=1e6,
                                                  unit="N m/sqrt(s)")
    gain: float = param(lo=0.0, hi=1.0)  # k_dob
    current_lead: float = param(lo=0.0, hi=100.0)  # c_L, control periods

    def __post_init__(self) -> None:
        validate(self, "observer")


@dataclass(frozen=True, eq=False)
class ObserverMatrices:
    """The observer as a controller runs it (all a table carries of it).

    a: (7, 7); b_voltage: (7, 2), the voltages u(k-n-1), u(k-n); b_known: (7, 2), a_m and
    -r F_ref; c: (3, 7); d_known: (3, 2); k: (7, 3), the filter gain; start: (7, 3), Z0;
    delay_periods: the whole periods n of the loop's delay the model has; then the
    compensation's gain, lead and R/K_T (A/(N m) times ohm: V per N m)."""

    a: np.ndarray
    b_voltage: np.ndarray
    b_known: np.ndarray
    c: np.ndarray
    d_known: np.ndarray
    k: np.ndarray
    start: np.ndarray
    delay_periods: int
    gain: float
    current_lead: float
    volt_per_nm: float

    def __post_init__(self) -> None:
        no, nm = N_OBSERVER, N_MEASURED
        want = {"a": (no, no), "b_voltage": (no, 2), "b_known": (no, 2), "c": (nm, no),
                "d_known": (nm, 2), "k": (no, nm), "start": (no, 3)}
        for name, shape in want.items():
            v = getattr(self, name)
            if v.shape != shape or not np.all(np.isfinite(v)):
                raise ConfigError(f"observer {name}: shape {v.shape} (want {shape}) or "
                                  "values not finite")
        if not 0 <= self.delay_periods <= 10:
            raise ConfigError(f"observer delay {self.delay_periods} periods is outside 0..10")
        for name, lo, hi in (("gain", 0.0, 1.0), ("current_lead", 0.0, 100.0),
                             ("volt_per_nm", 1e-9, 1e6)):
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ConfigError(f"observer {name} = {v:g} is outside {lo:g}..{hi:g}")

    def kernel_rows(self) -> np.ndarray:
        """Packed as the kernel reads it (rig.kernel): per state row A | b_voltage |
        b_known | K | Z0, then per measurement row C | D."""
        no = N_OBSERVER
        rows = np.zeros((no + N_MEASURED, no + 10))
        rows[:no] = np.hstack([self.a, self.b_voltage, self.b_known, self.k, self.start])
        rows[no:, :no + 2] = np.hstack([self.c, self.d_known])
        return rows

    # Its linear model, for the margins' loop (rig.margins.LoopModel.observer_loop), in the
    # deviations about the operating point (the known inputs a_m and -r F_ref at zero).

    def linear_correct(self, z: np.ndarray, y: np.ndarray, tau_c_prev: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(zc, dU, tau_c) from the priors ``z`` (7, m), the measurements ``y`` (3, m) and
        the compensated torques one sample ago (m,): as :func:`correct` and
        :func:`compensate`, column by column."""
        zc = z + self.k @ (y - self.c @ z)
        tau_c = -self.gain * zc[-1]
        return zc, self.volt_per_nm * (tau_c + self.current_lead * (tau_c - tau_c_prev)), tau_c

    def linear_predict(self, zc: np.ndarray, past: np.ndarray) -> np.ndarray:
        """The priors of the next sample from ``zc`` (7, m) and the computed voltages
        ``past`` (u(k), u(k-1), .. by row, m columns): as :func:`predict`."""
        n = self.delay_periods
        return (self.a @ zc + np.outer(self.b_voltage[:, 0], past[n + 1])
                + np.outer(self.b_voltage[:, 1], past[n]))

    def estimate_response(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """T_y (w, 3) and T_u (w,): the current estimate of d per measurement and per the
        voltage it is fed (its own, through the delay), at the points ``z`` = e^{j w T_s}."""
        no, n = len(self.a), self.delay_periods
        ikc = np.eye(no) - self.k @ self.c
        resolvent = np.linalg.inv(z[:, None, None] * np.eye(no) - self.a @ ikc)
        row = ikc[-1] @ resolvent  # e_d (I - K C) (zI - A (I - K C))^-1, (w, no)
        t_y = row @ (self.a @ self.k) + self.k[-1]
        drive = (self.b_voltage[:, 0] * z[:, None] ** -(n + 1)
                 + self.b_voltage[:, 1] * z[:, None] ** -n)
        return t_y, np.einsum("wi,wi->w", row, drive)

    def compensation_response(self, z: np.ndarray) -> np.ndarray:
        """H(z), V per N m of the estimate: dU = H d, at the points ``z`` = e^{j w T_s}."""
        return -self.gain * self.volt_per_nm * (1.0 + self.current_lead * (1.0 - 1.0 / z))

    def kernel_scalars(self) -> tuple[float, ...]:
        """Its scalars as the kernel reads them (rig.kernel, C_OBS..C_VPT): on, the whole
        periods of delay of its model, the compensation's gain, lead and R/K_T."""
        return 1.0, float(self.delay_periods), self.gain, self.current_lead, self.volt_per_nm


# The observer's law as the kernel runs it (rig.kernel._run_one; the firmware's
# lowg_observer.c in the same order, to the bit), on the rows of kernel_rows.

@numba.njit(cache=True, inline="always")
def _dot(row, x):
    acc = 0.0
    for i in range(N_OBSERVER):
        acc += row[i] * x[i]
    return acc


@numba.njit(cache=True, inline="always")
def start(rows, z, deviation_n, current_a, reference_n):
    """z <- Z0 [F_m - F_ref, i, F_ref]: at rest where the first sample says."""
    no = N_OBSERVER
    for q in range(no):
        row = rows[q]
        z[q] = row[no + 7] * deviation_n + row[no + 8] * current_a + row[no + 9] * reference_n


@numba.njit(cache=True, inline="always")
def correct(rows, z, zc, innov, meas, accel_m, tau_known):
    """zc <- the current estimate from the prior z and the measurements ``meas`` (tension
    minus reference N, current A, drum angle rad); innov: scratch (3,)."""
    no = N_OBSERVER
    for q in range(N_MEASURED):
        row = rows[no + q]
        innov[q] = meas[q] - _dot(row, z) - row[no] * accel_m - row[no + 1] * tau_known
    for q in range(no):
        row = rows[q]
        zc[q] = z[q] + (row[no + 4] * innov[0] + row[no + 5] * innov[1] + row[no + 6] * innov[2])


@numba.njit(cache=True, inline="always")
def compensate(gain, lead, volt_per_nm, d_hat, tau_c_prev):
    """(dU V, tau_c N m): the compensation of the estimate ``d_hat``, N m."""
    tau_c = -gain * d_hat
    return volt_per_nm * (tau_c + lead * (tau_c - tau_c_prev)), tau_c


@numba.njit(cache=True, inline="always")
def predict(rows, z, zc, u_old, u_now, accel_m, tau_known):
    """z <- the prior of the next sample from zc and this period's inputs (the voltages
    u(k-n-1), u(k-n), V)."""
    no = N_OBSERVER
    for q in range(no):
        row = rows[q]
        z[q] = (_dot(row, zc) + row[no] * u_old + row[no + 1] * u_now + row[no + 2] * accel_m
                + row[no + 3] * tau_known)


# The observer in a gain table's row (lowg-gains/3): each matrix element a column named
# obs_<matrix>_<row>_<column>, SI units of the states and inputs (docs/controller.md), then
# the compensation's constants.
MATRICES = {"a": ("obs_a", N_OBSERVER, N_OBSERVER), "b_voltage": ("obs_bv", N_OBSERVER, 2),
            "b_known": ("obs_bk", N_OBSERVER, 2), "c": ("obs_c", N_MEASURED, N_OBSERVER),
            "d_known": ("obs_dk", N_MEASURED, 2), "k": ("obs_k", N_OBSERVER, N_MEASURED),
            "start": ("obs_z0", N_OBSERVER, 3)}
SCALARS = {"gain": ("obs_gain", "1"), "current_lead": ("obs_current_lead", "periods"),
           "volt_per_nm": ("obs_volt_per_nm", "V/(N m)")}
COLUMNS: dict[str, str] = {
    **{f"{prefix}_{i}_{j}": "SI" for prefix, rows, cols in MATRICES.values()
       for i in range(rows) for j in range(cols)},
    **dict(SCALARS.values()),
}


def to_columns(ob: ObserverMatrices) -> dict[str, float]:
    """The observer as a row's columns (:data:`COLUMNS`)."""
    out = {f"{prefix}_{i}_{j}": float(getattr(ob, name)[i, j])
           for name, (prefix, rows, cols) in MATRICES.items()
           for i in range(rows) for j in range(cols)}
    return {**out, **{col: float(getattr(ob, name)) for name, (col, _) in SCALARS.items()}}


def from_columns(row: dict, delay_periods: int) -> ObserverMatrices:
    """The observer of a row's columns, its model's delay ``delay_periods`` whole periods."""
    mats = {name: np.array([[row[f"{prefix}_{i}_{j}"] for j in range(cols)]
                            for i in range(rows)], dtype=float)
            for name, (prefix, rows, cols) in MATRICES.items()}
    return ObserverMatrices(**mats, delay_periods=int(delay_periods),
                            **{name: float(row[col]) for name, (col, _) in SCALARS.items()})


def whole_delay_periods(delay_periods: float) -> int:
    """The whole control periods n of a loop's delay n + f (f in [0, 1))."""
    return math.floor(delay_periods + 1e-12)


def _model(plant: RigParams, ts: float):
    """Continuous (A, B) of the observer's state with inputs [U, a, tau], (C, D), and
    whether the force sensor lags."""
    a7, b7, c7, d7, c_m = loop_state_space(plant, stuck=False)
    keep = list(range(FORCE_SENSOR + 1))  # the accelerometer's state is not the observer's
    no = N_OBSERVER
    a = np.zeros((no, no))
    b = np.zeros((no, 3))
    a[:-1, :-1] = a7[np.ix_(keep, keep)]
    a[:-1, DISTURBANCE] = b7[keep, 2]  # d is a drum torque
    b[:-1] = b7[keep]
    c = np.zeros((N_MEASURED, no))
    d = np.zeros((N_MEASURED, 3))
    if c_m is not None:
        c[0, :-1] = c_m[keep]
    else:
        c[0, :-1], c[0, DISTURBANCE] = c7[keep], d7[2]
        d[0] = d7
    c[1, 0] = 1.0
    c[2, 2] = 1.0
    return a, b, c, d, c_m is not None


def _rest(plant: RigParams, ac: np.ndarray, bc: np.ndarray, lags: bool) -> np.ndarray:
    """Z0 (7, 3): the state at rest (drum, load and rod still; the drum angle 0) with the
    tension deviation, the current and the reference of the columns: the load height that
    puts the rod where that tension is, and d balancing the drum there."""
    _, _, c7, d7, _ = loop_state_space(plant, stuck=False)
    r = plant.motor.drum_radius_m
    y, d = 3, DISTURBANCE
    out = np.zeros((N_OBSERVER, 3))
    for col, (tension, current, reference) in enumerate(np.eye(3)):
        tau_known = -r * reference
        # Unknowns (y, d): the drum's acceleration 0 and the tension its deviation.
        lhs = np.array([[ac[1, y], ac[1, d]], [c7[y], d7[2]]])
        rhs = np.array([-ac[1, 0] * current - bc[1, 2] * tau_known,
                        tension - c7[0] * current - d7[2] * tau_known])
        out[[y, d], col] = np.linalg.solve(lhs, rhs)
        out[0, col] = current
        if lags:
            out[FORCE_SENSOR, col] = tension
    return out


def design(plant: RigParams, sample_time_s: float, settings: ObserverSettings,
           sensors: SensorModel) -> ObserverMatrices:
    """The observer of ``plant`` (the identified model at one load, in its loop) with the
    noise of ``sensors``: the steady-state Kalman gain of the current estimate."""
    ts = sample_time_s
    ac, bc, c, dfull, lags = _model(plant, ts)
    delay = plant.loop.delay_periods
    n = whole_delay_periods(delay)
    f = delay - n
    if f < 1e-12:
        f = 0.0
    phi, gam = discretise(ac, bc, ts)
    e_rest, g_rest = discretise(ac, bc, (1.0 - f) * ts)
    _, g_first = discretise(ac, bc, f * ts) if f > 0 else (None, np.zeros_like(bc))
    b_voltage = np.column_stack([(e_rest @ g_first)[:, 0], g_rest[:, 0]])
    b_known = gam[:, 1:]
    if not lags:  # an ideal force sensor: the lag state is a mode at 0, never excited
        phi[FORCE_SENSOR], phi[:, FORCE_SENSOR] = 0.0, 0.0
    # Process noise: d's random walk, the acceleration's noise through its input.
    q = np.zeros((N_OBSERVER, N_OBSERVER))
    q[DISTURBANCE, DISTURBANCE] = settings.disturbance_rate_nm_per_sqrt_s ** 2 * ts
    accel_std = max(sensors.accel_noise_std_m_s2, 1e-4)
    q += np.outer(b_known[:, 0], b_known[:, 0]) * accel_std ** 2
    q += np.eye(N_OBSERVER) * 1e-12  # keeps the Riccati equation well posed
    encoder_step = 2 * math.pi / sensors.encoder_counts_per_rev
    std = np.maximum([sensors.force_noise_std_n, sensors.current_noise_std_a,
                      encoder_step / math.sqrt(12.0)], _NOISE_FLOOR)
    r = np.diag(std ** 2)
    try:
        p = scipy.linalg.solve_discrete_are(phi.T, c.T, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigError(f"observer: no steady-state Kalman gain for this model ({exc})"
                          ) from None
    k = p @ c.T @ np.linalg.inv(c @ p @ c.T + r)
    m = plant.motor
    return ObserverMatrices(phi, b_voltage, b_known, c, dfull[:, 1:], k,
                            _rest(plant, ac, bc, lags), n, settings.gain,
                            settings.current_lead,
                            m.resistance_ohm / m.torque_constant_n_m_per_a)
