"""The tuning objective: the closed-loop tension error in a validation scenario.

For each candidate controller, averaged over the noise seeds:

    J = IAE + w_peak * peak + divergence_penalty * diverged

with the error e = F - F_ref averaged over ``average_s`` (10 ms, a force sensor's
bandwidth: raw 1 kHz peaks carry the ripple's direct path through the rod's inertia, about
2.3 N per N m, whatever the controller), IAE = integral of |e| dt from the disturbance on
(N s), peak = max |e| from the disturbance on (N); for a step of the reference
(``from_arrival``), from the first time the tension reaches the reference on, as the
validation judges it (the rise itself is not an error). A diverged run, or a step that
never arrives, scores the penalty instead of its (partial) error.
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lowg.rig import Controller, RigParams, Scenario, simulate
from lowg.rig.criteria import Criteria, case_metrics, failures
from lowg.rig.metrics import moving_average
from lowg.rig.simulator import SimSettings

__all__ = ["Objective"]


@dataclass(frozen=True)
class Objective:
    """How candidates are scored; evaluates a batch in the compiled simulator."""

    scenario: Scenario
    seeds: tuple[int, ...] = (0, 1, 2)
    average_s: float = 0.01
    peak_weight_s: float = 1.0  # N s per N of peak: the peak (the 0.2 % criterion) beside IAE
    divergence_penalty: float = 1e3  # N s
    from_arrival: bool = False  # a reference step: judged from the first arrival on
    judged_as: str | None = None  # with criteria: which validation scenario this is
    criteria: Criteria | None = None

    def evaluate(self, plant: RigParams, controllers: Sequence[Controller],
                 settings: SimSettings) -> dict[str, np.ndarray]:
        """Score, IAE, peak and divergence count of each controller (means over seeds) and,
        with criteria, the most criteria it breaks in any seed (``failures``)."""
        n, s = len(controllers), len(self.seeds)
        r = simulate(plant, [c for c in controllers for _ in self.seeds], self.scenario,
                     list(self.seeds) * n, signals=["tension_n", "reference_n"],
                     settings=settings)
        ts = controllers[0].sample_time_s
        e = moving_average(r.tension_error_n, max(1, round(self.average_s / ts)))
        broken = np.zeros(len(e))
        if self.criteria is not None:
            start = 0.0 if self.from_arrival else self.scenario.static_until_s
            c = self.criteria
            broken = np.array([len(failures(case_metrics(
                row, r.time_s, self.judged_as, start, plant.weight_n,
                c.fluctuation_fraction_at_max_load, c.fluctuation_n), self.judged_as,
                plant.mass_kg, plant.weight_n, c)) for row in e])
        diverged = np.isfinite(r.diverged_at_s) | ~np.all(np.isfinite(e), axis=1)
        if self.from_arrival:
            arrived = np.nan_to_num(e, nan=-np.inf) >= 0.0
            diverged |= ~arrived.any(axis=1)
            after = np.arange(e.shape[1]) >= arrived.argmax(axis=1)[:, None]
        else:
            after = np.broadcast_to(r.time_s >= self.scenario.static_until_s, e.shape)
        e = np.where(after & ~diverged[:, None], np.abs(e), 0.0)
        iae = e.sum(axis=1) * ts
        peak = e.max(axis=1)
        score = np.where(diverged, self.divergence_penalty,
                         iae + self.peak_weight_s * peak)
        shape = (n, s)
        return {"score": score.reshape(shape).mean(axis=1),
                "iae_n_s": iae.reshape(shape).mean(axis=1),
                "peak_n": peak.reshape(shape).max(axis=1),
                "diverged": diverged.reshape(shape).sum(axis=1),
                "failures": broken.reshape(shape).max(axis=1)}
