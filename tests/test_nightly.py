"""The nightly job end to end on a small configuration: deploy on a pass, keep the deployed
table on a failure, name unreadable recordings, survive kill -9."""

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.nightly import load_history, run_nightly
from rig import LowgError

SMALL = ["tune.loads_kg=[10.0, 50.0]", "tune.aco_ants=6", "tune.aco_iterations=2",
         "tune.excitation_s=2.0", "tune.objective_seeds=1", "tune.screen_keep=2",
         "tune.grid_kp_fraction=[0.75, 1.0]", "tune.grid_integral_corner_rad_s=[50.0, 100.0]",
         "tune.grid_derivative_time_s=[0.00015]", "tune.grid_eta_p=[0.0, 30.0]",
         "tune.grid_eta_i=[0.0]", "tune.grid_eta_d=[0.0]", "tune.grid_dead_zone_n=[0.3]",
         "validate.monte_carlo_n=2"]


def _tree_bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    """A first nightly on the simulated day (the README's demo, small)."""
    runs = tmp_path_factory.mktemp("runs")
    code, run = run_nightly(runs, overrides=SMALL)
    return runs, code, run


def test_a_passing_night_deploys_its_table_and_records_the_run(first):
    # Issue 6, item 1 (small): exit 0, the report, the deployed table equal to the run's.
    runs, code, run = first
    assert code == 0
    doc = json.loads((run / "run.json").read_text())
    assert doc["verdict"]["passed"]
    assert doc["verdict"]["deployed"]
    assert set(doc["stages"]) == {"simulate", "identify", "tune", "validate", "report"}
    assert all(i["read"] for i in doc["inputs"])
    assert len(doc["inputs"]) == 4
    assert (run / "report.html").stat().st_size > 100_000
    assert _tree_bytes(runs / "deployed") == {n: (run / "tune" / n).read_bytes()
                                              for n in ("gains.csv", "gains.h", "gains.json")}
    history = load_history(runs)
    assert [h["run_id"] for h in history] == [run.name]
    assert history[0]["passed"]
    assert not list(runs.glob("*.partial"))


def test_lowg_report_re_renders_a_run_without_recomputing(first, tmp_path):
    _, _, run = first
    before = (run / "report.html").read_bytes()
    done = subprocess.run(_lowg("report", str(run)), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert (run / "report.html").read_bytes() == before
    bad = subprocess.run(_lowg("report", str(tmp_path)), capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.strip() == f"lowg: error: {tmp_path}: not a run folder (no run.json)"


def test_a_failing_night_deploys_nothing_and_names_the_case(first):
    # Issue 6, item 2: criteria set impossibly tight: exit 1, deployed table byte-identical,
    # the report naming the failing case.
    runs, _, run = first
    before = _tree_bytes(runs / "deployed")
    code, failed = run_nightly(runs, logs=run / "day",
                               overrides=[*SMALL, "validate.fluctuation_n=0.01"])
    assert code == 1
    assert _tree_bytes(runs / "deployed") == before
    verdict = json.loads((failed / "run.json").read_text())["verdict"]
    assert not verdict["passed"]
    assert not verdict["deployed"]
    assert "10 kg, nominal, paper: peak error" in verdict["failures"][0]
    assert "10 kg, nominal, paper: peak error" in (failed / "report.html").read_text()
    assert [h["passed"] for h in load_history(runs)] == [True, False]


def test_an_unreadable_recording_is_named_and_left_out(first, tmp_path):
    _, _, run = first
    logs = tmp_path / "logs"
    shutil.copytree(run / "day", logs)
    (logs / "broken.mcap").write_bytes(b"not an mcap file")
    code, night = run_nightly(tmp_path / "runs", logs=logs, overrides=SMALL)
    assert code == 0
    inputs = json.loads((night / "run.json").read_text())["inputs"]
    broken = [i for i in inputs if not i["read"]]
    assert [Path(i["path"]).name for i in broken] == ["broken.mcap"]
    assert "broken.mcap" in (night / "report.html").read_text()
    for p in logs.glob("*_30kg.mcap"):
        p.write_bytes(b"\x89MCAP0\r\n truncated")
    with pytest.raises(LowgError, match=r"none of the 5 recordings can be read"):
        run_nightly(tmp_path / "runs", logs=logs, overrides=SMALL)


def _lowg(*args: str) -> list[str]:
    return [sys.executable, "-m", "pipeline.cli", *args]


@pytest.mark.parametrize("after_s", [2.0, 5.0, 8.5])
def test_kill_9_leaves_the_deployed_table_and_history_intact(first, tmp_path, after_s):
    # Issue 6, item 3: kill -9 at several points of a run; then the next run succeeds.
    runs = tmp_path / "runs"
    shutil.copytree(first[0], runs, symlinks=True)
    before = _tree_bytes(runs / "deployed")
    n_before = len(load_history(runs))
    args = _lowg("nightly", "--runs", str(runs), "--logs", str(first[2] / "day"), "--quiet",
                 *(a for s in SMALL for a in ("--set", s)))
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(after_s)
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    # The deployed table is whole: the one before, or (killed after deploying) the table
    # of a finished run whose validation passed.
    now = _tree_bytes(runs / "deployed")
    if now != before:
        source = runs / os.readlink(runs / "deployed").removeprefix("deployed-")
        assert json.loads((source / "run.json").read_text())["verdict"]["passed"]
        assert now == _tree_bytes(source / "tune")
    with sqlite3.connect(runs / "history.sqlite") as con:
        assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    con.close()
    assert len(load_history(runs)) in (n_before, n_before + 1)
    done = subprocess.run(args, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert len(load_history(runs)) >= n_before + 1
    latest = load_history(runs)[-1]["run_id"]
    assert (runs / "deployed" / "gains.json").read_bytes() == \
        (runs / latest / "tune" / "gains.json").read_bytes()


def test_a_night_without_a_buffer_excitation_does_not_break_the_next_night(first, tmp_path):
    # Issue 15, item 1: a day with only a friction sweep identifies no buffer and no
    # trouble; its identified.json is strict JSON (null, not NaN), and the complete day
    # after it succeeds on the same runs folder.
    _, _, run = first
    sweep_only = tmp_path / "sweep_only"
    sweep_only.mkdir()
    shutil.copy(run / "day" / "friction_sweep_30kg.mcap", sweep_only)
    runs = tmp_path / "runs"
    code, night = run_nightly(runs, logs=sweep_only, overrides=SMALL)
    assert code == 0
    text = (night / "identify" / "identified.json").read_text()
    assert "NaN" not in text
    buffer = json.loads(text)["parameters"]["buffer.damping_n_s_per_rad"]
    assert buffer["value"] is None
    assert not buffer["identified"]
    assert "no braked-drum buffer excitation" in buffer["note"]
    code, second = run_nightly(runs, logs=run / "day", overrides=SMALL)
    assert code == 0
    context = json.loads((second / "context.json").read_text())
    assert context["previous_identified"]["parameters"]["buffer.damping_n_s_per_rad"][
        "value"] is None
    # A runs folder written by the version before the fix (bare NaN in identified.json):
    # the damaged comparison is left out and logged, the night goes on.
    old = second / "identify" / "identified.json"
    old.write_text(old.read_text().replace('"value": 0.', '"value": NaN, "was": 0.', 1))
    code, third = run_nightly(runs, logs=run / "day", overrides=SMALL)
    assert code == 0
    assert json.loads((third / "context.json").read_text())["previous_identified"] is None
    assert "cannot be read as JSON" in (third / "log.txt").read_text()
    assert not list(runs.glob("*.partial"))
