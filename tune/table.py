"""The one reader of a gain table (gains.json, lowg-gains/3 or /2): complete and intact, or
refused.

Every consumer of a gains.json (``lowg validate``, the nightly's validation stage and its
view of the deployed table, ``lowg firmware``) reads it here. What a table must hold comes
from the single definition of its schema in :mod:`tune.export` (the shared ``controller``
constants and rules, the ``loop``, every row column with its unit), so a column is required
the day it is exported.
"""

import itertools
import math
from collections.abc import Sequence
from pathlib import Path

from lowg.rig.errors import LowgError, shown
from lowg.rig.ids import RIG_ID_RULE, is_rig_id, is_run_id
from lowg.rig.jsonio import is_number, read_json
from lowg.rig.observer import whole_delay_periods

from .export import (
    CONTENT_KEYS,
    CONTROLLER_KEYS,
    FAMILIES,
    FORMATS_READ,
    LEARNING,
    LOOP_KEYS,
    OBSERVER_FAMILY,
    RULE_VALUES,
    content_sha256,
    controller_of_row,
    family_of,
    row_units,
)

__all__ = ["GainsError", "check_gains", "read_gains"]

MAX_ROWS = 100  # loads in one table ([tune] loads_kg): the firmware's golden vectors grow with it


class GainsError(LowgError, ValueError):
    """A gain table that is not a complete, intact lowg-gains table (names file and key)."""


def _same(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0)


def _kg(masses: Sequence[float]) -> str:
    return "[" + ", ".join(f"{m:g}" for m in masses) + "] kg"


def check_gains(doc, path: Path, *, loads_kg: Sequence[float] | None = None,
                sample_time_s: float | None = None) -> dict:
    """``doc`` if it is a complete lowg-gains/3 (or /2) table, else a :class:`GainsError`.

    Complete: the format and every content key; a /3 table's controller family one of
    :data:`tune.export.FAMILIES` (an observer table's ``observer_delay_periods`` the whole
    periods of its loop's delay); the rig id a rig id, the run id null or
    a run id (:mod:`rig.ids`); the ``controller`` constants finite numbers
    (``sample_time_s`` equal to the controller's, s, when given) and its rules legal values;
    the ``loop`` numbers (a voltage limit of null: none); ``units`` naming every column of the
    family, and only those, with the unit lowg writes; ``rows`` a non-empty list, each row
    exactly the table's columns (finite numbers) and its learning kind, masses strictly
    increasing (one row per load of ``loads_kg`` when given), every row's controller within
    its legal ranges;
    ``content_sha256`` matching the content.
    """
    def fail(what: str) -> GainsError:
        return GainsError(f"{path}: {what}")

    if not isinstance(doc, dict) or doc.get("format") not in FORMATS_READ:
        raise fail(f"not a {' or '.join(FORMATS_READ)} table (format "
                   f"{shown(doc.get('format') if isinstance(doc, dict) else None)})")
    for key in (*CONTENT_KEYS, "content_sha256"):
        if key not in doc:
            raise fail(f"has no {key}")
    # The ids reach a C header, file names, HTML and terminals: nothing but their patterns.
    if not is_rig_id(doc["rig_id"]):
        raise fail(f"rig_id {shown(doc['rig_id'])} is not a rig id ({RIG_ID_RULE})")
    if doc["run_id"] is not None and not is_run_id(doc["run_id"]):
        raise fail(f"run_id {shown(doc['run_id'])} is neither null (a lowg tune candidate) "
                   "nor a run id (YYYYMMDDThhmmssZ-xxxxxxxx)")
    ctrl, loop, units, rows = doc["controller"], doc["loop"], doc["units"], doc["rows"]
    if not isinstance(ctrl, dict):
        raise fail("controller is not an object")
    for key in CONTROLLER_KEYS:
        v = ctrl.get(key)
        if not is_number(v) or (key == "dead_zone_samples" and not isinstance(v, int)):
            raise fail(f"controller.{key} {shown(v)} is not a finite number"
                       + (" of samples" if key == "dead_zone_samples" else ""))
    if not ctrl["sample_time_s"] > 0:
        raise fail(f"controller.sample_time_s {shown(ctrl['sample_time_s'])} is not positive")
    if sample_time_s is not None and not _same(ctrl["sample_time_s"], sample_time_s):
        raise fail(f"controller.sample_time_s {ctrl['sample_time_s']:g} s is not the "
                   f"controller's {sample_time_s:g} s ([controller] sample_time_s)")
    for key, legal in RULE_VALUES.items():
        if ctrl.get(key) not in legal:
            raise fail(f"controller.{key} {shown(ctrl.get(key))} is not one of {', '.join(legal)}")
    if doc["format"] == FORMATS_READ[0]:
        if "family" in ctrl:  # a /2 table is the paper's law: family_of reads it so
            raise fail("controller.family is not a key of a lowg-gains/2 table")
    elif ctrl.get("family") not in FAMILIES:
        raise fail(f"controller.family {shown(ctrl.get('family'))} is not one of "
                   f"{', '.join(FAMILIES)}")
    for key in LOOP_KEYS:
        v = loop.get(key, "missing") if isinstance(loop, dict) else "missing"
        if not (is_number(v) or (v is None and key == "voltage_limit_v")):
            raise fail(f"loop.{key} {shown(v)} is not a number")
    family = family_of(doc)
    if family == OBSERVER_FAMILY:
        n = ctrl.get("observer_delay_periods")
        if not (isinstance(n, int) and not isinstance(n, bool)
                and n == whole_delay_periods(loop["delay_periods"])):
            raise fail(f"controller.observer_delay_periods {shown(n)} is not the whole periods "
                       f"of loop.delay_periods {loop['delay_periods']:g}")
    if not isinstance(units, dict):
        raise fail("units is not an object")
    columns = row_units(family)
    for name, unit in columns.items():
        if name not in units:
            raise fail(f"units has no {name} (a column of every {family} table)")
        if units[name] != unit:
            raise fail(f"units.{name} is {shown(units[name])}, lowg writes {shown(unit)}")
    stray = [name for name in units if name not in columns]
    if stray:
        raise fail(f"units.{stray[0]} is not a column of an {family} table")
    if not isinstance(rows, list) or not rows:
        raise fail("rows is not a non-empty list (one row per load)")
    if len(rows) > MAX_ROWS:
        raise fail(f"rows holds {len(rows)} rows, more than a table of at most {MAX_ROWS} loads")
    for k, row in enumerate(rows):
        if not isinstance(row, dict):
            raise fail(f"rows[{k}] is not an object")
        missing = [c for c in (*units, "learning") if c not in row]
        if missing:
            raise fail(f"rows[{k}] has no {missing[0]}")
        extra = [c for c in row if c not in columns and c != "learning"]
        if extra:
            raise fail(f"rows[{k}].{extra[0]} is not a column of an {family} table")
        bad = [c for c in units if not is_number(row[c])]
        if bad:
            raise fail(f"rows[{k}].{bad[0]} {shown(row[bad[0]])} is not a finite number")
        if row["learning"] not in LEARNING:
            raise fail(f"rows[{k}].learning {shown(row['learning'])} is not one of "
                       f"{', '.join(LEARNING)}")
    masses = [r["mass_kg"] for r in rows]
    for k, (a, b) in enumerate(itertools.pairwise(masses), start=1):
        if not b > a:
            raise fail(f"rows[{k}].mass_kg {b:g} kg is not above the row before ({a:g} kg): "
                       "masses must strictly increase")
    if loads_kg is not None:
        want = sorted(loads_kg)
        if len(masses) != len(want) or not all(map(_same, masses, want)):
            raise fail(f"rows are for {_kg(masses)}, the configured loads are {_kg(want)} "
                       "([tune] loads_kg: one row per load)")
    for k, row in enumerate(rows):  # the controller's own settings within their ranges
        try:
            controller_of_row(doc, row)
        except LowgError as exc:
            raise fail(f"rows[{k}] ({row['mass_kg']:g} kg): {exc}") from None
    if doc["content_sha256"] != content_sha256(doc):
        raise fail("content_sha256 does not match the table's content (edited after export?)")
    return doc


def read_gains(path: str | Path, *, loads_kg: Sequence[float] | None = None,
               sample_time_s: float | None = None) -> dict:
    """The complete lowg-gains table in ``path`` (:func:`check_gains`); a one-line
    :class:`GainsError` naming the file and the key otherwise."""
    path = Path(path)
    return check_gains(read_json(path), path, loads_kg=loads_kg, sample_time_s=sample_time_s)
