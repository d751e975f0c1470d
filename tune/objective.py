"""The tuning objective: the closed-loop tension error in the validation scenario.

For each candidate controller, averaged over the noise seeds:

    J = IAE + w_peak * max(0, peak - peak_limit) + divergence_penalty * diverged

with the error e = F - F_ref averaged over ``average_s`` (10 ms, a force sensor's
bandwidth: raw 1 kHz peaks carry the ripple's direct path through the rod's inertia, about
2.3 N per N m, whatever the controller), IAE = integral of |e| dt from the disturbance on
(N s), peak = max |e| from the disturbance on (N). A diverged run scores the penalty
instead of its (partial) error.
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rig import Controller, RigParams, Scenario, simulate
from rig.metrics import moving_average
from rig.simulator import SimSettings

__all__ = ["Objective"]


@dataclass(frozen=True)
class Objective:
    """How candidates are scored; evaluates a batch in the compiled simulator."""

    scenario: Scenario
    seeds: tuple[int, ...] = (0, 1, 2)
    average_s: float = 0.01
    peak_limit_n: float = 1.0
    peak_weight_s: float = 1.0  # N s per N of peak over the limit
    divergence_penalty: float = 1e3  # N s

    def evaluate(self, plant: RigParams, controllers: Sequence[Controller],
                 settings: SimSettings) -> dict[str, np.ndarray]:
        """Score, IAE, peak and divergence count of each controller (means over seeds)."""
        n, s = len(controllers), len(self.seeds)
        r = simulate(plant, [c for c in controllers for _ in self.seeds], self.scenario,
                     list(self.seeds) * n, signals=["tension_n", "reference_n"],
                     settings=settings)
        ts = controllers[0].sample_time_s
        after = r.time_s >= self.scenario.static_until_s
        e = moving_average(r.tension_error_n, max(1, round(self.average_s / ts)))[:, after]
        diverged = np.isfinite(r.diverged_at_s)
        iae = np.where(diverged, 0.0, np.nansum(np.abs(e), axis=1) * ts)
        peak = np.where(diverged, 0.0, np.nanmax(np.abs(e), axis=1))
        score = np.where(diverged, self.divergence_penalty,
                         iae + self.peak_weight_s * np.maximum(0.0, peak - self.peak_limit_n))
        shape = (n, s)
        return {"score": score.reshape(shape).mean(axis=1),
                "iae_n_s": iae.reshape(shape).mean(axis=1),
                "peak_n": peak.reshape(shape).max(axis=1),
                "diverged": diverged.reshape(shape).sum(axis=1)}
