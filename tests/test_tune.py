"""The tuning stage end to end on a small case: reproducible over workers, exported."""

import dataclasses
import json
import subprocess

import numpy as np
import pytest

from lowg.rig import ConfigError
from lowg.tune.export import write_gains
from lowg.tune.parallel import Workers
from lowg.tune.run import tune_loads
from lowg.tune.schedule import GainSchedule, smooth


@pytest.fixture(scope="module")
def small(cfg):
    """A small tuning: two loads, a short colony, an eight-point grid and an observer grid
    of eight points."""
    return dataclasses.replace(
        cfg.tune, loads_kg=(10.0, 50.0), aco_ants=6, aco_iterations=2, excitation_s=2.0,
        validation_s=4.0, objective_seeds=1, grid_kp_fraction=(0.5, 1.0),
        grid_integral_corner_rad_s=(50.0, 200.0), grid_derivative_time_s=(0.0,),
        grid_eta_p=(0.0, 10.0), grid_eta_i=(0.0,), grid_eta_d=(0.0,), grid_dead_zone_n=(0.3,),
        screen_keep=4, final_checks=2, check_realisations=4,
        grid_observer_kp_fraction=(0.25, 0.5), grid_observer_gain=(0.3, 0.6),
        grid_observer_lead=(0.0,))


def _tune(cfg, s, **kwargs):
    return tune_loads(cfg.rig, cfg.controller, cfg.scenarios, cfg.simulator, s, cfg.margins,
                      cfg.stress, cfg.validate.judge(cfg.scenarios, cfg.sensors),
                      sensors=cfg.sensors, **kwargs)


@pytest.fixture(scope="module")
def exported(cfg, small, dask_cluster, tmp_path_factory):
    """The small tuning exported from one job, two jobs and the Dask LocalCluster."""
    out = {}
    for where in (1, 2, "dask"):
        with Workers(where if where != "dask" else 1,
                     scheduler=dask_cluster.scheduler_address if where == "dask" else None
                     ) as workers:
            schedule = _tune(cfg, small, workers=workers)
        d = tmp_path_factory.mktemp(f"jobs-{where}")
        out[where] = (d, write_gains(schedule, d, rig=cfg.rig, controller=cfg.controller,
                                     run_id=None, provenance={"seed": small.seed}))
    return out


@pytest.mark.slow
def test_one_job_two_jobs_and_dask_give_the_same_gain_table(exported):
    # Issue 5, item 3: the content hash does not depend on where the tasks ran.
    (_, one), (_, two), (_, dask) = exported[1], exported[2], exported["dask"]
    assert one["content_sha256"] == two["content_sha256"] == dask["content_sha256"]
    assert one["rows"] == two["rows"] == dask["rows"]
    assert [r["mass_kg"] for r in one["rows"]] == [10.0, 50.0]


@pytest.mark.slow
def test_gains_header_compiles_and_reads_back_the_50kg_row(exported, tmp_path):
    # Issue 5, item 4 (issue 12: one struct per row): gcc -Wall -Werror compiles gains.h,
    # and a C program built against it prints the 50 kg row, equal to gains.json to the
    # last bit.
    from lowg.tune.firmware.header import ROW_SCALARS

    d, doc = exported[1]
    names = list(ROW_SCALARS)
    body = "\n".join(f'    printf("%.17g\\n", lowg_rows[1].{n});' for n in names)
    src = tmp_path / "read.c"
    src.write_text(f'#include <stdio.h>\n#include "gains.h"\nint main(void) {{\n{body}\n'
                   "    return 0;\n}\n")
    subprocess.run(["gcc", "-Wall", "-Werror", "-c", "-x", "c", str(d / "gains.h"), "-o",
                    str(tmp_path / "gains.o")], check=True)
    subprocess.run(["gcc", "-Wall", "-Werror", "-I", str(d), str(src), "-o",
                    str(tmp_path / "read")], check=True)
    printed = subprocess.run([str(tmp_path / "read")], capture_output=True, text=True,
                             check=True).stdout.split()
    row = doc["rows"][1]
    assert [float(v) for v in printed] == [row[n] for n in names]
    assert json.loads((d / "gains.json").read_text())["content_sha256"] == doc["content_sha256"]
    assert (d / "gains.csv").read_text().splitlines()[1].startswith(
        ",".join(f"{n} [{u}]" for n, u in doc["units"].items()))


@pytest.mark.slow
def test_tuned_beats_the_paper_baselines_on_the_objective(exported):
    # Issue 5, item 2, on this small grid: the pick beats the paper's PID and its default
    # RBF-PID at 10 and 50 kg on the nominal plant (the same J, paper's case + sweep); the
    # default tuning's figures are in docs/tune.md.
    _, doc = exported[1]
    for row in doc["rows"]:
        assert row["score_nominal_n_s"] < row["score_pid_n_s"]
        assert row["score_nominal_n_s"] < row["score_pid_ff_n_s"]
        assert row["score_nominal_n_s"] < row["score_default_rbf_pid_n_s"]


@pytest.mark.slow
def test_each_row_carries_its_margins_and_the_loop_it_was_tuned_for(cfg, exported):
    # Issue 10, item 2: every row's starting PID, and the box its learning may reach, keep
    # the [margins] limits on the configured loop; the table names that loop. The written
    # margins are those rig.margins computes again from the row as the controller reads it
    # (controller_of_row), and every corner of the row's box keeps the limits too.
    import itertools

    from lowg.rig import PIDGains
    from lowg.rig.margins import LoopModel
    from lowg.tune.table import controller_of_row

    _, doc = exported[1]
    lim = cfg.margins
    assert doc["loop"] == {"delay_periods": 1.0, "force_sensor_lag_s": 0.001,
                           "accel_sensor_lag_s": 0.001, "voltage_limit_v": 72.0}
    for row in doc["rows"]:
        model = LoopModel(cfg.rig.at_mass(row["mass_kg"]), cfg.controller.sample_time_s)
        ctrl = controller_of_row(doc, row)
        again = model.margins(ctrl.gains, ctrl.observer)  # with its compensation, if any
        for key in ("gain_margin", "phase_margin_deg", "delay_margin_periods",
                    "sensitivity_peak"):
            assert row[key] == pytest.approx(getattr(again, key), rel=1e-9), key
        for kp, ki, kd in itertools.product(
                *((row[f"{g}_min_{u}"], row[f"{g}_max_{u}"]) for g, u in (
                    ("kp", "v_per_nm"), ("ki", "v_per_nm_s"), ("kd", "v_s_per_nm")))):
            corner = PIDGains(kp, ki, kd, ctrl.gains.derivative_filter_s)
            assert model.margins(corner, ctrl.observer).failures(lim) == [], corner
        for prefix in ("", "worst_"):
            assert row[f"{prefix}gain_margin"] >= lim.min_gain_margin
            assert row[f"{prefix}phase_margin_deg"] >= lim.min_phase_margin_deg
            assert row[f"{prefix}delay_margin_periods"] >= lim.min_delay_margin_periods
            assert row[f"{prefix}sensitivity_peak"] <= lim.max_sensitivity_peak + 1e-3
        assert row["kp_min_v_per_nm"] <= row["kp_v_per_nm"] <= row["kp_max_v_per_nm"]
        assert row["learning"] == ("fixed" if row["eta_p"] == 0 else "adaptive")


def test_schedule_smoothing_and_interpolation():
    m = np.array([10.0, 20.0, 30.0, 40.0, 50.0])
    v = np.array([5.0, 7.0, 6.0, 9.0, 8.0])
    np.testing.assert_allclose(smooth(m, v, smoothness=0.0), v, atol=1e-6)
    z = smooth(m, v, smoothness=10.0, increasing=True, lower=5.5)
    assert np.all(np.diff(z) >= -1e-9)
    assert z.min() >= 5.5 - 1e-9
    assert np.abs(np.diff(z, 2)).sum() < np.abs(np.diff(v, 2)).sum()
    s = GainSchedule(m, {"kp_v_per_nm": v}, {"kp_v_per_nm": "V/(N m)"})
    assert s.at(25.0)["kp_v_per_nm"] == pytest.approx(6.5)
    with pytest.raises(ConfigError, match=r"outside the scheduled 10\.\.50 kg"):
        s.at(60.0)


def test_a_task_past_its_time_limit_is_named_not_waited_for(cfg, small):
    # Issue 5, item 5 (time-limit case): a task running past task_timeout_s ends the run
    # with one line naming its load and part, instead of a hang.
    from lowg.tune.run import TuneError

    # Each grid task simulates a dozen points x 3000 s: tens of seconds, against 1 s.
    slow = dataclasses.replace(small, loads_kg=(10.0, 50.0), task_timeout_s=1.0,
                               validation_s=3000.0, grid_kp_fraction=(0.25, 0.5, 0.75, 1.0))
    # The first task past 1 s is named: a grid part (each over a minute of simulation) or,
    # on a machine slower than the limit, a task of the round before it (the grid on the
    # margins, or the colony's start net, over 1 s on this machine).
    with pytest.raises(TuneError, match=r"the task load [15]0 kg: (grid (part 1/1|on the "
                                        r"margins)|RBF start by the ant colony).* ran past "
                                        r"task_timeout_s = 1 s"):
        _tune(cfg, slow, workers=Workers(2))


@pytest.mark.slow
def test_an_observer_table_keeps_its_margins_with_the_compensation(cfg, small):
    # The observer family alone: every row is a fixed PID with an observer designed on the
    # rig's model at its load; the row's margins columns are those of the loop with the
    # compensation in it (1e-9), they meet the [margins] limits, and the loop is stable on
    # every plant of the stress set.
    from lowg.rig.margins import LoopModel
    from lowg.rig.stress import stress_cases
    from lowg.tune.export import gain_table
    from lowg.tune.table import controller_of_row

    schedule = _tune(cfg, dataclasses.replace(small, families=("rbf_pid_observer",)),
                     workers=Workers(1))
    doc = gain_table(schedule, cfg.rig, cfg.controller, run_id=None)
    assert doc["controller"]["family"] == "rbf_pid_observer"
    for row in doc["rows"]:
        assert row["learning"] == "fixed"
        ctrl = controller_of_row(doc, row)
        plant = cfg.rig.at_mass(row["mass_kg"])
        m = LoopModel(plant, cfg.controller.sample_time_s).margins(ctrl.gains, ctrl.observer)
        assert m.meets(cfg.margins)
        for name in ("gain_margin", "delay_margin_periods", "sensitivity_peak"):
            assert row[name] == pytest.approx(getattr(m, name), rel=1e-9)
        for case in stress_cases(plant, cfg.stress, model_error=True):  # the observer's set
            assert LoopModel(case.plant, cfg.controller.sample_time_s).stable(
                ctrl.gains, ctrl.observer), case.name


def test_the_family_kept_is_the_one_the_judge_passes_then_the_narrowest():
    # tune.run._best_family on judged rows (row, passed, nominal band over its limit, the
    # judge's memo).
    from types import SimpleNamespace

    from lowg.tune.run import _best_family

    families = ("rbf_pid", "rbf_pid_observer")
    loads = [SimpleNamespace(family=f) for f in families for _ in range(2)]

    def best(pid, obs):
        return _best_family(loads, [({}, *pid[0], {}), ({}, *pid[1], {}),
                                    ({}, *obs[0], {}), ({}, *obs[1], {})], families)

    passing, failing = (True, 0.9), (False, 0.8)
    assert best([passing, passing], [passing, failing]) == "rbf_pid"  # one row fails
    assert best([passing, (True, 0.95)], [passing, (True, 0.7)]) == "rbf_pid_observer"
    assert best([failing, (False, 1.2)], [failing, (False, 1.1)]) == "rbf_pid_observer"
    assert best([passing, passing], [passing, passing]) == "rbf_pid"  # a tie: the first


def test_a_first_screen_narrower_than_the_finalists_is_refused(cfg):
    with pytest.raises(ConfigError, match=r"\[tune\] screen_first_keep = 8 is below "
                                          r"screen_keep = 16"):
        dataclasses.replace(cfg.tune, screen_first_keep=8, screen_keep=16)


@pytest.mark.slow
def test_the_validation_finds_the_tuners_judged_cases_and_decides_as_without_them(cfg, small,
                                                                                tmp_path):
    # The tuner judges each row's controller as the table will hold it (every value to 15
    # digits, read back as the validation reads it), so the figures it leaves (the memo)
    # are those of the exported table's controllers: the validation of that table finds
    # every case of its judged controllers there (it simulates none of them again) and
    # writes the same document and traces as a validation that simulates them all.
    from lowg.reports.validate import validate_gains
    from lowg.tune.table import read_gains

    # (the lab's criteria, tests/conftest.py: rows that pass, whose verdicts the tuner runs
    # to the end; a failing row's stops at its first failed case)
    s = dataclasses.replace(small, check_realisations=8)
    validate = dataclasses.replace(cfg.validate, realisations=8, fluctuation_n=3.0,
                                   fluctuation_fraction_at_max_load=0.01, decay_s=2.5,
                                   step_settle_s=3.0)
    memo = {}
    schedule = tune_loads(cfg.rig, cfg.controller, cfg.scenarios, cfg.simulator, s,
                          cfg.margins, cfg.stress, validate.judge(cfg.scenarios, cfg.sensors),
                          sensors=cfg.sensors, workers=Workers(1), memo=memo)
    write_gains(schedule, tmp_path, rig=cfg.rig, controller=cfg.controller, run_id=None,
                provenance={})
    args = (read_gains(tmp_path / "gains.json"), cfg.rig, None, cfg.controller, cfg.scenarios,
            cfg.simulator, validate, cfg.margins, cfg.stress, cfg.sensors)
    judged = set(memo)
    assert judged
    with_memo, traces = validate_gains(*args, memo)
    assert with_memo["passed"]
    alone = {}
    without, traces_alone = validate_gains(*args, alone)
    # It simulated exactly what the tuner had not judged (the paper's controllers, ...) and
    # found the rest, nominal and stress cases alike, in the memo.
    assert set(memo) - judged == set(alone) - judged
    assert judged & set(alone)
    assert json.dumps(with_memo, sort_keys=True) == json.dumps(without, sort_keys=True)
    assert traces.keys() == traces_alone.keys()
    assert all(np.array_equal(traces[k], traces_alone[k]) for k in traces)
