"""Scenarios: what the load does, what the controller is asked for, and the start state.

A scenario's load acceleration is a sum of components, each sampled at the middle of
every controller period and held over it (their content lies below 3 Hz, or is itself
held noise). Two coordinate systems:

- ``equilibrium``: the load hangs at rest, tension m g, the rod horizontal, the drum
  stuck with the motor torque r m g + ``friction_preload_nm`` (friction carries the
  preload), the controller's integrator at the holding voltage. The reference is m g.
- ``deviation``: the linear model from rest at zero (T_p = 0), the reference a step to
  m g, ideal or smoothed (Fig. 11). The drum starts stuck at zero torque.
"""

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from lowg.core.errors import ConfigError
from lowg.core.fields import param, validate

# The experiments of a rig's day (ScenarioConfig.by_name) and their default lengths, s.
DEFAULT_DURATIONS_S = {"hold": 30.0, "friction_sweep": 60.0, "buffer_excitation": 30.0,
                       "disturbance": 10.0}
EPOCH_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z: log times of simulated days

__all__ = [
    "DEFAULT_DURATIONS_S",
    "EPOCH_NS",
    "AccelNoise",
    "AccelSine",
    "AccelStep",
    "AccelSweep",
    "AccelTable",
    "PositionChirp",
    "Scenario",
    "ScenarioConfig",
    "StartState",
    "VelocityStaircase",
    "band_limited_noise",
]


class Component(Protocol):
    def accel(self, t: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...

    def jerk(self, t: np.ndarray) -> np.ndarray:
        """d accel/dt, m/s^3, of the smooth part (0 for steps and held noise)."""


def band_limited_noise(power: float, sample_time_s: float, t: np.ndarray,
                       rng: np.random.Generator) -> np.ndarray:
    """Held white noise at times t: a new N(0, power/sample_time_s) value every sample_time_s."""
    n = math.floor(t[-1] / sample_time_s + 1e-9) + 1 if len(t) else 0
    draws = rng.standard_normal(n) * math.sqrt(power / sample_time_s)
    return draws[np.floor(t / sample_time_s + 1e-9).astype(np.int64)]


@dataclass(frozen=True)
class AccelStep:
    """a = accel_m_s2 from time_s on (section 3.6: 0.1 m/s^2 at 3 s)."""

    time_s: float
    accel_m_s2: float

    def accel(self, t, rng):
        return np.where(t >= self.time_s, self.accel_m_s2, 0.0)

    def jerk(self, t):
        return np.zeros_like(t)


@dataclass(frozen=True)
class AccelSine:
    """a = amplitude sin(2 pi f (t - start)) from start_s on."""

    amplitude_m_s2: float
    frequency_hz: float
    start_s: float = 0.0

    def accel(self, t, rng):
        tau = t - self.start_s
        wave = self.amplitude_m_s2 * np.sin(2 * np.pi * self.frequency_hz * tau)
        return np.where(tau >= 0, wave, 0.0)

    def jerk(self, t):
        tau = t - self.start_s
        w = 2 * np.pi * self.frequency_hz
        return np.where(tau >= 0, self.amplitude_m_s2 * w * np.cos(w * tau), 0.0)


@dataclass(frozen=True)
class AccelNoise:
    """Band-limited white acceleration noise, power in (m/s^2)^2 s, from start_s on."""

    power: float
    sample_time_s: float
    start_s: float = 0.0

    def accel(self, t, rng):
        noise = band_limited_noise(self.power, self.sample_time_s, t, rng)
        return np.where(t >= self.start_s, noise, 0.0)

    def jerk(self, t):
        return np.zeros_like(t)


@dataclass(frozen=True)
class AccelSweep:
    """a = amplitude sin(phase), frequency rising linearly from start_hz to stop_hz."""

    amplitude_m_s2: float
    start_hz: float
    stop_hz: float
    start_s: float
    duration_s: float

    def accel(self, t, rng):
        tau = t - self.start_s
        k = (self.stop_hz - self.start_hz) / self.duration_s
        phase = 2 * np.pi * (self.start_hz * tau + 0.5 * k * tau**2)
        inside = (tau >= 0) & (tau <= self.duration_s)
        return np.where(inside, self.amplitude_m_s2 * np.sin(phase), 0.0)

    def jerk(self, t):
        tau = t - self.start_s
        k = (self.stop_hz - self.start_hz) / self.duration_s
        phase = 2 * np.pi * (self.start_hz * tau + 0.5 * k * tau**2)
        rate = 2 * np.pi * (self.start_hz + k * tau)
        inside = (tau >= 0) & (tau <= self.duration_s)
        return np.where(inside, self.amplitude_m_s2 * rate * np.cos(phase), 0.0)


@dataclass(frozen=True)
class VelocityStaircase:
    """The stage runs the load at each speed in turn, ramping at accel_m_s2 between them.

    Speeds in m/s (positive up), each held for hold_s once reached; the last level is
    followed by a ramp back to rest.
    """

    speeds_m_s: tuple[float, ...]
    hold_s: float
    accel_m_s2: float
    start_s: float = 0.0

    def segments(self) -> list[tuple[float, float, float]]:
        """(start, end, acceleration) of each ramp."""
        out, t, v = [], self.start_s, 0.0
        for target in (*self.speeds_m_s, 0.0):
            dt = abs(target - v) / self.accel_m_s2
            out.append((t, t + dt, math.copysign(self.accel_m_s2, target - v)))
            t += dt + self.hold_s
            v = target
        return out

    @property
    def duration_s(self) -> float:
        """End of the last ramp, s."""
        return self.segments()[-1][1]

    def accel(self, t, rng):
        a = np.zeros_like(t)
        for t0, t1, acc in self.segments():
            a += np.where((t >= t0) & (t < t1), acc, 0.0)
        return a

    def jerk(self, t):
        return np.zeros_like(t)


@dataclass(frozen=True)
class PositionChirp:
    """y = amplitude (1 - cos phase): a chirp of the load height starting at rest."""

    amplitude_m: float
    start_hz: float
    stop_hz: float
    duration_s: float

    def accel(self, t, rng):
        k = (self.stop_hz - self.start_hz) / self.duration_s
        phase = 2 * np.pi * (self.start_hz * t + 0.5 * k * t**2)
        rate = 2 * np.pi * (self.start_hz + k * t)
        a = self.amplitude_m * (np.cos(phase) * rate**2 + np.sin(phase) * 2 * np.pi * k)
        return np.where(t <= self.duration_s, a, 0.0)

    def jerk(self, t):
        k = (self.stop_hz - self.start_hz) / self.duration_s
        phase = 2 * np.pi * (self.start_hz * t + 0.5 * k * t**2)
        rate = 2 * np.pi * (self.start_hz + k * t)
        dk = 2 * np.pi * k
        j = self.amplitude_m * (-np.sin(phase) * rate**3 + np.cos(phase) * 2 * rate * dk
                                + np.cos(phase) * rate * dk)
        return np.where(t <= self.duration_s, j, 0.0)


@dataclass(frozen=True, eq=False)
class AccelTable:
    """A recorded load acceleration: one value per period of ``sample_time_s``, held."""

    values_m_s2: np.ndarray
    sample_time_s: float

    def accel(self, t, rng):
        k = np.clip(np.floor(t / self.sample_time_s + 1e-9).astype(np.int64), 0,
                    len(self.values_m_s2) - 1)
        return self.values_m_s2[k]

    def jerk(self, t):
        return np.zeros_like(t)


@dataclass(frozen=True)
class StartState:
    """A recorded start (equilibrium coordinates: T_p = m g, the load's height counted from
    its start): the plant's state at t = 0 and the voltage applied before it."""

    current_a: float
    drum_velocity_rad_s: float
    drum_angle_rad: float  # from the angle at which the rod is horizontal
    load_velocity_m_s: float
    force_sensor_n: float  # the force sensor's reading minus m g
    accel_sensor_m_s2: float
    voltage_v: float
    stuck: bool


@dataclass(frozen=True)
class Scenario:
    """A closed-loop (or braked) case: load motion, reference, start state, duration."""

    name: str
    duration_s: float
    disturbances: tuple = ()
    coordinates: str = "equilibrium"  # or "deviation"
    reference_smoothing_s: float = 0.0  # deviation only: raised-cosine rise time, 0 ideal
    friction_preload_nm: float = 0.0  # equilibrium only: torque friction holds at start
    drum_braked: bool = False
    static_until_s: float = 0.0  # no gain learning (and no divergence check) before this
    start: StartState | None = None  # equilibrium only: a recorded start instead of rest

    def __post_init__(self) -> None:
        if self.coordinates not in ("equilibrium", "deviation"):
            raise ConfigError(f"scenario {self.name}: coordinates {self.coordinates!r} "
                              "is not equilibrium or deviation")
        if not self.duration_s > 0:
            raise ConfigError(f"scenario {self.name}: duration_s = {self.duration_s} must be > 0")

    def describe(self) -> str:
        """One line: the scenario and its start state."""
        if self.coordinates == "deviation":
            start = "linear model from rest at zero tension, reference step to m g"
        else:
            start = (f"equilibrium at m g, drum stuck carrying a friction preload of "
                     f"{self.friction_preload_nm:+g} N m")
        brake = ", drum braked" if self.drum_braked else ""
        return f"{self.name}: {self.duration_s:g} s, {start}{brake}"

    def load_accel(self, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The true load acceleration at times t, m/s^2."""
        a = np.zeros_like(t)
        for c in self.disturbances:
            a = a + c.accel(t, rng)
        return a

    def load_jerk(self, t: np.ndarray) -> np.ndarray:
        """d/dt of the load acceleration's smooth part at times t, m/s^3 (steps and held
        noise are held: 0)."""
        j = np.zeros_like(t)
        for c in self.disturbances:
            j = j + c.jerk(t)
        return j

    def reference(self, t: np.ndarray, weight_n: float) -> np.ndarray:
        """The tension reference at times t, N."""
        if self.coordinates == "equilibrium":
            return np.full_like(t, weight_n)
        if self.reference_smoothing_s == 0:
            return np.full_like(t, weight_n)
        x = np.clip(t / self.reference_smoothing_s, 0.0, 1.0)
        return weight_n * 0.5 * (1 - np.cos(np.pi * x))


@dataclass(frozen=True)
class ScenarioConfig:
    """The [scenarios] table: the paper's disturbances and the rig's experiments."""

    step_time_s: float = param(3.0, lo=0.0, hi=1e4, unit="s")
    step_accel_m_s2: float = param(0.1, lo=-10.0, hi=10.0, unit="m/s^2")
    sine_amplitude_m_s2: float = param(0.05, lo=0.0, hi=10.0, unit="m/s^2")
    sine_frequency_hz: float = param(1.0, lo=0.0, lo_open=True, hi=100.0, unit="Hz")
    noise_power: float = param(1e-6, lo=0.0, hi=1.0, unit="(m/s^2)^2 s")
    noise_sample_time_s: float = param(0.01, lo=0.0, lo_open=True, hi=1.0, unit="s")
    sweep_amplitude_m_s2: float = param(0.1, lo=0.0, hi=10.0, unit="m/s^2")
    sweep_start_hz: float = param(0.0, lo=0.0, hi=100.0, unit="Hz")
    sweep_stop_hz: float = param(3.0, lo=0.0, hi=100.0, unit="Hz")
    sweep_duration_s: float = param(10.0, lo=0.0, lo_open=True, hi=1e4, unit="s")
    sweep_speeds_m_s: tuple[float, ...] = param(
        (0.05, 0.1, 0.2, 0.3, -0.05, -0.1, -0.2, -0.3), lo=-0.3, hi=0.3, unit="m/s")
    sweep_ramp_m_s2: float = param(0.1, lo=0.0, lo_open=True, hi=10.0, unit="m/s^2")
    chirp_amplitude_m: float = param(0.005, lo=0.0, lo_open=True, hi=0.05, unit="m")
    chirp_start_hz: float = param(0.1, lo=0.0, hi=100.0, unit="Hz")
    chirp_stop_hz: float = param(3.0, lo=0.0, lo_open=True, hi=100.0, unit="Hz")

    def __post_init__(self) -> None:
        validate(self, "scenarios")

    # The paper's cases (sections 3.3-4.3).
    def reference_step(self, duration_s: float = 3.0, smoothing_s: float = 0.0) -> Scenario:
        """Fig. 11: the linear model driven from zero to m g by an (ideal) step."""
        return Scenario("reference_step", duration_s, coordinates="deviation",
                        reference_smoothing_s=smoothing_s, static_until_s=duration_s)

    def accel_step(self, duration_s: float = 6.0, preload_nm: float = 0.0,
                   accel_m_s2: float | None = None) -> Scenario:
        """Figs. 14, 17, 22: a load-acceleration step from equilibrium."""
        a = self.step_accel_m_s2 if accel_m_s2 is None else accel_m_s2
        return Scenario("accel_step", duration_s, (AccelStep(self.step_time_s, a),),
                        friction_preload_nm=preload_nm, static_until_s=self.step_time_s)

    def sine(self, duration_s: float = 6.0) -> Scenario:
        """A 1 Hz acceleration sine from the step time on."""
        sine = AccelSine(self.sine_amplitude_m_s2, self.sine_frequency_hz, self.step_time_s)
        return Scenario("sine", duration_s, (sine,), static_until_s=self.step_time_s)

    def accel_noise(self, duration_s: float = 6.0) -> Scenario:
        """Band-limited acceleration noise only."""
        return Scenario("accel_noise", duration_s,
                        (AccelNoise(self.noise_power, self.noise_sample_time_s),))

    def sweep(self) -> Scenario:
        """Fig. 23: a 0-3 Hz acceleration sweep after one second at rest."""
        return Scenario("sweep", 1.0 + self.sweep_duration_s, (AccelSweep(
            self.sweep_amplitude_m_s2, self.sweep_start_hz, self.sweep_stop_hz, 1.0,
            self.sweep_duration_s),), static_until_s=1.0)

    def paper_validation(self, duration_s: float = 6.0) -> Scenario:
        """Fig. 32: the step at 3 s with the 1 Hz sine and band-limited noise."""
        t0 = self.step_time_s
        return Scenario("paper_validation", duration_s, (
            AccelStep(t0, self.step_accel_m_s2),
            AccelSine(self.sine_amplitude_m_s2, self.sine_frequency_hz, t0),
            AccelNoise(self.noise_power, self.noise_sample_time_s, t0)), static_until_s=t0)

    # The rig's experiments (rig-log-format.md).
    def hold(self, duration_s: float = 30.0) -> Scenario:
        """The load hangs at rest under control."""
        return Scenario("hold", duration_s)

    def friction_sweep(self, duration_s: float = 60.0) -> Scenario:
        """A staircase of constant load speeds, both directions, under control."""
        ramp = sum(abs(b - a) for a, b in zip((0.0, *self.sweep_speeds_m_s),
                                               (*self.sweep_speeds_m_s, 0.0), strict=True))
        ramp_s = ramp / self.sweep_ramp_m_s2
        hold_s = (duration_s - ramp_s) / (len(self.sweep_speeds_m_s) + 2)  # rest first and last
        if hold_s <= 0:
            raise ConfigError(f"friction_sweep: {duration_s:g} s is too short for the ramps "
                              f"({ramp_s:g} s)")
        return Scenario("friction_sweep", duration_s, (VelocityStaircase(
            self.sweep_speeds_m_s, hold_s, self.sweep_ramp_m_s2, hold_s),))

    def buffer_excitation(self, duration_s: float = 30.0) -> Scenario:
        """Drum braked, the load moved through a small chirp of height."""
        return Scenario("buffer_excitation", duration_s, (PositionChirp(
            self.chirp_amplitude_m, self.chirp_start_hz, self.chirp_stop_hz, duration_s),),
            drum_braked=True)

    def disturbance(self, duration_s: float = 10.0) -> Scenario:
        """The paper's disturbance (step, sine and noise) under control."""
        return self.paper_validation(duration_s)

    def by_name(self, name: str, **kwargs) -> Scenario:
        """A scenario by its name (the methods above)."""
        if name not in SCENARIOS:
            raise ConfigError(f"unknown scenario {name!r}; one of {', '.join(SCENARIOS)}")
        return getattr(self, name)(**kwargs)


SCENARIOS = ("reference_step", "accel_step", "sine", "accel_noise", "sweep", "paper_validation",
             "hold", "friction_sweep", "buffer_excitation", "disturbance")
