"""The disturbance observer (rig.observer): its estimate against the simulator's true drum
torques, its loop's margins against the PID's without compensation and against where the
compiled simulator diverges."""

import dataclasses
import math

import numpy as np
import pytest
from checks import delay_margin_holds

from lowg.pipeline.config import load_config
from lowg.reports.validate import validate_gains
from lowg.rig import (
    FeedForward,
    FrictionParams,
    LoopParams,
    PIDGains,
    RippleParams,
    SensorModel,
    simulate,
)
from lowg.rig.judge import BANDED, Judge
from lowg.rig.margins import LoopModel
from lowg.rig.observer import ObserverSettings, design
from lowg.tune.export import gain_table
from lowg.tune.table import controller_of_row

LOOP = LoopParams(1.0, 0.001, 0.001, math.inf)


def _observed(cfg, plant, gains: PIDGains, settings: ObserverSettings):
    ob = design(plant, cfg.controller.sample_time_s, settings, SensorModel())
    return dataclasses.replace(cfg.controller, pid=gains).pid_controller(), ob


@pytest.mark.parametrize(("coulomb_pos", "coulomb_neg", "viscous", "loop"), [
    (2.0, 2.0, 0.05, LOOP), (0.5, 0.4, 0.01, LoopParams.ideal()),
    (5.0, 3.6, 0.2, LoopParams(2.0, 0.002, 0.0, math.inf))])
def test_the_estimate_is_the_drum_torque_the_model_lacks(cfg, coulomb_pos, coulomb_neg, viscous,
                                                           loop):
    # The friction sweep (constant load speeds, both directions) on plants with a spread of
    # true friction values, observed with the model of that plant: 0.5 s after each ramp the
    # estimate d is the Coulomb friction the linear model lacks (the simulator's friction
    # torque minus its viscous part) within 5e-3 N m (0.25 % of the paper's 2 N m).
    p = cfg.rig.at_mass(40.0).replace(
        friction=FrictionParams(coulomb_pos, coulomb_neg, viscous),
        ripple=RippleParams.none(), loop=loop)
    pid, ob = _observed(cfg, p, cfg.controller.pid, ObserverSettings(3.0, 0.5, 2.0))
    r = simulate(p, dataclasses.replace(pid, observer=ob), cfg.scenarios.friction_sweep(40.0),
                 settings=cfg.simulator)
    acc, v = r["load_accel_m_s2"][0], r["load_velocity_m_s"][0]
    last_change = np.maximum.accumulate(np.where(acc != 0, np.arange(len(acc)), 0))
    settled = (np.arange(len(acc)) - last_change > 500) & (np.abs(v) > 0.01)
    assert settled.sum() > 10_000
    lacking = r["friction_nm"][0] + viscous * r["drum_velocity_rad_s"][0]
    np.testing.assert_allclose(r["disturbance_estimate_nm"][0, settled], lacking[settled],
                               rtol=0, atol=5e-3)


@pytest.mark.parametrize("loop", [LoopParams.ideal(), LOOP,
                                  LoopParams(2.0, 0.002, 0.0, math.inf)])
def test_without_compensation_the_loop_is_the_pids(cfg, loop):
    # An observer whose compensation gain is 0 leaves the PID's loop: the loop response
    # (built from the controller's three measurements) equals the PID's to 1e-9, and so do
    # the margins; the closed loop's modes are the PID loop's and the filter's own,
    # A (I - K C).
    p = cfg.rig.at_mass(30.0).replace(loop=loop)
    gains = PIDGains(3.0, 300.0, 0.001)
    _, ob = _observed(cfg, p, gains, ObserverSettings(3.0, 0.0, 5.0))
    model = LoopModel(p, cfg.controller.sample_time_s)
    m, loop_response = model.observer_loop(gains, ob)
    np.testing.assert_allclose(loop_response, model.loop_response(gains), rtol=1e-9)
    rho = [np.max(np.abs(np.linalg.eigvals(x))) for x in (
        m, model.closed_loop(gains), ob.a @ (np.eye(len(ob.a)) - ob.k @ ob.c))]
    assert rho[0] == pytest.approx(max(rho[1:]), abs=1e-9)
    assert rho[0] < 1.0
    ours, pid = model.margins(gains, ob), model.margins(gains)
    for name in ("gain_margin", "phase_margin_deg", "delay_margin_periods",
                 "sensitivity_peak"):
        assert getattr(ours, name) == pytest.approx(getattr(pid, name), rel=1e-9), name


@pytest.mark.parametrize(("mass", "gains", "settings"), [
    (50.0, PIDGains(1.5, 300.0, 0.0005), ObserverSettings(100.0, 0.4, 4.0)),
    (10.0, PIDGains(3.0, 300.0, 0.001), ObserverSettings(3.0, 0.3, 2.0)),
    (30.0, PIDGains(2.0, 500.0, 0.002), ObserverSettings(10.0, 0.6, 1.0))])
def test_observer_delay_margin_predicts_where_the_simulated_loop_diverges(cfg, mass, gains,
                                                                          settings):
    # Issue 22, must-show 4, as for the PID (test_margins): the observer is designed for the
    # configured loop (1 period, 1 ms lag) and keeps that model while the plant's delay
    # grows; the delay margin of its loop is where the compiled simulator's loop (no
    # friction, no ripple, no voltage limit) turns unstable, within one control period.
    p = cfg.rig.at_mass(mass).replace(friction=FrictionParams.none(),
                                      ripple=RippleParams.none(), loop=LOOP)
    pid, ob = _observed(cfg, p, gains, settings)
    ctrl = dataclasses.replace(pid, observer=ob)
    dm = LoopModel(p, cfg.controller.sample_time_s).margins(gains, ob).delay_margin_periods
    assert 1.0 < dm < 6.0
    delay_margin_holds(cfg, p, ctrl, dm)


@pytest.mark.parametrize("loop", [LoopParams.ideal(), LOOP, LoopParams(2.0, 0.002, 0.0, 72.0)])
@pytest.mark.parametrize("mass", [10.0, 50.0])
def test_the_observer_starts_at_rest_where_the_first_sample_says(cfg, loop, mass):
    # The paper's case holds the load still for its static stage (no ripple): an observer
    # that starts where the first sample says (the rod at the measured tension, d
    # balancing the drum) estimates no disturbance and moves no voltage there, to 1e-9.
    p = cfg.rig.at_mass(mass).replace(ripple=RippleParams.none(), loop=loop)
    pid, ob = _observed(cfg, p, cfg.controller.pid, ObserverSettings(3.0, 0.5, 2.0))
    sc = cfg.scenarios.paper_validation(4.0)
    r = simulate(p, dataclasses.replace(pid, observer=ob), sc, settings=cfg.simulator)
    static = round(sc.static_until_s / cfg.controller.sample_time_s)
    assert np.abs(r["disturbance_estimate_nm"][0, :static]).max() < 1e-9
    assert np.ptp(r["controller_voltage_v"][0, :static]) < 1e-9
    assert np.abs(r["disturbance_estimate_nm"][0, static:]).max() > 0.1  # then it works


@pytest.mark.parametrize("loop", [LoopParams.ideal(), LOOP, LoopParams(1.5, 0.002, 0.0, 72.0)])
@pytest.mark.parametrize("settings", [ObserverSettings(3.0, 0.4, 5.0),
                                      ObserverSettings(100.0, 0.8, 1.0)])
def test_the_loop_is_the_law_stepped_from_unit_states(cfg, loop, settings):
    # Two constructions of the controller with compensation: the margins' closed forms
    # (the observer's responses T_y, T_u and the compensation H) and the state space of
    # the law stepped once from each unit state and input, whose frequency response
    # Cc (zI - Ac)^-1 Bc + Dc times the plant's is the loop; equal to 1e-9.
    from lowg.rig.margins import _controller_lti

    p = cfg.rig.at_mass(30.0).replace(loop=loop)
    gains = PIDGains(3.0, 300.0, 0.001, 0.0003)
    _, ob = _observed(cfg, p, gains, settings)
    model = LoopModel(p, cfg.controller.sample_time_s)
    _, ours = model.observer_loop(gains, ob)
    ac, bc, cc, dc = _controller_lti(gains, ob, model.sample_time_s, model.radius_m)
    z = np.exp(1j * model.w_rad_s * model.sample_time_s)
    k = np.einsum("i,wij->wj", cc, np.linalg.solve(z[:, None, None] * np.eye(len(ac)) - ac,
                                                   bc)) + dc
    g = model._g3
    np.testing.assert_allclose(ours, -np.sum(k * g, axis=1), rtol=1e-9)


@pytest.mark.slow  # a whole validation
def test_the_ablation_tells_what_each_layer_of_the_law_holds(cfg, hand_schedule):
    # Issue 22, item 4: an observer table's validation reports per load the band of the
    # paper's PID + FF, of the row without its observer and of the row, nominal and in the
    # row's worst stress case: the row's own the figure its judged cases have, the others
    # run afresh here with the same realisations; a table of the paper's law has none.
    c = load_config(overrides=["validate.realisations=8"])
    doc = gain_table(hand_schedule((10.0, 50.0), eta=(0.0, 0.0, 0.0),
                                   observer=ObserverSettings(10.0, 0.4, 2.0)),
                     c.rig, c.controller, run_id=None)
    args = (c.rig, None, c.controller, c.scenarios, c.simulator, c.validate, c.margins,
            c.stress, c.sensors)
    val, _ = validate_gains(doc, *args)
    judge = Judge(c.validate.judge(c.scenarios, c.sensors), c.simulator)
    assert [a["mass_kg"] for a in val["ablation"]] == [10.0, 50.0]
    for a, row in zip(val["ablation"], doc["rows"], strict=True):
        plant, tuned = c.rig.at_mass(a["mass_kg"]), controller_of_row(doc, row)
        mine = [x for x in val["cases"] if x["judged"] and x["mass_kg"] == a["mass_kg"]
                and x["scenario"] in BANDED]
        nominal = [x["metrics"]["peak_error_n"] for x in mine if x["stress"] == "nominal"]
        stressed = [x for x in mine if x["stress"] not in ("nominal", "halfway")]
        there = [x["metrics"]["peak_error_n"] for x in stressed
                 if x["stress"] == a["worst_stress_case"]]
        if None in there:  # diverged there: the worst a case can be
            assert a["worst_stress"]["rbf_pid_ff"] is None
        else:
            assert a["worst_stress"]["rbf_pid_ff"] == max(there) == max(
                x["metrics"]["peak_error_n"] for x in stressed)
        assert a["nominal"]["rbf_pid_ff"] == max(nominal)
        assert a["nominal"]["without_part"] == judge.band_n(
            plant, dataclasses.replace(tuned, observer=None))
        assert a["nominal"]["pid_ff"] == judge.band_n(
            plant, c.controller.pid_controller(FeedForward.from_motor(plant.motor)))
        assert a["worst_stress"]["pid_ff"] > 0
    paper = gain_table(hand_schedule((10.0, 50.0)), c.rig, c.controller, run_id=None)
    assert validate_gains(paper, *args)[0]["ablation"] == []
