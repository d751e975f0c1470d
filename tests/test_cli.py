"""The lowg command line, through subprocess as a user runs it."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from lowg.rig.margins import LoopModel
from lowg.rig.paper import figures
from lowg.tune.table import controller_of_row, read_gains


def lowg(*args):
    return subprocess.run([sys.executable, "-m", "lowg", *args], capture_output=True,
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


def test_a_disturbance_too_long_for_the_drive_is_one_line(tmp_path):
    # The disturbance's 0.1 m/s^2 step at 3 s speeds the load up for as long as it runs: at
    # 50 kg the 72 V drive (38 V to hold, about 24 V per m/s of back-EMF) is out of voltage
    # from about 1.4 m/s on, and the tension is lost after. The line says so, with the
    # load's speed then (the step's, v = 0.1 (t - 3) m/s, the sine adding under 0.01), and
    # nothing is written.
    out = tmp_path / "d.mcap"
    run = lowg("simulate", "--experiment", "disturbance", "--mass", "50", "--duration", "40",
               "--out", str(out))
    assert run.returncode == 2
    (line,) = run.stderr.splitlines()
    assert line.startswith("lowg: error: disturbance at 50 kg: the rig's pid loop diverged at ")
    assert "the drive at its 72 V limit with the load at " in line
    diverged_s = float(line.split("diverged at ")[1].split(" s")[0])
    speed_m_s = float(line.split("the load at ")[1].split(" m/s")[0])
    assert speed_m_s == pytest.approx(0.1 * (diverged_s - 3.0), abs=0.06)  # 2 digits
    assert speed_m_s > (72.0 - 38.0) / 24.0
    assert not out.exists()


def test_version_is_the_installed_one():
    from importlib.metadata import version

    run = lowg("--version")
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == f"lowg {version('lowg')}"


def test_python_m_lowg_runs_the_cli():
    run = subprocess.run([sys.executable, "-m", "lowg", "model", "--mass", "30", "--json"],
                         capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["weight_n"] == pytest.approx(30 * 9.8)


COMMANDS = ("model", "reproduce", "simulate", "inspect", "identify", "tune", "nightly",
            "history", "rollback", "validate", "firmware", "report")
NO_CONFIG = ("report", "history", "rollback")  # they read run folders, not the rig config


def test_reproduce_prints_the_papers_figures_beside_ours_as_the_library_computes_them(setup):
    # The command is rig.paper.figures of the default config, row for row; and its rows
    # against the paper's section 3.1 (K2 0.688, K1 2.506 N/mm at 50 kg: 0.1 %).
    run = lowg("reproduce", "--json")
    assert run.returncode == 0, run.stderr
    rows = json.loads(run.stdout)
    assert rows == [r.__dict__ for r in figures(setup)]
    by_what = {r["what"]: r for r in rows}
    assert float(by_what["K2 (N/mm)"]["ours"]) == pytest.approx(0.688, rel=1e-3)
    assert float(by_what["K1 at 50 kg (N/mm)"]["ours"]) == pytest.approx(2.506, rel=1e-3)
    text = lowg("reproduce")
    assert text.returncode == 0, text.stderr
    assert all(f"ours:  {r['ours']}" in text.stdout for r in rows)


def test_tune_as_a_command_writes_a_table_the_controller_reads_within_the_margins(tmp_path,
                                                                                  tiny, cfg):
    # `lowg tune` on the configured rig (the tiny budget): gains.json intact for the one
    # reader (its content hash), gains.csv and gains.h of that content, the JSON printed
    # is the file's, and every row's margins recomputed from the row as the controller
    # reads it keep the [margins] limits.
    out = tmp_path / "tuned"
    run = lowg("tune", *[a for o in tiny for a in ("--set", o)], "--out", str(out), "--json")
    assert run.returncode == 0, run.stderr
    table = read_gains(out / "gains.json")
    printed = json.loads(run.stdout)
    assert printed.pop("gains_json") == str(out / "gains.json")
    assert printed == table
    assert [r["mass_kg"] for r in table["rows"]] == [10.0, 50.0]
    assert f'"{table["content_sha256"]}"' in (out / "gains.h").read_text()
    csv = (out / "gains.csv").read_text().splitlines()  # the hash line, the header, the rows
    assert f"content_sha256={table['content_sha256']}" in csv[0]
    assert len(csv) == 2 + len(table["rows"])
    for row in table["rows"]:
        ctrl = controller_of_row(table, row)
        model = LoopModel(cfg.rig.at_mass(row["mass_kg"]), cfg.controller.sample_time_s)
        assert model.margins(ctrl.gains, ctrl.observer).failures(cfg.margins) == []


def test_every_subcommand_is_listed_and_tested():
    from lowg.pipeline.cli import COMMANDS as DEFINED

    assert set(DEFINED) == set(COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_help_has_a_description_examples_and_the_common_options(command):
    from lowg.pipeline.cli import COMMANDS as DEFINED

    run = lowg(command, "--help")
    assert run.returncode == 0, run.stderr
    text = " ".join(run.stdout.split())
    assert " ".join(DEFINED[command][1].split()) in text
    examples = run.stdout.split("examples:\n", 1)[1]
    assert examples.count(f"lowg {command}") >= 1
    for option in ("-v, --verbose", "-q, --quiet"):
        assert option in run.stdout
    assert ("--json" in run.stdout) == (command != "rollback")  # it prints no results
    if command not in NO_CONFIG:
        assert "--config FILE" in run.stdout
        assert "--set TABLE.KEY=VALUE" in run.stdout


def test_a_closed_pipe_is_no_traceback():
    # the reader closes before lowg writes: the write fails with EPIPE
    day = Path(__file__).resolve().parents[1] / "data" / "day"  # from any working folder
    with subprocess.Popen([sys.executable, "-m", "lowg", "inspect",
                           str(day / "hold_30kg.mcap"), "--json"], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE) as p:
        p.stdout.close()
        err = p.stderr.read().decode()
        assert p.wait(timeout=60) == 141
    assert err == ""


@pytest.mark.parametrize(("override", "message"), [
    ("friction.coulomb_pos_nm=-1", "--set friction.coulomb_pos_nm=-1: [friction] "
                                   "coulomb_pos_nm = -1.0 is outside 0..1000 N m"),
    ("friction", "--set 'friction' is not TABLE.KEY=VALUE"),
])
def test_a_bad_set_names_the_override(override, message):
    run = lowg("model", "--mass", "30", "--set", override)
    assert run.returncode == 2
    assert run.stderr.strip() == f"lowg: error: {message}"


def test_set_and_config_environment_reach_every_reader(tmp_path, monkeypatch):
    """LOWG_CONFIG is the default --config; --set applies on top of it."""
    from lowg.pipeline.config import DEFAULT_RIG_CONFIG

    other = tmp_path / "rig.toml"
    other.write_text(DEFAULT_RIG_CONFIG.read_text().replace(
        "gravity_m_s2 = 9.8", "gravity_m_s2 = 9.81"))
    monkeypatch.setenv("LOWG_CONFIG", str(other))
    doc = json.loads(lowg("model", "--mass", "10", "--json").stdout)
    assert doc["weight_n"] == pytest.approx(98.1, rel=1e-12)
    doc = json.loads(lowg("model", "--mass", "10", "--json", "--set",
                          "rig.gravity_m_s2=9.0").stdout)
    assert doc["weight_n"] == pytest.approx(90.0, rel=1e-12)
    monkeypatch.setenv("LOWG_CONFIG", str(tmp_path / "missing.toml"))
    run = lowg("model", "--mass", "10")
    assert run.stderr.strip() == f"lowg: error: {tmp_path / 'missing.toml'}: no such config file"


@pytest.mark.slow
def test_runs_environment_is_the_default_runs_folder(tmp_path, monkeypatch):
    """LOWG_RUNS names the runs folder: a file there is refused before any work (exit 2)."""
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("LOWG_RUNS", str(tmp_path / "file" / "runs"))
    run = lowg("nightly")
    assert run.returncode == 2
    assert run.stderr.strip() == (f"lowg: error: argument --runs: {tmp_path}/file/runs: cannot "
                                  f"be written, {tmp_path}/file is a file, not a folder")


def test_simulate_json_lists_what_it_wrote(tmp_path):
    run = lowg("simulate", "--experiment", "hold", "--mass", "30", "--duration", "1",
               "--out", str(tmp_path / "h.mcap"), "--json", "-q")
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout) == {"recordings": [str(tmp_path / "h.mcap")]}
    run = lowg("inspect", str(tmp_path / "h.mcap"), "--json")
    assert json.loads(run.stdout)["duration_s"] == pytest.approx(1.0, abs=2e-3)


def test_the_docs_list_the_exit_statuses_lowg_has_in_its_order_of_severity():
    # Issue 24, item 4: one list of exit statuses (lowg.core.errors.ExitStatus); docs/nightly.md's
    # table has a row for each and no other, and its order of the worst is SEVERITY's.
    import re

    from lowg.core.errors import SEVERITY, ExitStatus, worst

    text = (Path(__file__).parent.parent / "docs" / "nightly.md").read_text()
    section = text.split("## Exit statuses", 1)[1].split("\n## ", 1)[0]
    documented = [int(m) for m in re.findall(r"^\| (\d+) \|", section, flags=re.M)]
    assert sorted(documented) == sorted(int(s) for s in ExitStatus)
    order = re.search(r"in this order \(worst\s+first\): ([\d, ]+)\.", section).group(1)
    assert [int(c) for c in order.split(", ")] == [int(s) for s in SEVERITY]
    assert set(SEVERITY) == set(ExitStatus) - {ExitStatus.PIPE}
    assert (worst([0, 75, 4, 1]), worst([0, 74, 2]), worst([])) == (1, 74, 0)


def test_simulate_fleet_writes_each_rig_a_config_and_a_day_of_its_truth(tmp_path):
    # Issue 25, item 7: N rigs drawn around the configured one (seeded: a smaller fleet is
    # the start of a larger one), each config the configured one with its rig id, each
    # recording naming its rig and simulated with the truth truth.json records.
    from lowg.pipeline.config import load_config
    from lowg.pipeline.rigs import rig_of
    from lowg.recording import summary_metadata

    done = lowg("simulate", "--fleet", "3", "--out", str(tmp_path / "a"), "--duration", "12",
                "--seed", "5", "--json")
    assert done.returncode == 0, done.stderr
    assert len(json.loads(done.stdout)["files"]) == 3 * 5 + 1
    truth = json.loads((tmp_path / "a" / "truth.json").read_text())["rigs"]
    assert sorted(truth) == ["sim-00", "sim-01", "sim-02"]
    for rig_id, true in truth.items():
        cfg = load_config(tmp_path / "a" / "configs" / f"{rig_id}.toml")
        assert cfg.document == load_config(overrides=[f"rig.rig_id={rig_id}"]).document
        days = sorted((tmp_path / "a" / "day").glob(f"{rig_id}_*.mcap"))
        assert len(days) == 4
        assert {rig_of(p, cfg) for p in days} == {rig_id}
        assert true["loop.delay_periods"] in (0.0, 1.0, 2.0)
        assert true["load_mass_kg"] in (10.0, 30.0, 50.0)
        recorded = {k: float(v) for k, v in summary_metadata(days[0])["truth"].items()}
        for key in ("friction.coulomb_pos_nm", "friction.coulomb_neg_nm",
                    "friction.viscous_nm_s_per_rad", "ripple.noise_power"):
            assert recorded[key] == true[key]
        assert 1.0 <= true["friction.coulomb_pos_nm"] <= 3.5
        assert recorded["load.mass_kg"] == true["load_mass_kg"]
    done = lowg("simulate", "--fleet", "2", "--out", str(tmp_path / "b"), "--duration", "12",
                "--seed", "5")
    assert done.returncode == 0, done.stderr
    smaller = json.loads((tmp_path / "b" / "truth.json").read_text())["rigs"]
    assert smaller == {k: truth[k] for k in ("sim-00", "sim-01")}
    for name in ("sim-01_hold.mcap", "sim-00_disturbance.mcap"):
        assert (tmp_path / "b" / "day" / name).read_bytes() == (
            tmp_path / "a" / "day" / name).read_bytes()
