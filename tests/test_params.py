"""Rig parameters against section 3.1 of Cao et al. (2023), and config validation."""

import subprocess
import sys

import numpy as np
import pytest

from lowg.pipeline.config import DEFAULT_RIG_CONFIG, load_config
from lowg.rig import BufferOverride, ConfigError, LoadCurve
from lowg.rig.parameters import PARAMETERS
from lowg.rig.stress import stress_cases


def test_springs_section_3_1(cfg):
    # Section 3.1: K2 = 0.688 N/mm; 50 kg: K1 = 2.506 N/mm, K_h = 68.92 N/rad; 10 kg:
    # K_h = 45 N/rad (section 4.3). g = 9.8. Tolerance 0.1 %.
    p50, p10 = cfg.rig.at_mass(50.0), cfg.rig.at_mass(10.0)
    assert p50.k2_n_per_m == pytest.approx(688.0, rel=1e-3)
    assert p50.k1_n_per_m == pytest.approx(2506.0, rel=1e-3)
    assert p50.buffer_stiffness_n_per_rad == pytest.approx(68.92, rel=1e-3)
    assert p10.buffer_stiffness_n_per_rad == pytest.approx(45.0, rel=1e-3)
    # Eq. (14): J_h = 0.154, eta_h = 3.846 (printed to three decimals).
    assert p50.buffer_inertia_kg_m == pytest.approx(0.154, abs=5e-4)
    assert p50.buffer_damping_n_s_per_rad == pytest.approx(3.846, abs=5e-4)


def test_preload_holds_the_weight(cfg):
    # T_p = (K1 l_b l_c - K2 l_f l_e)/l_a must equal m g at every load (closed form).
    geo = cfg.rig.buffer
    for m in np.linspace(10, 100, 7):
        p = cfg.rig.at_mass(float(m))
        tp = (p.k1_n_per_m * geo.ob_length_m * geo.c_x_m
              - p.k2_n_per_m * geo.f_length_m * geo.e_x_m) / geo.rod_length_m
        assert tp == pytest.approx(m * 9.8, rel=1e-12)


@pytest.mark.parametrize(("k_h", "m0"), [(40.0, 10.0), (68.92, 50.0), (120.0, 30.0)])
def test_measured_stiffness_carried_by_spring_model(cfg, k_h, m0):
    # An identified K_h at m0 moves with the load as the derived one does: only K1 changes,
    # so K_h(m) - K_h(m0) equals the derived difference exactly.
    rig = cfg.rig
    measured = type(rig)(**{**rig.__dict__, "buffer_override": BufferOverride(
        stiffness_n_per_rad=k_h, stiffness_load_mass_kg=m0)})
    for m in (10.0, 35.0, 80.0):
        derived_shift = (rig.at_mass(m).buffer_stiffness_n_per_rad
                         - rig.at_mass(m0).buffer_stiffness_n_per_rad)
        assert measured.at_mass(m).buffer_stiffness_n_per_rad == pytest.approx(
            k_h + derived_shift, rel=1e-12)


@pytest.mark.parametrize("p", PARAMETERS, ids=lambda p: p.name)
def test_each_registered_parameter_reaches_the_plant_where_it_says(cfg, p):
    # rig.parameters is the one list: a value given by its name (as identification writes
    # it) must come out of the plant of every load by its plant field, exactly, and leave
    # every other registered value as it was; a value that holds at a load only (no config
    # field) goes in as a load curve and is refused as a single value.
    if not p.model:
        return
    value = 2.625 * (p.of(cfg.rig.at_mass(30.0)) or 0.25)  # within its range (a lag: 2.6 ms)
    if p.config_field is None:
        with pytest.raises(ConfigError, match=p.name):
            cfg.rig.with_identified({p.name: value})
        rig = cfg.rig.with_identified({}, load_curves=(LoadCurve(p.name, (20.0, 40.0),
                                                                 (value, 2 * value)),))
        expect = {20.0: value, 30.0: 1.5 * value, 40.0: 2 * value}
    else:
        rig = cfg.rig.with_identified({p.name: value})
        expect = dict.fromkeys((10.0, 30.0, 50.0), value)
    for mass, v in expect.items():
        plant, before = rig.at_mass(mass), cfg.rig.at_mass(mass)
        assert p.of(plant) == pytest.approx(v, rel=1e-15)
        assert [q.of(plant) for q in PARAMETERS if q.model and q is not p] == \
            [q.of(before) for q in PARAMETERS if q.model and q is not p]


def test_stress_spreads_scale_the_registered_parameters_of_their_group(cfg):
    # friction+-: every friction term times 1 +- spread, nothing else; damping+-: the buffer
    # damping (the registry's spread groups), at the configured 0.3.
    plant = cfg.rig.at_mass(30.0).replace(friction=cfg.rig.friction.__class__(
        2.0, 1.5, 0.05, 0.4, 0.3))
    cases = {c.name: c.plant for c in stress_cases(plant, cfg.stress)}
    for group in ("friction", "damping"):
        for sign, name in ((-1, "-"), (1, "+")):
            stressed = cases[f"{group}{name}"]
            for q in PARAMETERS:
                factor = 1 + sign * 0.3 if q.spread == group else 1.0
                assert q.of(stressed) == pytest.approx(q.of(plant) * factor, rel=1e-15), q.name


def test_the_model_error_suite_moves_every_group_in_eight_sign_patterns(cfg):
    # Issue 22, item 4: for a model-based family, friction and damping at +-30 % and the
    # rest of the identified model (the buffer's inertia and stiffness) at +-5 %, together,
    # in each of the 8 sign patterns; an identified interval wider than a spread widens it.
    # The suite holds friction and damping at their spreads: it replaces their four cases.
    plant = cfg.rig.at_mass(30.0)
    plain = [c.name for c in stress_cases(plant, cfg.stress)]
    cases = {c.name: c.plant for c in stress_cases(plant, cfg.stress, {"model": 0.08},
                                                   model_error=True)}
    suite = [n for n in cases if n.startswith("model_error_")]
    assert [n for n in cases if n not in suite] == [
        n for n in plain if n[:-1] not in ("friction", "damping")]
    assert len(plain) == len(cases) - len(suite) + 4
    assert len(suite) == len(set(suite)) == 8
    spread = {"friction": 0.3, "damping": 0.3, "model": 0.08}
    for name in suite:
        signs = dict(zip(("friction", "damping", "model"), name[-5::2], strict=True))
        assert name[len("model_error_"):][::2] == "fdm"
        for q in PARAMETERS:
            k = (1 + (spread[q.spread] if signs[q.spread] == "+" else -spread[q.spread])
                 if q.spread else 1.0)
            assert q.of(cases[name]) == pytest.approx(q.of(plant) * k, rel=1e-15), (name, q)
    assert {q.name for q in PARAMETERS if q.spread == "model"} == {
        "buffer.inertia_kg_m", "buffer.stiffness_n_per_rad"}


def test_mass_outside_range_is_rejected(cfg):
    with pytest.raises(ConfigError, match=r"mass_kg=120.0 is outside 10..100 kg"):
        cfg.rig.at_mass(120.0)


def _write_config(tmp_path, old, new):
    text = DEFAULT_RIG_CONFIG.read_text()
    assert old in text
    path = tmp_path / "rig.toml"
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize(("old", "new", "message"), [
    ("coulomb_pos_nm = 2.0", "coulomb_pos_nm = -1.0",
     r"\[friction\] coulomb_pos_nm = -1.0 is outside 0..1000 N m"),
    ("resistance_ohm = 1.85", "resistance_ohm = 0.0",
     r"\[motor\] resistance_ohm = 0.0 is outside \(0..1000 ohm"),
    ("noise_power = 3e-4", "noise_power = \"big\"", r"ripple.noise_power = 'big' is not a number"),
    ("drum_radius_m = 0.1", "drum_radius_mm = 100", r"\[motor\] unknown key 'drum_radius_mm'"),
    ("[friction]", "[frictions]", r"unknown table \[frictions\]"),
    ("dead_zone_rule = \"literal\"", "dead_zone_rule = \"maybe\"", r"dead_zone_rule = 'maybe'"),
])
def test_bad_config_value_names_file_key_and_range(tmp_path, old, new, message):
    path = _write_config(tmp_path, old, new)
    with pytest.raises(ConfigError, match=message) as info:
        load_config(path)
    assert str(info.value).startswith(str(path))
    assert "\n" not in str(info.value)


def test_bad_config_through_cli_is_one_line_exit_2(tmp_path):
    path = _write_config(tmp_path, "inductance_h = 3.8e-3", "inductance_h = -3.8e-3")
    run = subprocess.run([sys.executable, "-m", "lowg", "model", "--mass", "50",
                          "--config", str(path)], capture_output=True, text=True, check=False)
    assert run.returncode == 2
    assert run.stdout == ""
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "inductance_h = -0.0038 is outside (0..10 H" in lines[0]
    assert "Traceback" not in run.stderr
