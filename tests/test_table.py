"""The gain table reader (tune/table.py): a complete, intact table or one line naming the
file and the key (issue 15, item 2)."""

import copy
import json

import pytest

from lowg.core.errors import DocumentError
from lowg.tune.export import write_gains
from lowg.tune.table import CONTENT_KEYS, GainsError, content_sha256, read_gains
from lowg.tune.table import ROW_UNITS as COLUMNS

LOADS = (10.0, 20.0, 30.0, 40.0, 50.0)
TS = 0.001


@pytest.fixture(scope="module")
def table(cfg, hand_schedule, tmp_path_factory):
    """A gains.json as tune.export writes it, five loads."""
    out = tmp_path_factory.mktemp("table")
    doc = write_gains(hand_schedule(LOADS), out, rig=cfg.rig, controller=cfg.controller,
                      run_id=None, provenance={"inputs": []})
    return out / "gains.json", doc


def _write(tmp_path, doc, rehash=True):
    if rehash and all(k in doc for k in CONTENT_KEYS):  # each defect on its own, not by the hash
        doc["content_sha256"] = content_sha256(doc)
    path = tmp_path / "gains.json"
    path.write_text(json.dumps(doc))
    return path


def test_the_exported_table_reads_back_whole(table):
    path, doc = table
    assert read_gains(path, loads_kg=LOADS, sample_time_s=TS) == doc
    assert list(doc["units"]) == list(COLUMNS)


def _as_v2(doc: dict) -> dict:
    """The table as lowg-gains/2 wrote it: no family (nor the observer's rule)."""
    doc = copy.deepcopy(doc)
    doc["format"] = "lowg-gains/2"
    del doc["controller"]["family"], doc["rules"]["observer"]
    return doc


def test_a_lowg_gains_2_table_still_reads_as_the_papers_law(table, tmp_path):
    # A deployed table of the format before (no family) reads and runs the RBF-PID, the
    # same controller as its lowg-gains/3 twin; one that names a family is refused.
    from lowg.tune.table import controller_of_row, family_of

    _, doc = table
    old = read_gains(_write(tmp_path, _as_v2(doc)), loads_kg=LOADS, sample_time_s=TS)
    assert family_of(old) == "rbf_pid"
    for row_old, row in zip(old["rows"], doc["rows"], strict=True):
        a, b = controller_of_row(old, row_old), controller_of_row(doc, row)
        assert a.observer is None
        assert (a.gains, a.learning) == (b.gains, b.learning)
    named = _as_v2(doc)
    named["controller"]["family"] = "rbf_pid_observer"
    with pytest.raises(GainsError, match=r"controller\.family is not a key of a lowg-gains/2"):
        read_gains(_write(tmp_path, named))


def _rows(doc, keep):
    doc["rows"] = [r for r in doc["rows"] if r["mass_kg"] in keep]


def _set(key, value, row=0):
    def change(doc):
        doc["rows"][row][key] = value
    return change


@pytest.mark.parametrize(("defect", "message"), [
    (lambda d: d.update(rows=[]), r"rows is not a non-empty list \(one row per load\)"),
    (lambda d: _rows(d, (10.0, 20.0)), r"rows are for \[10, 20\] kg, the configured loads are "
                                       r"\[10, 20, 30, 40, 50\] kg \(\[tune\] loads_kg"),
    (lambda d: _rows(d, (30.0,)), r"rows are for \[30\] kg, the configured loads are"),
    (lambda d: _rows(d, (10.0, 20.0, 30.0, 40.0)), r"rows are for \[10, 20, 30, 40\] kg"),
    (lambda d: d["rows"].insert(1, dict(d["rows"][0])),
     r"rows\[1\].mass_kg 10 kg is not above the row before \(10 kg\)"),
    (lambda d: d["rows"].reverse(), r"rows\[1\].mass_kg 40 kg is not above the row before"),
    (lambda d: d["controller"].update(sample_time_s=0.1),
     r"controller.sample_time_s 0.1 s is not the controller's 0.001 s \(\[controller\] "
     r"sample_time_s\)"),
    (lambda d: d["controller"].update(sample_time_s="0.001"),
     r"controller.sample_time_s '0.001' is not a finite number"),
    (_set("kp_v_per_nm", "5"), r"rows\[0\].kp_v_per_nm '5' is not a finite number"),
    (_set("ki_v_per_nm_s", True, 2), r"rows\[2\].ki_v_per_nm_s True is not a finite number"),
    (_set("k_p", 5.0), r"rows\[0\].k_p is not a column of an rbf_pid table"),
    (lambda d: d.update(format="lowg-gains/1"), r"not a lowg-gains/2 or lowg-gains/3 table"),
    (lambda d: d.pop("loop"), r"has no loop"),
    (lambda d: d["controller"].update(dead_zone_rule="x"),
     r"controller.dead_zone_rule 'x' is not one of literal, counter"),
    (lambda d: d["loop"].update(delay_periods="1"), r"loop.delay_periods '1' is not a number"),
    (_set("learning", "maybe"), r"rows\[0\].learning 'maybe' is not one of adaptive, fixed"),
    (_set("rbf_width_0", -1.0), r"rows\[0\] \(10 kg\): RBF widths"),
    (lambda d: d["units"].pop("eta_p"), r"units has no eta_p \(a column of every rbf_pid table\)"),
    (lambda d: d["units"].update(kp_v_per_nm="V/N"),
     r"units.kp_v_per_nm is 'V/N', lowg writes 'V/\(N m\)'"),
])
def test_an_incomplete_table_is_refused_naming_the_key(table, tmp_path, defect, message):
    doc = copy.deepcopy(table[1])
    defect(doc)
    path = _write(tmp_path, doc)
    with pytest.raises(GainsError, match=f"^{path}: {message}") as info:
        read_gains(path, loads_kg=LOADS, sample_time_s=TS)
    assert "\n" not in str(info.value)


def test_every_column_of_the_export_is_required_in_every_row(table, tmp_path):
    # The required fields are the export's columns (tune.export.ROW_UNITS), not a second
    # list.
    for name in COLUMNS:
        doc = copy.deepcopy(table[1])
        del doc["rows"][3][name]
        path = _write(tmp_path, doc)
        with pytest.raises(GainsError, match=rf"rows\[3\] has no {name}$"):
            read_gains(path, loads_kg=LOADS, sample_time_s=TS)


def test_an_edited_table_no_longer_matches_its_hash(table, tmp_path):
    doc = copy.deepcopy(table[1])
    doc["rows"][1]["kp_v_per_nm"] = 40.0  # issue 11: a hand-edited k_p
    path = _write(tmp_path, doc, rehash=False)
    with pytest.raises(GainsError, match=r"content_sha256 does not match the table's content"):
        read_gains(path)
    doc.pop("rows")
    path = _write(tmp_path, doc, rehash=False)
    with pytest.raises(GainsError, match=rf"^{path}: has no rows$"):
        read_gains(path)


def test_a_table_that_is_not_strict_json_is_refused(table, tmp_path):
    text = table[0].read_text()
    path = tmp_path / "gains.json"
    path.write_text(text.replace(f"{table[1]['rows'][0]['eta_p']!r}", "NaN", 1))
    with pytest.raises(DocumentError, match=r"cannot be read as JSON \(NaN is not a "):
        read_gains(path)
    path.write_text(text[: len(text) // 2])
    with pytest.raises(DocumentError, match=r"cannot be read as JSON"):
        read_gains(path)
