"""The review gates (pipeline/review.py) on identified documents and history rows built by
hand: like compared with like, the reference runs, the thresholds, the harmonics, the model
check. End to end (a drifted rig, --accept-drift): tests/test_rigs.py."""

from dataclasses import replace

import pytest

from lowg.identify.result import IdentifiedRig, check_identified
from lowg.pipeline.nightly import _verdict
from lowg.pipeline.review import (
    drift,
    drift_line,
    harmonic_amplitudes,
    identified_values,
    load_values,
    model_check_failures,
    reference_runs,
)

FRACTION, RUNS, FLOOR = 0.25, 5, 0.02  # data/rig.toml's drift gate, ripple reporting floor


def _entry(value: float, unit: str = "N m", ci95=True) -> dict:
    return {"value": value, "ci95": [0.9 * value, 1.1 * value] if ci95 else None,
            "unit": unit, "identified": True, "sources": []}


def _identified(loads: dict[float, dict[str, float]], *, delay: float = 1.0,
                harmonics: dict[int, float] | None = None) -> IdentifiedRig:
    """A lowg-identified/2 document: per load the given values, ``parameters`` at the
    heaviest load with the delay; harmonics None: not resolved (a ripple power without an
    interval)."""
    per_load = [{"load_mass_kg": m, "parameters": {k: _entry(v) for k, v in p.items()}}
                for m, p in sorted(loads.items())]
    heaviest = dict(per_load[-1]["parameters"])
    heaviest["ripple.noise_power"] = _entry(3e-4, "(N m)^2 s", ci95=harmonics is not None)
    heaviest["loop.delay_periods"] = _entry(delay, "periods")
    return IdentifiedRig.from_dict(check_identified(
        {"format": "lowg-identified/2", "reference_load_mass_kg": max(loads),
         "parameters": heaviest, "loads": per_load,
         "ripple_harmonics": [{"order": k, "amplitude_nm": a, "phase_rad": 0.0}
                              for k, a in (harmonics or {}).items()]}, "identified.json"))


def _row(doc: IdentifiedRig, status: str = "passed", *, accepted: bool = False,
         rolled_back: dict | None = None) -> dict:
    """A history row of a run that identified ``doc`` (the keys the gates read)."""
    return {"status": status, "accepted_drift": accepted, "rolled_back": rolled_back,
            "parameters": identified_values(doc), "loads": load_values(doc),
            "harmonics": harmonic_amplitudes(doc)}


C = "friction.coulomb_pos_nm"


def test_a_value_is_compared_with_the_same_loads_values_only():
    # Friction that grows with the load: 1 N m at 10 kg, 2 N m at 50 kg. A history of the
    # heaviest load only says nothing of tonight's 10 kg; a 10 kg value is never held
    # against a 50 kg one.
    past = [_row(_identified({50.0: {C: 2.0}})) for _ in range(5)]
    assert drift(_identified({10.0: {C: 1.0}, 50.0: {C: 2.0}}), past, FRACTION, RUNS, FLOOR) == []
    (flag,) = drift(_identified({10.0: {C: 1.0}, 50.0: {C: 2.6}}), past, FRACTION, RUNS, FLOOR)
    assert flag == {"parameter": C, "load_kg": 50.0, "value": 2.6, "reference": 2.0, "runs": 5,
                    "change_fraction": pytest.approx(0.3, rel=1e-12), "threshold": FRACTION}
    assert drift_line(flag) == (f"{C} at 50 kg: 2.6 is 30% off 2, the median of 5 reference "
                                "runs (threshold 25%)")
    both = [_row(_identified({10.0: {C: 1.0}, 50.0: {C: 2.0}})) for _ in range(3)]
    flags = drift(_identified({10.0: {C: 1.3}, 50.0: {C: 2.0}}), both, FRACTION, RUNS, FLOOR)
    assert [(f["parameter"], f["load_kg"]) for f in flags] == [(C, 10.0)]


def test_the_threshold_and_the_median():
    # Exactly the threshold is no drift, just beyond it is; one outlier run among five does
    # not move the reference (the median).
    past = [_row(_identified({30.0: {C: v}})) for v in (2.0, 2.0, 9.0, 2.0, 2.0)]
    assert drift(_identified({30.0: {C: 2.5}}), past, FRACTION, RUNS, FLOOR) == []
    (flag,) = drift(_identified({30.0: {C: 2.5 + 1e-9}}), past, FRACTION, RUNS, FLOOR)
    assert flag["reference"] == 2.0
    assert drift(_identified({30.0: {C: 1.5}}), past, FRACTION, RUNS, FLOOR) == []
    assert len(drift(_identified({30.0: {C: 1.49}}), past, FRACTION, RUNS, FLOOR)) == 1


def test_the_reference_runs():
    # Only runs that passed every gate and were not rolled back; from the last run whose
    # drift was accepted on; the last drift_runs of them; none: nothing to compare with.
    old, new = _identified({30.0: {C: 2.0}}), _identified({30.0: {C: 3.0}})
    history = [_row(old) for _ in range(4)]
    history += [_row(new, "needs review"), _row(new, "validation failed"),
                _row(new, rolled_back={"at": "2026-12-14T05:15:00+00:00", "to": "x"})]
    assert reference_runs(history, RUNS) == history[:4]
    assert len(drift(new, history, FRACTION, RUNS, FLOOR)) == 1
    history.append(_row(new, accepted=True))
    assert reference_runs(history, RUNS) == history[-1:]
    assert drift(new, history, FRACTION, RUNS, FLOOR) == []
    assert len(drift(old, history, FRACTION, RUNS, FLOOR)) == 1  # back to the old rig: drift
    assert reference_runs([_row(old) for _ in range(9)], 3) == [_row(old)] * 3
    assert drift(new, [], FRACTION, RUNS, FLOOR) == []


def test_the_delay_is_measured_against_a_period_at_least():
    # 0 -> 0.2 periods is 20 % of a period: no drift; 0 -> 0.3 is; 2 -> 2.6 is 30 %.
    def flags(before: float, now: float) -> list[dict]:
        past = [_row(_identified({30.0: {C: 2.0}}, delay=before))] * 3
        return drift(_identified({30.0: {C: 2.0}}, delay=now), past, FRACTION, RUNS, FLOOR)

    assert flags(0.0, 0.2) == []
    assert [f["parameter"] for f in flags(0.0, 0.3)] == ["loop.delay_periods"]
    assert flags(2.0, 2.4) == []
    (flag,) = flags(2.0, 2.6)
    assert flag["load_kg"] is None
    assert flag["change_fraction"] == pytest.approx(0.3, rel=1e-12)


def test_harmonics_order_by_order():
    # An order that grows, appears or vanishes is a drift; a change within the reporting
    # floor is not; a day that could not resolve harmonics compares none.
    def flags(now: dict[int, float] | None) -> list[tuple[str, float]]:
        past = [_row(_identified({30.0: {C: 2.0}}, harmonics={6: 0.10}))] * 3
        return [(f["parameter"], round(f["change_fraction"], 6)) for f in drift(
            _identified({30.0: {C: 2.0}}, harmonics=now), past, FRACTION, RUNS, FLOOR)]

    assert flags({6: 0.12}) == []
    assert flags({6: 0.14}) == [("ripple.harmonic.6.amplitude_nm", round(0.04 / 0.14, 6))]
    assert flags({}) == [("ripple.harmonic.6.amplitude_nm", 1.0)]
    assert flags({6: 0.10, 12: 0.05}) == [("ripple.harmonic.12.amplitude_nm", 1.0)]
    assert flags({6: 0.10, 12: 0.019}) == []  # under the floor: cannot be told from none
    assert flags(None) == []


def test_the_ripple_std_is_not_watched_twice():
    # ripple.std_nm is sqrt(power / hold time): its drift is the power's.
    past = [_row(_identified({30.0: {C: 2.0, "ripple.std_nm": 0.2}}))] * 3
    assert drift(_identified({30.0: {C: 2.0, "ripple.std_nm": 0.4}}), past, FRACTION, RUNS,
                 FLOOR) == []


def _checked(passed: bool, failing: dict[str, tuple[float, float]]) -> dict:
    """identified.json's model_check as identify.model_check writes it: the failing
    recordings' tension fit (%) and error over the ripple's, the rest passing."""
    return {"floor_pct": 0.0, "max_error_over_ripple": 1.5, "passed": passed,
            "failing": list(failing),
            "recordings": [{"recording": "hold_30kg.mcap", "checked": True,
                            "fit_tension_pct": 12.0, "error_over_ripple": 1.02},
                           *({"recording": name, "checked": True, "fit_tension_pct": fit,
                              "error_over_ripple": ratio}
                             for name, (fit, ratio) in failing.items())]}


def test_the_model_check_gate():
    # A line per failing recording with its figures beside the limits; a passed check or
    # none: no line; a failed check that names no recording: the one general line.
    doc = _identified({30.0: {C: 2.0}})
    assert model_check_failures(doc) == []
    assert model_check_failures(replace(doc, model_check=_checked(True, {}))) == []
    failed = replace(doc, model_check=_checked(False, {"disturbance_30kg.mcap": (-1449.2, 25.55)}))
    assert model_check_failures(failed) == [
        "model check: disturbance_30kg.mcap: the identified model's tension fit -1.45e+03 % "
        "(floor 0 %), its error 25.6 times the ripple's (1.5 times allowed)"]
    bare = model_check_failures(replace(doc, model_check={"passed": False}))
    assert len(bare) == 1
    assert "model_check.passed is false" in bare[0]


def test_the_verdict_of_each_gate():
    # Validation first; then drift (accepted or not) and the model check: each its status.
    passed = {"passed": True, "failures": []}
    doc = _identified({30.0: {C: 2.0}})
    flag = drift(_identified({30.0: {C: 3.0}}), [_row(doc)], FRACTION, RUNS, FLOOR)
    failed_check = replace(doc, model_check=_checked(False, {"disturbance_30kg.mcap": (-3.0, 4.0)}))
    assert _verdict(passed, doc, [], False)["status"] == "passed"
    review = _verdict(passed, doc, flag, False)
    assert (review["status"], review["review"]) == ("needs review", [drift_line(flag[0])])
    accepted = _verdict(passed, doc, flag, True)
    assert (accepted["status"], accepted["accepted_drift"]) == ("passed", True)
    assert accepted["drift"] == [drift_line(flag[0])]
    assert _verdict(passed, failed_check, flag, True)["review"] == \
        model_check_failures(failed_check)
    assert _verdict(passed, failed_check, [], False)["status"] == "needs review"
    assert _verdict({"passed": False, "failures": ["x"]}, doc, flag, True)["status"] == (
        "validation failed")
