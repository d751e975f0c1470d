"""Validation of a gain table on the identified plant, before it may reach the controller.

For each row of gains.json (a load), on its nominal plant and on every plant of the stress
set (``rig.stress``: delay + 1 period, sensor lags doubled, friction and damping at the ends
of their spread, the ideal loop), and in each scenario (the paper's validation case, the
0-3 Hz sweep, the step to m g), four controllers: the paper's PID, PID with feed-forward,
the row's controller with its learning frozen (its starting PID with feed-forward), and the
row's controller as tuned (the judged one). A row that diverges or breaks a criterion in
any case fails the table; so does a row whose starting PID, or any gain its learning may
reach, breaks the margin limits (``rig.margins``), and the interpolated controller halfway
between two rows on the plant of that load.

Metrics are taken on the tension error averaged over ``average_s`` (10 ms, a force
sensor's bandwidth, as the tuning objective), from the disturbance on (the step: peak from
the first time the tension reaches m g, settling from the step). Robustness: the judged
controller on plants drawn uniformly from the identified parameters' 95 % intervals
(seeded), the worst case and the pass rate.
"""

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lowg.identify.result import model_parameters, relative_half_widths, rig_with
from lowg.rig import (
    Controller,
    ControllerConfig,
    FeedForward,
    RigConfig,
    RigParams,
    Scenario,
    ScenarioConfig,
)
from lowg.rig import simulate as simulate_batch
from lowg.rig._fields import param, validate
from lowg.rig.criteria import SCENARIOS, Criteria, case_metrics, failures
from lowg.rig.margins import LoopModel, MarginLimits
from lowg.rig.metrics import moving_average
from lowg.rig.simulator import SimSettings
from lowg.rig.stress import StressSettings, stress_cases
from lowg.tune.export import controller_of_row, row_at
from lowg.tune.grid import worst_margins

__all__ = ["FORMAT", "FORMATS_READ", "ValidateSettings", "adaptation", "case_metrics",
           "judged_scenarios", "validate_gains"]

FORMAT = "lowg-validation/2"
FORMATS_READ = ("lowg-validation/1", FORMAT)  # /1: runs before the loop model
CONTROLLERS = ("pid", "pid_ff", "frozen", "rbf_pid_ff")
JUDGED = "rbf_pid_ff"
GAIN_SIGNALS = ("kp_v_per_nm", "ki_v_per_nm_s", "kd_v_s_per_nm")
METRICS = ("peak_error_n", "rms_error_n", "settle_1n_s")


@dataclass(frozen=True)
class ValidateSettings:
    """The [validate] table: criteria (defaults from the paper's indicators) and the
    Monte Carlo over the identified intervals."""

    fluctuation_n: float = param(lo=0.0, lo_open=True, hi=100.0, unit="N")
    fluctuation_fraction_at_max_load: float = param(lo=0.0, lo_open=True, hi=1.0)
    max_load_kg: float = param(lo=0.0, lo_open=True, hi=100.0, unit="kg")
    decay_s: float = param(lo=0.0, lo_open=True, hi=100.0, unit="s")
    step_settle_s: float = param(lo=0.0, lo_open=True, hi=100.0, unit="s")
    paper_s: float = param(lo=3.5, hi=1e4, unit="s")
    step_s: float = param(lo=0.5, hi=1e4, unit="s")
    average_s: float = param(lo=0.0, hi=0.05, unit="s")  # a force sensor's bandwidth at most
    monte_carlo_n: int = param(lo=16, hi=10**5)  # floors: docs/nightly.md, "Safety floors"
    min_pass_rate: float = param(lo=0.9, hi=1.0)
    seed: int = param(lo=0, hi=2**63)

    def __post_init__(self) -> None:
        validate(self, "validate")

    def criteria(self) -> Criteria:
        """The criteria a judged run must meet (rig.criteria)."""
        return Criteria(self.fluctuation_n, self.fluctuation_fraction_at_max_load,
                        self.max_load_kg, self.decay_s, self.step_settle_s)


def judged_scenarios(sc: ScenarioConfig, s: ValidateSettings) -> dict[str, tuple[Scenario, float]]:
    """Each validation scenario with the time its metrics start, s."""
    return {"paper": (sc.paper_validation(s.paper_s), sc.step_time_s),
            "sweep": (sc.sweep(), 1.0),
            "step": (sc.reference_step(s.step_s), 0.0)}


def _draws(doc: dict, n: int, seed: int) -> list[dict[str, float]]:
    """n sets of identified values, each drawn uniformly within its 95 % interval."""
    rng = np.random.default_rng(seed)
    names = sorted(k for k, v in model_parameters(doc).items() if v.get("ci95"))
    lo = np.array([doc["parameters"][k]["ci95"][0] for k in names])
    hi = np.array([doc["parameters"][k]["ci95"][1] for k in names])
    u = rng.random((n, len(names)))
    return [dict(zip(names, (lo + row * (hi - lo)).tolist(), strict=True)) for row in u]


def _frozen(tuned: Controller) -> Controller:
    """The tuned controller with its learning frozen: its starting PID with feed-forward."""
    return dataclasses.replace(tuned, kind="pid", net=None, learning=None)


class _Runner:
    """Simulates one set of controllers on one plant in every scenario: the metrics of each
    and, where asked, the traces."""

    def __init__(self, scenarios: ScenarioConfig, simulator: SimSettings,
                 s: ValidateSettings) -> None:
        self.cases = judged_scenarios(scenarios, s)
        self.simulator, self.s = simulator, s

    def run(self, plants: RigParams | Sequence[RigParams], controllers: Sequence[Controller],
            scenario: str, signals: Sequence[str] = ()) -> tuple[list[dict], object, np.ndarray]:
        """Metrics of each (plant, controller) pair in one scenario, the raw result and the
        averaged errors."""
        sc, start = self.cases[scenario]
        seed = self.s.seed + SCENARIOS.index(scenario)
        r = simulate_batch(plants, list(controllers), sc, seed,
                           signals=["tension_n", "reference_n", *signals],
                           settings=self.simulator)
        ts = controllers[0].sample_time_s
        e = moving_average(r.tension_error_n, max(1, round(self.s.average_s / ts)))
        ps = plants if isinstance(plants, Sequence) else [plants] * len(controllers)
        metrics = [case_metrics(e[j], r.time_s, scenario, start, p.weight_n,
                                self.s.fluctuation_fraction_at_max_load)
                   for j, p in enumerate(ps)]
        return metrics, r, e


def validate_gains(gains: dict, rig: RigConfig, identified: dict | None,
                   controller: ControllerConfig, scenarios: ScenarioConfig,
                   simulator: SimSettings, s: ValidateSettings, limits: MarginLimits,
                   stress: StressSettings) -> tuple[dict, dict]:
    """The lowg-validation/2 document and the traces (key -> array, docs/nightly.md)."""
    runner = _Runner(scenarios, simulator, s)
    cases, improvement, margins, traces = [], [], [], {}
    relative_ci = relative_half_widths(identified)
    ts = controller.sample_time_s
    for row in gains["rows"]:
        mass = float(row["mass_kg"])
        plant = rig.at_mass(mass)
        tuned = controller_of_row(gains, row)
        ctrls = {"pid": controller.pid_controller(),
                 "pid_ff": controller.pid_controller(FeedForward.from_motor(plant.motor)),
                 "frozen": _frozen(tuned), JUDGED: tuned}
        margins.append(_margins(plant, tuned, ts, limits, traces))
        for case in stress_cases(plant, stress, relative_ci):
            for name in SCENARIOS:
                nominal = case.name == "nominal"
                ms, r, e = runner.run(case.plant, list(ctrls.values()), name,
                                      GAIN_SIGNALS if nominal else ())
                by = {}
                for j, (cname, m) in enumerate(zip(ctrls, ms, strict=True)):
                    judged = cname == JUDGED
                    fails = failures(m, name, mass, plant.weight_n, s.criteria()) if judged else []
                    cases.append({"mass_kg": mass, "stress": case.name, "scenario": name,
                                  "controller": cname, "metrics": m, "judged": judged,
                                  "passed": not fails, "failures": fails})
                    by[cname] = m
                    if nominal:
                        key = f"{mass:g}kg/{name}/{cname}"
                        traces[f"{key}/time_s"] = r.time_s
                        traces[f"{key}/tension_error_n"] = e[j]
                        if cname == JUDGED:
                            for sig in GAIN_SIGNALS:
                                traces[f"{key}/{sig}"] = r[sig][j]
                if nominal:
                    improvement.append({"mass_kg": mass, "scenario": name,
                                        "deviation_pct": _gain(by["pid"]["peak_error_n"],
                                                               by[JUDGED]["peak_error_n"]),
                                        "settling_pct": _gain(by["pid"]["settle_1n_s"],
                                                              by[JUDGED]["settle_1n_s"])})
    cases += _halfway(gains, rig, runner, s)
    robustness = _robustness(gains, rig, identified, runner, s)
    failed = [f"{c['mass_kg']:g} kg, {c['stress']}, {c['scenario']}: {f}"
              for c in cases for f in c["failures"]]
    failed += [f"{m['mass_kg']:g} kg, margins: {f}" for m in margins for f in m["failures"]]
    failed += [f"{r['mass_kg']:g} kg, {r['scenario']}: robustness pass rate "
               f"{r['pass_rate']:.0%} below {s.min_pass_rate:.0%}"
               for r in robustness if not r["passed"]]
    doc = {"format": FORMAT, "passed": not failed,
           "criteria": {**dataclasses.asdict(s.criteria()), "min_pass_rate": s.min_pass_rate},
           "margin_limits": dataclasses.asdict(limits), "stress": dataclasses.asdict(stress),
           "cases": cases, "margins": margins, "improvement": improvement,
           "adaptation": adaptation(cases), "robustness": robustness, "failures": failed}
    return doc, traces


def _margins(plant: RigParams, tuned: Controller, sample_time_s: float, limits: MarginLimits,
             traces: dict) -> dict:
    """The row's starting PID's margins on its nominal loop, the worst over the box its
    learned gains may reach, and the sensitivity |S| over frequency (into ``traces``)."""
    model = LoopModel(plant, sample_time_s)
    start = model.margins(tuned.gains)
    worst = worst_margins(model, tuned.gains, tuned.learning, sample_time_s)
    key = f"{plant.mass_kg:g}kg/margins"
    traces[f"{key}/frequency_hz"] = model.w_rad_s / (2 * np.pi)
    traces[f"{key}/sensitivity"] = model.sensitivity(tuned.gains)
    fails = start.failures(limits)
    if not worst["stable"]:
        fails.append("unstable where the learned gains may go")
    fails += [f"{what} where the learned gains may go" for what, bad in (
        (f"gain margin {worst['gain_margin']:.3g}",
         worst["gain_margin"] < limits.min_gain_margin),
        (f"phase margin {worst['phase_margin_deg']:.3g} deg",
         worst["phase_margin_deg"] < limits.min_phase_margin_deg),
        (f"delay margin {worst['delay_margin_periods']:.3g} periods",
         worst["delay_margin_periods"] < limits.min_delay_margin_periods),
        (f"sensitivity peak {worst['sensitivity_peak']:.3g}",
         worst["sensitivity_peak"] > limits.max_sensitivity_peak)) if worst["stable"] and bad]
    return {"mass_kg": plant.mass_kg, "start": start.as_dict(),
            "worst": {k: (float(v) if np.isfinite(v) else None) if not isinstance(v, bool)
                      else v for k, v in worst.items()},
            "passed": not fails, "failures": fails}


def _halfway(gains: dict, rig: RigConfig, runner: _Runner, s: ValidateSettings) -> list[dict]:
    """The interpolated controller halfway between each pair of rows, on that load's nominal
    plant, in every scenario (judged)."""
    masses = np.array([r["mass_kg"] for r in gains["rows"]])
    out = []
    for m in (masses[1:] + masses[:-1]) / 2:
        plant = rig.at_mass(float(m))
        tuned = controller_of_row(gains, row_at(gains, float(m)))
        for name in SCENARIOS:
            (met,), _, _ = runner.run(plant, [tuned], name)
            fails = failures(met, name, float(m), plant.weight_n, s.criteria())
            out.append({"mass_kg": float(m), "stress": "halfway", "scenario": name,
                        "controller": JUDGED, "metrics": met, "judged": True,
                        "passed": not fails, "failures": fails})
    return out


def adaptation(cases: Sequence[dict]) -> list[dict]:
    """Per load: what the adaptive part changes, tuned minus frozen, for each metric of
    the paper's case and the sweep, nominal and worst over the stress set (None where a
    value is missing: a diverged run or a settling that never happens)."""
    out = []
    for mass in sorted({c["mass_kg"] for c in cases if c["controller"] == "frozen"}):
        entry = {"mass_kg": mass}
        for scenario in ("paper", "sweep"):
            by = {(c["stress"], c["controller"]): c["metrics"] for c in cases
                  if c["mass_kg"] == mass and c["scenario"] == scenario
                  and c["controller"] in ("frozen", JUDGED)}
            for metric in METRICS:
                tuned = by.get(("nominal", JUDGED), {}).get(metric)
                frozen = by.get(("nominal", "frozen"), {}).get(metric)
                worst = [(by[(k, JUDGED)].get(metric), by[(k, "frozen")].get(metric))
                         for k, c in by if c == JUDGED and (k, "frozen") in by]
                entry[f"{scenario}_{metric}"] = {
                    "tuned": tuned, "frozen": frozen, "change": _delta(tuned, frozen),
                    "worst_tuned": _worst(t for t, _ in worst),
                    "worst_frozen": _worst(f for _, f in worst)}
        out.append(entry)
    return out


def _delta(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b


def _worst(values) -> float | None:
    values = list(values)
    return None if any(v is None for v in values) or not values else max(values)


def _gain(pid: float | None, tuned: float | None) -> float | None:
    """Improvement of the tuned controller over the PID, % (None when either is missing)."""
    if pid is None or tuned is None or pid == 0:
        return None
    return 100.0 * (1.0 - tuned / pid)


def _robustness(gains: dict, rig: RigConfig, identified: dict | None, runner: _Runner,
                s: ValidateSettings) -> list:
    """The judged controller on plants drawn within the identified intervals, per row and
    scenario: pass rate and the worst case (the largest peak; a diverged draw is the
    worst)."""
    if not identified or s.monte_carlo_n == 0:
        return []
    rigs = [rig_with(rig, identified, d) for d in _draws(identified, s.monte_carlo_n, s.seed)]
    out = []
    for row in gains["rows"]:
        mass = float(row["mass_kg"])
        tuned = controller_of_row(gains, row)
        plants = [r.at_mass(mass) for r in rigs]
        for name in SCENARIOS:
            metrics, _, _ = runner.run(plants, [tuned] * len(plants), name)
            passed = [not failures(m, name, mass, p.weight_n, s.criteria())
                      for m, p in zip(metrics, plants, strict=True)]
            worst = max(metrics, key=lambda m: np.inf if m["peak_error_n"] is None
                        else m["peak_error_n"])
            rate = float(np.mean(passed))
            out.append({"mass_kg": mass, "scenario": name, "n": len(plants), "pass_rate": rate,
                        "worst": worst, "passed": rate >= s.min_pass_rate})
    return out

