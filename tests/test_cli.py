"""The lowg command line, through subprocess as a user runs it."""

import json
import subprocess
import sys

import pytest


def lowg(*args):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True,
                          text=True, check=False)


def test_model_json_carries_the_contract():
    run = lowg("model", "--mass", "50", "--json")
    assert run.returncode == 0, run.stderr
    doc = json.loads(run.stdout)
    assert doc["mass_kg"] == 50.0
    assert doc["k1_n_per_m"] == pytest.approx(2506.0, rel=1e-3)
    assert doc["k2_n_per_m"] == pytest.approx(688.0, rel=1e-3)
    assert doc["buffer"]["stiffness_n_per_rad"] == pytest.approx(68.92, rel=1e-3)
    assert doc["buffer"]["inertia_kg_m"] == pytest.approx(0.154, abs=5e-4)
    assert doc["buffer"]["damping_n_s_per_rad"] == pytest.approx(3.846, abs=5e-4)
    for name, order in (("tf_torque_over_voltage", 4), ("tf_torque_over_voltage_minimal", 3),
                        ("tf_buffer", 2)):
        assert len(doc[name]["den"]) == order + 1
    assert doc["tf_buffer"]["num"][-1] == pytest.approx(-530.1, rel=5e-3)


def test_model_text_mentions_the_load():
    run = lowg("model", "--mass", "10")
    assert run.returncode == 0
    assert "K_h 45.0150 N/rad" in run.stdout


@pytest.mark.parametrize(("args", "message"), [
    (("model", "--mass", "500"), "mass_kg=500.0 is outside 10..100 kg"),
    (("model", "--mass", "50", "--config", "/nonexistent/rig.toml"),
     "/nonexistent/rig.toml: no such config file"),
    (("tune", "--jobs", "0", "--out", "/tmp/never"),
     "argument --jobs: '0' is not a whole number of at least 1"),
])
def test_user_mistakes_are_one_line_exit_2(args, message):
    run = lowg(*args)
    assert run.returncode == 2
    assert run.stderr.strip() == f"lowg: error: {message}"
