"""Validation of a gain table on the identified plant, before it may reach the controller.

For each row of gains.json (a load) and each scenario (the paper's validation case, the
0-3 Hz sweep, the step to m g), three controllers: the paper's PID, PID with feed-forward,
and the row's RBF-PID with feed-forward (the judged one). Metrics are taken on the tension
error averaged over ``average_s`` (10 ms, a force sensor's bandwidth, as the tuning
objective), from the disturbance on (the step: peak from the first time the tension reaches
m g, settling from the step). Robustness: the judged controller on plants drawn uniformly
from the identified parameters' 95 % intervals (seeded), the worst case and the pass rate.
"""

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from identify.result import model_parameters, rig_with
from rig import Controller, ControllerConfig, FeedForward, RigConfig, Scenario, ScenarioConfig
from rig import simulate as simulate_batch
from rig._fields import param, validate
from rig.metrics import moving_average, settling_time_s, steady_error
from rig.simulator import SimSettings
from tune.export import controller_of_row

__all__ = ["FORMAT", "ValidateSettings", "case_metrics", "validate_gains"]

FORMAT = "lowg-validation/1"
SCENARIOS = ("paper", "sweep", "step")
CONTROLLERS = ("pid", "pid_ff", "rbf_pid_ff")
GAIN_SIGNALS = ("kp_v_per_nm", "ki_v_per_nm_s", "kd_v_s_per_nm")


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
    average_s: float = param(lo=0.0, hi=1.0, unit="s")
    monte_carlo_n: int = param(lo=16, hi=10**5)  # floors: docs/nightly.md, "Safety floors"
    min_pass_rate: float = param(lo=0.9, hi=1.0)
    seed: int = param(lo=0, hi=2**63)

    def __post_init__(self) -> None:
        validate(self, "validate")

    def criteria(self) -> dict[str, float]:
        return {"fluctuation_n": self.fluctuation_n,
                "fluctuation_fraction_at_max_load": self.fluctuation_fraction_at_max_load,
                "max_load_kg": self.max_load_kg, "decay_s": self.decay_s,
                "step_settle_s": self.step_settle_s, "min_pass_rate": self.min_pass_rate}


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def case_metrics(error_n: np.ndarray, time_s: np.ndarray, scenario: str, start_s: float,
                 weight_n: float, fraction: float) -> dict[str, float | None]:
    """Peak, RMS, settling into +-1 N and +-fraction m g, steady error of one averaged
    error trace, N and s (a settling that never happens, or a diverged run: None)."""
    if not np.all(np.isfinite(error_n)):
        return {"peak_error_n": None, "rms_error_n": None, "settle_1n_s": None,
                "settle_fraction_s": None, "steady_error_n": None}
    after = time_s >= start_s
    peak_from = after
    if scenario == "step":  # the rise is not an error to judge: from the first arrival on
        arrived = np.nonzero(error_n >= 0.0)[0]
        peak_from = time_s >= (time_s[arrived[0]] if len(arrived) else np.inf)
    e = error_n[after]
    return {"peak_error_n": float(np.max(np.abs(error_n[peak_from]))) if peak_from.any()
            else None,
            "rms_error_n": float(np.sqrt(np.mean(e**2))),
            "settle_1n_s": _finite(settling_time_s(error_n, time_s, 1.0, after_s=start_s)),
            "settle_fraction_s": _finite(settling_time_s(error_n, time_s, fraction * weight_n,
                                                         after_s=start_s)),
            "steady_error_n": steady_error(error_n, time_s)}


def _failures(m: Mapping[str, float | None], scenario: str, mass_kg: float, weight_n: float,
              s: ValidateSettings) -> list[str]:
    """What a judged case breaks, each as a phrase naming the metric and the limit."""
    if m["rms_error_n"] is None:
        return ["diverged"]
    limit = s.fluctuation_n
    if mass_kg >= s.max_load_kg:
        limit = min(limit, s.fluctuation_fraction_at_max_load * weight_n)
    out = []
    if scenario == "step":
        if abs(m["steady_error_n"]) > limit:
            out.append(f"steady error {m['steady_error_n']:.3g} N beyond {limit:.3g} N")
        if m["settle_1n_s"] is None or m["settle_1n_s"] > s.step_settle_s:
            out.append(f"settling into 1 N {_s(m['settle_1n_s'])} beyond {s.step_settle_s:g} s")
        return out
    if m["peak_error_n"] > limit:
        out.append(f"peak error {m['peak_error_n']:.3g} N beyond {limit:.3g} N")
    if scenario == "paper" and (m["settle_1n_s"] is None or m["settle_1n_s"] > s.decay_s):
        out.append(f"disturbance decayed into 1 N {_s(m['settle_1n_s'])} beyond {s.decay_s:g} s")
    return out


def _s(t: float | None) -> str:
    return "never" if t is None else f"after {t:.3g} s"


def _scenarios(sc: ScenarioConfig, s: ValidateSettings) -> dict[str, tuple[Scenario, float]]:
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


def _simulate(plants, controllers: Sequence[Controller], scenario: Scenario, seed: int,
              settings: SimSettings, average_s: float, signals: Sequence[str]):
    r = simulate_batch(plants, list(controllers), scenario, seed,
                       signals=["tension_n", "reference_n", *signals], settings=settings)
    ts = controllers[0].sample_time_s
    return r, moving_average(r.tension_error_n, max(1, round(average_s / ts)))


def validate_gains(gains: dict, rig: RigConfig, identified: dict | None,
                   controller: ControllerConfig, scenarios: ScenarioConfig,
                   simulator: SimSettings, s: ValidateSettings) -> tuple[dict, dict]:
    """The lowg-validation/1 document and the traces (key -> array, docs/nightly.md)."""
    cases, improvement, robustness, traces = [], [], [], {}
    draws = _draws(identified, s.monte_carlo_n, s.seed) if identified else []
    drawn_rigs = [rig_with(rig, identified, d) for d in draws]
    fraction = s.fluctuation_fraction_at_max_load
    for row in gains["rows"]:
        mass = float(row["mass_kg"])
        plant = rig.at_mass(mass)
        tuned = controller_of_row(controller, row)
        ctrls = {"pid": controller.pid_controller(),
                 "pid_ff": controller.pid_controller(FeedForward.from_motor(plant.motor)),
                 "rbf_pid_ff": tuned}
        for k, (name, (scenario, start)) in enumerate(_scenarios(scenarios, s).items()):
            seed = s.seed + k
            r, e = _simulate(plant, list(ctrls.values()), scenario, seed, simulator,
                             s.average_s, GAIN_SIGNALS)
            by = {}
            for j, cname in enumerate(ctrls):
                m = case_metrics(e[j], r.time_s, name, start, plant.weight_n, fraction)
                judged = cname == "rbf_pid_ff"
                fails = _failures(m, name, mass, plant.weight_n, s) if judged else []
                cases.append({"mass_kg": mass, "scenario": name, "controller": cname,
                              "metrics": m, "judged": judged, "passed": not fails,
                              "failures": fails})
                key = f"{mass:g}kg/{name}/{cname}"
                traces[f"{key}/time_s"] = r.time_s
                traces[f"{key}/tension_error_n"] = e[j]
                if judged:
                    for sig in GAIN_SIGNALS:
                        traces[f"{key}/{sig}"] = r[sig][j]
                by[cname] = m
            improvement.append({"mass_kg": mass, "scenario": name,
                                "deviation_pct": _gain(by["pid"]["peak_error_n"],
                                                       by["rbf_pid_ff"]["peak_error_n"]),
                                "settling_pct": _gain(by["pid"]["settle_1n_s"],
                                                      by["rbf_pid_ff"]["settle_1n_s"])})
            if drawn_rigs:
                robustness.append(_robustness(drawn_rigs, mass, tuned, name, scenario, start,
                                              seed, simulator, s))
    failures = [f"{c['mass_kg']:g} kg, {c['scenario']}: {f}" for c in cases for f in c["failures"]]
    failures += [f"{r['mass_kg']:g} kg, {r['scenario']}: robustness pass rate "
                 f"{r['pass_rate']:.0%} below {s.min_pass_rate:.0%}"
                 for r in robustness if not r["passed"]]
    doc = {"format": FORMAT, "passed": not failures, "criteria": s.criteria(), "cases": cases,
           "improvement": improvement, "robustness": robustness, "failures": failures}
    return doc, traces


def _gain(pid: float | None, tuned: float | None) -> float | None:
    """Improvement of the tuned controller over the PID, % (None when either is missing)."""
    if pid is None or tuned is None or pid == 0:
        return None
    return 100.0 * (1.0 - tuned / pid)


def _robustness(rigs: list[RigConfig], mass: float, tuned: Controller, name: str,
                scenario: Scenario, start: float, seed: int, simulator: SimSettings,
                s: ValidateSettings) -> dict:
    """The judged controller on every drawn plant: pass rate and the worst case (the
    largest peak error; a diverged draw is the worst)."""
    plants = [r.at_mass(mass) for r in rigs]
    r, e = _simulate(plants, [tuned] * len(plants), scenario, seed, simulator, s.average_s, ())
    metrics = [case_metrics(e[j], r.time_s, name, start, p.weight_n,
                            s.fluctuation_fraction_at_max_load) for j, p in enumerate(plants)]
    passed = [not _failures(m, name, mass, p.weight_n, s) for m, p in zip(metrics, plants,
                                                                          strict=True)]
    worst = max(metrics, key=lambda m: np.inf if m["peak_error_n"] is None
                else m["peak_error_n"])
    rate = float(np.mean(passed))
    return {"mass_kg": mass, "scenario": name, "n": len(plants), "pass_rate": rate,
            "worst": worst, "passed": rate >= s.min_pass_rate}
