"""A simulated fleet: rigs drawn around the configured one, each a day of recordings and a
config of its own, for the fleet's tests and benchmarks (``lowg simulate --fleet N``).

Each rig's truth is drawn (friction each way, viscous friction, rod damping, ripple power,
the loop's delay of 0, 1 or 2 periods and the sensors' lags, :func:`draw_rig`) and its day
is simulated with that truth, at one load drawn from ``masses``; its config is the
configured one with its rig id alone changed, so that the nightly knows none of the truth
and identifies it from the recordings, as on a real rig. Written into DIR:

- ``configs/<rig_id>.toml``: the rig's config (``--config DIR/configs`` runs the fleet);
- ``day/<rig_id>_<experiment>.mcap``: its recordings (each names its rig);
- ``truth.json``: each rig's drawn values and load (what the recordings do not say).

Rig k's draw comes from ``SeedSequence(seed, spawn_key=(k,))``: a fleet of N holds the
first N rigs of a larger one with the same seed.
"""

from pathlib import Path

import numpy as np

from lowg.core.jsonio import write_json
from lowg.rig.experiments import DEFAULT_DURATIONS_S, EPOCH_NS, simulate_experiment

from .config import load_config

__all__ = ["draw_rig", "simulate_fleet"]


def draw_rig(rng: np.random.Generator, delays) -> list[str]:
    """Config overrides of one rig unlike the configured one (its truth), its delay one of
    ``delays`` (control periods)."""
    return [f"friction.coulomb_pos_nm={rng.uniform(1.0, 3.5):.3f}",
            f"friction.coulomb_neg_nm={rng.uniform(1.0, 3.5):.3f}",
            f"friction.viscous_nm_s_per_rad={rng.uniform(0.02, 0.1):.4f}",
            f"buffer.rod_damping_n_m_s_per_rad={rng.uniform(0.3, 0.8):.3f}",
            f"ripple.noise_power={rng.uniform(1e-4, 6e-4):.2e}",
            f"loop.delay_periods={rng.choice(delays)}",
            f"loop.force_sensor_lag_s={rng.uniform(0.0005, 0.002):.5f}",
            f"loop.accel_sensor_lag_s={rng.uniform(0.0005, 0.002):.5f}"]


def simulate_fleet(out: Path, rigs: int, *, seed: int, masses, config=None,
                   overrides=(), duration_s: float | None = None) -> list[Path]:
    """Write a simulated fleet of ``rigs`` rigs into ``out`` (above); its files."""
    base = load_config(config, overrides)
    written, truth = [], {}
    (out / "day").mkdir(parents=True, exist_ok=True)
    (out / "configs").mkdir(exist_ok=True)
    for k in range(rigs):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(k,)))
        drawn = draw_rig(rng, (0.0, 1.0, 2.0))
        mass = float(rng.choice(list(masses)))
        rig_id = f"sim-{k:02d}"
        named = load_config(config, [*overrides, f"rig.rig_id={rig_id}"])
        true = load_config(config, [*overrides, f"rig.rig_id={rig_id}", *drawn])
        for j, experiment in enumerate(DEFAULT_DURATIONS_S):
            path = out / "day" / f"{rig_id}_{experiment}.mcap"
            written.append(simulate_experiment(
                true.experiments(), experiment, mass, path, duration_s=duration_s,
                seed=1000 * k + j, start_ns=EPOCH_NS + j * 3600 * 10**9))
        path = out / "configs" / f"{rig_id}.toml"
        named.write(path)
        written.append(path)
        truth[rig_id] = {"load_mass_kg": mass,
                         **{key: float(v) for key, v in (o.split("=", 1) for o in drawn)}}
    written.append(write_json(out / "truth.json", {
        "format": "lowg-fleet-truth/1", "seed": seed, "configured_rig_id": base.rig.rig_id,
        "rigs": truth}))
    return written
