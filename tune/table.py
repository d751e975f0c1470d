"""The one reader of a gain table (gains.json, lowg-gains/1): complete and intact, or refused.

Every consumer of a gains.json (``lowg validate``, the nightly's validation stage, its view
of the deployed table) reads it here. The columns a row must hold come from the single
definition of the table, :data:`tune.run.UNITS` (what :mod:`tune.export` writes), so a new
column is required the day it is exported.
"""

import math
from collections.abc import Sequence
from pathlib import Path

from rig.errors import LowgError
from rig.jsonio import read_json

from .export import FORMAT, content_sha256
from .run import UNITS

__all__ = ["COLUMNS", "GainsError", "check_gains", "read_gains"]

COLUMNS = {"mass_kg": "kg", **UNITS}  # every row's fields and their units


class GainsError(LowgError, ValueError):
    """A gain table that is not a complete, intact lowg-gains/1 table (names file and key)."""


def _number(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _same(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0)


def _kg(masses: Sequence[float]) -> str:
    return "[" + ", ".join(f"{m:g}" for m in masses) + "] kg"


def check_gains(doc, path: Path, *, loads_kg: Sequence[float] | None = None,
                sample_time_s: float | None = None) -> dict:
    """``doc`` if it is a complete lowg-gains/1 table, else a :class:`GainsError`.

    Complete: the format; ``sample_time_s`` a positive number (equal to ``sample_time_s``, s,
    when given: the controller's); ``units`` naming every column of :data:`COLUMNS` with its
    unit; ``rows`` a non-empty list of rows, each holding exactly the table's columns, each a
    finite number; masses strictly increasing (and, when ``loads_kg`` is given, one row per
    load); ``content_sha256`` matching the content.
    """
    def fail(what: str) -> GainsError:
        return GainsError(f"{path}: {what}")

    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise fail(f"not a {FORMAT} table (format "
                   f"{doc.get('format') if isinstance(doc, dict) else None!r})")
    ts = doc.get("sample_time_s")
    if not (_number(ts) and ts > 0):
        raise fail(f"sample_time_s {ts!r} is not a positive number of seconds")
    if sample_time_s is not None and not _same(ts, sample_time_s):
        raise fail(f"sample_time_s {ts:g} s is not the controller's {sample_time_s:g} s "
                   "([controller] sample_time_s)")
    units = doc.get("units")
    if not isinstance(units, dict):
        raise fail("has no units")
    for name, unit in COLUMNS.items():
        if name not in units:
            raise fail(f"units has no {name} (a column of every table)")
        if units[name] != unit:
            raise fail(f"units.{name} is {units[name]!r}, lowg writes {unit!r}")
    if "rows" not in doc:
        raise fail("has no rows")
    rows = doc["rows"]
    if not isinstance(rows, list) or not rows:
        raise fail("rows is not a non-empty list (one row per load)")
    for k, row in enumerate(rows):
        if not isinstance(row, dict):
            raise fail(f"rows[{k}] is not an object")
        missing = [c for c in units if c not in row]
        if missing:
            raise fail(f"rows[{k}] has no {missing[0]}")
        extra = [c for c in row if c not in units]
        if extra:
            raise fail(f"rows[{k}].{extra[0]} is not a column of the table's units")
        bad = [c for c in units if not _number(row[c])]
        if bad:
            raise fail(f"rows[{k}].{bad[0]} {row[bad[0]]!r} is not a finite number")
        if k and not row["mass_kg"] > rows[k - 1]["mass_kg"]:
            raise fail(f"rows[{k}].mass_kg {row['mass_kg']:g} kg is not above the row before "
                       f"({rows[k - 1]['mass_kg']:g} kg): masses must strictly increase")
    masses = [r["mass_kg"] for r in rows]
    if loads_kg is not None:
        want = sorted(loads_kg)
        if len(masses) != len(want) or not all(map(_same, masses, want)):
            raise fail(f"rows are for {_kg(masses)}, the configured loads are {_kg(want)} "
                       "([tune] loads_kg: one row per load)")
    if doc.get("content_sha256") != content_sha256(doc):
        raise fail("content_sha256 does not match the table's content (edited after export?)")
    return doc


def read_gains(path: str | Path, *, loads_kg: Sequence[float] | None = None,
               sample_time_s: float | None = None) -> dict:
    """The complete lowg-gains/1 table in ``path`` (:func:`check_gains`); a one-line
    :class:`GainsError` naming the file and the key otherwise."""
    path = Path(path)
    return check_gains(read_json(path), path, loads_kg=loads_kg, sample_time_s=sample_time_s)
