"""The nightly job end to end on a small configuration: deploy on a pass, keep the deployed
table on a failure, name unreadable and mislabelled recordings, say where its inputs are.
Kills, damaged runs folders, concurrent runs and bad input: tests/test_faults.py."""

import dataclasses
import hashlib
import json
import shutil
import socket
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest

from lowg.pipeline.config import load_config
from lowg.pipeline.nightly import run_nightly
from lowg.pipeline.runs import MARK, TABLE_FILES, open_runs, read_history
from lowg.recording import RecordingError, read_topics, write_recording
from lowg.rig.experiments import EPOCH_NS, simulate_experiment

pytestmark = pytest.mark.slow  # end to end (scripts/test -m 'not slow': the quick loop)


def _tree_bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def first(tmp_path_factory, small):
    """A first nightly on the simulated day (the README's demo, small)."""
    runs = tmp_path_factory.mktemp("runs")
    code, run = run_nightly(runs, overrides=small)
    return runs, code, run


def test_a_passing_night_deploys_its_table_and_records_the_run(first):
    # Issue 6, item 1 (small): exit 0, the report, the deployed table equal to the run's.
    runs, code, run = first
    assert code == 0
    doc = json.loads((run / "run.json").read_text())
    assert doc["verdict"]["passed"]
    assert doc["verdict"]["deployed"]
    assert set(doc["stages"]) == {"simulate", "identify", "tune", "validate", "report"}
    assert all(i["read"] and i["used"] for i in doc["inputs"])
    assert len(doc["inputs"]) == 4
    assert doc["recovered"] == []
    # Issue 15, item 9: a simulated day's inputs are named where they are now, in the run
    # folder (not in the .partial folder it was made in), in run.json and gains.json alike.
    provenance = json.loads((run / "tune" / "gains.json").read_text())["provenance"]
    for entry in (*doc["inputs"], *provenance["inputs"]):
        assert Path(entry["path"]).parent == run / "day"
        assert Path(entry["path"]).is_file()
    assert (run / "report.html").stat().st_size > 100_000
    # Issue 11, item 4: the deployed table is the run's, byte for byte, marked with the run
    # and the verdict that let it through (beside it, outside the hashed content).
    deployed = _tree_bytes(runs / "deployed")
    mark = json.loads(deployed.pop(MARK))
    assert deployed == {n: (run / "tune" / n).read_bytes() for n in TABLE_FILES}
    table = json.loads(deployed["gains.json"])
    assert mark == {"format": "lowg-deployed/1", "rig_id": "cao2023-sim", "run_id": run.name,
                    "content_sha256": table["content_sha256"],
                    "run_created_at": doc["created_at"],
                    "verdict": {"status": "passed", "passed": True, "accepted_drift": False,
                                "drift": []}}
    assert table["rig_id"] == doc["rig_id"] == "cao2023-sim"
    assert table["content_sha256"] == doc["table"]["content_sha256"]
    history = read_history(runs)
    assert [h["run_id"] for h in history] == [run.name]
    assert history[0]["passed"]
    assert history[0]["status"] == "passed"
    assert not list(runs.glob("*.partial"))


def test_run_json_says_where_the_run_came_from(first, small):
    # Issue 11, item 7: the resolved config (a copy, and RUN/config.toml that loads to the
    # same config), the command line, the host, the versions, the checkout's commit, every
    # seed used (the demo day's too: this one simulated its day).
    _, _, run = first
    doc = json.loads((run / "run.json").read_text())
    text = (run / "config.toml").read_text()
    assert doc["config_resolved"] == {"toml": text,
                                      "sha256": hashlib.sha256(text.encode()).hexdigest()}
    again, want = load_config(run / "config.toml"), load_config(None, small)
    for f in dataclasses.fields(want):
        if f.name not in ("path", "document"):
            assert getattr(again, f.name) == getattr(want, f.name), f.name
    assert again.document == want.document
    assert doc["overrides"] == small
    assert doc["host"] == socket.gethostname()
    assert doc["versions"]["lowg"] == version("lowg")
    root = Path(__file__).resolve().parents[1]
    if (root / ".git").exists():
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
        assert doc["source_revision"]["commit"] == head
    else:  # a tree that is no checkout (an unpacked sdist, a copy): no commit to name
        assert doc["source_revision"] is None
    assert doc["seeds"] == {"tune.seed": want.tune.seed, "validate.seed": want.validate.seed,
                            "nightly.simulated_seed": want.nightly.simulated_seed}


def test_config_toml_reruns_a_stage_exactly(first, tmp_path):
    # lowg validate with --config RUN/config.toml (and no --set) judges the run's table on
    # its identified rig as the night did: the same validation.json, byte for byte.
    _, _, run = first
    done = subprocess.run(_lowg("validate", "--gains", str(run / "tune" / "gains.json"),
                                "--identified", str(run / "identify" / "identified.json"),
                                "--config", str(run / "config.toml"), "--out", str(tmp_path)),
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "validation.json").read_bytes() == (
        run / "validate" / "validation.json").read_bytes()


def test_lowg_report_re_renders_a_run_without_recomputing(first, tmp_path):
    _, _, run = first
    before = (run / "report.html").read_bytes()
    done = subprocess.run(_lowg("report", str(run)), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert (run / "report.html").read_bytes() == before
    bad = subprocess.run(_lowg("report", str(tmp_path)), capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.strip() == f"lowg: error: {tmp_path}: not a run folder (no run.json)"


def test_a_failing_night_deploys_nothing_and_names_the_case(first, small, tmp_path):
    # Issue 6, item 2: criteria set impossibly tight: exit 1, deployed table byte-identical,
    # the report naming the failing case.
    runs = tmp_path / "runs"
    shutil.copytree(first[0], runs, symlinks=True)
    run = first[2]
    before = _tree_bytes(runs / "deployed")
    code, failed = run_nightly(runs, logs=run / "day",
                               overrides=[*small, "validate.fluctuation_n=0.01"])
    assert code == 1
    assert _tree_bytes(runs / "deployed") == before
    verdict = json.loads((failed / "run.json").read_text())["verdict"]
    assert not verdict["passed"]
    assert not verdict["deployed"]
    assert "10 kg, nominal, paper: peak error" in verdict["failures"][0]
    assert "10 kg, nominal, paper: peak error" in (failed / "report.html").read_text()
    assert [h["passed"] for h in read_history(runs)] == [True, False]


def test_a_failed_model_check_needs_review_and_deploys_nothing(first, small, tmp_path):
    # The rig changed during the day: its disturbance recording is of a drum with more
    # friction (3.5 N m each way, the configured 2) than the other recordings'. The
    # identified model fails its check on that recording (the held-out replay's error many
    # times the ripple's): validation passes, the review gate stops the table, exit 4.
    runs = tmp_path / "runs"
    shutil.copytree(first[0], runs, symlinks=True)
    before = _tree_bytes(runs / "deployed")
    logs = tmp_path / "logs"
    shutil.copytree(first[2] / "day", logs)
    (logs / "disturbance_30kg.mcap").unlink()
    stiff = load_config(overrides=["friction.coulomb_pos_nm=3.5", "friction.coulomb_neg_nm=3.5"])
    simulate_experiment(stiff.experiments(), "disturbance", 30.0, logs / "disturbance_30kg.mcap",
                        seed=7, start_ns=EPOCH_NS)
    code, night = run_nightly(runs, logs=logs, overrides=small)
    assert code == 4
    verdict = json.loads((night / "run.json").read_text())["verdict"]
    assert (verdict["status"], verdict["passed"], verdict["deployed"]) == \
        ("needs review", True, False)
    (line,) = verdict["review"]  # the recording named, with its error against the limit
    assert line.startswith("model check: disturbance_30kg.mcap: the identified model's "
                           "tension fit ")
    assert line.endswith("the ripple's (1.5 times allowed)")
    check = json.loads((night / "identify" / "identified.json").read_text())["model_check"]
    assert (check["passed"], check["failing"]) == (False, ["disturbance_30kg.mcap"])
    assert _tree_bytes(runs / "deployed") == before


def test_an_unreadable_recording_is_named_and_left_out(first, small, tmp_path, capsys):
    _, _, run = first
    logs = tmp_path / "logs"
    shutil.copytree(run / "day", logs)
    (logs / "broken.mcap").write_bytes(b"not an mcap file")
    code, night = run_nightly(tmp_path / "runs", logs=logs, overrides=small)
    assert code == 0
    inputs = json.loads((night / "run.json").read_text())["inputs"]
    broken = [i for i in inputs if not i["read"]]
    assert [Path(i["path"]).name for i in broken] == ["broken.mcap"]
    assert "broken.mcap" in (night / "report.html").read_text()
    warnings = capsys.readouterr().err.splitlines()
    assert len(warnings) == 1
    assert warnings[0].startswith(f"lowg: warning: {logs / 'broken.mcap'}: left out: ")
    for p in logs.glob("*_30kg.mcap"):
        p.write_bytes(b"\x89MCAP0\r\n truncated")
    with pytest.raises(RecordingError, match=r"none of the 5 recordings can be read"):
        run_nightly(tmp_path / "runs", logs=logs, overrides=small)
    # The bad-input night is kept as .failed, its log ending with the error (issue 15,
    # item 9); nothing is left .partial.
    failed = sorted((tmp_path / "runs").glob("*.failed"))
    assert len(failed) == 1
    assert not list((tmp_path / "runs").glob("*.partial"))
    assert (failed[0] / "log.txt").read_text().splitlines()[-1].endswith(
        "none of the 5 recordings can be read (first: " + broken[0]["error"] + ")")


def test_a_mislabelled_recording_is_named_and_left_out(first, small, tmp_path, capsys):
    # Issue 15, item 9: a disturbance recording labelled "hold" (its drum turns) is left
    # out of the night, as an unreadable one is, instead of aborting it.
    cfg = load_config()
    _, _, run = first
    logs = tmp_path / "logs"
    shutil.copytree(run / "day", logs)
    raw = read_topics(logs / "disturbance_30kg.mcap", cfg.recording.fields())
    topics = {t: (d.log_time_ns, {f: v for f, v in d.values.items() if not np.all(np.isnan(v))})
              for t, d in raw.topics.items()}
    wrong = write_recording(logs / "wrong_hold.mcap", topics,
                            {**raw.metadata["rig"], "experiment": "hold"})
    code, night = run_nightly(tmp_path / "runs", logs=logs, overrides=small)
    assert code == 0
    inputs = {Path(i["path"]).name: i for i in
              json.loads((night / "run.json").read_text())["inputs"]}
    assert inputs["wrong_hold.mcap"]["read"]
    assert not inputs["wrong_hold.mcap"]["used"]
    assert inputs["wrong_hold.mcap"]["error"] == f"{wrong}: experiment is hold but the drum turns"
    assert all(i["used"] for name, i in inputs.items() if name != "wrong_hold.mcap")
    identified = json.loads((night / "identify" / "identified.json").read_text())
    assert "wrong_hold.mcap" not in identified["diagnostics"]["recordings"]
    assert capsys.readouterr().err == (f"lowg: warning: {wrong}: left out: {wrong}: experiment "
                                       "is hold but the drum turns\n")
    assert "wrong_hold.mcap" in (night / "report.html").read_text()


def test_run_ids_are_unique_within_a_second(tmp_path):
    # Issue 15, item 3: two runs of the same inputs in the same second get distinct ids.
    with open_runs(tmp_path, "cao2023-sim") as runs:
        first = runs.run_id("20261214T051500Z", "1a2b3c4d")
        (tmp_path / first).mkdir()
        second = runs.run_id("20261214T051500Z", "1a2b3c4d")
        (tmp_path / second).mkdir()
        third = runs.run_id("20261214T051500Z", "1a2b3c4d")
    assert (first, second, third) == ("20261214T051500Z-1a2b3c4d", "20261214T051500Z-1a2b3c4d-2",
                                      "20261214T051500Z-1a2b3c4d-3")


def _lowg(*args: str) -> list[str]:
    return [sys.executable, "-m", "lowg", *args]


def test_a_night_without_a_buffer_excitation_does_not_break_the_next_night(first, small,
                                                                            tmp_path):
    # Issue 15, item 1: a day with only a friction sweep identifies no buffer and no
    # trouble; its identified.json is strict JSON (null, not NaN), and the complete day
    # after it succeeds on the same runs folder.
    _, _, run = first
    sweep_only = tmp_path / "sweep_only"
    sweep_only.mkdir()
    shutil.copy(run / "day" / "friction_sweep_30kg.mcap", sweep_only)
    runs = tmp_path / "runs"
    code, night = run_nightly(runs, logs=sweep_only, overrides=small)
    assert code == 0
    text = (night / "identify" / "identified.json").read_text()
    assert "NaN" not in text
    buffer = json.loads(text)["parameters"]["buffer.damping_n_s_per_rad"]
    assert buffer["value"] is None
    assert not buffer["identified"]
    assert "no braked-drum buffer excitation" in buffer["note"]
    code, second = run_nightly(runs, logs=run / "day", overrides=small)
    assert code == 0
    context = json.loads((second / "context.json").read_text())
    assert context["previous_identified"]["parameters"]["buffer.damping_n_s_per_rad"][
        "value"] is None
    # A runs folder written by the version before the fix (bare NaN in identified.json):
    # the damaged comparison is left out and logged, the night goes on.
    old = second / "identify" / "identified.json"
    old.write_text(old.read_text().replace('"value": 0.', '"value": NaN, "was": 0.', 1))
    code, third = run_nightly(runs, logs=run / "day", overrides=small)
    assert code == 0
    assert json.loads((third / "context.json").read_text())["previous_identified"] is None
    assert "cannot be read as JSON" in (third / "log.txt").read_text()
    assert not list(runs.glob("*.partial"))
