"""Simulated rig experiments, written as recordings exactly as the rig's logger would.

The experiments of rig-log-format.md: ``hold``, ``friction_sweep``, ``disturbance`` under
the PID (the rig's standing controller while it is being identified) and
``buffer_excitation`` with the drum braked and the motor voltage held. The sensor model
applies; the ``truth`` metadata carries every parameter the simulation used.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lowg.core.errors import SimulationError
from lowg.recording import write_recording

from .controllers import ControllerConfig
from .parameters import PARAMETERS
from .params import RigConfig, RigParams
from .scenarios import DEFAULT_DURATIONS_S, EPOCH_NS, ScenarioConfig
from .sensors import SensorModel
from .simulator import SimSettings, noise_streams, simulate

__all__ = ["DEFAULT_DURATIONS_S", "EPOCH_NS", "ExperimentSetup", "simulate_experiment",
           "truth_of"]



@dataclass(frozen=True)
class ExperimentSetup:
    """What a simulated experiment needs from the config."""

    rig: RigConfig
    controller: ControllerConfig
    scenarios: ScenarioConfig
    simulator: SimSettings
    sensors: SensorModel


def truth_of(p: RigParams, sensors: SensorModel, seed: int) -> dict[str, float]:
    """Every parameter the simulation used, by the names identification reports (the
    identified ones from rig.parameters)."""
    m, f, r = p.motor, p.friction, p.ripple
    truth = {
        "load.mass_kg": p.mass_kg, "load.gravity_m_s2": p.gravity_m_s2,
        "motor.inertia_kg_m2": m.inertia_kg_m2, "motor.inductance_h": m.inductance_h,
        "motor.resistance_ohm": m.resistance_ohm,
        "motor.torque_constant_n_m_per_a": m.torque_constant_n_m_per_a,
        "motor.back_emf_v_s_per_rad": m.back_emf_v_s_per_rad,
        "motor.drum_radius_m": m.drum_radius_m,
        **{q.name: q.of(p) for q in PARAMETERS},
        "friction.stribeck_velocity_rad_s": f.stribeck_velocity_rad_s,
        "ripple.sample_time_s": r.sample_time_s,
        "buffer.rod_length_m": p.rod_length_m,
        "buffer.k1_n_per_m": p.k1_n_per_m, "buffer.k2_n_per_m": p.k2_n_per_m,
        "sensors.force_noise_std_n": sensors.force_noise_std_n,
        "sensors.accel_noise_std_m_s2": sensors.accel_noise_std_m_s2,
        "sensors.current_noise_std_a": sensors.current_noise_std_a,
        "sensors.encoder_counts_per_rev": sensors.encoder_counts_per_rev,
        "sensors.code_disk_counts_per_rev": sensors.code_disk_counts_per_rev,
        "loop.force_sensor_lag_s": p.loop.force_sensor_lag_s,
        "loop.accel_sensor_lag_s": p.loop.accel_sensor_lag_s,
        "loop.voltage_limit_v": p.loop.voltage_limit_v,
        "simulation.seed": seed,
    }
    for k, h in enumerate(r.harmonics):
        truth |= {f"ripple.harmonic.{k}.order": h.order,
                  f"ripple.harmonic.{k}.amplitude_nm": h.amplitude_nm,
                  f"ripple.harmonic.{k}.phase_rad": h.phase_rad}
    return truth


def _at_the_limit(r, p: RigParams) -> str:
    """Why a run diverged, when the drive was out of voltage just before (its last finite
    0.1 s): a load driven too fast for the drive's limit (back-EMF), not the loop."""
    ok = np.isfinite(r.traces["voltage_v"][0])
    last = np.nonzero(ok)[0][-100:]
    if not len(last) or np.max(np.abs(r.traces["voltage_v"][0][last])) < (
            0.999 * p.loop.voltage_limit_v):
        return ""
    speed = abs(r.traces["load_velocity_m_s"][0][last[-1]])
    return (f", the drive at its {p.loop.voltage_limit_v:g} V limit with the load at "
            f"{speed:.2g} m/s (a shorter duration keeps it slower)")


def simulate_experiment(setup: ExperimentSetup, experiment: str, mass_kg: float, out: Path, *,
                        duration_s: float | None = None, seed: int = 0,
                        start_ns: int = EPOCH_NS) -> Path:
    """Simulate one experiment at one load and write it to ``out`` (an .mcap file)."""
    duration_s = DEFAULT_DURATIONS_S[experiment] if duration_s is None else duration_s
    scenario = setup.scenarios.by_name(experiment, duration_s=duration_s)
    p = setup.rig.at_mass(mass_kg)
    braked = experiment == "buffer_excitation"
    ctrl = setup.controller.open_loop() if braked else setup.controller.pid_controller()
    r = simulate(p, ctrl, scenario, seed, sensors=setup.sensors, settings=setup.simulator)
    if np.isfinite(r.diverged_at_s[0]):
        raise SimulationError(f"{experiment} at {mass_kg:g} kg: the rig's {ctrl.kind} loop "
                              f"diverged at {r.diverged_at_s[0]:.3f} s{_at_the_limit(r, p)} "
                              f"({p.loop.describe()})")
    tr = {name: trace[0] for name, trace in r.traces.items()}
    measured = setup.sensors.measure(tr, noise_streams(seed)["recorded_sensors"])
    ts = setup.controller.sample_time_s
    times = start_ns + np.round(r.time_s * 1e9).astype(np.int64)
    drum = measured["drum_angle_rad"]
    velocity = np.concatenate([[0.0], np.diff(drum) / ts])  # the drive's encoder difference
    topics = {
        "/rig/tension": (times, {"force_n": tr["tension_measured_n"]}),
        "/rig/motor": (times, {"voltage_v": tr["voltage_v"], "current_a": measured["current_a"],
                               "angle_rad": drum, "velocity_rad_s": velocity}),
        "/rig/buffer": (times, {"angle_rad": measured["rod_angle_rad"]}),
        "/rig/load": (times, {"accel_m_s2": tr["load_accel_measured_m_s2"],
                              "velocity_m_s": tr["load_velocity_m_s"],
                              "position_m": tr["load_position_m"]}),
        "/rig/setpoint": (times[:1], {"tension_n": tr["reference_n"][:1],
                                      "load_mass_kg": np.array([mass_kg])}),
    }
    if not braked:
        topics["/rig/controller"] = (times, {
            "u_v": tr["controller_voltage_v"], "u_ff_v": tr["feedforward_v"],
            "kp": tr["kp_v_per_nm"], "ki": tr["ki_v_per_nm_s"], "kd": tr["kd_v_s_per_nm"]})
    rig_meta = {"rig_id": setup.rig.rig_id, "load_mass_kg": repr(float(mass_kg)),
                "experiment": experiment, "controller": ctrl.kind,
                "notes": f"simulated by lowg: {scenario.describe()}; seed {seed}"}
    return write_recording(out, topics, rig_meta, truth_of(p, setup.sensors, seed))
