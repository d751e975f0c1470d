"""Stability margins of the sampled loop, with the loop as configured (rig.loop).

The loop: the incremental PID (as the kernel runs it, derivative filter included) on the
sling-torque error r (F_ref - F_m), its voltage reaching the drum ``delay_periods`` later
and held (zero-order hold), the drum sliding (friction other than viscous left out), the
force read through the sensor's lag. Sampled exactly: with the delay d = n + f periods,

    x(k+1) = Phi x(k) + B1 u(k - n - 1) + B2 u(k - n),
    Phi = e^{A T},  B1 = e^{A (1 - f) T} Gamma(f T),  B2 = Gamma((1 - f) T),

Gamma(t) = int_0^t e^{A s} ds B, and F_m(k) = c x(k), from :func:`rig.linear.loop_state_space`
(the simulator's own matrices). On the unit circle z = e^{j w T} the loop transfer is
L = r C(z) G(z). Definitions as python-control's ``stability_margins`` and MATLAB's
``allmargin``: the gain margin 1/|L| where the phase crosses -180 deg (the smallest above
1), the phase margin 180 deg + arg L where |L| = 1 (the smallest), the delay margin
PM / (w_c T) in control periods: the extra delay the loop tolerates beyond the configured
one; M_s = max |1/(1 + L)|. Stability from the closed loop's eigenvalues: all inside the
circle of radius STABLE_RADIUS = 1 - 1e-9. A mode on the unit circle is not asymptotically
stable, and with k_i = 0 the incremental PID has one by structure (the voltage it holds):
its radius computes as 1 or 1 - 2e-16 by rounding alone, so the tuner and the validation
could judge the same corner of a learned gains' box differently.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lowg.core.fields import param, validate

from .controllers import PIDGains
from .linear import FORCE_SENSOR, discretise, loop_state_space
from .observer import ObserverMatrices
from .params import RigParams

__all__ = ["STABLE_RADIUS", "LoopModel", "MarginLimits", "Margins", "loop_margins"]

STABLE_RADIUS = 1.0 - 1e-9  # the closed loop's eigenvalues within this, or unstable


@dataclass(frozen=True)
class MarginLimits:
    """The [margins] table: the least margins a starting PID (and every gain the learning
    may reach) must keep."""

    # Floors (lo, hi): below them a "margin" no longer guards anything (docs/nightly.md).
    min_gain_margin: float = param(2.0, lo=1.5, hi=100.0)
    min_phase_margin_deg: float = param(35.0, lo=20.0, hi=90.0, unit="deg")
    min_delay_margin_periods: float = param(2.0, lo=0.5, hi=100.0, unit="control periods")
    max_sensitivity_peak: float = param(2.0, lo=1.0, hi=4.0)

    def __post_init__(self) -> None:
        validate(self, "margins")


@dataclass(frozen=True)
class Margins:
    """The margins of one loop (inf where nothing crosses; all 0 for an unstable loop)."""

    stable: bool
    gain_margin: float
    phase_margin_deg: float
    delay_margin_periods: float
    sensitivity_peak: float
    crossover_hz: float  # the gain crossover that sets the delay margin

    def failures(self, limits: MarginLimits) -> list[str]:
        """What breaks the limits, each as a phrase with the value and the limit."""
        if not self.stable:
            return ["unstable"]
        out = []
        if self.gain_margin < limits.min_gain_margin:
            out.append(f"gain margin {self.gain_margin:.3g} below {limits.min_gain_margin:g}")
        if self.phase_margin_deg < limits.min_phase_margin_deg:
            out.append(f"phase margin {self.phase_margin_deg:.3g} deg below "
                       f"{limits.min_phase_margin_deg:g} deg")
        if self.delay_margin_periods < limits.min_delay_margin_periods:
            out.append(f"delay margin {self.delay_margin_periods:.3g} periods below "
                       f"{limits.min_delay_margin_periods:g}")
        if self.sensitivity_peak > limits.max_sensitivity_peak:
            out.append(f"sensitivity peak {self.sensitivity_peak:.3g} above "
                       f"{limits.max_sensitivity_peak:g}")
        return out

    def meets(self, limits: MarginLimits) -> bool:
        return not self.failures(limits)

    def as_dict(self) -> dict[str, float | bool | None]:
        """For JSON: infinite margins as None."""
        def finite(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None
        return {"stable": self.stable, "gain_margin": finite(self.gain_margin),
                "phase_margin_deg": finite(self.phase_margin_deg),
                "delay_margin_periods": finite(self.delay_margin_periods),
                "sensitivity_peak": finite(self.sensitivity_peak),
                "crossover_hz": finite(self.crossover_hz)}


class LoopModel:
    """The sampled loop of one plant, from the voltage to the force sensor's sample:
    precomputed once, then the margins of any PID gains (:meth:`margins`)."""

    def __init__(self, plant: RigParams, sample_time_s: float, n_freq: int = 1200) -> None:
        a, b, c, _, c_m = loop_state_space(plant, stuck=False)
        keep = [0, 1, 2] + ([FORCE_SENSOR] if c_m is not None else [])  # what U reaches
        a, b = a[np.ix_(keep, keep)], b[keep, :1]
        out = (c_m if c_m is not None else c)[keep]
        ts = sample_time_s
        d = plant.loop.delay_periods
        n = math.floor(d + 1e-12)
        f = d - n
        phi, _ = discretise(a, b, ts)
        e_rest, g_rest = discretise(a, b, (1.0 - f) * ts)
        _, g_first = discretise(a, b, f * ts)
        self.phi, self.b1, self.b2 = phi, (e_rest @ g_first)[:, 0], g_rest[:, 0]
        self.c = out
        self.n_delay = n
        self.sample_time_s = ts
        self.radius_m = plant.motor.drum_radius_m
        # G(z) = c (zI - Phi)^-1 (B1 z^-(n+1) + B2 z^-n) on a log grid up to Nyquist.
        self.w_rad_s = np.geomspace(0.1, math.pi / ts, n_freq)
        z = np.exp(1j * self.w_rad_s * ts)[:, None]
        drive = self.b1 * z ** -(n + 1) + self.b2 * z ** -n
        x = np.linalg.solve(z[:, :, None] * np.eye(len(keep)) - phi, drive[:, :, None])
        self.g = x[:, :, 0] @ out
        self._g3 = x[:, :, 0] @ self._outputs().T  # the three measurements (observer loops)
        self._filters: dict[tuple, tuple] = {}
        self._q = np.exp(-1j * self.w_rad_s * ts)  # z^-1 on the grid
        self._one_minus_q = 1 - self._q
        self._denominators: dict[float, np.ndarray] = {}

    def controller_response(self, gains: PIDGains) -> np.ndarray:
        """C(e^{j w T}) of the incremental PID on the grid, V per N m."""
        return self._controller_responses([gains])[0]

    def _controller_responses(self, many: Sequence[PIDGains]) -> np.ndarray:
        """:meth:`controller_response` of each of many gains, (len(many), w)."""
        kp, ki_s, kd_s, beta = self._laws(many)
        return (kp + ki_s / self._one_minus_q + kd_s * beta * self._one_minus_q
                / np.array([self._filter_denominator(b) for b in beta[:, 0].tolist()]))

    def _laws(self, many: Sequence[PIDGains]) -> tuple[np.ndarray, ...]:
        """k_p, k_i T, k_d / T (the incremental law's gains) and the derivative filter's
        beta = T / (T_f + T) of each of many gains, as columns (len(many), 1)."""
        ts = self.sample_time_s
        kp, ki_s, kd_s = np.array([g.incremental(ts) for g in many]).T[:, :, None]
        beta = np.array([ts / (g.derivative_filter_s + ts) for g in many])[:, None]
        return kp, ki_s, kd_s, beta

    def _filter_denominator(self, beta: float) -> np.ndarray:
        """1 - (1 - beta) q on the grid, q = e^{-j w T}: the derivative filter's (kept per
        beta: a table's rows share one filter)."""
        if beta not in self._denominators:
            self._denominators[beta] = 1 - (1 - beta) * self._q
        return self._denominators[beta]

    def loop_response(self, gains: PIDGains) -> np.ndarray:
        """L(e^{j w T}) = r C G on the grid (negative feedback)."""
        return self.radius_m * self.controller_response(gains) * self.g

    def sensitivity(self, gains: PIDGains, observer: ObserverMatrices | None = None
                    ) -> np.ndarray:
        """|1/(1 + L)| on the grid (for plots), with ``observer``'s compensation if given."""
        loop = (self.loop_response(gains) if observer is None
                else self.observer_loop(gains, observer)[1])
        return 1.0 / np.abs(1.0 + loop)

    def closed_loop(self, gains: PIDGains) -> np.ndarray:
        """z(k+1) = M z(k), z = [x, u(k-1) .. u(k-n-1), e(k-1), e_f(k-1), e_f(k-2)]."""
        return self._closed_loops([gains])[0]

    def _closed_loops(self, many: Sequence[PIDGains]) -> np.ndarray:
        """:meth:`closed_loop` of each of many gains, (len(many), size, size)."""
        kp, ki_s, kd_s, beta = self._laws(many)
        nx, n = len(self.c), self.n_delay
        iu, ie = nx, nx + n + 1  # u(k-1) first, then older; e(k-1), e_f(k-1), e_f(k-2)
        size = ie + 3
        unit = np.eye(size)
        e_row = np.zeros(size)
        e_row[:nx] = -self.radius_m * self.c  # e(k) = -r F_m(k) about the reference
        ef_row = (1 - beta) * unit[ie + 1] + beta * e_row
        u_row = (unit[iu] + kp * (e_row - unit[ie]) + ki_s * e_row
                 + kd_s * (ef_row - 2 * unit[ie + 1] + unit[ie + 2]))
        m = self._plant_rows(u_row)
        m[:, ie], m[:, ie + 1], m[:, ie + 2] = e_row, ef_row, unit[ie + 1]
        return m

    def _plant_rows(self, u_rows: np.ndarray) -> np.ndarray:
        """Closed loops' step matrices (one per row of ``u_rows``) with the rows of the
        plant and of the voltages kept for the delay filled in, state [x, u(k-1) ..
        u(k-n-1), the controller's]: u(k) = u_row . state, x(k+1) = Phi x + B1 u(k-n-1) +
        B2 u(k-n)."""
        size, nx, n = u_rows.shape[-1], len(self.c), self.n_delay
        iu = nx
        unit = np.eye(size)
        m = np.zeros((len(u_rows), size, size))
        m[:, :nx, :nx] = self.phi
        m[:, :nx] += np.outer(self.b1, unit[iu + n])  # u(k - n - 1)
        m[:, :nx] += self.b2[:, None] * (u_rows if n == 0 else unit[[iu + n - 1]])[:, None, :]
        m[:, iu] = u_rows
        for i in range(1, n + 1):
            m[:, iu + i] = unit[iu + i - 1]
        return m

    def stable(self, gains: PIDGains, observer: ObserverMatrices | None = None) -> bool:
        """Whether the closed loop's eigenvalues lie within STABLE_RADIUS (with
        ``observer``'s compensation if given)."""
        m = (self.closed_loop(gains) if observer is None
             else self.observer_closed_loop(gains, observer))
        return bool(np.max(np.abs(np.linalg.eigvals(m))) < STABLE_RADIUS)

    def margins(self, gains: PIDGains, observer: ObserverMatrices | None = None) -> Margins:
        """Gain, phase and delay margins and M_s of the loop closed by ``gains`` (and the
        compensation of ``observer``: :meth:`observer_loop`)."""
        if observer is not None:
            m, loop = self.observer_loop(gains, observer)
            rho = np.max(np.abs(np.linalg.eigvals(m)))
            return self._margins_of_loops(loop[None])[0] if rho < STABLE_RADIUS else UNSTABLE
        return self.margins_of([gains])[0]

    def observer_loop(self, gains: PIDGains, observer: ObserverMatrices
                      ) -> tuple[np.ndarray, np.ndarray]:
        """The loop of the PID with a disturbance observer's compensation (rig.observer):
        its closed-loop step matrix (the plant, its delay, the controller's states) and
        L(e^{j w T}) broken at the voltage, L = -K(z) G(z) with K the controller from the
        three measurements (tension, current, drum angle) to the voltage and G the plant
        from the voltage to them. The controller reads its own voltages (the observer's
        input): with d = T_y y + T_u u the observer's estimate and H(z) the compensation,
        K = (-r C_pid e_F + H T_y) / (1 - H T_u)."""
        m = self.observer_closed_loop(gains, observer)
        t_y, t_u = self._estimate_response(observer)
        h = observer.compensation_response(np.exp(1j * self.w_rad_s * self.sample_time_s))
        k = h[:, None] * t_y
        k[:, 0] -= self.radius_m * self.controller_response(gains)
        k /= (1.0 - h * t_u)[:, None]
        return m, -np.sum(k * self._g3, axis=1)

    def observer_closed_loop(self, gains: PIDGains, observer: ObserverMatrices) -> np.ndarray:
        """The step matrix of the loop with the observer's compensation, state [x, u(k-1) ..
        u(k-n-1), the controller's (:func:`_controller_lti`)]: y = C3 x, u = Cc s + Dc y."""
        ac, bc, cc, dc = _controller_lti(gains, observer, self.sample_time_s, self.radius_m)
        nx, n = len(self.c), self.n_delay
        c3 = self._outputs()
        ic = nx + n + 1
        u_row = np.zeros(ic + len(ac))
        u_row[:nx], u_row[ic:] = dc @ c3, cc
        m = self._plant_rows(u_row[None])[0]
        m[ic:, :nx] = bc @ c3
        m[ic:, ic:] = ac
        return m

    def _outputs(self) -> np.ndarray:
        """C3: the tension (as the sensor reads it), the current and the drum angle."""
        c3 = np.zeros((3, len(self.c)))
        c3[0], c3[1, 0], c3[2, 2] = self.c, 1.0, 1.0
        return c3

    def _estimate_response(self, ob: ObserverMatrices) -> tuple[np.ndarray, np.ndarray]:
        """T_y (w, 3) and T_u (w,): the observer's estimate d per measurement and per the
        voltage it is fed, on the grid (kept per filter: observers that differ only in the
        compensation share it)."""
        key = (id(ob.a), id(ob.k), id(ob.c), id(ob.b_voltage), ob.delay_periods)
        if key not in self._filters:
            t_y, t_u = ob.estimate_response(np.exp(1j * self.w_rad_s * self.sample_time_s))
            self._filters[key] = (ob, t_y, t_u)  # ob kept: its arrays' ids stay their own
        return self._filters[key][1:]

    def margins_of(self, many: Sequence[PIDGains], observer: ObserverMatrices | None = None
                   ) -> list[Margins]:
        """:meth:`margins` of each of many gains (the eigenvalues in one batch)."""
        if observer is not None:
            return [self.margins(g, observer) for g in many]
        if not many:
            return []
        radius = np.max(np.abs(np.linalg.eigvals(self._closed_loops(many))), axis=1)
        stable = radius < STABLE_RADIUS
        kept = [g for g, ok in zip(many, stable, strict=True) if ok]
        found = iter(self._margins_of_loops(
            self.radius_m * self._controller_responses(kept) * self.g) if kept else ())
        return [next(found) if ok else UNSTABLE for ok in stable]

    def _margins_of_loops(self, loops: np.ndarray) -> list[Margins]:
        """The margins of each loop response (rows of ``loops``, on the grid)."""
        mags, phases = np.abs(loops), np.unwrap(np.angle(loops), axis=1)
        peaks = np.max(1.0 / np.abs(1.0 + loops), axis=1)
        return [self._margins_of_loop(*row) for row in zip(loops, mags, phases, np.log(mags),
                                                           peaks, strict=True)]

    def _margins_of_loop(self, loop: np.ndarray, mag: np.ndarray, phase: np.ndarray,
                         lm: np.ndarray, peak: float) -> Margins:
        """The margins of one loop response from its magnitude, unwrapped phase, log
        magnitude and M_s."""
        w = self.w_rad_s
        ms = float(peak)
        # Gain crossovers: |L| through 1, interpolated in log |L| over log w.
        idx = np.nonzero(np.sign(lm[:-1]) != np.sign(lm[1:]))[0]
        pm, dm, wc = math.inf, math.inf, math.nan
        for i in idx:
            t = lm[i] / (lm[i] - lm[i + 1])
            wi = w[i] * (w[i + 1] / w[i]) ** t
            ph = phase[i] + t * (phase[i + 1] - phase[i])
            margin = (ph + math.pi) % (2 * math.pi)  # lag still to go to -180 deg
            pm = min(pm, math.degrees(margin if margin <= math.pi else margin - 2 * math.pi))
            dm_i = margin / (wi * self.sample_time_s)
            if dm_i < dm:
                dm, wc = dm_i, wi
        # Phase crossovers: arg L through -180 deg (mod 360), where |L| < 1; and Nyquist,
        # where a sampled loop's L is real.
        turns = np.floor((phase + math.pi) / (2 * math.pi))
        jdx = np.nonzero(turns[:-1] != turns[1:])[0]
        gains_at = [mag[i] + (mag[i + 1] - mag[i]) * _fraction(phase, i) for i in jdx]
        if loop[-1].real < 0 and abs(loop[-1].imag) <= 1e-9 * abs(loop[-1]):
            gains_at.append(mag[-1])
        below = [g for g in gains_at if g < 1.0]
        gm = 1.0 / max(below) if below else math.inf
        return Margins(True, float(gm), float(pm), float(dm), ms, float(wc / (2 * math.pi)))


UNSTABLE = Margins(False, 0.0, 0.0, 0.0, math.inf, math.nan)


def _controller_lti(gains: PIDGains, ob: ObserverMatrices, ts: float, radius_m: float
                    ) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) of the PID with the observer's compensation as the kernel runs it, from
    the measurements' deviations [F_m, i, theta] to the voltage; state [u_fb, e(k-1),
    e_f(k-1), e_f(k-2), tau_c(k-1), the observer's prior (7), u(k-1) .. u(k-n-1)]. Built
    by stepping the law once from each unit state and input (the law is linear)."""
    kp, ki_s, kd_s = gains.incremental(ts)
    beta = ts / (gains.derivative_filter_s + ts)
    n = ob.delay_periods
    no = len(ob.a)
    size = 5 + no + n + 1

    def step(s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The law stepped once from each column of states ``s`` and measurements ``y``."""
        u_fb, e1, ef1, ef2, tc_prev = s[:5]
        z, hist = s[5:5 + no], s[5 + no:]
        e = -radius_m * y[0]
        ef = ef1 + beta * (e - ef1)
        u_fb = u_fb + kp * (e - e1) + ki_s * e + kd_s * (ef - 2 * ef1 + ef2)
        zc, du, tc = ob.linear_correct(z, y, tc_prev)
        u = u_fb + du
        past = np.vstack([u, hist])  # u(k), u(k-1), ..
        return np.vstack([u_fb, e, ef, ef1, tc, ob.linear_predict(zc, past),
                          past[:n + 1]]), u

    a, c = step(np.eye(size), np.zeros((3, size)))
    b, d = step(np.zeros((size, 3)), np.eye(3))
    return a, b, c, d


def _fraction(phase: np.ndarray, i: int) -> float:
    """Where between grid points i and i+1 the phase crosses -180 deg (mod 360)."""
    turns = np.floor((phase[i:i + 2] + math.pi) / (2 * math.pi))
    target = 2 * math.pi * max(turns) - math.pi
    return float((target - phase[i]) / (phase[i + 1] - phase[i]))


def loop_margins(plant: RigParams, gains: PIDGains, sample_time_s: float) -> Margins:
    """The margins of ``gains`` on ``plant``'s configured loop (one-off; build a
    :class:`LoopModel` to evaluate many gains on one plant)."""
    return LoopModel(plant, sample_time_s).margins(gains)
