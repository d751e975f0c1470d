"""The gain table's schema, its one reader and its row interpolation (gains.json,
lowg-gains/3; lowg-gains/2 still read); :mod:`tune.export` writes it.

gains.json specifies the controller completely (docs/controller.md): the constants every
row shares (``controller``: sample time, drum radius, the RBF identifier's settings, the
dead-zone rule, the static stage, the interpolation rule), the loop it was tuned and
validated in (``loop``: delay, sensor lags, the voltage limit the controller clamps at),
and per load the starting PID, learning rates, dead zone, the learned gains' bounds,
feed-forward and start net, beside the tuner's margins and scores. The table's controller
family (``controller.family``, one per table, :mod:`tune.families`): ``rbf_pid``, the
paper's law, or ``rbf_pid_observer``, the same with a disturbance observer's compensation,
whose rows carry the observer (:data:`rig.observer.COLUMNS`); a lowg-gains/2 table is an
``rbf_pid`` one.
The controller is built from the table alone (:func:`controller_of_row`, :func:`row_at`),
never from the config, so what was validated is what is exported.

The schema of a row is defined here once (:data:`CONTROLLER_COLUMNS`, :data:`TUNER_COLUMNS`,
:data:`CONTROLLER_KEYS`); ``content_sha256`` hashes the canonical JSON of everything but
the provenance (:data:`CONTENT_KEYS`), so the same inputs and seed give the same hash on
any machine and with any number of workers, and any change the controller could see
changes it. Every consumer of a gains.json (``lowg validate``, the nightly's validation
stage and its view of the deployed table, ``lowg firmware``) reads it with
:func:`read_gains`: complete and intact, or refused; a column is required the day it is
exported.
"""

import dataclasses
import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from lowg.core.errors import DocumentError, LowgError, shown
from lowg.core.ids import RIG_ID_RULE, is_rig_id, is_run_id
from lowg.core.jsonio import is_number, read_json
from lowg.rig import Controller, FeedForward, LearningSettings, LoopParams, PIDGains, RBFNet
from lowg.rig.controllers import HIDDEN, INPUTS

from .families import FAMILIES, FAMILY
from .schedule import GainSchedule

__all__ = ["CONTENT_KEYS", "CONTROLLER_COLUMNS", "CONTROLLER_KEYS", "FAMILIES", "FORMAT",
           "FORMATS_READ", "FORMAT_VERSION", "LEARNING", "LOOP_KEYS",
           "ROW_UNITS", "RULES", "RULE_VALUES", "TUNER_COLUMNS", "GainsError", "check_gains",
           "content_sha256", "controller_columns", "controller_of_row", "family_of", "loop_of",
           "net_of_row", "read_gains", "row_at", "row_units", "tabled"]

FORMAT_VERSION = 3
FORMAT = f"lowg-gains/{FORMAT_VERSION}"
FORMATS_READ = ("lowg-gains/2", FORMAT)

# What the controller reads of a row (continuous units), in the order of the C struct.
CONTROLLER_COLUMNS: dict[str, str] = {
    "mass_kg": "kg",
    "kp_v_per_nm": "V/(N m)", "ki_v_per_nm_s": "V/(N m s)", "kd_v_s_per_nm": "V s/(N m)",
    "derivative_filter_s": "s",
    "eta_p": "1", "eta_i": "1", "eta_d": "1",
    "dead_zone_n": "N",
    "kp_min_v_per_nm": "V/(N m)", "kp_max_v_per_nm": "V/(N m)",
    "ki_min_v_per_nm_s": "V/(N m s)", "ki_max_v_per_nm_s": "V/(N m s)",
    "kd_min_v_s_per_nm": "V s/(N m)", "kd_max_v_s_per_nm": "V s/(N m)",
    "ff_accel_v_s2_per_m": "V s^2/m", "ff_velocity_v_s_per_m": "V s/m",
    **{f"rbf_centre_{j}_{i}": ("V" if i == 0 else "N m") for j in range(HIDDEN)
       for i in range(INPUTS)},
    **{f"rbf_width_{j}": "1" for j in range(HIDDEN)},
    **{f"rbf_weight_{j}": "N m" for j in range(HIDDEN)},
}
# What the tuner measured of a row: in gains.json and gains.csv, never in the header.
TUNER_COLUMNS: dict[str, str] = {
    "gain_margin": "1", "phase_margin_deg": "deg", "delay_margin_periods": "periods",
    "sensitivity_peak": "1", "worst_gain_margin": "1", "worst_phase_margin_deg": "deg",
    "worst_delay_margin_periods": "periods", "worst_sensitivity_peak": "1",
    "score_n_s": "N s", "score_nominal_n_s": "N s", "score_worst_case_n_s": "N s",
    "criteria_broken": "1", "score_pid_n_s": "N s", "score_pid_ff_n_s": "N s",
    "score_default_rbf_pid_n_s": "N s",
}
ROW_UNITS = {**CONTROLLER_COLUMNS, **TUNER_COLUMNS}  # every numeric column of an rbf_pid row
# The constants every row shares: name -> unit (numbers), and the rules' legal values.
CONTROLLER_KEYS: dict[str, str] = {
    "sample_time_s": "s", "drum_radius_m": "m", "rbf_learning_rate": "1",
    "rbf_momentum": "1", "rbf_min_width": "1", "dead_zone_samples": "samples",
}
RULE_VALUES: dict[str, tuple[str, ...]] = {
    "dead_zone_rule": ("literal", "counter"), "static_stage": ("signalled",),
    "interpolation": ("linear",), "outside_mass_range": ("refused",),
}
LOOP_KEYS = tuple(f.name for f in dataclasses.fields(LoopParams))
RULES = {
    "error": "e = drum_radius_m (F_ref - F_m), N m, with F_m the measured tension and F_ref "
             "the reference; the sling torque y = drum_radius_m F_m feeds the RBF identifier",
    "static_stage": "signalled: the gains do not learn until the rig's sequencer signals the "
                    "end of the static stage (the load set free to move); from that sample on "
                    "they learn at every sample until the next reset. The RBF identifier "
                    "learns from the first sample",
    "dead_zone": "literal: k_i = its start while |e| <= dead_zone_n drum_radius_m; counter: "
                 "k_i frozen there, back to its start after dead_zone_samples samples in a "
                 "row; outside the zone k_i learns and the count restarts",
    "interpolation": "linear: at a load between two rows every controller column is "
                     "interpolated linearly in mass_kg, then the controller runs as for a row",
    "outside_mass_range": "refused: a load below the first row's mass_kg or above the last "
                          "one's has not been validated; the controller does not start",
    "voltage_limit": "the computed voltage is clipped at +-loop.voltage_limit_v (null: none) "
                     "and the integrator holds what was clipped (anti-windup)",
    **{f.part: f.rule for f in FAMILY.values() if f.part is not None},
}
CONTENT_KEYS = ("format", "rig_id", "run_id", "controller", "rules", "loop", "units", "rows")
LEARNING = ("adaptive", "fixed")  # a row's learning: some rate above zero, or all zero


def tabled(v: float) -> float:
    """``v`` as a table holds it, to 15 significant digits: the double nearest a short
    decimal (29.4, not the 29.400000000000002 that 0.1 x 30 x 9.8 makes in binary), at
    most 5e-16 away; a tabled value tables as itself."""
    return float(f"{float(v):.15g}")


def family_of(doc: Mapping) -> str:
    """The table's controller family (a lowg-gains/2 table's is rbf_pid)."""
    return doc["controller"].get("family", FAMILIES[0])


def controller_columns(family: str) -> dict[str, str]:
    """What the controller reads of a row of a table of ``family``, with units."""
    return {**CONTROLLER_COLUMNS, **FAMILY[family].columns}


def row_units(family: str) -> dict[str, str]:
    """Every numeric column of a row of a table of ``family``, with units."""
    return {**controller_columns(family), **TUNER_COLUMNS}


def content_sha256(doc: Mapping) -> str:
    """sha256 of the canonical JSON of the table's content (all but the provenance)."""
    keep = {k: doc[k] for k in CONTENT_KEYS}
    return hashlib.sha256(json.dumps(keep, sort_keys=True, separators=(",", ":"),
                                     allow_nan=False).encode()).hexdigest()



def loop_of(doc: Mapping) -> LoopParams:
    """The loop the table was tuned and validated in."""
    return LoopParams(**{k: math.inf if v is None else v for k, v in doc["loop"].items()})


def row_at(doc: Mapping, mass_kg: float) -> dict[str, float]:
    """The controller columns at ``mass_kg`` by the table's rule: linear between rows, a
    ConfigError outside them."""
    rows = doc["rows"]
    masses = np.array([r["mass_kg"] for r in rows])
    cols = {k: np.array([r[k] for r in rows], dtype=float)
            for k in controller_columns(family_of(doc)) if k != "mass_kg"}
    return {"mass_kg": float(mass_kg), **GainSchedule(masses, cols, {}).at(float(mass_kg))}


def net_of_row(row: Mapping[str, float]) -> RBFNet:
    """The start net of one row: centres, widths and weights."""
    return RBFNet(np.array([[row[f"rbf_centre_{j}_{i}"] for i in range(INPUTS)]
                            for j in range(HIDDEN)]),
                  np.array([row[f"rbf_width_{j}"] for j in range(HIDDEN)]),
                  np.array([row[f"rbf_weight_{j}"] for j in range(HIDDEN)]))


def controller_of_row(doc: Mapping, row: Mapping[str, float]) -> Controller:
    """The RBF-PID with feed-forward (and the observer of an rbf_pid_observer table) that
    one row of the table ``doc`` describes (a row of ``doc["rows"]`` or :func:`row_at`): the
    controller at that load, from the table alone."""
    c = doc["controller"]
    ts = c["sample_time_s"]
    gains = PIDGains(row["kp_v_per_nm"], row["ki_v_per_nm_s"], row["kd_v_s_per_nm"],
                     row["derivative_filter_s"])
    learning = LearningSettings(
        rbf_learning_rate=c["rbf_learning_rate"], rbf_momentum=c["rbf_momentum"],
        eta_p=row["eta_p"], eta_i=row["eta_i"], eta_d=row["eta_d"],
        dead_zone_n=row["dead_zone_n"], dead_zone_samples=c["dead_zone_samples"],
        kp_max=row["kp_max_v_per_nm"], ki_max=row["ki_max_v_per_nm_s"] * ts,
        kd_max=row["kd_max_v_s_per_nm"] / ts, min_width=c["rbf_min_width"],
        dead_zone_rule=c["dead_zone_rule"], kp_min=row["kp_min_v_per_nm"],
        ki_min=row["ki_min_v_per_nm_s"] * ts, kd_min=row["kd_min_v_s_per_nm"] / ts)
    ff = FeedForward(row["ff_accel_v_s2_per_m"], row["ff_velocity_v_s_per_m"])
    return Controller("rbf_pid", gains, ts, ff, net_of_row(row), learning,
                      drum_radius_m=c["drum_radius_m"],
                      voltage_limit_v=loop_of(doc).voltage_limit_v,
                      observer=FAMILY[family_of(doc)].part_of_row(row, c))


MAX_ROWS = 100  # loads in one table ([tune] loads_kg): the firmware's golden vectors grow with it


class GainsError(DocumentError):
    """A gain table that is not a complete, intact lowg-gains table (names file and key)."""


def _same(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0)


def _kg(masses: Sequence[float]) -> str:
    return "[" + ", ".join(f"{m:g}" for m in masses) + "] kg"


def check_gains(doc, path: Path, *, loads_kg: Sequence[float] | None = None,
                sample_time_s: float | None = None) -> dict:
    """``doc`` if it is a complete lowg-gains/3 (or /2) table, else a :class:`GainsError`.

    Complete: the format and every content key; a /3 table's controller family one of
    :data:`tune.families.FAMILIES` and its constants right (an observer table's
    ``observer_delay_periods`` the whole periods of its loop's delay); the rig id a rig
    id, the run id null or a run id (:mod:`lowg.core.ids`); the ``controller`` constants
    finite numbers (``sample_time_s`` equal to the controller's, s, when given) and its
    rules legal values; the ``loop`` numbers (a voltage limit of null: none); ``units``
    naming every column of the family, and only those, with the unit lowg writes; ``rows``
    a non-empty list, each row exactly the table's columns (finite numbers) and its
    learning kind, masses strictly increasing (one row per load of ``loads_kg`` when
    given), every row's controller within its legal ranges; ``content_sha256`` matching
    the content.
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
    wrong = FAMILY[family].wrong_constants(ctrl, loop)
    if wrong is not None:
        raise fail(wrong)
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
