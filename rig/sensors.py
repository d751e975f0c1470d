"""Sensor models for recordings: noise on force, acceleration and current, quantised angles.

The force, acceleration and current noise and the encoder's step act inside the loop (the
controller and its observer see them; in the judged runs where ``[validate] sensor_noise``);
the rest is applied to the recorded traces.
"""

import math
from dataclasses import dataclass

import numpy as np

from lowg.core.fields import param, validate

__all__ = ["SensorModel"]


@dataclass(frozen=True)
class SensorModel:
    """Noise standard deviations and angle resolutions of the rig's sensors."""

    force_noise_std_n: float = param(0.05, lo=0.0, hi=100.0, unit="N")
    accel_noise_std_m_s2: float = param(0.002, lo=0.0, hi=10.0, unit="m/s^2")
    current_noise_std_a: float = param(0.01, lo=0.0, hi=100.0, unit="A")
    encoder_counts_per_rev: int = param(2**17, lo=1, hi=2**40)
    code_disk_counts_per_rev: int = param(2**16, lo=1, hi=2**40)

    def __post_init__(self) -> None:
        validate(self, "sensors")

    def in_loop_noise(self, n: int, rng_force: np.random.Generator,
                      rng_accel: np.random.Generator, rng_current: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Force, acceleration and current noise for n samples, as the controller sees
        them (each from its own stream)."""
        return (rng_force.standard_normal(n) * self.force_noise_std_n,
                rng_accel.standard_normal(n) * self.accel_noise_std_m_s2,
                rng_current.standard_normal(n) * self.current_noise_std_a)

    def measure(self, traces: dict[str, np.ndarray], rng: np.random.Generator) -> dict:
        """Measured copies of the recorded traces: quantised angles, noisy current."""
        out = {}
        if "drum_angle_rad" in traces:
            out["drum_angle_rad"] = _quantise(traces["drum_angle_rad"], self.encoder_counts_per_rev)
        if "rod_angle_rad" in traces:
            out["rod_angle_rad"] = _quantise(traces["rod_angle_rad"], self.code_disk_counts_per_rev)
        if "current_a" in traces:
            cur = traces["current_a"]
            out["current_a"] = cur + rng.standard_normal(cur.shape) * self.current_noise_std_a
        return out


def _quantise(angle_rad: np.ndarray, counts_per_rev: int) -> np.ndarray:
    step = 2 * math.pi / counts_per_rev
    return np.round(angle_rad / step) * step
