"""Controllers of section 4: PID, acceleration feed-forward, RBF identifier, RBF-PID.

All act on the sling-torque error e = r (F_ref - F), N m, sampled at 1 kHz (readings in
docs/model.md). The PID runs in incremental form,

    u(k) = u(k-1) + kp (e(k) - e(k-1)) + ki T_s e(k) + (kd/T_s) (e_f(k) - 2 e_f(k-1) + e_f(k-2)),

which equals the positional PID; e_f is e through an optional first-order derivative
filter. The RBF-PID learns kp, ki T_s and kd/T_s from the RBF net's Jacobian estimate.
The loop itself, and the RBF update it shares with offline identification runs
(:func:`rig.kernel.rbf_step`), are compiled in :mod:`rig.kernel`; this module holds the
settings.
"""

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from lowg.core.errors import ConfigError
from lowg.core.fields import param, validate

from .linear import one_sample_slope_nm_per_v
from .observer import ObserverMatrices
from .params import MotorParams, RigParams

__all__ = [
    "Controller",
    "ControllerConfig",
    "FeedForward",
    "LearningSettings",
    "PIDGains",
    "RBFNet",
]

HIDDEN = 6  # the paper's six hidden neurons
INPUTS = 3  # X = [du(k), y(k), y(k-1)]


@dataclass(frozen=True)
class PIDGains:
    """Continuous PID gains on the sling-torque error (section 3.3)."""

    kp_v_per_nm: float = param(lo=0.0, hi=1e4, unit="V/(N m)")
    ki_v_per_nm_s: float = param(lo=0.0, hi=1e6, unit="V/(N m s)")
    kd_v_s_per_nm: float = param(lo=0.0, hi=100.0, unit="V s/(N m)")
    derivative_filter_s: float = param(0.0, lo=0.0, hi=1.0, unit="s")  # 0: unfiltered

    def __post_init__(self) -> None:
        validate(self, "controller.pid")

    def incremental(self, sample_time_s: float) -> tuple[float, float, float]:
        """(kp, ki T_s, kd/T_s): the paper's incremental gains (5, 0.03, 2 at 1 kHz)."""
        return (self.kp_v_per_nm, self.ki_v_per_nm_s * sample_time_s,
                self.kd_v_s_per_nm / sample_time_s)


@dataclass(frozen=True)
class FeedForward:
    """u_ff = accel_gain a + velocity_gain integral(a dt), V: G_H = (R J s + K_T K_e)/(K_T r s)."""

    accel_gain_v_s2_per_m: float
    velocity_gain_v_s_per_m: float

    @classmethod
    def from_motor(cls, motor: MotorParams) -> "FeedForward":
        """Section 4.1: R J/(K_T r) on a, K_e/r on its integral (the L J s^2 term dropped)."""
        r = motor.drum_radius_m
        kt = motor.torque_constant_n_m_per_a
        return cls(motor.resistance_ohm * motor.inertia_kg_m2 / (kt * r),
                   motor.back_emf_v_s_per_rad / r)


@dataclass(frozen=True)
class LearningSettings:
    """How the RBF-PID learns (sections 4.2.1, 4.2.2, 4.2.4)."""

    rbf_learning_rate: float = param(lo=0.0, hi=10.0)  # eta
    rbf_momentum: float = param(lo=0.0, hi=1.0)  # alpha
    eta_p: float = param(lo=0.0, hi=1e6)
    eta_i: float = param(lo=0.0, hi=1e6)
    eta_d: float = param(lo=0.0, hi=1e6)
    dead_zone_n: float = param(lo=0.0, hi=100.0, unit="N")  # 0: no dead zone
    dead_zone_samples: int = param(lo=1, hi=10**7)
    kp_max: float = param(lo=0.0, hi=math.inf, unit="V/(N m)")
    ki_max: float = param(lo=0.0, hi=math.inf, unit="V/(N m)")  # incremental, ki T_s
    kd_max: float = param(lo=0.0, hi=math.inf, unit="V/(N m)")  # incremental, kd/T_s
    min_width: float = param(1e-3, lo=0.0, lo_open=True, hi=1e3)
    dead_zone_rule: str = "literal"  # or "counter" (readings in docs/model.md)
    kp_min: float = param(0.0, lo=0.0, hi=math.inf, unit="V/(N m)")  # learned gains stay
    ki_min: float = param(0.0, lo=0.0, hi=math.inf, unit="V/(N m)")  # in [min, max]
    kd_min: float = param(0.0, lo=0.0, hi=math.inf, unit="V/(N m)")

    def __post_init__(self) -> None:
        validate(self, "controller.rbf_pid")
        for name in ("kp", "ki", "kd"):
            lo, hi = getattr(self, f"{name}_min"), getattr(self, f"{name}_max")
            if lo > hi:
                raise ConfigError(f"[controller.rbf_pid] {name}_min = {lo:g} is above "
                                  f"{name}_max = {hi:g}")
        if self.dead_zone_rule not in ("literal", "counter"):
            raise ConfigError(f"[controller.rbf_pid] dead_zone_rule = {self.dead_zone_rule!r} "
                              "is not 'literal' or 'counter'")


@dataclass(frozen=True, eq=False)
class RBFNet:
    """Gaussian RBF net, h_j = exp(-|X - C_j|^2 / (2 b_j^2)), y_m = sum w_j h_j."""

    centres: np.ndarray  # (6, 3): [du in V, y in N m, y(k-1) in N m]
    widths: np.ndarray  # (6,)
    weights: np.ndarray  # (6,), N m

    def __post_init__(self) -> None:
        shapes = (self.centres.shape, self.widths.shape, self.weights.shape)
        if shapes != ((HIDDEN, INPUTS), (HIDDEN,), (HIDDEN,)):
            raise ConfigError(f"RBF net shapes {shapes} are not ((6, 3), (6,), (6,))")
        if not np.all(self.widths > 0):
            raise ConfigError(f"RBF widths {self.widths} must be positive")

    @classmethod
    def slope_matched(cls, torque_nm: float, slope_nm_per_v: float, *,
                      du_spacing_v: float = 1.0, width: float = 20.0) -> "RBFNet":
        """A start that outputs ``torque_nm`` with Jacobian ``slope_nm_per_v`` at rest.

        Centres at du = (-2.5 .. 2.5) * du_spacing_v, y = torque_nm; the weights are the
        least-norm solution of y_m(X0) = torque_nm and dy_m/du(X0) = slope at
        X0 = [0, torque_nm, torque_nm]. A model-based default, before the ant colony.
        """
        du = (np.arange(HIDDEN) - (HIDDEN - 1) / 2) * du_spacing_v
        centres = np.column_stack([du, np.full(HIDDEN, torque_nm), np.full(HIDDEN, torque_nm)])
        widths = np.full(HIDDEN, width)
        h = np.exp(-du**2 / (2 * width**2))
        rows = np.vstack([h, h * du / width**2])
        weights = np.linalg.lstsq(rows, np.array([torque_nm, slope_nm_per_v]), rcond=None)[0]
        return cls(centres, widths, weights)

    @classmethod
    def for_plant(cls, plant: RigParams, sample_time_s: float) -> "RBFNet":
        """The slope-matched start at the plant's holding torque r m g and one-sample slope."""
        return cls.slope_matched(plant.weight_n * plant.motor.drum_radius_m,
                                 one_sample_slope_nm_per_v(plant, sample_time_s))

    def as_vector(self) -> np.ndarray:
        """Centres, widths, weights flattened into one vector of 30."""
        return np.concatenate([self.centres.ravel(), self.widths, self.weights])

    @classmethod
    def from_vector(cls, v: np.ndarray) -> "RBFNet":
        """Inverse of :meth:`as_vector`."""
        n = HIDDEN * INPUTS
        return cls(np.array(v[:n]).reshape(HIDDEN, INPUTS), np.array(v[n:n + HIDDEN]),
                   np.array(v[n + HIDDEN:]))


@dataclass(frozen=True, eq=False)
class Controller:
    """One controller: 'open_loop' (voltage held), 'pid' or 'rbf_pid', feed-forward optional,
    or 'replay': the voltages of ``replay_v`` computed one per sample (a recording's own,
    played back through the loop to check a model against it).

    Its error is r (F_ref - F_m) with ``drum_radius_m`` r, and its output is clipped at
    ``voltage_limit_v`` with the integrator holding what is applied (anti-windup). Left
    None, both are the plant's (its drum radius and its drive's limit,
    :class:`rig.loop.LoopParams`); a controller exported in a gain table carries its own,
    so that a plant with another drum or drive does not change what it computes."""

    kind: str
    gains: PIDGains
    sample_time_s: float
    feedforward: FeedForward | None = None
    net: RBFNet | None = None
    learning: LearningSettings | None = None
    drum_radius_m: float | None = None  # m
    voltage_limit_v: float | None = None  # V
    replay_v: np.ndarray | None = None  # V, one per sample
    observer: ObserverMatrices | None = None  # a disturbance observer's compensation added

    def __post_init__(self) -> None:
        if self.kind not in ("open_loop", "pid", "rbf_pid", "replay"):
            raise ConfigError(f"controller kind {self.kind!r} is not open_loop, pid, rbf_pid "
                              "or replay")
        if self.kind == "rbf_pid" and (self.net is None or self.learning is None):
            raise ConfigError("an rbf_pid controller needs a net and learning settings")
        if (self.kind == "replay") != (self.replay_v is not None):
            raise ConfigError("a replay controller, and it alone, has voltages to replay")
        if self.observer is not None and self.kind not in ("pid", "rbf_pid"):
            raise ConfigError(f"a {self.kind} controller has no disturbance observer")

    def with_feedforward(self, ff: FeedForward | None) -> "Controller":
        """The same controller with feed-forward ``ff`` (None: none)."""
        return dataclasses.replace(self, feedforward=ff)


@dataclass(frozen=True)
class ControllerConfig:
    """The [controller] table: sample time, PID gains, RBF-PID learning."""

    sample_time_s: float = param(lo=0.0, lo_open=True, hi=0.1, unit="s")
    pid: PIDGains = field(default_factory=lambda: PIDGains(5.0, 30.0, 0.002))
    rbf_pid: LearningSettings | None = None

    def __post_init__(self) -> None:
        validate(self, "controller")

    def pid_controller(self, ff: FeedForward | None = None) -> Controller:
        """The paper's PID, optionally with feed-forward."""
        return Controller("pid", self.pid, self.sample_time_s, ff)

    def rbf_pid_controller(self, net: RBFNet, ff: FeedForward | None = None,
                           learning: LearningSettings | None = None) -> Controller:
        """The RBF-PID started from the PID gains and ``net``."""
        learning = learning or self.rbf_pid
        if learning is None:
            raise ConfigError("[controller.rbf_pid] missing table")
        return Controller("rbf_pid", self.pid, self.sample_time_s, ff, net, learning)

    def open_loop(self) -> Controller:
        """Voltage held at its starting value (e.g. the drum braked)."""
        return Controller("open_loop", self.pid, self.sample_time_s)

    def replay(self, voltages_v: np.ndarray) -> Controller:
        """The voltages a controller computed, one per sample, played back."""
        return Controller("replay", self.pid, self.sample_time_s,
                          replay_v=np.asarray(voltages_v, dtype=float))
