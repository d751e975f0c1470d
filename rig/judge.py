"""The judge of a table row: its controllers in the judged scenarios over the noise
realisations, and what each case breaks. One definition for the validation stage, which
decides, and the tuner, which must choose what the validation will pass
(:mod:`rig.criteria` for the metrics, the statistics and the criteria).

A case is one plant (the nominal one, a stress case, a halfway load) in one scenario (the
paper's validation case, the 0-3 Hz sweep, the step to m g). Its noise realisations are
the same seeds for every controller and plant (:func:`rig.criteria.realisation_seeds`), so
that two controllers, or two corners of a box, are compared on the same noise.
"""

import copy
import dataclasses
import hashlib
import itertools
import pickle
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .controllers import Controller
from .criteria import (
    SCENARIOS,
    Criteria,
    case_metrics,
    case_statistics,
    failures,
    realisation_seeds,
)
from .metrics import moving_average
from .params import RigParams
from .scenarios import Scenario
from .sensors import SensorModel
from .simulator import SimResult, SimSettings, runs_as, simulate

__all__ = ["BANDED", "Judge", "JudgeSettings", "box_corners", "frozen"]

BANDED = ("paper", "sweep")  # the scenarios whose peak makes the band a controller holds

_GAINS = {"kp": "kp_v_per_nm", "ki": "ki_v_per_nm_s", "kd": "kd_v_s_per_nm"}


@dataclass(frozen=True)
class JudgeSettings:
    """How a case is judged: the scenarios with the time their metrics start (s), the
    criteria (nominal, and the stress set's with the peak limit widened), the noise
    realisations and the quantile that makes a case's figure, the averaging window (s),
    and the sensors whose noise the controller reads in each realisation (None: ideal)."""

    scenarios: Mapping[str, tuple[Scenario, float]]
    criteria: Criteria
    stress_criteria: Criteria
    seed: int
    realisations: int
    quantile: float
    average_s: float
    sensors: SensorModel | None = None

    def criteria_of(self, stress: bool) -> Criteria:
        """The criteria of a nominal case, or of the stress set's."""
        return self.stress_criteria if stress else self.criteria


class Judge:
    """Runs controllers on plants in one judged scenario over the realisations."""

    def __init__(self, settings: JudgeSettings, simulator: SimSettings,
                 memo: dict[str, dict] | None = None) -> None:
        self.s, self.simulator = settings, simulator
        self.seeds = {name: realisation_seeds(settings.seed, name, settings.realisations)
                      for name in SCENARIOS}
        self.memo = {} if memo is None else memo
        self._tag = pickle.dumps((settings, simulator))

    def figures(self, plants: RigParams | Sequence[RigParams], controllers: Sequence[Controller],
                scenario: str, *, stress: bool = False) -> list[dict]:
        """:meth:`run`'s figures over the realisations of each (plant, controller) pair:
        a pair already judged with these settings from :attr:`memo` (keyed by the pickled
        plant, what the kernel runs of the controller, the scenario and the settings: a run
        depends on nothing else, and a batch's runs not on each other), the rest simulated
        and kept there. The tuner's judged rows leave theirs for the validation of the same
        table (the same document as without them, sooner)."""
        ps = list(plants) if isinstance(plants, Sequence) else [plants] * len(controllers)
        keys = [hashlib.sha256(pickle.dumps((self._tag, p, runs_as(c, p), scenario, stress))
                               ).hexdigest() for p, c in zip(ps, controllers, strict=True)]
        todo = [i for i, k in enumerate(keys) if k not in self.memo]
        if todo:
            got = self.run([ps[i] for i in todo], [controllers[i] for i in todo], scenario,
                           stress=stress)[0]
            self.memo.update(zip([keys[i] for i in todo], got, strict=True))
        return [copy.deepcopy(self.memo[k]) for k in keys]

    def run(self, plants: RigParams | Sequence[RigParams], controllers: Sequence[Controller],
            scenario: str, signals: Sequence[str] = (), *, stress: bool = False,
            realisations: bool = True) -> tuple[list[dict], SimResult, np.ndarray, list[int]]:
        """Per (plant, controller) pair in one scenario: its figures over the realisations
        (``realisations``; :func:`rig.criteria.case_statistics`, with the realisations that
        break a criterion of the case, ``broken_realisations``) or one run's metrics (the
        first realisation's noise), settling judged into the band of the nominal or the
        ``stress`` criteria; the raw result, the averaged errors and the index of each
        pair's first realisation in them."""
        sc, start = self.s.scenarios[scenario]
        seeds = self.seeds[scenario] if realisations else self.seeds[scenario][:1]
        k, n = len(seeds), len(controllers)
        ps = list(plants) if isinstance(plants, Sequence) else [plants] * n
        r = simulate([p for p in ps for _ in seeds], [c for c in controllers for _ in seeds],
                     sc, seeds * n, sensors=self.s.sensors,
                     signals=["tension_n", "reference_n", *signals], settings=self.simulator)
        ts = controllers[0].sample_time_s
        e = moving_average(r.tension_error_n, max(1, round(self.s.average_s / ts)))
        fraction = self.s.criteria.fluctuation_fraction_at_max_load
        band = self.s.criteria_of(stress).fluctuation_n
        runs = [case_metrics(e[i], r.time_s, scenario, start, ps[i // k].weight_n, fraction,
                             band) for i in range(k * n)]
        metrics = [case_statistics(runs[j * k:(j + 1) * k], self.s.quantile) if realisations
                   else runs[j * k] for j in range(n)]
        if realisations:  # which realisations break a criterion (rig.criteria.union_failures)
            crit = self.s.criteria_of(stress)
            for j, m in enumerate(metrics):
                m["broken_realisations"] = [i for i in range(k) if failures(
                    runs[j * k + i], scenario, ps[j].mass_kg, ps[j].weight_n, crit)]
        return metrics, r, e, [j * k for j in range(n)]

    def band_n(self, plant: RigParams, controller: Controller) -> float | None:
        """The band ``controller`` holds on ``plant``, nominal criteria: its largest peak
        figure over the realisations of the paper's case and the sweep, N (None: it
        diverges in one)."""
        peaks = [self.run(plant, [controller], name)[0][0]["peak_error_n"] for name in BANDED]
        return None if None in peaks else max(peaks)


def frozen(tuned: Controller) -> Controller:
    """The tuned controller with its learning frozen: its starting PID with feed-forward."""
    return dataclasses.replace(tuned, kind="pid", net=None, learning=None)


def box_corners(tuned: Controller, box: Mapping[str, tuple[float, float]]
                ) -> dict[str, Controller]:
    """The row's starting PID with feed-forward, its learned gains pinned at each corner of
    ``box`` (continuous units, by "kp", "ki", "kd") with the learning frozen there, by a
    label naming the corner ("kp min, kd max"); none for a row that learns nothing. Every
    point of the box must perform, not only keep the margins: the learning may take the
    gains anywhere in it."""
    ls = tuned.learning
    if ls is None:
        return {}
    learned = [n for n, rate in zip(_GAINS, (ls.eta_p, ls.eta_i, ls.eta_d), strict=True)
               if rate > 0]
    out = {}
    for ends in itertools.product((0, 1), repeat=len(learned)) if learned else ():
        label = ", ".join(f"{n} {('min', 'max')[end]}" for n, end in zip(learned, ends,
                                                                          strict=True))
        gains = dataclasses.replace(tuned.gains, **{_GAINS[n]: box[n][end]
                                                    for n, end in zip(learned, ends,
                                                                      strict=True)})
        out[label] = dataclasses.replace(frozen(tuned), gains=gains)
    return out
