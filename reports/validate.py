"""Validation of a gain table on the identified plant, before it may reach the controller.

For each row of gains.json (a load), on its nominal plant and on every plant of the stress
set (``rig.stress``: delay + 1 period, sensor lags doubled, friction and damping at the ends
of their spread, the ideal loop), and in each scenario (the paper's validation case, the
0-3 Hz sweep, the step to m g), four controllers: the paper's PID, PID with feed-forward,
the row's controller with its learning frozen (its starting PID with feed-forward), and the
row's controller as tuned (the judged one), and, for a learning row, its starting PID with
the learned gains pinned at each corner of their box. Each case runs ``realisations`` noise
realisations and is judged on its figures over them (``rig.criteria.case_statistics``: the
95th percentile of each metric), with the paper's criteria in the nominal case and the peak
limit ``stress_band_factor`` times wider in the stress set's. A row that diverges or breaks
a criterion in any case, at its tuned gains or at a corner of its box, fails the table; so
does a row whose starting PID, or any gain its learning may reach, breaks the margin limits
(``rig.margins``), and the interpolated controller halfway between two rows on the plant of
that load (nominal criteria).

Metrics are taken on the tension error averaged over ``average_s`` (10 ms, a force
sensor's bandwidth, as the tuning objective), from the disturbance on (the step: peak from
the first time the tension reaches m g, settling from the step). Robustness: the judged
controller on plants drawn uniformly from the identified parameters' 95 % intervals
(seeded), the worst case and the pass rate.
"""

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from lowg.core.fields import param, validate
from lowg.identify.result import IdentifiedRig, model_parameters, relative_half_widths, rig_with
from lowg.rig import (
    Controller,
    ControllerConfig,
    FeedForward,
    FrictionParams,
    RigConfig,
    RigParams,
    RippleParams,
    Scenario,
    ScenarioConfig,
    SensorModel,
)
from lowg.rig.criteria import (
    SCENARIOS,
    Criteria,
    broken_together,
    case_metrics,
    failures,
    union_failures,
)
from lowg.rig.judge import BANDED, Judge, JudgeSettings, box_corners, frozen
from lowg.rig.margins import LoopModel, MarginLimits
from lowg.rig.simulator import SimSettings
from lowg.rig.stress import StressSettings, stress_cases
from lowg.tune.families import FAMILY
from lowg.tune.grid import box_of, worst_margins
from lowg.tune.table import controller_of_row, family_of, row_at

__all__ = ["FORMAT", "FORMATS_READ", "ValidateSettings", "adaptation", "case_metrics",
           "judged_scenarios", "reach_lines", "validate_gains"]

FORMAT = "lowg-validation/3"
# /1: runs before the loop model; /2: one noise realisation per case
FORMATS_READ = ("lowg-validation/1", "lowg-validation/2", FORMAT)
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
    realisations: int = param(lo=8, hi=10**4)  # floors: docs/nightly.md, "Safety floors"
    quantile: float = param(lo=0.9, hi=1.0)
    stress_band_factor: float = param(lo=1.0, hi=3.0)
    sensor_noise: bool  # judged runs read the sensors' noise of [sensors] (docs/nightly.md)
    monte_carlo_n: int = param(lo=16, hi=10**5)
    min_pass_rate: float = param(lo=0.9, hi=1.0)
    seed: int = param(lo=0, hi=2**63)

    def __post_init__(self) -> None:
        validate(self, "validate")

    def criteria(self) -> Criteria:
        """The criteria a judged run must meet (rig.criteria)."""
        return Criteria(self.fluctuation_n, self.fluctuation_fraction_at_max_load,
                        self.max_load_kg, self.decay_s, self.step_settle_s)

    def judge(self, scenarios: ScenarioConfig, sensors: SensorModel) -> JudgeSettings:
        """How a case is judged (rig.judge): the scenarios, the criteria (the stress set's
        with the peak limit widened), the realisations and their quantile, the sensors'
        noise (``sensors``, where ``sensor_noise``)."""
        return JudgeSettings(judged_scenarios(scenarios, self), self.criteria(),
                             self.criteria().widened(self.stress_band_factor), self.seed,
                             self.realisations, self.quantile, self.average_s,
                             sensors if self.sensor_noise else None)


def judged_scenarios(sc: ScenarioConfig, s: ValidateSettings) -> dict[str, tuple[Scenario, float]]:
    """Each validation scenario with the time its metrics start, s."""
    return {"paper": (sc.paper_validation(s.paper_s), sc.step_time_s),
            "sweep": (sc.sweep(), 1.0),
            "step": (sc.reference_step(s.step_s), 0.0)}


def _draws(doc: IdentifiedRig, n: int, seed: int) -> list[dict[str, float]]:
    """n sets of identified values, each drawn uniformly within its 95 % interval."""
    rng = np.random.default_rng(seed)
    estimates = model_parameters(doc)
    names = sorted(k for k, e in estimates.items() if e.ci95)
    lo = np.array([estimates[k].ci95[0] for k in names])
    hi = np.array([estimates[k].ci95[1] for k in names])
    u = rng.random((n, len(names)))
    return [dict(zip(names, (lo + row * (hi - lo)).tolist(), strict=True)) for row in u]


def validate_gains(gains: dict, rig: RigConfig, identified: IdentifiedRig | None,
                   controller: ControllerConfig, scenarios: ScenarioConfig,
                   simulator: SimSettings, s: ValidateSettings, limits: MarginLimits,
                   stress: StressSettings, sensors: SensorModel,
                   memo: dict[str, dict] | None = None) -> tuple[dict, dict]:
    """The lowg-validation/3 document and the traces (key -> array, docs/nightly.md).
    ``memo``: the judge's figures the tuning of this table left (:meth:`Judge.figures`),
    used wherever the same controller meets the same plant in the same case (the same
    document as without it, sooner); a nominal case's traces are its first realisation,
    run again with the gains' signals."""
    runner = Judge(s.judge(scenarios, sensors), simulator, memo)
    cases, improvement, margins, corners, traces, unions = [], [], [], [], {}, []
    relative_ci = relative_half_widths(identified)
    model_based = FAMILY[family_of(gains)].model_based
    ts = controller.sample_time_s
    for row in gains["rows"]:
        mass = float(row["mass_kg"])
        plant = rig.at_mass(mass)
        tuned = controller_of_row(gains, row)
        ctrls = {"pid": controller.pid_controller(),
                 "pid_ff": controller.pid_controller(FeedForward.from_motor(plant.motor)),
                 "frozen": frozen(tuned), JUDGED: tuned}
        pinned = box_corners(tuned, box_of(tuned.learning, ts))
        learns = bool(pinned)
        margins.append(_margins(plant, tuned, ts, limits, traces, learns=learns))
        for case in stress_cases(plant, stress, relative_ci, model_error=model_based):
            nominal = case.name == "nominal"
            criteria = runner.s.criteria_of(stress=not nominal)
            own = []  # the judged controller's figures in each scenario
            for name in SCENARIOS:
                # Over the realisations: the judged controller, its frozen self (a fixed
                # row is its frozen self), the corners of its box, and the paper's
                # controllers in the nominal case; in a stress case those on one.
                many = {k: c for k, c in ctrls.items() if k == JUDGED or (
                    k == "frozen" and learns) or (nominal and k != "frozen")}
                batch = [*many.values(), *pinned.values()]
                ms = runner.figures(case.plant, batch, name, stress=not nominal)
                first = ()
                if nominal:  # its traces are the report's: each controller's first realisation
                    _, r, e, first = runner.run(case.plant, list(many.values()), name,
                                                GAIN_SIGNALS, realisations=False)
                got = dict(zip(many, ms, strict=False))
                at = dict(zip(many, first, strict=False))
                if not nominal:
                    got |= dict(zip(("pid", "pid_ff"), runner.run(
                        case.plant, [ctrls["pid"], ctrls["pid_ff"]], name, stress=True,
                        realisations=False)[0], strict=True))
                got.setdefault("frozen", got[JUDGED])
                own.append(got[JUDGED])
                if nominal:
                    at.setdefault("frozen", at[JUDGED])
                for cname in ctrls:
                    m = got[cname]
                    judged = cname == JUDGED
                    fails = failures(m, name, mass, plant.weight_n, criteria) if judged else []
                    cases.append({"mass_kg": mass, "stress": case.name, "scenario": name,
                                  "controller": cname, "metrics": m, "judged": judged,
                                  "passed": not fails, "failures": fails})
                    if nominal:
                        key = f"{mass:g}kg/{name}/{cname}"
                        traces[f"{key}/time_s"] = r.time_s
                        traces[f"{key}/tension_error_n"] = e[at[cname]]
                        if judged:
                            for sig in GAIN_SIGNALS:
                                traces[f"{key}/{sig}"] = r[sig][at[cname]]
                for label, m in zip(pinned, ms[len(many):], strict=True):
                    fails = failures(m, name, mass, plant.weight_n, criteria)
                    corners.append({"mass_kg": mass, "stress": case.name, "scenario": name,
                                    "corner": label, "metrics": m, "passed": not fails,
                                    "failures": fails})
                if nominal:
                    improvement.append({"mass_kg": mass, "scenario": name,
                                        "deviation_pct": _gain(got["pid"]["peak_error_n"],
                                                               got[JUDGED]["peak_error_n"]),
                                        "settling_pct": _gain(got["pid"]["settle_1n_s"],
                                                              got[JUDGED]["settle_1n_s"])})
            if nominal:
                unions.append(_union(mass, case.name, own, runner.s.quantile, any(
                    not c["passed"] for c in cases if c["judged"] and c["mass_kg"] == mass
                    and c["stress"] == case.name)))
    halfway = _halfway(gains, rig, runner, s)
    cases += halfway
    for m in sorted({c["mass_kg"] for c in halfway}):
        mine = [c for c in halfway if c["mass_kg"] == m]
        unions.append(_union(m, "halfway", [c["metrics"] for c in mine], runner.s.quantile,
                             any(not c["passed"] for c in mine)))
    robustness = _robustness(gains, rig, identified, runner, s)
    failed = [f"{c['mass_kg']:g} kg, {c['stress']}, {c['scenario']}: {f}"
              for c in cases for f in c["failures"]]
    failed += [f"{c['mass_kg']:g} kg, {c['stress']}, {c['scenario']}, learned gains pinned "
               f"at {c['corner']}: {f}" for c in corners for f in c["failures"]]
    failed += [f"{u['mass_kg']:g} kg, {u['stress']}, the scenarios together: {f}"
               for u in unions for f in u["failures"]]
    failed += [f"{m['mass_kg']:g} kg, margins: {f}" for m in margins for f in m["failures"]]
    failed += [f"{r['mass_kg']:g} kg, {r['scenario']}: robustness pass rate "
               f"{r['pass_rate']:.0%} below {s.min_pass_rate:.0%}"
               for r in robustness if not r["passed"]]
    reach = _reach(gains, rig, cases, runner) if failed else []
    layers = _ablation(gains, rig, controller, cases, runner,
                       lambda p: stress_cases(p, stress, relative_ci, model_error=model_based))
    doc = {"format": FORMAT, "passed": not failed,
           "criteria": {**dataclasses.asdict(s.criteria()), "min_pass_rate": s.min_pass_rate,
                        "realisations": s.realisations, "quantile": s.quantile,
                        "stress_band_factor": s.stress_band_factor},
           "margin_limits": dataclasses.asdict(limits), "stress": dataclasses.asdict(stress),
           "cases": cases, "unions": unions, "corners": corners, "margins": margins,
           "improvement": improvement, "adaptation": adaptation(cases),
           "robustness": robustness, "reach": reach, "ablation": layers, "failures": failed}
    return doc, traces


def _band(cases: Sequence[dict], mass_kg: float, nominal: bool) -> tuple[float | None, str]:
    """The band the judged row holds at one load, N (its largest peak figure over the
    paper's case and the sweep; None: diverged), nominal or over the stress set, and the
    case that sets it."""
    worst, where = 0.0, ""
    for c in cases:
        if (c["mass_kg"] == mass_kg and c["judged"] and c["scenario"] in BANDED
                and (c["stress"] == "nominal") == nominal and c["stress"] != "halfway"):
            peak = c["metrics"]["peak_error_n"]
            if peak is None:
                return None, f"{c['stress']}, {c['scenario']}"
            if peak >= worst:
                worst, where = peak, f"{c['stress']}, {c['scenario']}"
    return worst, where


def _reach(gains: dict, rig: RigConfig, cases: Sequence[dict], runner: Judge) -> list[dict]:
    """What the rig can reach with this table, per load, when it fails: the band it holds
    (the peak figure, nominal and in the worst stress case) and the nominal band with each
    effect taken away in turn (the ripple, friction, one period of the loop's delay; the
    same table and realisations), the effect whose removal narrows it most named as the one
    that limits it."""
    out = []
    for row in gains["rows"]:
        mass = float(row["mass_kg"])
        plant, tuned = rig.at_mass(mass), controller_of_row(gains, row)
        nominal, _ = _band(cases, mass, nominal=True)
        stress, where = _band(cases, mass, nominal=False)
        plants = {"ripple": plant.replace(ripple=RippleParams.none()),
                  "friction": plant.replace(friction=FrictionParams.none())}
        if plant.loop.delay_periods >= 1.0:
            plants["one period of delay"] = plant.replace(loop=plant.loop.replace(
                delay_periods=plant.loop.delay_periods - 1.0))
        without = {what: runner.band_n(p, tuned) for what, p in plants.items()}
        narrowed = {k: v for k, v in without.items() if v is not None}
        out.append({"mass_kg": mass, "band_nominal_n": nominal, "band_stress_n": stress,
                    "worst_stress_case": where, "without": without,
                    "limited_by": min(narrowed, key=narrowed.get) if narrowed else None,
                    "limit_n": runner.s.criteria.peak_limit_n(mass, plant.weight_n)})
    return out


# The layers of a law with a part beyond the paper's (reports.details.ablation_table).
LAYERS = ("pid_ff", "without_part", JUDGED)


def _ablation(gains: dict, rig: RigConfig, controller: ControllerConfig, cases: Sequence[dict],
              runner: Judge, stress_set: Callable[[RigParams], list]) -> list[dict]:
    """What each layer of the table's law buys, per load, where its family has a part
    beyond the paper's law (the observer's; none otherwise): the band (the peak figure
    over the paper's case and the sweep, over the realisations, N; None: diverged) of the
    paper's PID + FF, of the row with its part taken away (its own PID + FF) and of the
    row, on the nominal plant and in the row's worst stress case (``stress_set``: a
    plant's stress cases, rig.stress)."""
    if FAMILY[family_of(gains)].part is None:
        return []
    out = []
    for row in gains["rows"]:
        mass = float(row["mass_kg"])
        plant, tuned = rig.at_mass(mass), controller_of_row(gains, row)
        _, where = _band(cases, mass, nominal=False)
        worst = where.split(", ")[0]
        plants = {"nominal": plant, "worst_stress": next(
            (c.plant for c in stress_set(plant) if c.name == worst and worst != "nominal"),
            None)}
        layers = (controller.pid_controller(FeedForward.from_motor(plant.motor)),
                  dataclasses.replace(tuned, observer=None), tuned)
        out.append({"mass_kg": mass, "worst_stress_case": worst or None, **{
            key: {k: _banded(runner, p, c, key != "nominal")
                  for k, c in zip(LAYERS, layers, strict=True)} if p is not None else {}
            for key, p in plants.items()}})
    return out


def _banded(runner: Judge, plant: RigParams, ctrl: Controller, stress: bool) -> float | None:
    """The band ``ctrl`` holds on ``plant``: its largest peak figure over the realisations
    of the paper's case and the sweep, N (None: it diverges in one); the judge's memo
    reused."""
    peaks = [runner.figures(plant, [ctrl], name, stress=stress)[0]["peak_error_n"]
             for name in BANDED]
    return None if None in peaks else max(peaks)


def _margins(plant: RigParams, tuned: Controller, sample_time_s: float, limits: MarginLimits,
             traces: dict, *, learns: bool) -> dict:
    """The row's starting PID's margins on its nominal loop, the worst over the box its
    learned gains may reach (``learns``: a box to reach; a fixed row's is its start, whose
    failures are not told twice), and the sensitivity |S| over frequency (into
    ``traces``)."""
    model = LoopModel(plant, sample_time_s)
    start = model.margins(tuned.gains, tuned.observer)
    worst = worst_margins(model, tuned.gains, tuned.learning, sample_time_s, tuned.observer)
    key = f"{plant.mass_kg:g}kg/margins"
    traces[f"{key}/frequency_hz"] = model.w_rad_s / (2 * np.pi)
    traces[f"{key}/sensitivity"] = model.sensitivity(tuned.gains, tuned.observer)
    fails = start.failures(limits)
    if learns and not worst["stable"]:
        fails.append("unstable where the learned gains may go")
    fails += [f"{what} where the learned gains may go" for what, bad in (
        (f"gain margin {worst['gain_margin']:.3g} below {limits.min_gain_margin:g}",
         worst["gain_margin"] < limits.min_gain_margin),
        (f"phase margin {worst['phase_margin_deg']:.3g} deg below "
         f"{limits.min_phase_margin_deg:g}",
         worst["phase_margin_deg"] < limits.min_phase_margin_deg),
        (f"delay margin {worst['delay_margin_periods']:.3g} periods below "
         f"{limits.min_delay_margin_periods:g}",
         worst["delay_margin_periods"] < limits.min_delay_margin_periods),
        (f"sensitivity peak {worst['sensitivity_peak']:.3g} above "
         f"{limits.max_sensitivity_peak:g}",
         worst["sensitivity_peak"] > limits.max_sensitivity_peak)) if learns and worst["stable"]
        and bad]
    return {"mass_kg": plant.mass_kg, "start": start.as_dict(),
            "worst": {k: (float(v) if np.isfinite(v) else None) if not isinstance(v, bool)
                      else v for k, v in worst.items()},
            "passed": not fails, "failures": fails}


def _union(mass_kg: float, stress: str, figures: Sequence[dict], quantile: float,
           told: bool) -> dict:
    """A nominal plant's promise over its scenarios together (rig.criteria.union_failures):
    the realisations broken in any scenario, whether that passes, and what it breaks where
    no scenario's own case has ``told`` it already (a case that fails alone breaks its
    realisations together too)."""
    fails = union_failures(figures, quantile)
    return {"mass_kg": mass_kg, "stress": stress,
            "broken_realisations": broken_together(figures),
            "passed": not fails, "failures": [] if told else fails}


def _halfway(gains: dict, rig: RigConfig, runner: Judge, s: ValidateSettings) -> list[dict]:
    """The interpolated controller halfway between each pair of rows, on that load's nominal
    plant, in every scenario (judged)."""
    masses = np.array([r["mass_kg"] for r in gains["rows"]])
    out = []
    for m in (masses[1:] + masses[:-1]) / 2:
        plant = rig.at_mass(float(m))
        tuned = controller_of_row(gains, row_at(gains, float(m)))
        for name in SCENARIOS:
            (met,), _, _, _ = runner.run(plant, [tuned], name)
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


def _robustness(gains: dict, rig: RigConfig, identified: IdentifiedRig | None, runner: Judge,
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
            metrics, _, _, _ = runner.run(plants, [tuned] * len(plants), name,
                                          realisations=False)
            passed = [not failures(m, name, mass, p.weight_n, s.criteria())
                      for m, p in zip(metrics, plants, strict=True)]
            worst = max(metrics, key=lambda m: np.inf if m["peak_error_n"] is None
                        else m["peak_error_n"])
            rate = float(np.mean(passed))
            out.append({"mass_kg": mass, "scenario": name, "n": len(plants), "pass_rate": rate,
                        "worst": worst, "passed": rate >= s.min_pass_rate})
    return out



def _n(value: float | None) -> str:
    return "diverges" if value is None else f"{value:.3g} N"


def reach_lines(validation: dict) -> list[str]:
    """The validation's ``reach`` (a failed table: what the rig can reach, per load) as
    lines for a terminal: the band held nominal and in the worst stress case beside the
    limit, and what limits it."""
    out = []
    for r in validation.get("reach", []):
        others = ", ".join(f"without {k} {_n(v)}" for k, v in r["without"].items())
        out.append(f"{r['mass_kg']:g} kg: holds {_n(r['band_nominal_n'])} nominal against "
                   f"{r['limit_n']:.3g} N, {_n(r['band_stress_n'])} in the worst stress case "
                   f"({r['worst_stress_case']}); limited by "
                   f"{r['limited_by'] or 'every effect alike'} ({others})")
    return out
