"""Identification over a day of several loads (issue 16), duplicates (issue 15 item 5),
values no rig can have (issue 16 item 5), and intervals on short recordings (issue 15 item
10), against the known truth of simulated recordings."""

import copy
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from test_identify import TOLERANCES

from lowg.core.errors import DocumentError
from lowg.identify import identify, rig_with
from lowg.identify.result import (
    Estimate,
    IdentifiedRig,
    check_identified,
    describe_plant,
    model_parameters,
)
from lowg.pipeline.config import load_config
from lowg.recording import read_recording
from lowg.reports.validate import _draws
from lowg.rig.experiments import EPOCH_NS, simulate_experiment

pytestmark = pytest.mark.slow  # end to end (scripts/test -m 'not slow': the quick loop)

DURATIONS = {"hold": 5.0, "friction_sweep": 60.0, "buffer_excitation": 30.0,
             "disturbance": 10.0}
DEMO = dict.fromkeys(DURATIONS, 6.0)  # data/day: 6 s each, the staircase ramp at 0.3 m/s^2
COULOMB = {10.0: 1.7, 30.0: 2.3, 50.0: 2.9}  # issue 16: grows with the sling's pull


def simulate_day(folder, sets_by_mass, durations=DURATIONS, seed=0):
    """Every experiment at every load, each load's rig from its --set overrides (the
    simulator has no load model of friction: one config per load); the paths and each
    load's truth."""
    folder.mkdir(parents=True, exist_ok=True)
    paths, truth, k = [], {}, 0
    for mass, sets in sets_by_mass.items():
        cfg = load_config(overrides=sets)
        for experiment, duration in durations.items():
            paths.append(simulate_experiment(
                cfg.experiments(), experiment, mass, folder / f"{experiment}_{mass:g}kg.mcap",
                duration_s=duration, seed=1000 * seed + k, start_ns=EPOCH_NS + k * 3600 * 10**9))
            truth[mass] = read_recording(paths[-1], cfg.recording).truth
            k += 1
    return paths, truth


def identify_paths(paths, cfg=None):
    cfg = cfg or load_config()
    recs = [read_recording(p, cfg.recording) for p in paths]
    result, _ = identify(recs, cfg.rig, cfg.identify)
    return result


def coulomb_sets(pos: float, neg: float) -> list[str]:
    return [f"friction.coulomb_pos_nm={pos}", f"friction.coulomb_neg_nm={neg}"]


@pytest.fixture(scope="module")
def three_loads(tmp_path_factory):
    """Issue 16's day: 10, 30 and 50 kg, all four experiments each, Coulomb friction
    1.7 / 2.3 / 2.9 N m both ways, the rest the paper's rig."""
    folder = tmp_path_factory.mktemp("three_loads")
    paths, truth = simulate_day(folder, {m: coulomb_sets(c, c) for m, c in COULOMB.items()})
    result = identify_paths(paths)
    return folder, result, truth, json.loads(json.dumps(result.as_dict()))


def assert_per_load(result, truth):
    """Every load within the identify stage's tolerances (tests/test_identify.py)."""
    for mass, params in result.loads:
        for key, rel in TOLERANCES.items():
            est = params[key]
            assert est.identified, (mass, key, est.note)
            assert est.value == pytest.approx(truth[mass][key], rel=rel), (mass, key)


def test_three_loads_friction_per_load_and_the_buffer_from_one_joint_fit(three_loads):
    _, result, truth, doc = three_loads
    assert [m for m, _ in result.loads] == [10.0, 30.0, 50.0]
    assert_per_load(result, truth)
    # Coulomb friction is linear in the load: 1.4 N m + 0.03 N m/kg both ways. The load
    # model's coefficients cover it.
    for key in ("friction.coulomb_pos_nm", "friction.coulomb_neg_nm"):
        model = doc["load_models"][key]
        assert model["kind"] == "linear"
        assert model["tests"]["equal_p"] < 1e-6
        c = model["coefficients"]
        assert c["slope_per_kg"]["ci95"][0] <= 0.03 <= c["slope_per_kg"]["ci95"][1], key
        assert c["intercept"]["ci95"][0] <= 1.4 <= c["intercept"]["ci95"][1], key
    # The viscous term and the ripple do not depend on the load: pooled.
    assert doc["load_models"]["friction.viscous_nm_s_per_rad"]["kind"] == "pooled"
    assert doc["load_models"]["ripple.noise_power"]["kind"] == "pooled"
    # The stiffness: per load within 2 %, its slope the spring model's g l_cy/l_c
    # (0.5977 N/rad per kg), which the simulator uses.
    k = doc["load_models"]["buffer.stiffness_n_per_rad"]
    assert k["kind"] == "linear"
    assert k["spring_model_slope_per_kg"] == pytest.approx(9.8 * 0.0086 / 0.141, rel=1e-12)
    lo, hi = k["fitted_slope_per_kg"]["ci95"]
    assert lo <= k["spring_model_slope_per_kg"] <= hi
    assert k["agrees_with_spring_model"]
    assert k["outside_slope_per_kg"] == k["spring_model_slope_per_kg"]
    # parameters: at the reference load (the heaviest), as lowg-identified/1 had them.
    assert doc["format"] == "lowg-identified/2"
    assert doc["reference_load_mass_kg"] == 50.0 == doc["buffer"]["load_mass_kg"]
    assert doc["parameters"]["friction.coulomb_pos_nm"] == \
        doc["loads"][2]["parameters"]["friction.coulomb_pos_nm"]
    check_identified(doc, "identified.json")


def test_every_row_gets_the_plant_of_its_own_load(three_loads, cfg):
    _, result, truth, raw = three_loads
    doc = IdentifiedRig.from_dict(raw)
    assert doc == result  # the typed document read back is the one identification wrote
    rig = rig_with(cfg.rig, doc)
    loads = {m: p for m, p in result.loads}
    for mass in COULOMB:
        plant = rig.at_mass(mass)
        assert plant.friction.coulomb_pos_nm == loads[mass]["friction.coulomb_pos_nm"].value
        assert plant.buffer_stiffness_n_per_rad == pytest.approx(
            truth[mass]["buffer.stiffness_n_per_rad"], rel=0.02)
    # Between loads seen: the load model; beyond them: friction held at the heaviest,
    # the stiffness carried by the spring model's slope.
    m10, m50 = (loads[m]["friction.coulomb_pos_nm"].value for m in (10.0, 50.0))
    assert rig.at_mass(20.0).friction.coulomb_pos_nm == pytest.approx(m10 + (m50 - m10) / 4)
    assert rig.at_mass(100.0).friction.coulomb_pos_nm == pytest.approx(m50)
    k50 = loads[50.0]["buffer.stiffness_n_per_rad"].value
    assert rig.at_mass(100.0).buffer_stiffness_n_per_rad == pytest.approx(
        k50 + 50.0 * 9.8 * 0.0086 / 0.141)
    rows = {r["parameter"]: r for r in describe_plant(rig, doc, 100.0)}
    assert rows["friction.coulomb_pos_nm"]["source"] == \
        "linear load model, held at 50 kg, the nearest load seen"
    assert "by the spring model" in rows["buffer.stiffness_n_per_rad"]["source"]
    assert rows["friction.viscous_nm_s_per_rad"]["source"] == \
        "identified, pooled over 10, 30, 50 kg"
    assert rows["friction.stribeck_pos_nm"]["source"] == "configured"
    assert rows["buffer.stiffness_n_per_rad"]["value"] == rig.at_mass(100.0) \
        .buffer_stiffness_n_per_rad
    # The validation's Monte Carlo draws (reports.validate) move every load's friction
    # within that load's interval, never below zero.
    models = doc.load_models["friction.coulomb_pos_nm"]
    for draw in _draws(doc, 8, seed=3):
        drawn = rig_with(cfg.rig, doc, draw)
        for mass, (lo, hi) in zip(models["knots_kg"], models["ci95"], strict=True):
            assert lo - 1e-12 <= drawn.at_mass(mass).friction.coulomb_pos_nm <= hi + 1e-12


def test_the_nightly_on_three_loads_is_judged_by_validation(three_loads, tmp_path, small):
    # Issue 16: the nightly on that day passes or fails on validation, never on an
    # identified value (it stopped with "[friction] stribeck_pos_nm = -2.396 ...").
    from lowg.pipeline.nightly import run_nightly

    folder, *_ = three_loads
    code, run = run_nightly(tmp_path / "runs", logs=folder, overrides=small)
    doc = json.loads((run / "identify" / "identified.json").read_text())
    assert [x["load_mass_kg"] for x in doc["loads"]] == [10.0, 30.0, 50.0]
    validation = json.loads((run / "validate" / "validation.json").read_text())
    # The seeds fix the outcome: with the lab's criteria of the small nightly, it deploys.
    assert (code, validation["passed"]) == (0, True)


def test_another_rig_two_loads_asymmetric_friction_growing_with_the_load(tmp_path):
    # Issue 16, must show 4: rigs we do not see. Asymmetric Coulomb friction growing with
    # the load (0.8 -> 1.6 winding, 1.1 -> 2.0 unwinding), viscous 0.12, rod damping 1,
    # ripple 5e-4 with an order-6 harmonic of 0.15 N m, at 20 and 45 kg.
    rig = ["friction.viscous_nm_s_per_rad=0.12", "buffer.rod_damping_n_m_s_per_rad=1.0",
           "ripple.noise_power=5e-4",
           "ripple.harmonics=[{order=6, amplitude_nm=0.15, phase_rad=1.0}]"]
    paths, truth = simulate_day(tmp_path, {20.0: [*rig, *coulomb_sets(0.8, 1.1)],
                                           45.0: [*rig, *coulomb_sets(1.6, 2.0)]}, seed=5)
    result = identify_paths(paths)
    assert_per_load(result, truth)
    assert result.load_models["friction.coulomb_neg_nm"]["kind"] == "linear"
    assert [h["order"] for h in result.ripple_harmonics] == [6]
    assert result.ripple_harmonics[0]["amplitude_nm"] == pytest.approx(0.15, rel=0.1)


def test_simulate_day_then_identify_finds_the_buffer(tmp_path):
    # Issue 16, must show 2: the project's own multi-load day, through the command line.
    day = tmp_path / "day"
    lowg = [sys.executable, "-m", "lowg"]
    sim = subprocess.run([*lowg, "simulate", "--day", str(day), "--masses", "10,30,50",
                          "--duration", "8", "--set", "scenarios.sweep_ramp_m_s2=0.3"],
                         capture_output=True, text=True, check=False)
    assert sim.returncode == 0, sim.stderr
    run = subprocess.run([*lowg, "identify", *map(str, sorted(day.glob("*.mcap"))), "--out",
                          str(tmp_path / "out")], capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr
    doc = json.loads((tmp_path / "out" / "identified.json").read_text())
    cfg = load_config()
    for entry in doc["loads"]:
        p = cfg.rig.at_mass(entry["load_mass_kg"])
        for key, truth in (("buffer.inertia_kg_m", p.buffer_inertia_kg_m),
                           ("buffer.damping_n_s_per_rad", p.buffer_damping_n_s_per_rad),
                           ("buffer.stiffness_n_per_rad", p.buffer_stiffness_n_per_rad)):
            est = entry["parameters"][key]
            assert est["identified"], (key, est)
            assert est["value"] == pytest.approx(truth, rel=TOLERANCES[key])
    assert doc["load_models"]["buffer.stiffness_n_per_rad"]["agrees_with_spring_model"]
    assert "buffer.stiffness_n_per_rad over the loads: linear" in run.stdout


def test_a_recording_given_twice_is_used_once(tmp_path):
    # Issue 15, item 5: the same file twice, a copy of it, or a recording of the same rig
    # and experiment over an overlapping log time: used once, reported, intervals as for
    # one (they were narrowed by sqrt 2).
    cfg = load_config()
    a = simulate_experiment(cfg.experiments(), "friction_sweep", 30.0, tmp_path / "a.mcap",
                            duration_s=20.0, seed=1)
    copy_of_a = shutil.copy(a, tmp_path / "copy.mcap")
    other = simulate_experiment(cfg.experiments(), "friction_sweep", 30.0, tmp_path / "b.mcap",
                                duration_s=15.0, seed=2, start_ns=EPOCH_NS + 5 * 10**9)
    once = identify_paths([a])
    for given, why in (([a, a], "the same content"), ([a, copy_of_a], "the same content"),
                       ([other, a], "over an overlapping log time")):
        result = identify_paths(given)
        assert result.parameters == once.parameters
        (dup,) = result.diagnostics["duplicates"]
        assert why in dup["why"]
        assert dup["same_as"] == str(a)
    # Another experiment over the same log time (lowg simulate --experiment writes every
    # file from one start time) is not a duplicate.
    excitation = simulate_experiment(cfg.experiments(), "buffer_excitation", 30.0,
                                     tmp_path / "c.mcap", duration_s=10.0, seed=3)
    assert identify_paths([a, excitation]).diagnostics["duplicates"] == []
    run = subprocess.run([sys.executable, "-m", "lowg", "identify", str(a),
                          str(copy_of_a), "--out", str(tmp_path / "out")], capture_output=True,
                         text=True, check=False)
    assert run.returncode == 0, run.stderr
    assert f"left out {copy_of_a}: the same content as {a}" in run.stdout
    doc = json.loads((tmp_path / "out" / "identified.json").read_text())
    assert doc["diagnostics"]["duplicates"][0]["recording"] == str(copy_of_a)


@pytest.mark.parametrize(("value", "ci", "why"), [
    (-2.396, (-3.0, -1.8), "not above zero"), (0.4, (-0.1, 0.9), "not above zero"),
    (0.4, (0.1, 0.55), "wider than its value"), (0.0, (0.0, 0.0), "not above zero")])
def test_a_value_no_rig_can_have_is_not_identified(value, ci, why):
    est = Estimate(value, ci, "N m", True, ("a.mcap",)).checked(0.25, "configured value kept")
    assert not est.identified
    assert est.value == 0.25
    assert est.ci95 is None
    assert why in est.note
    good = Estimate(0.4, (0.3, 0.5), "N m", True)
    assert good.checked(0.25, "kept") is good


def test_stribeck_that_is_not_there_is_not_identified(tmp_path):
    # A slow sweep on a rig without a Stribeck excess: the term can be fitted, comes out at
    # or near zero with an interval reaching it, and is reported not identified with the
    # configured value kept (it reached the validation as -2.4 N m, issue 16).
    cfg = load_config(overrides=["friction.stribeck_velocity_rad_s=0.4", "scenarios."
                                 "sweep_speeds_m_s=[0.02, 0.04, 0.08, 0.2, -0.02, -0.04, -0.08,"
                                 " -0.2]"])
    path = simulate_experiment(cfg.experiments(), "friction_sweep", 30.0,
                               tmp_path / "slow.mcap", duration_s=60.0, seed=4)
    result = identify_paths([path], cfg)
    for key in ("friction.stribeck_pos_nm", "friction.stribeck_neg_nm"):
        est = result.parameters[key]
        assert not est.identified, (key, est)
        assert est.value == 0.0
        assert "not above zero" in est.note or "wider than its value" in est.note
    assert result.parameters["friction.coulomb_pos_nm"].value == pytest.approx(2.0, rel=0.03)


def test_an_older_file_with_an_interval_below_zero_is_never_handed_on(three_loads, cfg):
    # A lowg-identified/1 file of the version before (one load): its Stribeck interval
    # reaches below zero. It is read; the value stays out of the rig and of the draws.
    doc = three_loads[3]
    old = {"format": "lowg-identified/1", "parameters": copy.deepcopy(doc["parameters"]),
           "ripple_harmonics": [], "buffer": {"load_mass_kg": 50.0}, "diagnostics": {}}
    old["parameters"]["friction.stribeck_pos_nm"] |= {"value": 0.1, "ci95": [-2.4, 2.6],
                                                       "identified": True}
    old = IdentifiedRig.from_dict(check_identified(old, "old.json"))
    doc = IdentifiedRig.from_dict(doc)
    assert "friction.stribeck_pos_nm" not in model_parameters(old)
    for draw in _draws(old, 16, seed=1):
        assert "friction.stribeck_pos_nm" not in draw
        rig_with(cfg.rig, old, draw).at_mass(10.0)
    # At the load its stiffness holds at, the /1 file gives the /2 file's stiffness.
    new = rig_with(cfg.rig, doc)
    assert rig_with(cfg.rig, old).at_mass(50.0).buffer_stiffness_n_per_rad == \
        new.at_mass(50.0).buffer_stiffness_n_per_rad


@pytest.mark.parametrize(("change", "message"), [
    (lambda d: d["load_models"]["friction.coulomb_pos_nm"].update(values=[-1.0, 2.9]),
     "load_models.friction.coulomb_pos_nm values [-1.0, 2.9] are not one positive number"),
    (lambda d: d["load_models"]["friction.coulomb_pos_nm"].update(knots_kg=[50.0, 10.0]),
     "load_models.friction.coulomb_pos_nm knots_kg [50.0, 10.0] is not increasing"),
    (lambda d: d["load_models"].update({"motor.inertia_kg_m2": {}}),
     "load_models.motor.inertia_kg_m2 is not a parameter that can depend on the load"),
    (lambda d: d["loads"][1].pop("load_mass_kg"), "loads[1] is not {load_mass_kg, parameters}"),
    (lambda d: d["loads"][0]["parameters"]["buffer.inertia_kg_m"].update(value="big"),
     "loads[0].parameters.buffer.inertia_kg_m value 'big' is not a number or null"),
])
def test_a_damaged_identified_file_is_named_with_its_key(three_loads, tmp_path, change,
                                                         message):
    from lowg.identify import read_identified

    doc = copy.deepcopy(three_loads[3])
    change(doc)
    path = tmp_path / "identified.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(DocumentError, match="^" + str(path).replace("/", r"\/") + ": "
                       + message.replace("[", r"\[").replace("{", r"\{")):
        read_identified(path)


def test_intervals_on_the_demo_days_durations(tmp_path):
    # Issue 15, item 10, the small check (bench/identification.py --coverage has the full
    # one): 20 demo days (6 s each experiment). The friction sweep spans under two drum
    # revolutions, too little to tell an angle-locked ripple from friction or noise:
    # friction and ripple come without an interval. The buffer's intervals hold the truth
    # in 17 of 20 days or more.
    hits = dict.fromkeys(("buffer.inertia_kg_m", "buffer.damping_n_s_per_rad",
                          "buffer.stiffness_n_per_rad"), 0)
    for seed in range(20):
        paths, truth = simulate_day(tmp_path / str(seed), {30.0: [
            "scenarios.sweep_ramp_m_s2=0.3"]}, DEMO, seed=seed)
        result = identify_paths(paths)
        for key in ("friction.coulomb_pos_nm", "friction.viscous_nm_s_per_rad",
                    "ripple.noise_power"):
            est = result.parameters[key]
            assert est.identified, (key, est)
            assert est.ci95 is None
            assert "drum revolutions" in est.note
        for key in hits:
            hits[key] += result.parameters[key].covers(truth[30.0][key])
    assert min(hits.values()) >= 17, hits
    assert np.isclose(result.parameters["friction.coulomb_pos_nm"].value, 2.0, rtol=0.03)
