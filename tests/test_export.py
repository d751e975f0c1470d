"""gains.json (lowg-gains/3) specifies the controller: the table alone builds it, its hash
covers all it reads, gains.csv carries units and ids (issue 12, items 1 and 5)."""

import csv
import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from lowg.rig import ConfigError, simulate
from lowg.tune.export import gain_table, write_gains
from lowg.tune.firmware.header import gains_header
from lowg.tune.table import (
    CONTROLLER_COLUMNS,
    CONTROLLER_KEYS,
    FORMAT,
    ROW_UNITS,
    RULE_VALUES,
    GainsError,
    content_sha256,
    controller_of_row,
    read_gains,
    row_at,
)

RUN_ID = "20261215T000000Z-0badcafe"


@pytest.fixture(scope="module")
def written(cfg, hand_schedule, tmp_path_factory):
    """A three-row table written by write_gains, and its folder."""
    d = tmp_path_factory.mktemp("gains")
    doc = write_gains(hand_schedule((10.0, 30.0, 50.0)), d, rig=cfg.rig,
                      controller=cfg.controller, run_id=RUN_ID, provenance={"seed": 1})
    return d, doc


def _numbers(ctrl) -> list[float]:
    """Every number a Controller hands the simulator's kernel."""
    ls = ctrl.learning
    return [ctrl.sample_time_s, ctrl.drum_radius_m, ctrl.voltage_limit_v,
            *dataclasses.astuple(ctrl.gains), *dataclasses.astuple(ctrl.feedforward),
            *ctrl.net.centres.ravel(), *ctrl.net.widths, *ctrl.net.weights,
            *(getattr(ls, f.name) for f in dataclasses.fields(ls))]


def test_the_table_holds_every_constant_of_the_controller_with_the_configured_values(
        cfg, written):
    d, doc = written
    assert doc["format"] == FORMAT == "lowg-gains/3"
    assert (doc["rig_id"], doc["run_id"]) == (cfg.rig.rig_id, RUN_ID)
    ls = cfg.controller.rbf_pid
    assert doc["controller"] == {
        "family": "rbf_pid", "sample_time_s": cfg.controller.sample_time_s,
        "drum_radius_m": cfg.rig.motor.drum_radius_m,
        "rbf_learning_rate": ls.rbf_learning_rate, "rbf_momentum": ls.rbf_momentum,
        "rbf_min_width": ls.min_width, "dead_zone_rule": ls.dead_zone_rule,
        "dead_zone_samples": ls.dead_zone_samples, "static_stage": "signalled",
        "interpolation": "linear", "outside_mass_range": "refused"}
    assert set(doc["controller"]) == set(CONTROLLER_KEYS) | set(RULE_VALUES) | {"family"}
    assert doc["loop"] == dataclasses.asdict(cfg.rig.loop)
    for row in doc["rows"]:
        assert set(row) == set(ROW_UNITS) | {"learning"}
    assert read_gains(d / "gains.json") == doc


def test_the_controller_comes_from_the_table_as_it_was_tuned(cfg, written):
    # The row's controller, built from the table alone, is the configured one with the
    # row's values: the kernel gets the same numbers either way.
    from lowg.rig import PIDGains
    from lowg.tune.grid import GridPoint

    _, doc = written
    row = doc["rows"][1]
    ts = cfg.controller.sample_time_s
    learning = dataclasses.replace(
        cfg.controller.rbf_pid, eta_p=row["eta_p"], eta_i=row["eta_i"], eta_d=row["eta_d"],
        dead_zone_n=row["dead_zone_n"], kp_min=row["kp_min_v_per_nm"],
        kp_max=row["kp_max_v_per_nm"], ki_min=row["ki_min_v_per_nm_s"] * ts,
        ki_max=row["ki_max_v_per_nm_s"] * ts, kd_min=row["kd_min_v_s_per_nm"] / ts,
        kd_max=row["kd_max_v_s_per_nm"] / ts)
    table = controller_of_row(doc, row)
    gains = PIDGains(row["kp_v_per_nm"], row["ki_v_per_nm_s"], row["kd_v_s_per_nm"],
                     row["derivative_filter_s"])
    tuned = GridPoint(gains, learning).controller(cfg.controller, table.net, table.feedforward)
    tuned = dataclasses.replace(tuned, drum_radius_m=cfg.rig.motor.drum_radius_m,
                                voltage_limit_v=cfg.rig.loop.voltage_limit_v)
    assert _numbers(table) == _numbers(tuned)


def test_the_content_hash_changes_whenever_anything_the_controller_reads_changes(written):
    # Every leaf of the content, moved by a relative 1e-9 (a lower bound down, the rest
    # up; a count by one, a string edited, still an id): the hash changes; and every leaf the
    # controller or the header reads is one of them. The provenance is not hashed.
    _, doc = written
    base_header = gains_header(doc)
    read = 0
    paths = ([("rig_id",), ("run_id",)]
             + [("controller", k) for k in doc["controller"]]
             + [("rules", k) for k in doc["rules"]] + [("loop", k) for k in doc["loop"]]
             + [("rows", i, k) for i, r in enumerate(doc["rows"]) for k in r])
    for path in paths:
        moved = json.loads(json.dumps(doc))
        *parents, leaf = path
        node = moved
        for p in parents:
            node = node[p]
        v = node[leaf]
        step = -1e-9 if "_min_" in str(leaf) else 1e-9
        node[leaf] = (v * (1 + step) if isinstance(v, float) and v else 1e-9
                      if isinstance(v, float) else v + 1 if isinstance(v, int)
                      else "counter" if v == "literal" else (v or "") + "-2")
        assert content_sha256(moved) != doc["content_sha256"], path
        moved["content_sha256"] = content_sha256(moved)
        if path == ("controller", "family"):  # no family's table: the header refuses it
            with pytest.raises(ValueError, match="no family"):
                gains_header(moved)
            continue
        changed = gains_header(moved) != base_header
        if path[0] == "rows" and path[2] in CONTROLLER_COLUMNS and path[2] != "mass_kg":
            assert _numbers(controller_of_row(moved, moved["rows"][path[1]])) != _numbers(
                controller_of_row(doc, doc["rows"][path[1]])), path
            assert changed, path
        read += changed
    assert read > len(doc["rows"]) * len(CONTROLLER_COLUMNS)
    moved = json.loads(json.dumps(doc))
    moved["provenance"]["seed"] = 2
    assert content_sha256(moved) == doc["content_sha256"]


def test_gains_csv_has_ids_one_header_row_with_units_and_decimal_points(written):
    d, doc = written
    lines = (d / "gains.csv").read_text().splitlines()
    assert lines[0] == (f'# lowg-gains/3 rig_id="cao2023-sim" run_id="{RUN_ID}" '
                        f"content_sha256={doc['content_sha256']}")
    rows = list(csv.reader(lines[1:]))
    assert rows[0] == [f"{k} [{u}]" for k, u in ROW_UNITS.items()] + ["learning"]
    assert rows[0][1] == "kp_v_per_nm [V/(N m)]"
    assert len(rows) == 1 + len(doc["rows"])
    for values, row in zip(rows[1:], doc["rows"], strict=True):
        assert [float(v) for v in values[:-1]] == [row[k] for k in ROW_UNITS]
        assert values[-1] == row["learning"]
        assert all("." in v or "e" in v for v in values[:-1])  # never a decimal comma


def test_the_table_between_and_outside_its_rows(written):
    # Linear in every controller column between rows; refused outside them.
    doc = written[1]
    lo, hi = doc["rows"][0], doc["rows"][1]
    at = row_at(doc, 17.5)
    for k in CONTROLLER_COLUMNS:
        assert at[k] == pytest.approx(lo[k] + 0.375 * (hi[k] - lo[k]), rel=1e-12, abs=1e-15)
    assert row_at(doc, 30.0) == {k: doc["rows"][1][k] for k in CONTROLLER_COLUMNS}
    for m in (9.99, 50.01):
        with pytest.raises(ConfigError, match=r"outside the scheduled 10\.\.50 kg"):
            row_at(doc, m)


def test_the_simulated_controller_uses_its_own_drum_radius_and_voltage_limit(cfg, written):
    # A table's controller on a plant with another drum and another drive: the error uses
    # the table's radius and the clip its limit (both the plant's when left None).
    _, doc = written
    ctrl = controller_of_row(doc, doc["rows"][2])
    plant = cfg.rig.at_mass(50.0)
    sc = cfg.scenarios.reference_step(0.4)
    sig = ["controller_voltage_v", "voltage_v"]

    def run(c, p=plant):
        return simulate(p, c, sc, settings=cfg.simulator, signals=sig)

    same = run(dataclasses.replace(ctrl, drum_radius_m=None, voltage_limit_v=None))
    np.testing.assert_array_equal(run(ctrl)["controller_voltage_v"],
                                  same["controller_voltage_v"])
    limited = run(dataclasses.replace(ctrl, voltage_limit_v=50.0))["controller_voltage_v"]
    assert limited.max() == 50.0
    assert same["controller_voltage_v"].max() == 72.0
    # A plant whose drive stops at 60 V: the table's controller still computes up to 72 V,
    # the drive applies 60 V at most.
    drive = run(ctrl, plant.replace(loop=plant.loop.replace(voltage_limit_v=60.0)))
    assert (drive["controller_voltage_v"].max(), drive["voltage_v"].max()) == (72.0, 60.0)
    # Unclipped, the first voltage of the step is (k_p + k_i T_s + k_d/T_s) r m g.
    free = dataclasses.replace(ctrl, voltage_limit_v=math.inf)
    u_r = run(free)["controller_voltage_v"][0, 0]
    u_long = run(dataclasses.replace(free, drum_radius_m=0.11))["controller_voltage_v"][0, 0]
    kp, ki, kd = free.gains.incremental(free.sample_time_s)
    assert u_r == pytest.approx((kp + ki + kd) * 0.1 * plant.weight_n, rel=1e-12)
    assert u_long == pytest.approx(1.1 * u_r, rel=1e-12)


def test_a_bad_table_is_one_line_naming_file_and_key(written, tmp_path):
    doc = written[1]
    cases = {
        "v1": ({**doc, "format": "lowg-gains/1"}, "not a lowg-gains/2 or lowg-gains/3 table"),
        "missing": ({k: v for k, v in doc.items() if k != "loop"}, "has no loop"),
        "edited": ({**doc, "rows": [{**doc["rows"][0], "kp_v_per_nm": 9.0}, *doc["rows"][1:]]},
                   "content_sha256 does not match"),
        "rule": ({**doc, "controller": {**doc["controller"], "dead_zone_rule": "x"}},
                 "controller.dead_zone_rule 'x' is not one of literal, counter"),
        "width": ({**doc, "rows": [{**doc["rows"][0], "rbf_width_0": -1.0}, *doc["rows"][1:]]},
                  r"rows\[0\] \(10 kg\): RBF widths"),
        "order": ({**doc, "rows": doc["rows"][::-1]}, "masses must strictly increase"),
    }
    for name, (bad, message) in cases.items():
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(bad))
        with pytest.raises(GainsError, match=message):
            read_gains(path)
    run = subprocess.run([sys.executable, "-m", "lowg", "firmware", "--gains",
                          str(tmp_path / "edited.json"), "--out", str(tmp_path / "fw")],
                         capture_output=True, text=True, check=False)
    assert run.returncode == 2
    assert run.stderr == (f"lowg: error: {tmp_path / 'edited.json'}: content_sha256 does not "
                          "match the table's content (edited after export?)\n")
    assert not (tmp_path / "fw").exists()


def test_gain_table_refuses_a_schedule_of_other_columns(cfg, hand_schedule):
    s = hand_schedule((10.0,))
    del s.columns["rbf_width_3"]
    with pytest.raises(ValueError, match=r"missing \['rbf_width_3'\]"):
        gain_table(s, cfg.rig, cfg.controller, run_id=None)
