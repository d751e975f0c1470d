"""Several rigs, review gates, history and rollback (issue 11, Must show 1 to 4) on simulated
rigs whose friction, damping and ripple are not the configured ones: a lab of two rigs in one
folder; the demo beside a real rig; a drifted rig; tampered tables; rollbacks. Two nightlies
at once and kill -9 (Must show 5): tests/test_faults.py."""

import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
import tomli_w
from checks import one_line
from test_hostile import HOSTILE_BAGS, _hostile_bag
from test_identify import DAY, TOLERANCES

from lowg.pipeline.config import DEFAULT_RIG_CONFIG, load_config
from lowg.pipeline.nightly import run_nightly
from lowg.pipeline.rigs import _drain, _side_by_side, run_rigs
from lowg.pipeline.runs import (
    KILL_ENV,
    MARK,
    TABLE_FILES,
    StoreError,
    history_row,
    open_runs,
    read_history,
)
from lowg.recording import read_recording
from lowg.rig.experiments import EPOCH_NS, simulate_experiment
from lowg.tune.parallel import Workers

pytestmark = pytest.mark.slow  # end to end (scripts/test -m 'not slow': the quick loop)

# Two rigs unlike the configured one (Coulomb 2 N m, viscous 0.05 N m s/rad, rod damping
# 0.5 N m s/rad, ripple power 3e-4 (N m)^2 s): their configs keep the configured values,
# the recordings say the truth.
RIGS = {"B-7": ["friction.coulomb_pos_nm=2.6", "friction.coulomb_neg_nm=2.3",
                "friction.viscous_nm_s_per_rad=0.07", "buffer.rod_damping_n_m_s_per_rad=0.8",
                "ripple.noise_power=4e-4"],
        "C-2": ["friction.coulomb_pos_nm=1.2", "friction.coulomb_neg_nm=1.5",
                "friction.viscous_nm_s_per_rad=0.1", "buffer.rod_damping_n_m_s_per_rad=1.0",
                "ripple.noise_power=2e-4"]}
# The lab's criteria for its rigs (the operator's, docs/nightly.md): looser than the
# paper's, so that the small tuning budget of these tests deploys; what is tested here is
# which rig's table goes where. How far the tuning reaches on unseen rigs with the paper's
# criteria: bench/unseen_rigs.py.
CRITERIA = {"fluctuation_n": 3.0, "fluctuation_fraction_at_max_load": 0.01, "decay_s": 2.5,
            "step_settle_s": 3.0, "realisations": 8}
MASS_KG = 50.0


def _config(path: Path, rig_id: str) -> None:
    """data/rig.toml as the config of rig ``rig_id``, with the lab's criteria."""
    doc = tomllib.loads(DEFAULT_RIG_CONFIG.read_text())
    doc["rig"]["rig_id"] = rig_id
    doc["validate"] |= CRITERIA
    path.write_text(tomli_w.dumps(doc))


def _simulate(day: Path, rig_id: str, truth: list[str], seed: int,
              experiments: dict[str, float] = DAY) -> None:
    """A day of rig ``rig_id`` with the true values ``truth``: ``<rig_id>_<experiment>.mcap``."""
    cfg = load_config(overrides=[f"rig.rig_id={rig_id}", *truth])
    for k, (experiment, duration) in enumerate(experiments.items()):
        simulate_experiment(cfg.experiments(), experiment, MASS_KG,
                            day / f"{rig_id}_{experiment}.mcap", duration_s=duration,
                            seed=seed + k, start_ns=EPOCH_NS + k * 3600 * 10**9)


def _lowg(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lowg", *args], capture_output=True,
                          text=True, env=env)


def _sets(overrides: list[str]) -> list[str]:
    return [a for s in overrides for a in ("--set", s)]


def _tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (links followed), by relative path."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}



@pytest.fixture(scope="module")
def lab(tmp_path_factory, small):
    """One night of a lab: B-7's and C-2's days (and one recording of D-1, which has no
    config) in one folder, configs/B-7.toml and C-2.toml."""
    tmp = tmp_path_factory.mktemp("lab")
    day, configs = tmp / "day", tmp / "configs"
    day.mkdir()
    configs.mkdir()
    for seed, (rig_id, truth) in enumerate(RIGS.items()):
        _simulate(day, rig_id, truth, 100 * seed)
        _config(configs / f"{rig_id}.toml", rig_id)
    _simulate(day, "D-1", [], 7, {"hold": 6.0})
    done = _lowg("nightly", "--logs", str(day), "--config", str(configs), "--runs",
                 str(tmp / "runs"), "--quiet", *_sets(small))
    return tmp, done


def _run(store: Path) -> Path:
    (run,) = [p for p in store.iterdir() if (p / "run.json").is_file()]
    return run


def test_two_rigs_one_night_each_in_its_own_runs_folder(lab):
    # Must show 1: one run per rig in RUNS/<rig_id>/, each rig identified within the
    # identify stage's tolerances of its own truth, each deployed table naming its rig; the
    # rig without a config skipped and named; one verdict line per rig.
    tmp, done = lab
    assert done.returncode == 0, done.stderr
    runs = tmp / "runs"
    assert sorted(p.name for p in runs.iterdir()) == ["B-7", "C-2", "index.html"]
    lines = done.stdout.splitlines()
    for rig_id in RIGS:
        run = _run(runs / rig_id)
        assert f"{rig_id}: deployed, run {run.name}" in lines
        doc = json.loads((run / "run.json").read_text())
        assert doc["rig_id"] == rig_id
        assert sorted(Path(i["path"]).name for i in doc["inputs"]) == sorted(
            f"{rig_id}_{e}.mcap" for e in DAY)
        truth = read_recording(tmp / "day" / f"{rig_id}_friction_sweep.mcap",
                               load_config().recording).truth
        params = json.loads((run / "identify" / "identified.json").read_text())["parameters"]
        for key, rel in TOLERANCES.items():
            assert params[key]["identified"], (rig_id, key)
            assert params[key]["value"] == pytest.approx(truth[key], rel=rel), (rig_id, key)
        deployed = runs / rig_id / "deployed"
        assert json.loads((deployed / "gains.json").read_text())["rig_id"] == rig_id
        assert json.loads((deployed / MARK).read_text())["rig_id"] == rig_id
        assert f'rig_id="{rig_id}"' in (deployed / "gains.csv").read_text().splitlines()[0]
        assert f'#define LOWG_RIG_ID "{rig_id}"' in (deployed / "gains.h").read_text()
    note = f"skipped: 1 recording(s) (D-1_hold.mcap) and no config D-1.toml in {tmp / 'configs'}"
    assert lines[0] == f"D-1: {note}"
    assert done.stderr == f"lowg: warning: rig D-1: {note}\n"


def test_one_config_refuses_a_folder_of_several_rigs(lab):
    # Must show 1: the same folder with a single config: exit 2, one line naming the
    # recording, the foreign rig and the config's; nothing written.
    tmp, _ = lab
    config = tmp / "configs" / "B-7.toml"
    done = _lowg("nightly", "--logs", str(tmp / "day"), "--config", str(config), "--runs",
                 str(tmp / "runs-one"), "--quiet")
    one_line(done, 2, f"lowg: error: {tmp / 'day' / 'C-2_buffer_excitation.mcap'}: a recording "
                       f"of rig C-2, not of rig B-7 ({config} [rig] rig_id)")
    assert not (tmp / "runs-one").exists()


def test_identify_never_mixes_rigs(lab, tmp_path):
    tmp, _ = lab
    other = tmp / "day" / "C-2_disturbance.mcap"
    done = _lowg("identify", str(other), str(tmp / "day" / "B-7_disturbance.mcap"),
                 "--config", str(tmp / "configs" / "B-7.toml"), "--out", str(tmp_path / "out"))
    one_line(done, 2, f"lowg: error: {other}: a recording of rig C-2, not of rig B-7 (the "
                       "config's [rig] rig_id)")
    assert not (tmp_path / "out" / "identified.json").exists()


def test_a_rig_alone_gets_what_it_gets_in_the_lab_night(lab, small, tmp_path):
    # The rigs run one after another; each rig's night depends on its config and recordings
    # only: C-2 alone (--rig C-2) identifies and tunes exactly as in the night of both (each
    # in a process of its own: summation orders, e.g. of BLAS threads, are the process's).
    tmp, _ = lab
    done = _lowg("nightly", "--logs", str(tmp / "day"), "--config", str(tmp / "configs"),
                 "--rig", "C-2", "--runs", str(tmp_path), "--quiet", *_sets(small))
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # D-1 is not named: only C-2 was asked for
    assert sorted(p.name for p in tmp_path.iterdir()) == ["C-2", "index.html"]
    lab_run = _run(tmp / "runs" / "C-2")
    for name in ("identify/identified.json", "tune/gains.json"):
        alone, together = (json.loads((r / name).read_text())
                           for r in (_run(tmp_path / "C-2"), lab_run))
        key = "parameters" if name.startswith("identify") else "rows"
        assert alone[key] == together[key], name


def test_the_demo_beside_a_real_rig_leaves_its_table_alone(lab, tiny, tmp_path):
    # Must show 2: the demo nightly (simulated rig cao2023-sim) on the lab's runs folder
    # deploys into RUNS/cao2023-sim/; B-7's and C-2's folders stay byte-identical.
    tmp, _ = lab
    runs = tmp_path / "runs"
    shutil.copytree(tmp / "runs", runs, symlinks=True)
    before = {r: _tree(runs / r) for r in RIGS}
    (night,) = run_rigs(runs, overrides=tiny)
    assert night.code == 0
    assert night.run.parent == runs / "cao2023-sim"
    assert {r: _tree(runs / r) for r in RIGS} == before
    table = json.loads((runs / "cao2023-sim" / "deployed" / "gains.json").read_text())
    assert table["rig_id"] == "cao2023-sim"


def test_a_runs_folder_of_the_layout_before_rig_ids_is_refused(lab, tmp_path):
    # Its controller reads RUNS/deployed, which no night would update: one line, exit 2.
    tmp, _ = lab
    shutil.copytree(tmp / "runs" / "B-7", tmp_path / "old", symlinks=True)
    before = _tree(tmp_path / "old")
    done = _lowg("nightly", "--runs", str(tmp_path / "old"), "--quiet")
    one_line(done, 2, f"lowg: error: {tmp_path / 'old'}: a runs folder of one rig as lowg "
                       "wrote it before rig ids")
    assert _tree(tmp_path / "old") == before


# -- a drifted rig: needs review, then accepted ---------------------------------------------

@pytest.fixture(scope="module")
def drifted(lab, small, tmp_path_factory):
    """B-7's runs folder from the lab night, then three nights on a day of B-7 whose winding
    Coulomb friction grew 40 % (2.6 -> 3.64 N m): as it comes (needs review), with
    --accept-drift, and as it comes again. The deployed tables after each night."""
    tmp, _ = lab
    runs = tmp_path_factory.mktemp("drifted") / "runs"
    shutil.copytree(tmp / "runs" / "B-7", runs / "B-7", symlinks=True)
    day = runs.parent / "day"
    day.mkdir()
    _simulate(day, "B-7", [*RIGS["B-7"], "friction.coulomb_pos_nm=3.64"], 300)
    night = ["nightly", "--logs", str(day), "--config", str(tmp / "configs" / "B-7.toml"),
             "--runs", str(runs), "--quiet", *_sets(small)]
    tables = [_tree(runs / "B-7" / "deployed")]
    nights = []
    for extra in ((), ("--accept-drift",)):
        nights.append(_lowg(*night, *extra))
        tables.append(_tree(runs / "B-7" / "deployed"))
    (last,) = run_rigs(runs, logs=day, config=tmp / "configs" / "B-7.toml", overrides=small)
    tables.append(_tree(runs / "B-7" / "deployed"))
    return runs, nights, last, tables


def _history(runs: Path) -> list[dict]:
    return read_history(runs / "B-7")


DRIFT = "friction.coulomb_pos_nm at 50 kg: "


def test_a_drift_beyond_the_threshold_needs_review_and_deploys_nothing(drifted):
    # Must show 3: exit 4, nothing deployed, the terminal and the report name the parameter.
    runs, (review, _), _, tables = drifted
    assert review.returncode == 4, review.stderr
    assert tables[1] == tables[0]
    out = review.stdout.splitlines()
    (line,) = [x for x in out if x.startswith("  drift: ")]
    assert line.startswith(f"  drift: {DRIFT}3.6")
    assert "% off 2.59" in line
    assert out[-1] == ("B-7: needs review, nothing deployed (the reasons above); "
                       "--accept-drift deploys a table that only drift stopped")
    row = _history(runs)[1]
    assert (row["status"], row["passed"], row["deployed"]) == ("needs review", True, False)
    run = runs / "B-7" / row["run_id"]
    verdict = json.loads((run / "run.json").read_text())["verdict"]
    assert [d.split(": ")[0] for d in verdict["drift"]] == [DRIFT[:-2]]
    assert verdict["review"] == verdict["drift"]
    page = (run / "report.html").read_text()
    assert "NEEDS REVIEW" in page
    assert DRIFT in page
    assert "<tr><td>friction.coulomb_pos_nm</td><td>50 kg</td>" in page  # the drift table


def test_accept_drift_deploys_and_says_so(drifted):
    runs, (_, accepted), _, tables = drifted
    assert accepted.returncode == 0, accepted.stderr
    row = _history(runs)[2]
    assert (row["status"], row["accepted_drift"], row["deployed"]) == ("passed", True, True)
    assert accepted.stdout.splitlines()[-1] == f"B-7: deployed, run {row['run_id']} (drift " \
                                               "accepted)"
    assert any(x.startswith(f"  drift (accepted): {DRIFT}") for x in accepted.stdout.splitlines())
    mark = json.loads(tables[2][MARK])
    assert mark["run_id"] == row["run_id"]
    assert mark["verdict"]["accepted_drift"]
    assert mark["verdict"]["drift"][0].startswith(DRIFT)
    assert {k: v for k, v in tables[2].items() if k != MARK} == {
        n: (runs / "B-7" / row["run_id"] / "tune" / n).read_bytes() for n in TABLE_FILES}


def test_after_an_accepted_drift_the_rig_is_compared_with_itself(drifted):
    # The accepted run starts a new reference: the same drifted rig the next night passes.
    runs, _, last, _ = drifted
    assert last.code == 0
    verdict = json.loads((last.run / "run.json").read_text())["verdict"]
    assert verdict["drift"] == []
    assert [h["deployed"] for h in _history(runs)] == [True, False, True, True]


# -- the table's integrity and rollback -----------------------------------------------------

def _tamper(path: Path) -> bytes:
    """Set k_p of the first row to 40 V/(N m), content_sha256 left as it was; the bytes
    before."""
    before = path.read_bytes()
    doc = json.loads(before)
    doc["rows"][0]["kp_v_per_nm"] = 40.0
    path.write_text(json.dumps(doc))
    return before


def test_a_tampered_table_is_refused_by_validate_and_report(lab, tmp_path):
    tmp, _ = lab
    run = tmp_path / "run"
    shutil.copytree(_run(tmp / "runs" / "B-7"), run)
    gains = run / "tune" / "gains.json"
    _tamper(gains)
    stale = f"{gains}: content_sha256 does not match the table's content (edited after export?)"
    done = _lowg("validate", "--gains", str(gains), "--identified",
                 str(run / "identify" / "identified.json"), "--config",
                 str(run / "config.toml"), "--out", str(tmp_path / "out"))
    one_line(done, 2, f"lowg: error: {stale}")
    assert not (tmp_path / "out").exists()
    one_line(_lowg("report", str(run)), 2, f"lowg: error: {stale}")


def test_rollback_steps_back_through_the_deployed_tables(drifted, tmp_path):
    # Must show 4: deployed tables of nights 1, 3, 4 (night 2 needed review). Each rollback
    # puts the one before back byte for byte (night 1's made again from its run folder: the
    # deploy of night 4 removed its copy), refuses a tampered table, and is recorded.
    src, _, _, tables = drifted
    runs = tmp_path / "runs"
    shutil.copytree(src, runs, symlinks=True)
    ids = [h["run_id"] for h in _history(runs)]
    assert not (runs / "B-7" / f"deployed-{ids[0]}").exists()
    done = _lowg("rollback", "--runs", str(runs))
    assert done.returncode == 0, done.stderr
    assert done.stdout == (f"B-7: rolled back; deployed again: the table of run {ids[2]} (that "
                           f"of {ids[3]} is kept beside it)\n")
    assert _tree(runs / "B-7" / "deployed") == tables[2]
    gains = runs / "B-7" / ids[0] / "tune" / "gains.json"
    before = _tamper(gains)
    one_line(_lowg("rollback", "--runs", str(runs), "--rig", "B-7"), 2,
              f"lowg: error: {gains}: content_sha256 does not match the table's content")
    assert _tree(runs / "B-7" / "deployed") == tables[2]
    gains.write_bytes(before)
    assert _lowg("rollback", "--runs", str(runs)).returncode == 0
    assert _tree(runs / "B-7" / "deployed") == tables[0]
    one_line(_lowg("rollback", "--runs", str(runs)), 2,
              f"lowg: error: {runs / 'B-7'}: no table was deployed before that of {ids[0]}")
    listed = json.loads(_lowg("history", "--runs", str(runs), "--json").stdout)["B-7"]
    assert [h["deployed_now"] for h in listed] == [True, False, False, False]
    assert [(h["rolled_back"] or {}).get("to") for h in listed] == [None, None, ids[0], ids[2]]
    assert all(h["folder_kept"] for h in listed)
    for h in listed:
        assert {k: v for k, v in h.items() if k not in ("deployed_now", "folder_kept")} == (
            history_row(runs / "B-7" / h["run_id"]))


def test_history_lists_every_rig_and_rollback_needs_a_rig_among_several(lab):
    tmp, _ = lab
    runs = tmp / "runs"
    done = _lowg("history", "--runs", str(runs))
    assert done.returncode == 0, done.stderr
    heads = [x for x in done.stdout.splitlines() if not x.startswith(" ")]
    assert heads == [f"B-7: 1 run ({runs / 'B-7'})", f"C-2: 1 run ({runs / 'C-2'})"]
    row = done.stdout.splitlines()[1]
    assert row.endswith("passed; deployed, deployed now")
    assert "friction.coulomb_pos_nm 2.59" in done.stdout.splitlines()[2]
    assert re.match(r"    judged peaks \(N\): 10kg/paper \d+\.\d+, 10kg/sweep \d+\.\d+",
                    done.stdout.splitlines()[3])
    one_line(_lowg("rollback", "--runs", str(runs)), 2,
              f"lowg: error: {runs}: holds the runs of rigs B-7, C-2: name one with --rig")
    one_line(_lowg("history", "--runs", str(runs), "--rig", "X-1"), 2,
              f"lowg: error: {runs / 'X-1'}: no runs of rig X-1")


def test_a_rollback_killed_before_it_recorded_is_recorded_by_the_next_open(drifted, tmp_path):
    src, _, _, _ = drifted
    runs = tmp_path / "runs"
    shutil.copytree(src, runs, symlinks=True)
    ids = [h["run_id"] for h in _history(runs)]
    done = _lowg("rollback", "--runs", str(runs), env={**os.environ, KILL_ENV: "rolled-back"})
    assert done.returncode == -9
    assert os.readlink(runs / "B-7" / "deployed") == f"deployed-{ids[2]}"
    assert not _history(runs)[3]["rolled_back"]
    with open_runs(runs / "B-7", "B-7") as store:
        assert store.recovered == [f"{runs / 'B-7' / ids[3]}: rolled back to {ids[2]} by a "
                                   "rollback killed before it was recorded: recorded now"]
    assert _history(runs)[3]["rolled_back"]["to"] == ids[2]


def test_a_runs_folder_serves_one_rig(lab, tmp_path):
    # C-2's night on B-7's runs folder (renamed by hand): refused before anything is
    # written (the lock file aside), naming both rigs.
    tmp, _ = lab
    runs = tmp_path / "C-2"
    shutil.copytree(tmp / "runs" / "B-7", runs, symlinks=True)
    before = _tree(runs)
    with pytest.raises(StoreError, match=f"^{runs}: the runs folder of rig B-7 \\(its deployed "
                                        "table\\), not of rig C-2: a runs folder serves one rig$"):
        run_nightly(runs, logs=tmp / "day", recordings=sorted((tmp / "day").glob("C-2_*")),
                    config=tmp / "configs" / "C-2.toml")
    after = _tree(runs)
    for tree in (before, after):
        tree.pop("nightly.lock")  # holds the pid of whoever took the lock last
    assert after == before


def _fleet_row(page: str, rig_id: str) -> list[str]:
    """The cells of a rig's row of the fleet page, as text."""
    row = page.split(f'<tr id="rig-{rig_id}">', 1)[1].split("</tr>", 1)[0]
    return [re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<td>(.*?)</td>", row)]


def test_a_fleet_night_leaves_each_store_as_its_rig_ended_and_the_fleet_page_says_so(
        tmp_path, small, lab_criteria):
    # Issue 25, must-show 5: three rigs, one deploys (B-7), one fails validation (C-2, whose
    # lab asks for a band no controller holds), one is busy (E-3: its runs folder locked by
    # a rollback in progress, here this process), after a fleet night killed with -9. Each
    # store as its rig ended; the night's status the worst of theirs (1); RUNS/index.html a
    # row per rig with tonight's word, the last night's status, the deployed table's run
    # and the band it holds.
    day, configs, runs = tmp_path / "day", tmp_path / "configs", tmp_path / "runs"
    day.mkdir()
    configs.mkdir()
    for seed, rig_id in enumerate(("B-7", "C-2", "E-3")):
        _simulate(day, rig_id, RIGS.get(rig_id, []), 100 * seed)
        _config(configs / f"{rig_id}.toml", rig_id)
    strict = configs / "C-2.toml"
    doc = tomllib.loads(strict.read_text())
    doc["validate"]["fluctuation_n"] = 0.05
    strict.write_text(tomli_w.dumps(doc))
    budget = [o for o in small if o not in lab_criteria]  # each config's criteria its own
    night = ["nightly", "--logs", str(day), "--config", str(configs), "--runs", str(runs),
             "--quiet", *_sets(budget)]
    with open_runs(runs / "E-3", "E-3", command="rollback"):  # as a rollback holds it
        # kill -9 mid-fleet (the rigs side by side on the two workers: the first to start
        # its tuning kills the process), then the fleet night that recovers every store
        killed = _lowg(*night, env={**os.environ, KILL_ENV: "tune"})
        assert killed.returncode == -9, killed.stderr
        assert list(runs.glob("*/*.partial"))
        done = _lowg(*night)
    assert done.returncode == 1, done.stderr
    for rig_id in ("B-7", "C-2"):  # each killed run kept as .failed, its log says so
        (failed,) = (runs / rig_id).glob("*.failed")
        assert (failed / "log.txt").read_text().splitlines()[-1].startswith("killed: found")
        assert f"{failed.with_suffix('.partial')}: a nightly killed at work" in done.stderr
    history = {r: read_history(runs / r) for r in ("B-7", "C-2", "E-3")}
    assert [h["status"] for h in history["B-7"]] == ["passed"]
    assert [h["status"] for h in history["C-2"]] == ["validation failed"]
    assert history["E-3"] == []
    assert (runs / "B-7" / "deployed").is_symlink()
    assert not (runs / "C-2" / "deployed").exists()
    assert [p.name for p in (runs / "E-3").iterdir()] == ["nightly.lock"]
    page = (runs / "index.html").read_text()
    b7, c2, e3 = (_fleet_row(page, r) for r in ("B-7", "C-2", "E-3"))
    run_b7, run_c2 = history["B-7"][0]["run_id"], history["C-2"][0]["run_id"]
    assert b7[:5] == ["B-7", "deployed", run_b7, "passed", run_b7]
    nominal, stress = (max(v for k, v in history["B-7"][0]["metrics"].items()
                           if k.split("/")[1] in ("paper", "sweep") and k.endswith("/stress") == s)
                       for s in (False, True))
    assert (float(b7[6]), float(b7[7])) == pytest.approx((nominal, stress), rel=1e-4)
    assert c2[:6] == ["C-2", "validation failed", run_c2, "validation failed", "—", "—"]
    assert e3[1].startswith(f"error (exit 75): {runs / 'E-3'}: another lowg is at work on this "
                            f"runs folder (lowg rollback, pid {os.getpid()} on ")
    assert e3[2:5] == ["—", "no night yet", "—"]
    for rig_id, run_id in (("B-7", run_b7), ("C-2", run_c2)):
        assert f'<a href="{rig_id}/{run_id}/report.html">' in page
        assert (runs / rig_id / run_id / "report.html").is_file()


def test_in_a_fleet_night_a_refused_rig_a_rig_without_recordings_and_an_unknown_file_end_alone(
        lab, small, tmp_path):
    # docs/nightly.md, several rigs: C-2's runs folder is B-7's (copied by hand), so C-2's
    # night is refused (exit 2, its one line) and it alone ends; E-9, configured, has no
    # recording tonight: "not run", status 0; a rosbag2 whose metadata.yaml is hostile names
    # no rig: left out of every rig's night with a line naming it. B-7 deploys; the night's
    # status is the worst of its rigs' (2), and each rig has its row on the fleet page.
    tmp, _ = lab
    day, configs, runs = tmp_path / "day", tmp_path / "configs", tmp_path / "runs"
    day.mkdir()
    for rig_id in RIGS:  # B-7's and C-2's recordings, not D-1's
        for path in (tmp / "day").glob(f"{rig_id}_*.mcap"):
            shutil.copy(path, day)
    bag = _hostile_bag(day / "bomb", "an alias bomb of 9 levels")
    shutil.copytree(tmp / "configs", configs)
    _config(configs / "E-9.toml", "E-9")
    shutil.copytree(tmp / "runs" / "B-7", runs / "C-2", symlinks=True)
    before = _tree(runs / "C-2")
    done = _lowg("nightly", "--logs", str(day), "--config", str(configs), "--runs", str(runs),
                 "--quiet", *_sets(small))
    assert done.returncode == 2, done.stderr
    refused = (f"{runs / 'C-2'}: the runs folder of rig B-7 (its deployed table), not of rig "
               "C-2: a runs folder serves one rig")
    left_out = (f"lowg: warning: {bag}: left out of every rig's night: its rig cannot be told "
                f"({bag / 'metadata.yaml'}: ")
    warning, error = done.stderr.splitlines()
    assert warning.startswith(left_out), warning
    assert HOSTILE_BAGS["an alias bomb of 9 levels"][1] in warning
    assert error == f"lowg: error: rig C-2: {refused}"
    lines = done.stdout.splitlines()
    not_run = f"not run: no recording of this rig in {day}"
    assert lines[0] == f"E-9: {not_run}"  # told before any rig runs
    assert "C-2: ended in an error (exit 2)" in lines
    run = _run(runs / "B-7")
    assert lines[-1] == f"B-7: deployed, run {run.name}"  # C-2 ends first, at its open
    assert sorted(Path(i["path"]).name for i in json.loads((run / "run.json").read_text())[
        "inputs"]) == sorted(f"B-7_{e}.mcap" for e in DAY)  # the bag is not among them
    assert os.readlink(runs / "B-7" / "deployed") == f"deployed-{run.name}"
    after = _tree(runs / "C-2")
    for tree in (before, after):
        tree.pop("nightly.lock")  # holds the pid of whoever took the lock last
    assert after == before
    assert sorted(p.name for p in runs.iterdir()) == ["B-7", "C-2", "index.html"]  # no E-9/
    page = (runs / "index.html").read_text()
    assert _fleet_row(page, "B-7")[:5] == ["B-7", "deployed", run.name, "passed", run.name]
    # C-2's folder holds B-7's runs: none of them is shown as C-2's
    assert _fleet_row(page, "C-2") == ["C-2", f"error (exit 2): {refused}", "—",
                                       "no night yet", "—", "—", "—", "—", "—"]
    assert _fleet_row(page, "E-9") == ["E-9", not_run, "—", "no night yet", "—", "—", "—",
                                       "—", "—"]
    # E-9 alone (--rig): a rig without recordings tonight is no error, 0 (a day without any
    # recording, or one config on another rig's day, is bad input: 2); the bag named again.
    alone = _lowg("nightly", "--logs", str(day), "--config", str(configs), "--runs", str(runs),
                  "--rig", "E-9", "--quiet")
    assert alone.returncode == 0, alone.stderr
    assert alone.stdout == f"E-9: {not_run}\n"
    assert alone.stderr == f"{warning}\n"


def test_a_ctrl_c_while_one_rigs_end_is_handled_ends_the_other_rigs_nights():
    # The fleet's main thread handles each rig's end (the fleet page, a line) between its
    # waits for the rigs' threads: a Ctrl-C there ends every other rig's night (at its next
    # check, or before it began), as a Ctrl-C in the wait does (one run of the suite: both
    # rigs ran to their ends and deployed after a Ctrl-C mid-fleet, then exit 130).
    workers, ends = Workers(2), []

    def one(name: str) -> str:
        for _ in range(200 if name == "slow" else 0):  # 10 s unless cancelled
            workers.check()
            time.sleep(0.05)
        ends.append(name)
        return name

    def on_end(night: str) -> None:
        raise KeyboardInterrupt  # while the first end is handled

    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        _drain(_side_by_side(["quick", "slow"], one, workers, 2), on_end)
    assert ends == ["quick"]  # the slow rig's night never reached its end
    assert time.monotonic() - t0 < 5.0


def test_ctrl_c_mid_fleet_closes_each_rigs_run_as_ctrl_c_closes_one_night(lab, small, tmp_path):
    # Issue 25, item 1: SIGINT while the rigs run side by side (the first to start its
    # identification sends it): 130, no traceback; every rig's run that had begun kept as
    # .failed with the reason in its log (a rig whose thread had not yet opened its run
    # when the signal came, as on a slower machine, has none and is not begun after it),
    # nothing recorded or deployed, no lock held.
    tmp, _ = lab
    done = _lowg("nightly", "--logs", str(tmp / "day"), "--config", str(tmp / "configs"),
                 "--runs", str(tmp_path), "--quiet", *_sets(small),
                 env={**os.environ, KILL_ENV: "identify:INT"})
    assert done.returncode == 130, done.stderr
    assert "Traceback" not in done.stderr
    assert done.stderr.splitlines()[-1] == "lowg: interrupted"
    begun = 0
    for rig_id in RIGS:
        store = tmp_path / rig_id
        runs = [p for p in store.glob("*") if p.is_dir()]
        assert [p.suffix for p in runs] in ([], [".failed"])
        for failed in runs:
            assert (failed / "log.txt").read_text().rstrip().endswith(
                "ERROR interrupted (SIGINT)")
            begun += 1
        assert not (store / "deployed").exists()
        assert read_history(store) == []
        with open_runs(store, rig_id):  # the lock is free
            pass
    assert begun >= 1  # the rig that sent the signal
