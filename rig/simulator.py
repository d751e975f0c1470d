"""Batched closed-loop simulation: N candidates (plants, controllers, seeds) in one call.

Candidate j draws its randomness from ``SeedSequence(seeds[j])`` spawned into independent
streams (ripple, disturbance, force sensor, accelerometer), so a candidate's run does not
depend on the batch it is in, and switching sensors on does not change the ripple.
"""

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lowg.core.errors import SimulationError

from . import kernel
from .controllers import HIDDEN, INPUTS, Controller
from .linear import discretise, loop_state_space
from .params import RigParams
from .scenarios import Scenario, band_limited_noise
from .sensors import SensorModel

__all__ = ["SIGNALS", "SimResult", "SimSettings", "kernel_inputs", "noise_streams", "runs_as",
           "simulate", "start_current_a"]

SIGNALS = kernel.SIGNALS


@dataclass(frozen=True)
class SimSettings:
    """The [simulator] table: plant steps per controller period, divergence threshold, N."""

    plant_substeps: int
    divergence_error_n: float

    def __post_init__(self) -> None:
        if not 1 <= self.plant_substeps <= 1000:
            raise SimulationError(f"plant_substeps = {self.plant_substeps} is outside 1..1000")
        if not self.divergence_error_n > 0:
            raise SimulationError(f"divergence_error_n = {self.divergence_error_n} must be > 0")


@dataclass(frozen=True, eq=False)
class SimResult:
    """Traces at the controller samples: ``traces[name]`` has shape (N, n_samples)."""

    time_s: np.ndarray
    traces: dict[str, np.ndarray]
    diverged_at_s: np.ndarray  # (N,), NaN where the run did not diverge
    scenario: Scenario

    def __getitem__(self, name: str) -> np.ndarray:
        return self.traces[name]

    @property
    def tension_error_n(self) -> np.ndarray:
        """Tension minus reference, N, shape (N, n)."""
        return self.traces["tension_n"] - self.traces["reference_n"]


@functools.lru_cache(maxsize=256)
def _plant_matrices(plant: RigParams, step_s: float, split: float):
    """Per mode (sliding, stuck): the plant step's (Ad, Bd), the tension rows, and the two
    parts of a step split at ``split`` of it (zeros where no delay ends inside a step)."""
    nx = kernel.NX
    ad, bd, cc, dd = (np.empty((2, nx, nx)), np.empty((2, nx, 3)), np.empty((2, 5)),
                      np.empty((2, 3)))
    adf, bdf = np.zeros((2, 2, nx, nx)), np.zeros((2, 2, nx, 3))
    for mode, stuck in enumerate((False, True)):
        a, b, c, d, _ = loop_state_space(plant, stuck=stuck)
        ad[mode], bd[mode] = discretise(a, b, step_s)
        cc[mode], dd[mode] = c[:5], d  # the tension depends on the drum states alone
        if split > 0.0:
            for part, length in enumerate((split, 1.0 - split)):
                adf[part, mode], bdf[part, mode] = discretise(a, b, length * step_s)
    return ad, bd, adf, bdf, cc, dd


def _controller_row(ctrl: Controller, plant: RigParams) -> np.ndarray:
    row = np.zeros(kernel.N_CTRL)
    ts = ctrl.sample_time_s
    row[kernel.C_R] = (plant.motor.drum_radius_m if ctrl.drum_radius_m is None
                       else ctrl.drum_radius_m)
    row[kernel.C_UMAX] = (plant.loop.voltage_limit_v if ctrl.voltage_limit_v is None
                          else ctrl.voltage_limit_v)
    row[kernel.C_KIND] = {"open_loop": kernel.KIND_OPEN, "pid": kernel.KIND_PID,
                          "rbf_pid": kernel.KIND_RBF, "replay": kernel.KIND_REPLAY}[ctrl.kind]
    row[kernel.C_KP:kernel.C_KD + 1] = ctrl.gains.incremental(ts)
    ob = ctrl.observer
    if ob is not None:
        row[kernel.C_OBS:kernel.C_VPT + 1] = ob.kernel_scalars()
    row[kernel.C_BETA] = ts / (ctrl.gains.derivative_filter_s + ts)
    if ctrl.feedforward is not None:
        row[kernel.C_FFA] = ctrl.feedforward.accel_gain_v_s2_per_m
        row[kernel.C_FFV] = ctrl.feedforward.velocity_gain_v_s_per_m
    if ctrl.learning is not None:
        ls = ctrl.learning
        row[[kernel.C_LR, kernel.C_MOM, kernel.C_ETAP, kernel.C_ETAI, kernel.C_ETAD,
             kernel.C_DZ, kernel.C_DZN, kernel.C_KPMIN, kernel.C_KPMAX, kernel.C_KIMIN,
             kernel.C_KIMAX, kernel.C_KDMIN, kernel.C_KDMAX, kernel.C_BMIN]] = (
            ls.rbf_learning_rate, ls.rbf_momentum, ls.eta_p, ls.eta_i, ls.eta_d,
            ls.dead_zone_n, ls.dead_zone_samples, ls.kp_min, ls.kp_max, ls.ki_min, ls.ki_max,
            ls.kd_min, ls.kd_max, ls.min_width)
        row[kernel.C_DZRULE] = {"literal": 0, "counter": 1}[ls.dead_zone_rule]
    return row


def runs_as(ctrl: Controller, plant: RigParams) -> bytes:
    """What the kernel runs of ``ctrl`` on ``plant``, as bytes: its period, its row of
    parameters, its net, its observer and its replayed voltages (two controllers with the
    same bytes run the same, whatever their field types or defaults)."""
    parts = [np.float64(ctrl.sample_time_s), _controller_row(ctrl, plant)]
    if ctrl.net is not None:
        parts += [ctrl.net.centres, ctrl.net.widths, ctrl.net.weights]
    if ctrl.observer is not None:
        parts.append(ctrl.observer.kernel_rows())
    if ctrl.replay_v is not None:
        parts.append(np.asarray(ctrl.replay_v, float))
    return b"|".join(np.ascontiguousarray(x, float).tobytes() for x in parts)


def start_current_a(plant: RigParams, scenario: Scenario) -> float:
    """The motor current at the scenario's start, A: the torque r T_p + friction preload
    (equilibrium) or none (deviation). The controller's integrator starts at R times it, the
    voltage that holds it."""
    m, f = plant.motor, plant.friction
    if scenario.coordinates != "equilibrium":
        return 0.0
    preload = scenario.friction_preload_nm
    static = (f.coulomb_pos_nm + f.stribeck_pos_nm if preload > 0
              else f.coulomb_neg_nm + f.stribeck_neg_nm)
    if abs(preload) > static:
        raise SimulationError(f"scenario {scenario.name}: friction preload {preload:g} N m "
                              f"exceeds the static friction {static:g} N m")
    return (m.drum_radius_m * plant.weight_n + preload) / m.torque_constant_n_m_per_a


NOISE_STREAMS = ("ripple", "disturbance", "force_sensor", "accelerometer", "recorded_sensors",
                 "current_sensor")  # appended streams leave the earlier ones unchanged


def noise_streams(seed: int) -> dict[str, np.random.Generator]:
    """The independent random streams of one candidate, spawned from ``seed``."""
    children = np.random.SeedSequence(seed).spawn(len(NOISE_STREAMS))
    return {name: np.random.default_rng(c) for name, c in zip(NOISE_STREAMS, children,
                                                                strict=True)}


@functools.lru_cache(maxsize=256)
def _realisation(seed: int, scenario: Scenario, n: int, ts: float, sensors: SensorModel | None,
                 ripple_power: float, ripple_sample_time_s: float, n_rip: int
                 ) -> tuple[np.ndarray, ...]:
    """One noise realisation's inputs of ``n`` controller periods of ``ts`` s: the ripple's
    held noise (N m), the load's acceleration (m/s^2) and jerk (m/s^3) at mid-period, and
    with ``sensors`` the force, acceleration and current noise the controller reads. Kept
    (read-only) for the next run on the same seed: a batch's candidates share a
    realisation's draws, and each run of them drew the same arrays again."""
    rng = noise_streams(seed)
    t_mid = np.arange(n) * ts + 0.5 * ts  # mid-period, as t + ts / 2 of the run
    ripple = np.zeros(n_rip)
    if ripple_power > 0:
        ripple[:] = band_limited_noise(ripple_power, ripple_sample_time_s,
                                       np.arange(n_rip) * ripple_sample_time_s, rng["ripple"])
    out = [ripple, scenario.load_accel(t_mid, rng["disturbance"]), scenario.load_jerk(t_mid)]
    if sensors is not None:
        out += sensors.in_loop_noise(n, rng["force_sensor"], rng["accelerometer"],
                                     rng["current_sensor"])
    for a in out:
        a.flags.writeable = False
    return tuple(out)


def _broadcast(items, n: int, what: str) -> list:
    items = list(items) if isinstance(items, Sequence) and not isinstance(items, str) else [items]
    if len(items) == 1:
        return items * n
    if len(items) != n:
        raise SimulationError(f"{len(items)} {what} for a batch of {n}")
    return items


def simulate(plants: RigParams | Sequence[RigParams],
             controllers: Controller | Sequence[Controller],
             scenario: Scenario,
             seeds: int | Sequence[int] = 0,
             *,
             sensors: SensorModel | None = None,
             signals: Sequence[str] | None = None,
             settings: SimSettings) -> SimResult:
    """Simulate a batch; plants, controllers and seeds broadcast against each other.

    A run is flagged diverged (and its traces NaN from there) when the tension is not
    finite, or, after the scenario's static stage, off its reference by more than
    ``settings.divergence_error_n``. ``signals`` selects the traces kept (default all).
    """
    args, names, t, ts = kernel_inputs(plants, controllers, scenario, seeds, sensors=sensors,
                                       signals=signals, settings=settings)
    with kernel.LAUNCH:
        kernel.run_batch(*args)
    out, diverged = args[-2], args[-1]
    traces = {name: out[:, i, :] for i, name in enumerate(names)}
    return SimResult(t, traces, np.where(diverged >= 0, diverged * ts, np.nan), scenario)


def kernel_inputs(plants, controllers, scenario: Scenario, seeds=0, *,
                  sensors: SensorModel | None = None, signals: Sequence[str] | None = None,
                  settings: SimSettings) -> tuple[tuple, list[str], np.ndarray, float]:
    """What :func:`simulate` hands the kernel (``kernel.run_batch(*args)`` fills the last two,
    the traces and the divergence steps), the signals kept, the sample times and the
    controller period, s."""
    seeds_list = list(np.atleast_1d(seeds))
    sizes = [len(x) if isinstance(x, Sequence) else 1 for x in (plants, controllers)]
    n_cand = max(*sizes, len(seeds_list))
    plants = _broadcast(plants, n_cand, "plants")
    controllers = _broadcast(controllers, n_cand, "controllers")
    seeds_list = _broadcast(seeds_list, n_cand, "seeds")
    ts = controllers[0].sample_time_s
    if any(c.sample_time_s != ts for c in controllers):
        raise SimulationError("all controllers of a batch must share one sample time")
    n = round(scenario.duration_s / ts)
    t = np.arange(n) * ts
    step = ts / settings.plant_substeps
    names = list(SIGNALS) if signals is None else list(signals)
    unknown = [s for s in names if s not in SIGNALS]
    if unknown:
        raise SimulationError(f"unknown signal {unknown[0]!r}")
    slot = np.full(len(SIGNALS), -1, dtype=np.int64)
    for i, name in enumerate(names):
        slot[SIGNALS.index(name)] = i

    n_harm = max(len(p.ripple.harmonics) for p in plants)
    ad = np.empty((n_cand, 2, kernel.NX, kernel.NX))
    bd = np.empty((n_cand, 2, kernel.NX, 3))
    adf = np.empty((n_cand, 2, 2, kernel.NX, kernel.NX))
    bdf = np.empty((n_cand, 2, 2, kernel.NX, 3))
    cc = np.empty((n_cand, 2, 5))
    dd = np.empty((n_cand, 2, 3))
    pp = np.empty((n_cand, kernel.N_PLANT))
    harm = np.zeros((n_cand, n_harm, 3))
    cp = np.empty((n_cand, kernel.N_CTRL))
    net_c = np.zeros((n_cand, HIDDEN, INPUTS))
    net_b = np.ones((n_cand, HIDDEN))
    net_w = np.zeros((n_cand, HIDDEN))
    x0 = np.zeros((n_cand, kernel.NX))
    u0 = np.zeros(n_cand)
    accel = np.empty((n_cand, n))
    jerk = np.empty((n_cand, n))
    stuck0 = np.ones(n_cand, dtype=np.bool_)
    uplay = np.zeros((n_cand, n if any(c.replay_v is not None for c in controllers) else 0))
    fref = np.empty((n_cand, n))
    n_rip = max(math.floor(t[-1] / p.ripple.sample_time_s + 1e-9) + 1 for p in plants)
    ripple = np.zeros((n_cand, n_rip))
    noisy = sensors is not None
    fnoise = np.zeros((n_cand, n if noisy else 0))
    anoise = np.zeros((n_cand, n if noisy else 0))
    inoise = np.zeros((n_cand, n if noisy else 0))
    obs = np.zeros((n_cand, kernel.NO + kernel.NM, kernel.NO + 10))
    encoder_step = 2 * math.pi / sensors.encoder_counts_per_rev if noisy else 0.0

    for j, (p, ctrl, seed) in enumerate(zip(plants, controllers, seeds_list, strict=True)):
        loop = p.loop
        delay_n, delay_s, split = loop.delay_steps(settings.plant_substeps)
        ad[j], bd[j], adf[j], bdf[j], cc[j], dd[j] = _plant_matrices(p, step, split)
        m, f = p.motor, p.friction
        tp = p.weight_n if scenario.coordinates == "equilibrium" else 0.0
        pp[j] = (m.drum_radius_m, p.rod_length_m, tp, m.torque_constant_n_m_per_a,
                 f.viscous_nm_s_per_rad, f.coulomb_pos_nm, f.coulomb_neg_nm, f.stribeck_pos_nm,
                 f.stribeck_neg_nm, f.stribeck_velocity_rad_s, p.ripple.sample_time_s,
                 delay_n, delay_s, split, loop.force_sensor_lag_s > 0,
                 loop.accel_sensor_lag_s > 0, loop.voltage_limit_v, encoder_step)
        for q, hm in enumerate(p.ripple.harmonics):
            harm[j, q] = (hm.order, hm.amplitude_nm, hm.phase_rad)
        cp[j] = _controller_row(ctrl, p)
        if ctrl.observer is not None:
            obs[j] = ctrl.observer.kernel_rows()
        if ctrl.net is not None:
            net_c[j], net_b[j], net_w[j] = ctrl.net.centres, ctrl.net.widths, ctrl.net.weights
        if scenario.start is None:
            x0[j, 0] = start_current_a(p, scenario)
            u0[j] = m.resistance_ohm * x0[j, 0]
        else:
            st = scenario.start
            x0[j] = (st.current_a, st.drum_velocity_rad_s, st.drum_angle_rad, 0.0,
                     st.load_velocity_m_s, st.force_sensor_n, st.accel_sensor_m_s2)
            u0[j], stuck0[j] = st.voltage_v, st.stuck
        if ctrl.replay_v is not None:
            uplay[j, :min(n, len(ctrl.replay_v))] = ctrl.replay_v[:n]
        draws = _realisation(int(seed), scenario, n, ts, sensors, p.ripple.noise_power,
                             p.ripple.sample_time_s, n_rip)
        ripple[j], accel[j], jerk[j] = draws[:3]
        if noisy:
            fnoise[j], anoise[j], inoise[j] = draws[3:]
        fref[j] = scenario.reference(t, p.weight_n)

    out = np.empty((n_cand, len(names), n))
    diverged = np.full(n_cand, -1, dtype=np.int64)
    k_static = round(scenario.static_until_s / ts)
    return ((ad, bd, adf, bdf, cc, dd, pp, harm, cp, net_c, net_b, net_w, obs, x0, stuck0, u0,
             accel, jerk, fref, uplay, ripple, fnoise, anoise, inoise, ts,
             settings.plant_substeps, k_static, scenario.drum_braked,
             settings.divergence_error_n, slot, out, diverged), names, t, ts)
