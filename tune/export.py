"""The gain table: gains.json (lowg-gains/3; lowg-gains/2 still read), gains.csv and gains.h.

gains.json specifies the controller completely (docs/controller.md): the constants every
row shares (``controller``: sample time, drum radius, the RBF identifier's settings, the
dead-zone rule, the static stage, the interpolation rule), the loop it was tuned and
validated in (``loop``: delay, sensor lags, the voltage limit the controller clamps at),
and per load the starting PID, learning rates, dead zone, the learned gains' bounds,
feed-forward and start net, beside the tuner's margins and scores. The table's controller
family (``controller.family``, one per table): ``rbf_pid``, the paper's law, or
``rbf_pid_observer``, the same with a disturbance observer's compensation, whose rows carry
the observer (:data:`rig.observer.COLUMNS`); a lowg-gains/2 table is an ``rbf_pid`` one.
The controller is built
from the table alone (:func:`controller_of_row`, :func:`row_at`), never from the config, so
what was validated is what is exported.

The schema of a row is defined here once (:data:`CONTROLLER_COLUMNS`, :data:`TUNER_COLUMNS`,
:data:`CONTROLLER_KEYS`); ``content_sha256`` hashes the canonical JSON of everything but
the provenance (:data:`CONTENT_KEYS`), so the same inputs and seed give the same hash on
any machine and with any number of workers, and any change the controller could see
changes it. Every file is written atomically.
"""

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path

import numpy as np

from lowg.rig import (
    ConfigError,
    Controller,
    ControllerConfig,
    FeedForward,
    LearningSettings,
    LoopParams,
    PIDGains,
    RBFNet,
    RigConfig,
)
from lowg.rig.atomic import atomic_write
from lowg.rig.controllers import HIDDEN, INPUTS
from lowg.rig.jsonio import dumps
from lowg.rig.observer import COLUMNS as OBSERVER_COLUMNS
from lowg.rig.observer import from_columns, whole_delay_periods

from .schedule import GainSchedule

__all__ = [
    "CONTENT_KEYS",
    "CONTROLLER_COLUMNS",
    "CONTROLLER_KEYS",
    "FAMILIES",
    "FORMAT",
    "FORMATS_READ",
    "FORMAT_VERSION",
    "LEARNING",
    "LOOP_KEYS",
    "OBSERVER_FAMILY",
    "ROW_UNITS",
    "RULES",
    "RULE_VALUES",
    "TUNER_COLUMNS",
    "content_sha256",
    "controller_columns",
    "controller_of_row",
    "family_of",
    "file_sha256",
    "gain_table",
    "loop_of",
    "net_of_row",
    "row_at",
    "row_units",
    "write_gains",
]

FORMAT_VERSION = 3
FORMAT = f"lowg-gains/{FORMAT_VERSION}"
FORMATS_READ = ("lowg-gains/2", FORMAT)
OBSERVER_FAMILY = "rbf_pid_observer"
FAMILIES = ("rbf_pid", OBSERVER_FAMILY)  # a lowg-gains/2 table is the first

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
    "observer": "rbf_pid_observer: a disturbance observer (obs_ columns, "
                "controller.observer_delay_periods) estimates a lumped drum torque from the "
                "measured tension, current and drum angle, and its compensation is added to "
                "the voltage outside the integrator (docs/controller.md); its matrices are "
                "interpolated as every column",
}
CONTENT_KEYS = ("format", "rig_id", "run_id", "controller", "rules", "loop", "units", "rows")
LEARNING = ("adaptive", "fixed")  # a row's learning: some rate above zero, or all zero


def family_of(doc: Mapping) -> str:
    """The table's controller family (a lowg-gains/2 table's is rbf_pid)."""
    return doc["controller"].get("family", FAMILIES[0])


def controller_columns(family: str) -> dict[str, str]:
    """What the controller reads of a row of a table of ``family``, with units."""
    return {**CONTROLLER_COLUMNS, **(OBSERVER_COLUMNS if family == OBSERVER_FAMILY else {})}


def row_units(family: str) -> dict[str, str]:
    """Every numeric column of a row of a table of ``family``, with units."""
    return {**controller_columns(family), **TUNER_COLUMNS}


def file_sha256(path: Path) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _decimal(v: float) -> float:
    """``v`` to 15 significant digits: the double nearest a short decimal (29.4, not the
    29.400000000000002 that 0.1 x 30 x 9.8 makes in binary), at most 5e-16 away."""
    return float(f"{float(v):.15g}")


def gain_table(schedule: GainSchedule, rig: RigConfig, controller: ControllerConfig, *,
               run_id: str | None) -> dict:
    """The lowg-gains/3 document of a tuned schedule (no provenance yet): the rows (each
    value to 15 significant digits, :func:`_decimal`), and the shared constants from the
    configured controller, drum and loop of the rig it was tuned for; the family is the
    observer's where the schedule has its columns. ``run_id``: the nightly run's id, None
    for a ``lowg tune`` candidate."""
    family = OBSERVER_FAMILY if set(OBSERVER_COLUMNS) & set(schedule.columns) else FAMILIES[0]
    units = row_units(family)
    missing = set(units) - {"mass_kg", *schedule.columns}
    extra = set(schedule.columns) - set(units)
    if missing or extra:
        raise ValueError(f"schedule columns differ from the table's: missing {sorted(missing)}, "
                         f"extra {sorted(extra)}")
    rows = [{"mass_kg": _decimal(m), **{k: _decimal(schedule.columns[k][i]) for k in units
                                        if k != "mass_kg"}}
            for i, m in enumerate(schedule.masses_kg)]
    for r in rows:  # a row whose rates are all zero is a fixed-gain PID with feed-forward
        r["learning"] = LEARNING[0] if r["eta_p"] or r["eta_i"] or r["eta_d"] else LEARNING[1]
    ls = controller.rbf_pid
    if ls is None:
        raise ConfigError("[controller.rbf_pid] missing table")
    observer = ({"observer_delay_periods": whole_delay_periods(rig.loop.delay_periods)}
                if family == OBSERVER_FAMILY else {})
    doc = {"format": FORMAT, "rig_id": rig.rig_id, "run_id": run_id,
           "controller": {"family": family, **observer,
                          "sample_time_s": controller.sample_time_s,
                          "drum_radius_m": rig.motor.drum_radius_m,
                          "rbf_learning_rate": ls.rbf_learning_rate,
                          "rbf_momentum": ls.rbf_momentum, "rbf_min_width": ls.min_width,
                          "dead_zone_rule": ls.dead_zone_rule,
                          "dead_zone_samples": ls.dead_zone_samples,
                          "static_stage": "signalled", "interpolation": "linear",
                          "outside_mass_range": "refused"},
           "rules": RULES,
           "loop": {k: (v if math.isfinite(v) else None)
                    for k, v in ((k, getattr(rig.loop, k)) for k in LOOP_KEYS)},
           "units": units, "rows": rows}
    doc["content_sha256"] = content_sha256(doc)
    return doc


def content_sha256(doc: Mapping) -> str:
    """sha256 of the canonical JSON of the table's content (all but the provenance)."""
    keep = {k: doc[k] for k in CONTENT_KEYS}
    return hashlib.sha256(json.dumps(keep, sort_keys=True, separators=(",", ":"),
                                     allow_nan=False).encode()).hexdigest()


def _csv(doc: Mapping) -> str:
    """One comment line (format, rig and run id, hash), one header row with units, a row
    per load; numbers as Python's shortest round-trip repr (a decimal point, any locale)."""
    ids = (f"# {doc['format']} rig_id={json.dumps(doc['rig_id'])} "
           f"run_id={json.dumps(doc['run_id'])} content_sha256={doc['content_sha256']}\n")
    units = doc["units"]
    head = ",".join([*(f"{k} [{u}]" for k, u in units.items()), "learning"]) + "\n"
    body = "".join(",".join([*(repr(float(r[k])) for k in units), r["learning"]]) + "\n"
                   for r in doc["rows"])
    return ids + head + body


def write_gains(schedule: GainSchedule, out: Path, *, rig: RigConfig,
                controller: ControllerConfig, run_id: str | None, provenance: dict) -> dict:
    """Write DIR/gains.json, gains.csv and gains.h; return the JSON document (see
    :func:`gain_table`)."""
    from .firmware.header import gains_header

    doc = gain_table(schedule, rig, controller, run_id=run_id)
    doc["provenance"] = {**provenance, "lowg_version": version("lowg"),
                         "created_at": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")}
    texts = [("gains.csv", _csv(doc)), ("gains.h", gains_header(doc)),
             ("gains.json", dumps(doc))]  # all made before any file is opened
    out.mkdir(parents=True, exist_ok=True)
    for name, text in texts:
        with atomic_write(out / name) as fh:
            fh.write(text.encode())
    return doc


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
    observer = (from_columns(row, c["observer_delay_periods"])
                if family_of(doc) == OBSERVER_FAMILY else None)
    return Controller("rbf_pid", gains, ts, ff, net_of_row(row), learning,
                      drum_radius_m=c["drum_radius_m"],
                      voltage_limit_v=loop_of(doc).voltage_limit_v, observer=observer)
