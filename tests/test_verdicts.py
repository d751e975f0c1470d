"""Verdicts over noise realisations (issue 21): a case's figure is a quantile over its
realisations with a distribution-free interval, the stress set has its own band, and the
config cannot put the stress set's longer delay at the margins' edge."""

import dataclasses
import functools
import math
import subprocess
import sys

import numpy as np
import pytest

from lowg.identify.result import Estimate, IdentifiedRig, rig_with
from lowg.pipeline.config import load_config
from lowg.reports.validate import validate_gains
from lowg.rig import FeedForward, PIDGains, RBFNet
from lowg.rig.criteria import Criteria, case_metrics, case_statistics, failures, union_failures
from lowg.rig.judge import Judge
from lowg.rig.margins import LoopModel
from lowg.rig.parameters import PARAMETER
from lowg.tune import run
from lowg.tune.export import table_header, write_gains
from lowg.tune.grid import GridPoint, _fixed_learning, box_of, row_box, with_box
from lowg.tune.parallel import Workers
from lowg.tune.table import read_gains


def _runs(peaks):
    return [{"peak_error_n": p, "rms_error_n": 0.1, "settle_1n_s": 0.0, "settle_band_s": 0.0,
             "settle_fraction_s": 0.0, "steady_error_n": 0.0} for p in peaks]


def test_the_figure_is_the_order_statistic_of_the_quantile():
    # 20 realisations, 95th percentile: the 19th smallest (ceil(0.95 * 20)).
    stats = case_statistics(_runs(np.arange(1.0, 21.0)), 0.95)
    assert stats["peak_error_n"] == 19.0
    assert stats["realisations"] == 20
    assert stats["diverged"] == 0


def test_the_interval_covers_the_true_quantile_as_promised():
    # Exponential peaks (true 95th percentile ln 20): the lower end of the 95 % interval is
    # below it in at least 97.5 % of 2000 cases of 32 realisations (less 1 % for the
    # sampling of the check itself), and the upper end is unbounded at 32 (the binomial
    # law needs more realisations to bound the 95th percentile from above).
    rng = np.random.default_rng(3)
    true = math.log(20.0)
    lows = [case_statistics(_runs(rng.exponential(1.0, 32)), 0.95)["ci95"]["peak_error_n"]
            for _ in range(2000)]
    assert np.mean([lo[0] <= true for lo in lows]) >= 0.965
    assert all(lo[1] is None for lo in lows)
    hi = case_statistics(_runs(rng.exponential(1.0, 200)), 0.95)["ci95"]["peak_error_n"]
    assert hi[0] < true < hi[1]


def test_one_diverged_realisation_fails_the_case(cfg):
    runs = _runs([0.5] * 31)
    runs.append(dict.fromkeys(runs[0]))
    stats = case_statistics(runs, 0.95)
    assert stats["peak_error_n"] is None
    crit = cfg.validate.criteria()
    assert failures(stats, "paper", 30.0, 294.0, crit) == ["diverged in 1 of 32 realisations"]


def test_a_case_whose_seeded_run_passes_and_whose_percentile_fails_is_failed(cfg):
    # The paper's PID with feed-forward on the default 30 kg plant, the paper's case: the
    # first realisation (the one seed a single-draw validation judged) peaks lower than
    # the 95th percentile over 32; with the limit between them, the case fails.
    settings = cfg.validate.judge(cfg.scenarios, cfg.sensors)
    judge = Judge(settings, cfg.simulator)
    plant = cfg.rig.at_mass(30.0)
    pid_ff = cfg.controller.pid_controller(FeedForward.from_motor(plant.motor))
    (one,), *_ = judge.run(plant, [pid_ff], "paper", realisations=False)
    (many,), *_ = judge.run(plant, [pid_ff], "paper")
    assert one["peak_error_n"] < many["peak_error_n"]
    limit = 0.5 * (one["peak_error_n"] + many["peak_error_n"])
    crit = Criteria(limit, 1.0, 100.0, 100.0, 100.0)  # the peak alone judged here
    assert failures(one, "paper", 30.0, plant.weight_n, crit) == []
    (broken,) = failures(many, "paper", 30.0, plant.weight_n, crit)
    assert broken.startswith("peak error ")


def test_the_scenarios_together_break_what_each_alone_keeps():
    # Three scenarios of one plant, 32 realisations each, each case one broken realisation
    # (its 95th percentile, the 31st of 32, within the limit): broken in different
    # realisations the night breaks in 2 of 32 where 1 is allowed; in the same one, 1.
    def figs(*broken):
        return [{"realisations": 32, "broken_realisations": list(b)} for b in broken]

    assert union_failures(figs([3], [7], []), 0.95) == [
        "2 of 32 realisations break a criterion in some scenario, 1 allowed"]
    assert union_failures(figs([3], [3], []), 0.95) == []
    assert union_failures(figs([], [], []), 0.95) == []
    # 20 realisations at the 95th percentile: the 19th, 1 allowed; at the 90th, 2
    assert union_failures([{"realisations": 20, "broken_realisations": [1, 2]}], 0.9) == []
    assert union_failures([{"realisations": 20, "broken_realisations": [1, 2]}], 0.95) != []


def test_the_judge_marks_the_realisations_whose_run_breaks_a_criterion(cfg):
    # The paper's PID with feed-forward at 30 kg in the paper's case, the peak limit at the
    # median of its 32 peaks: the realisations it marks broken are those whose own run's
    # peak (the metrics of its trace alone) is beyond the limit, no other.
    settings = cfg.validate.judge(cfg.scenarios, cfg.sensors)
    plant = cfg.rig.at_mass(30.0)
    pid_ff = cfg.controller.pid_controller(FeedForward.from_motor(plant.motor))
    _, r, e, _ = Judge(settings, cfg.simulator).run(plant, [pid_ff], "paper")
    peaks = np.array([case_metrics(e[k], r.time_s, "paper", settings.scenarios["paper"][1],
                                   plant.weight_n, 0.002)["peak_error_n"] for k in range(32)])
    limit = float(np.median(peaks))
    crit = Criteria(limit, 1.0, 100.0, 100.0, 100.0)  # the peak alone judged here
    judge = Judge(dataclasses.replace(settings, criteria=crit), cfg.simulator)
    (m,), *_ = judge.run(plant, [pid_ff], "paper")
    assert m["broken_realisations"] == [int(k) for k in np.nonzero(peaks > limit)[0]]
    assert len(m["broken_realisations"]) == 16


@pytest.mark.parametrize(("margin", "extra"), [("1", "1"), ("1.5", "2")])
def test_a_delay_margin_not_above_the_stress_delay_is_refused(margin, extra):
    run = subprocess.run([sys.executable, "-m", "lowg", "model", "--mass", "30", "--set",
                          f"margins.min_delay_margin_periods={margin}", "--set",
                          f"stress.extra_delay_periods={extra}"],
                         capture_output=True, text=True, check=False)
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1
    assert run.stderr.startswith("lowg: error: --set ")
    assert (f"[margins] min_delay_margin_periods = {margin} periods must exceed [stress] "
            f"extra_delay_periods = {extra}") in run.stderr


def test_a_learning_box_whose_corner_breaks_a_criterion_is_shrunk_or_fixed(cfg):
    # k_p learning at 20 kg with the widest box the margins allow (down to k_p 0): the box
    # keeps the margins, but pinned at its lower corner the loop barely rejects the
    # disturbance (decay 2.9 s measured, beyond 0.5 s). The tuner's check shrinks the box
    # (or fixes the row) until every corner passes, and says so in its verdict.
    ts = cfg.controller.sample_time_s
    plant = cfg.rig.at_mass(20.0)
    model = LoopModel(plant, ts)
    gains = PIDGains(3.0, 300.0, 6e-4, cfg.controller.pid.derivative_filter_s)
    learning = dataclasses.replace(cfg.controller.rbf_pid, eta_p=30.0, eta_i=0.0, eta_d=0.0)
    box = row_box(model, gains, learning, cfg.margins)
    wide = GridPoint(gains, with_box(learning, {"kp": (box["kp_min_v_per_nm"],
                                                       box["kp_max_v_per_nm"]),
                                                "ki": (300.0, 300.0), "kd": (6e-4, 6e-4)}, ts))
    judge = dataclasses.replace(cfg.validate.judge(cfg.scenarios, cfg.sensors), realisations=4)
    load = run._Load(plant, cfg.controller, cfg.scenarios, cfg.simulator, cfg.tune,
                     cfg.margins, judge, np.random.SeedSequence(0),
                     (("nominal", plant),), "rbf_pid", cfg.sensors,
                     table_header(cfg.rig, cfg.controller, "rbf_pid"))
    net = RBFNet.for_plant(plant, ts)
    first = run._verdict(load, run._tabled(load, run._controller_columns(load, wide, net)),
                         stop=False)
    assert box["kp_min_v_per_nm"] < 0.5 * gains.kp_v_per_nm
    assert first.corner_failures
    assert not first.failures
    assert any("kp min" in f for f in first.corner_failures)
    chosen, verdict = run._checked(load, wide, net)
    assert verdict.passed
    lo, hi = box_of(chosen.learning, ts)["kp"]
    if chosen.adaptive:  # shrunk toward the start
        assert box["kp_min_v_per_nm"] < lo <= gains.kp_v_per_nm <= hi < box["kp_max_v_per_nm"]
    else:
        assert lo == hi == gains.kp_v_per_nm


# A table refused for exactly one reason, each reason alone: a table built by hand (rows at
# 10 and 40 kg) passes the lab's criteria (tests/conftest.py, 8 realisations), then one
# input changes, its value taken from the table's own figures in the passing run. Fixed
# rows (no box to pin: a few seconds a run) but for the margins, which only a box tells
# apart from the start.
@pytest.fixture(scope="module")
def lab(lab_criteria):
    """--set overrides: the lab's criteria, 8 realisations, the shortest paper's case."""
    return [*lab_criteria, "validate.realisations=8", "validate.paper_s=3.5"]


@pytest.fixture(scope="module")
def tables(cfg, hand_schedule, tmp_path_factory):
    """The tables as the validation reads them (exported, read back): rows that learn
    nothing, and rows that learn within their boxes on the default [margins]."""
    out = {}
    for name, eta in (("fixed", (0.0, 0.0, 0.0)), ("learning", (30.0, 5.0, 100.0))):
        d = tmp_path_factory.mktemp(f"verdicts-{name}")
        write_gains(hand_schedule((10.0, 40.0), eta=eta), d, rig=cfg.rig,
                    controller=cfg.controller, run_id=None, provenance={})
        out[name] = read_gains(d / "gains.json")
    return out


def _validated(gains: dict, lab: list[str], overrides=(), identified=None) -> dict:
    """The validation of ``gains`` on the default rig with ``lab`` and ``overrides`` set
    (and the identified values put in, as lowg validate does)."""
    cfg = load_config(overrides=[*lab, *overrides])
    rig = rig_with(cfg.rig, identified) if identified else cfg.rig
    doc, _ = validate_gains(gains, rig, identified, cfg.controller, cfg.scenarios,
                            cfg.simulator, cfg.validate, cfg.margins, cfg.stress, cfg.sensors)
    return doc


def _passes(doc: dict) -> None:
    assert doc["passed"] is True
    assert doc["failures"] == []


def _settling(doc: dict) -> list[tuple[float, dict]]:
    """Every judged step case (each row nominal and stressed, the halfway load) with its
    settling into the case's band, s, slowest first."""
    cases = [(c["metrics"]["settle_band_s"], c) for c in doc["cases"]
             if c["judged"] and c["scenario"] == "step"]
    return sorted(cases, key=lambda sc: -sc[0])


@pytest.fixture(scope="module")
def fixed_passes(tables, lab):
    """The validation of the fixed table with the lab's criteria: passed."""
    doc = _validated(tables["fixed"], lab)
    _passes(doc)
    assert doc["corners"] == []  # no box to pin
    assert doc["robustness"] == []  # nothing identified
    return doc


@pytest.mark.slow  # whole validations (scripts/test -m 'not slow': the quick loop)
def test_a_table_refused_by_its_robustness_alone(cfg, tables, lab):
    # The buffer damping identified within +-30 % (the stress set's own spread, so its
    # cases are unchanged): the table passes, every draw included. A draw is judged on the
    # nominal criteria, the stress set's damping- case (-30 %) on its 1.5 times wider band:
    # draws near -30 % settle after the step into 3 N later (0.71 s, the worst-peak draw)
    # than that case into 4.5 N (0.705 s, the slowest case the validation judges). With
    # step_settle_s half a sample above that case, only 40 kg draws break it (7 of 16
    # measured: below the 90 % pass rate), the same draws as before (the same worst peak).
    damping = PARAMETER["buffer.damping_n_s_per_rad"]
    v, spread = damping.of(cfg.rig.at_mass(10.0)), cfg.stress.damping_spread
    identified = IdentifiedRig({damping.name: Estimate(
        v, (v * (1 - spread), v * (1 + spread)), damping.unit, True)})
    assert all(rig_with(cfg.rig, identified).at_mass(m) == cfg.rig.at_mass(m)
               for m in (10.0, 25.0, 40.0))  # the identified value is the configured one
    base = _validated(tables["fixed"], lab, identified=identified)
    _passes(base)
    assert [r["pass_rate"] for r in base["robustness"]] == [1.0] * 6  # 2 rows, 3 scenarios
    slowest, case = _settling(base)[0]
    assert (case["mass_kg"], case["stress"]) == (40.0, "damping-")
    before = {(r["mass_kg"], r["scenario"]): r["worst"] for r in base["robustness"]}
    assert before[40.0, "step"]["settle_band_s"] > slowest
    doc = _validated(tables["fixed"], lab, [f"validate.step_settle_s={slowest + 5e-4!r}"],
                     identified)
    (failed,) = [r for r in doc["robustness"] if not r["passed"]]
    assert (failed["mass_kg"], failed["scenario"]) == (40.0, "step")
    assert failed["pass_rate"] < 0.9
    assert failed["worst"]["peak_error_n"] == before[40.0, "step"]["peak_error_n"]
    assert doc["passed"] is False
    assert doc["failures"] == [
        f"40 kg, step: robustness pass rate {failed['pass_rate']:.0%} below 90%"]


@pytest.mark.slow  # whole validations (scripts/test -m 'not slow': the quick loop)
def test_a_table_refused_by_one_stress_case_alone(tables, lab, fixed_passes):
    # The slowest settling after the step is a stress case's (40 kg, buffer damping -30 %:
    # 0.705 s into its 4.5 N band; every other within 0.54 s). With the limit halfway to the
    # next slowest, that case alone fails. (The stress set's own band cannot be narrowed
    # instead: stress_band_factor's floor 1 leaves it at the lab's 3 N, above every peak of
    # the stress set, 1.07 N at most.)
    (slowest, case), (second, _) = _settling(fixed_passes)[:2]
    assert case["stress"] not in ("nominal", "halfway")
    stress_peaks = [c["metrics"]["peak_error_n"] for c in fixed_passes["cases"]
                    if c["judged"] and c["stress"] not in ("nominal", "halfway")
                    and c["scenario"] != "step"]  # the step is judged on its settling
    assert max(stress_peaks) < fixed_passes["criteria"]["fluctuation_n"]
    limit = 0.5 * (slowest + second)
    doc = _validated(tables["fixed"], lab, [f"validate.step_settle_s={limit!r}"])
    assert doc["passed"] is False
    assert doc["failures"] == [f"40 kg, {case['stress']}, step: settling into 4.5 N after "
                               f"{slowest:.3g} s beyond {limit:g} s"]


@pytest.mark.slow  # whole validations (scripts/test -m 'not slow': the quick loop)
def test_a_table_refused_by_its_margins_alone(tables, lab, fixed_passes):
    # The learning rows' boxes keep the default [margins] (35 deg); their phase margins:
    # 76.2 deg at the worst corner of the 10 kg box, 79.0 at the 40 kg one's, 81.7 and
    # 91.0 at the starts. A lab asking for a phase margin halfway between the two smallest:
    # the 10 kg box alone breaks it, one line (a learning row's start breaking a limit
    # breaks it at the worst corner too: two lines; a fixed row's, one).
    base = _validated(tables["learning"], lab)
    _passes(base)
    pm = sorted((m[k]["phase_margin_deg"], m["mass_kg"], k) for m in base["margins"]
                for k in ("start", "worst"))
    (lowest, mass, where), (second, _, _) = pm[:2]
    assert (mass, where) == (10.0, "worst")
    limit = 0.5 * (lowest + second)
    doc = _validated(tables["learning"], lab, [f"margins.min_phase_margin_deg={limit!r}"])
    assert doc["passed"] is False
    assert doc["failures"] == [
        f"10 kg, margins: phase margin {lowest:.3g} deg below {limit:g} where the learned "
        "gains may go"]
    # A fixed row's box is its start: a limit its start breaks is one line, not two.
    (low, at), (high, _) = sorted((m["start"]["phase_margin_deg"], m["mass_kg"])
                                  for m in fixed_passes["margins"])
    between = 0.5 * (low + high)
    fixed = _validated(tables["fixed"], lab, [f"margins.min_phase_margin_deg={between!r}"])
    assert fixed["failures"] == [f"{at:g} kg, margins: phase margin {low:.3g} deg below "
                                 f"{between:g} deg"]


@pytest.mark.slow  # whole validations (scripts/test -m 'not slow': the quick loop)
def test_a_table_refused_by_its_halfway_load_alone(cfg, tables, lab, fixed_passes):
    # Interpolation alone does not make the halfway load fail: the hand rows' columns are
    # linear in the load, so the controller at 25 kg is the hand design there and each of
    # its figures lies between the rows' (checked; rows at 10 and 45 kg measured alike, and
    # from 50 kg a hand row breaks the margins). What tells the halfway load apart is the
    # band proportional to the load (fluctuation_fraction_at_max_load, from max_load_kg up).
    # From 25 kg up at the lab's 1 % of m g the table passes; then the fraction is set
    # halfway between the two largest the cases from 25 kg up need (a peak, or the step's
    # steady error, over m g; a stress case's over 1.5 m g): the halfway sweep's 0.0038 and
    # paper's 0.0032 (the 40 kg row's 0.0023 at most). The halfway sweep alone fails.
    nominal = {(c["mass_kg"], c["stress"], c["scenario"]): c["metrics"]
               for c in fixed_passes["cases"] if c["judged"]}
    for name, metric in (("paper", "peak_error_n"), ("sweep", "peak_error_n"),
                         ("step", "settle_band_s"), ("step", "steady_error_n")):
        rows = sorted(abs(nominal[m, "nominal", name][metric]) for m in (10.0, 40.0))
        assert rows[0] < abs(nominal[25.0, "halfway", name][metric]) < rows[1], (name, metric)
    from_halfway = [f"validate.max_load_kg={25.0!r}"]
    base = _validated(tables["fixed"], lab, from_halfway)
    _passes(base)
    factor = base["criteria"]["stress_band_factor"]
    needs = sorted(((abs(c["metrics"]["steady_error_n" if c["scenario"] == "step"
                                      else "peak_error_n"])
                     / (c["mass_kg"] * cfg.rig.gravity_m_s2)
                     / (1.0 if c["stress"] in ("nominal", "halfway") else factor), c)
                    for c in base["cases"] if c["judged"] and c["mass_kg"] >= 25.0),
                   key=lambda nc: -nc[0])
    (top, case), (second, _) = needs[:2]
    assert (case["stress"], case["scenario"]) == ("halfway", "sweep")
    fraction = 0.5 * (top + second)
    doc = _validated(tables["fixed"], lab,
                     [*from_halfway, f"validate.fluctuation_fraction_at_max_load={fraction!r}"])
    assert doc["passed"] is False
    limit = fraction * 25.0 * cfg.rig.gravity_m_s2
    assert doc["failures"] == [f"25 kg, halfway, sweep: peak error "
                               f"{case['metrics']['peak_error_n']:.3g} N beyond {limit:.3g} N"]


def test_the_family_nearest_to_passing_has_its_other_finalists_judged(cfg):
    # Issue 21, decision 3: where the first final_checks finalists of a load all fail (here
    # the paper's PID twice: 1.9 N against 1 N), the family nearest to passing has the rest
    # of its finalists judged, and the best-scored one that passes becomes the row.
    ts = cfg.controller.sample_time_s
    plant = cfg.rig.at_mass(20.0)
    paper = cfg.controller.pid
    good = PIDGains(3.6, 500.0, 2.9e-3, paper.derivative_filter_s)  # 0.876 N measured
    points = tuple(GridPoint(g, _fixed_learning(cfg.controller, g)) for g in (paper, paper, good))
    judge = dataclasses.replace(cfg.validate.judge(cfg.scenarios, cfg.sensors), realisations=4)
    s = dataclasses.replace(cfg.tune, final_checks=2)
    load = run._Load(plant, cfg.controller, cfg.scenarios, cfg.simulator, s, cfg.margins,
                     judge, np.random.SeedSequence(0), (("nominal", plant),), "rbf_pid",
                     cfg.sensors, table_header(cfg.rig, cfg.controller, "rbf_pid"), points)
    nets = (RBFNet.for_plant(plant, ts),)
    kept = run._Finalists(((0, 0), (1, 0), (2, 0)),
                          {k: np.array([1.0, 2.0, 3.0]) for k in ("score", "nominal", "worst",
                                                                   "broken")})
    judged = [run._judged(load, nets, kept.row(load, nets, 0), kept)]
    assert not judged[0][1]
    assert run._nearest_family([load], judged, s.families) == "rbf_pid"
    with Workers(1) as workers:
        walked = run._walked(functools.partial(workers.run, timeout_s=600.0), [load], [nets],
                             [kept], judged, None)
    row, passed, band, _ = walked[0]
    assert passed
    assert band < 0.95
    assert row["kp_v_per_nm"] == good.kp_v_per_nm
    assert run._nearest_family([load], walked, s.families) is None
