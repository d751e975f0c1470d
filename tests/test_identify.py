"""Identification against the known truth of simulated recordings, over spreads of values."""

import subprocess
import sys

import numpy as np
import pytest

from lowg.identify import identify
from lowg.pipeline.config import load_config
from lowg.recording import read_recording
from lowg.rig.experiments import EPOCH_NS, simulate_experiment

DAY = {"friction_sweep": 60.0, "buffer_excitation": 30.0, "disturbance": 10.0}


def identify_day(tmp_path, overrides=(), seed=0, mass=50.0, day=DAY):
    """Simulate the day's recordings with these true values, read them back, identify."""
    cfg = load_config(overrides=overrides)
    recs = []
    for k, (experiment, duration) in enumerate(day.items()):
        path = tmp_path / f"{experiment}_{seed}.mcap"
        simulate_experiment(cfg.experiments(), experiment, mass, path, duration_s=duration,
                            seed=1000 * seed + k, start_ns=EPOCH_NS + k * 3600 * 10**9)
        recs.append(read_recording(path, cfg.recording))
    result, _ = identify(recs, cfg.rig, cfg.identify)
    truth = {}
    for r in recs:
        truth |= r.truth
    return result, truth


TOLERANCES = {  # issue 4: relative tolerance of each identified value
    "friction.coulomb_pos_nm": 0.03, "friction.coulomb_neg_nm": 0.03,
    "friction.viscous_nm_s_per_rad": 0.10, "buffer.damping_n_s_per_rad": 0.05,
    "buffer.stiffness_n_per_rad": 0.02, "buffer.inertia_kg_m": 0.10, "ripple.noise_power": 0.20}


def assert_recovered(result, truth, loose=()):
    for key, rel in TOLERANCES.items():
        est = result.parameters[key]
        assert est.identified, key
        if key in loose:
            # Statistically out of reach of the 10 % (see the low case): the interval must
            # hold the truth and the error stay within twice the tolerance.
            assert est.covers(truth[key]), (key, est.ci95, truth[key])
            assert est.value == pytest.approx(truth[key], rel=2 * rel), key
        else:
            assert est.value == pytest.approx(truth[key], rel=rel), key


def test_default_day_recovers_the_truth(tmp_path):
    # The paper's rig, default sensor noise: 60 s sweep, 30 s buffer excitation, 10 s
    # disturbance at 50 kg.
    result, truth = identify_day(tmp_path)
    assert_recovered(result, truth)
    assert result.ripple_harmonics == ()  # the paper's ripple has none
    assert result.buffer_load_mass_kg == 50.0


SPREAD = [  # other rigs: Coulomb 0.5-5 N m, up to 30 % asymmetric, viscous 0.01-0.2,
    # rod damping 0.1-2 N m s/rad, ripple power 1e-4..1e-3, a harmonic of 0.1 N m or more
    ["friction.coulomb_pos_nm=0.5", "friction.coulomb_neg_nm=0.65",
     "friction.viscous_nm_s_per_rad=0.01", "buffer.rod_damping_n_m_s_per_rad=0.1",
     "ripple.noise_power=1e-4", "ripple.harmonics=[{order=6, amplitude_nm=0.1, phase_rad=0.5}]"],
    ["friction.coulomb_pos_nm=5.0", "friction.coulomb_neg_nm=3.5",
     "friction.viscous_nm_s_per_rad=0.2", "buffer.rod_damping_n_m_s_per_rad=2.0",
     "ripple.noise_power=1e-3", "ripple.harmonics=[{order=3, amplitude_nm=0.3, phase_rad=-1.0}]"],
    ["friction.coulomb_pos_nm=1.2", "friction.coulomb_neg_nm=1.5",
     "friction.viscous_nm_s_per_rad=0.1", "buffer.rod_damping_n_m_s_per_rad=1.0",
     "ripple.noise_power=5e-4",
     "ripple.harmonics=[{order=12, amplitude_nm=0.15, phase_rad=2.0}, "
     "{order=1, amplitude_nm=0.2, phase_rad=0.0}]"],
]


@pytest.mark.parametrize("overrides", SPREAD, ids=["low", "high", "mid"])
def test_spread_of_true_values(tmp_path, overrides):
    # At viscous 0.01 N m s/rad the 60 s sweep's 95 % interval is +-18 % (ripple std
    # 0.14 N m, 12 thousand independent 5 ms holds, speeds within +-3 rad/s): 10 % is not
    # reachable there, so that one value is held to its interval and 20 %.
    result, truth = identify_day(tmp_path, overrides, seed=7)
    loose = ("friction.viscous_nm_s_per_rad",) if truth[
        "friction.viscous_nm_s_per_rad"] < 0.02 else ()
    assert_recovered(result, truth, loose)
    found = {h["order"]: h for h in result.ripple_harmonics}
    k = 0
    while f"ripple.harmonic.{k}.order" in truth:
        order = int(truth[f"ripple.harmonic.{k}.order"])
        assert order in found, (order, found)
        assert found[order]["amplitude_nm"] == pytest.approx(
            truth[f"ripple.harmonic.{k}.amplitude_nm"], rel=0.10)
        k += 1
    assert len(found) == k  # no spurious harmonics


@pytest.mark.slow  # twenty days identified (a minute): the full suite's, not the quick loop's
def test_intervals_cover_the_truth_in_17_of_20_seeds(tmp_path):
    # 95 % intervals: each parameter's covers its true value in at least 17 of 20 seeds.
    keys = [k for k in TOLERANCES]
    hits = dict.fromkeys(keys, 0)
    for seed in range(20):
        result, truth = identify_day(tmp_path, seed=100 + seed)
        for k in keys:
            hits[k] += result.parameters[k].covers(truth[k])
    assert min(hits.values()) >= 17, hits


def test_what_the_recordings_cannot_determine_is_reported_not_fitted(tmp_path):
    # A hold only: no friction, ripple or buffer from it; the configured values are kept
    # and marked. A sweep at one low speed each way: Coulomb, but not the viscous term.
    # The loop's delay does show in a hold: the ripple keeps the voltage moving.
    result, _ = identify_day(tmp_path, day={"hold": 10.0})
    cfg = load_config()
    delay = result.parameters.pop("loop.delay_periods")
    assert delay.identified
    assert delay.ci95[0] - 0.01 <= cfg.rig.loop.delay_periods <= delay.ci95[1] + 0.01
    for key, est in result.parameters.items():
        assert not est.identified, key
        assert est.ci95 is None
        assert "not identified" in est.note or "no recording" in est.note or (
            "no braked" in est.note), (key, est.note)
    assert result.parameters["friction.coulomb_pos_nm"].value == cfg.rig.friction.coulomb_pos_nm
    slow = ["scenarios.sweep_speeds_m_s=[0.03, -0.03]"]  # 0.3 rad/s each way, nothing else
    result, _ = identify_day(tmp_path, slow, day={"friction_sweep": 30.0})
    assert result.parameters["friction.coulomb_pos_nm"].identified
    assert not result.parameters["friction.viscous_nm_s_per_rad"].identified
    assert not result.parameters["buffer.stiffness_n_per_rad"].identified


def test_a_recording_that_contradicts_its_experiment_is_an_error(tmp_path):
    # A friction sweep labelled buffer_excitation: one line naming the file, exit 2.
    from lowg.recording import read_topics, write_recording

    cfg = load_config()
    src = simulate_experiment(cfg.experiments(), "friction_sweep", 30.0,
                              tmp_path / "sweep.mcap", duration_s=30.0)
    raw = read_topics(src, cfg.recording.fields())
    topics = {t: (d.log_time_ns, {f: v for f, v in d.values.items() if not np.all(np.isnan(v))})
              for t, d in raw.topics.items()}
    wrong = write_recording(tmp_path / "wrong.mcap", topics,
                            {**raw.metadata["rig"], "experiment": "buffer_excitation"})
    run = subprocess.run([sys.executable, "-m", "lowg", "identify", str(wrong),
                          "--out", str(tmp_path / "out")], capture_output=True, text=True,
                         check=False)
    assert run.returncode == 2
    assert run.stderr.strip() == (f"lowg: error: {wrong}: experiment is buffer_excitation but "
                                  "the drum turns (a braked drum does not)")
    assert not (tmp_path / "out" / "identified.json").exists()


def test_stribeck_is_identified_where_the_drum_slides_slowly(tmp_path):
    # A sweep with slow steps (0.2 to 2 rad/s) on a rig with a Stribeck excess: both
    # directions found within 15 % (a term that trades with Coulomb and viscous friction
    # near stick); the default sweep, never slower than 0.5 rad/s, leaves it unidentified.
    stribeck = ["friction.stribeck_pos_nm=0.6", "friction.stribeck_neg_nm=0.4",
                "friction.stribeck_velocity_rad_s=0.4",
                "scenarios.sweep_speeds_m_s=[0.02, 0.04, 0.08, 0.2, -0.02, -0.04, -0.08, -0.2]"]
    result, truth = identify_day(tmp_path, stribeck, seed=3, day={"friction_sweep": 60.0})
    for key in ("friction.stribeck_pos_nm", "friction.stribeck_neg_nm",
                "friction.coulomb_pos_nm", "friction.coulomb_neg_nm"):
        assert result.parameters[key].identified, key
        assert result.parameters[key].value == pytest.approx(truth[key], rel=0.15), key
    result, _ = identify_day(tmp_path, seed=3, day={"friction_sweep": 60.0})
    assert not result.parameters["friction.stribeck_pos_nm"].identified
    assert "below 0.2 rad/s" in result.parameters["friction.stribeck_pos_nm"].note


@pytest.mark.parametrize(("delay", "lag_s"), [(0.0, 0.0), (1.3, 0.001), (2.0, 0.002)])
def test_the_loop_delay_is_identified_from_the_computed_voltage_and_the_current(
        tmp_path, delay, lag_s):
    # Issue 10, item 6: recordings of a rig with another delay (and force-sensor lag) than
    # the configured one, identified with the default config: the delay's 95 % interval
    # holds the truth and is narrower than a tenth of a period; the configured value does
    # not leak in.
    truth = load_config(overrides=[f"loop.delay_periods={delay}",
                                   f"loop.force_sensor_lag_s={lag_s}"])
    cfg = load_config()
    recs = []
    for k, (experiment, duration) in enumerate({"friction_sweep": 20.0,
                                                "disturbance": 6.0}.items()):
        path = tmp_path / f"{experiment}.mcap"
        simulate_experiment(truth.experiments(), experiment, 30.0, path, duration_s=duration,
                            seed=k, start_ns=EPOCH_NS + k * 3600 * 10**9)
        recs.append(read_recording(path, cfg.recording))
    result, _ = identify(recs, cfg.rig, cfg.identify)
    est = result.parameters["loop.delay_periods"]
    assert est.identified
    assert est.ci95[0] - 1e-9 <= delay <= est.ci95[1] + 1e-9, est
    assert est.ci95[1] - est.ci95[0] < 0.1
    assert abs(est.value - delay) < 0.05
    # ... and it is the delay the tables are then tuned and validated for.
    from lowg.identify.result import rig_with

    assert rig_with(cfg.rig, result).loop.delay_periods == est.value


@pytest.mark.parametrize(("force_lag_s", "accel_lag_s", "damping"),
                         [(0.0, 0.0, 0.5), (6e-4, 1.8e-3, 0.3), (2.2e-3, 3e-4, 0.8)])
def test_the_sensors_lags_are_identified_from_the_buffer_excitation(
        tmp_path, force_lag_s, accel_lag_s, damping):
    # Issue 21: a rig whose force sensor and accelerometer lag otherwise than the configured
    # 1 ms, identified with the default config from a 30 s braked-drum excitation. The force
    # lag's interval is about +-0.14 ms there, the accelerometer's +-0.01 ms (plus up to
    # 0.04 ms of the simulator's own sampling of the load's acceleration, measured near zero
    # lag); tolerances 0.3 and 0.1 ms. The buffer damping stays within its tolerance.
    truth = load_config(overrides=[f"loop.force_sensor_lag_s={force_lag_s}",
                                   f"loop.accel_sensor_lag_s={accel_lag_s}",
                                   f"buffer.rod_damping_n_m_s_per_rad={damping}"])
    cfg = load_config()
    path = tmp_path / "buffer_excitation.mcap"
    simulate_experiment(truth.experiments(), "buffer_excitation", 30.0, path, duration_s=30.0,
                        seed=7)
    rec = read_recording(path, cfg.recording)
    result, _ = identify([rec], cfg.rig, cfg.identify)
    force, accel = (result.parameters[f"loop.{k}_sensor_lag_s"] for k in ("force", "accel"))
    assert force.identified, force
    assert accel.identified, accel
    assert force.value == pytest.approx(force_lag_s, abs=3e-4), force
    assert accel.value == pytest.approx(accel_lag_s, abs=1e-4), accel
    assert force.ci95[1] - force.ci95[0] < 4e-4
    damping_est = result.parameters["buffer.damping_n_s_per_rad"]
    assert damping_est.value == pytest.approx(rec.truth["buffer.damping_n_s_per_rad"], rel=0.05)
    from lowg.identify.result import rig_with

    loop = rig_with(cfg.rig, result).loop  # the lags the tables are tuned and validated for
    assert (loop.force_sensor_lag_s, loop.accel_sensor_lag_s) == (force.value, accel.value)


def test_without_a_buffer_excitation_the_configured_lags_are_kept(tmp_path):
    result, _ = identify_day(tmp_path, day={"friction_sweep": 20.0})
    for key in ("loop.force_sensor_lag_s", "loop.accel_sensor_lag_s"):
        est = result.parameters[key]
        assert not est.identified
        assert est.value == 1e-3 == load_config().rig.loop.force_sensor_lag_s
        assert "no braked-drum buffer excitation" in est.note


def test_without_the_computed_voltage_the_configured_delay_is_kept(tmp_path):
    # A braked buffer excitation logs no /rig/controller: the delay cannot show.
    result, _ = identify_day(tmp_path, day={"buffer_excitation": 10.0})
    est = result.parameters["loop.delay_periods"]
    assert not est.identified
    assert est.value == load_config().rig.loop.delay_periods
    assert "/rig/controller u_v" in est.note


def _checked_day(tmp_path, truth, cfg, seed: int):
    """A friction sweep (30 s), a disturbance (6 s) and a buffer excitation (10 s) at 30 kg
    simulated with ``truth``, read with ``cfg``, and identified with it: (recordings,
    (result, fit data))."""
    recs = []
    for k, (experiment, duration) in enumerate({"friction_sweep": 30.0, "disturbance": 6.0,
                                                "buffer_excitation": 10.0}.items()):
        path = tmp_path / f"{experiment}.mcap"
        simulate_experiment(truth.experiments(), experiment, 30.0, path, duration_s=duration,
                            seed=seed + k, start_ns=EPOCH_NS + k * 3600 * 10**9)
        recs.append(read_recording(path, cfg.recording))
    return recs, identify(recs, cfg.rig, cfg.identify, cfg.simulator)


def test_the_identified_model_predicts_recordings_the_configured_one_does_not(tmp_path):
    # Issue 13, item 4: a rig whose friction and buffer differ from the config. Replayed
    # with the recorded voltage, load motion and start, the identified model predicts the
    # recorded tension better than its mean (fit >= 0 %, the check passes) and the
    # configured model far worse (fit below -100 %); the drum speed follows the load either
    # way (> 90 %); each recording also predicted by the model identified without it.
    truth = load_config(overrides=["friction.coulomb_pos_nm=3.0", "friction.coulomb_neg_nm=1.2",
                                   "friction.viscous_nm_s_per_rad=0.09",
                                   "buffer.rod_damping_n_m_s_per_rad=0.8"])
    cfg = load_config()
    recs, (result, fit_data) = _checked_day(tmp_path, truth, cfg, seed=0)
    check = result.model_check
    assert check["passed"], check
    entries = {e["recording"]: e for e in check["recordings"]}
    assert set(entries) == {"friction_sweep.mcap", "disturbance.mcap"}  # closed loop, moving
    for e in entries.values():
        assert e["fit_tension_pct"] >= 0.0
        assert e["fit_tension_pct_configured"] < -100.0
        assert e["fit_speed_pct"] > 90.0
        assert e["fit_tension_pct_held_out"] is not None
        assert 0.0 <= e["whiteness_p"] <= 1.0
    assert set(fit_data["model_check"]["recording"]) == set(entries)
    # The gate: the configured (wrong) model as if identified fails the check, naming both.
    from lowg.identify.model_check import check_model

    wrong, _ = check_model(recs, cfg.rig, cfg.rig, cfg.simulator, cfg.identify.check,
                           refit=lambda others: cfg.rig)
    assert not wrong["passed"]
    assert sorted(wrong["failing"]) == sorted(entries)


@pytest.mark.parametrize("noise_power", [2e-4, 6e-4])
def test_a_right_models_error_is_the_ripples_and_a_wrong_ones_is_not(tmp_path, noise_power):
    # Issue 21 (an unseen rig with no delay and strong ripple held for review by a right
    # model): replayed with the recorded voltage, a right model's tension error is the open
    # loop response to the ripple it does not know, which the replays with the identified
    # ripple noise measure: their ratio is 1 within 15 % whatever the ripple (its fit may
    # then be below zero), and the check passes. The configured model on the same rig (its
    # friction 40 % off) errs 3 times the ripple and more, and fails.
    truth = load_config(overrides=[
        "friction.coulomb_pos_nm=2.74", "friction.coulomb_neg_nm=1.85",
        "friction.viscous_nm_s_per_rad=0.021", "buffer.rod_damping_n_m_s_per_rad=0.38",
        f"ripple.noise_power={noise_power}", "loop.delay_periods=0.0",
        "loop.force_sensor_lag_s=0.0015"])
    cfg = load_config()
    recs, (result, _) = _checked_day(tmp_path, truth, cfg, seed=600)
    check = result.model_check
    assert check["passed"], check
    for e in check["recordings"]:
        assert 0.85 <= e["error_over_ripple"] <= 1.15, e
    from lowg.identify.model_check import check_model

    wrong, _ = check_model(recs, cfg.rig, cfg.rig, cfg.simulator, cfg.identify.check,
                           refit=lambda others: cfg.rig)
    assert not wrong["passed"]
    assert all(e["error_over_ripple"] > 3.0 for e in wrong["recordings"]), wrong
