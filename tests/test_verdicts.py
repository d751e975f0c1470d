"""Verdicts over noise realisations (issue 21): a case's figure is a quantile over its
realisations with a distribution-free interval, the stress set has its own band, and the
config cannot put the stress set's longer delay at the margins' edge."""

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from lowg.rig import FeedForward, PIDGains, RBFNet
from lowg.rig.criteria import Criteria, case_statistics, failures
from lowg.rig.judge import Judge
from lowg.rig.margins import LoopModel
from lowg.tune import run
from lowg.tune.export import table_header
from lowg.tune.grid import GridPoint, box_of, row_box, with_box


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
