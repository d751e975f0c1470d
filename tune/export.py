"""Writing the gain table: gains.json (lowg-gains/3), gains.csv and gains.h, each atomically,
from a tuned schedule (its schema, reader and row interpolation: :mod:`tune.table`). Values
are written to 15 significant digits (:func:`tune.table.tabled`); ``content_sha256`` is the
table's (:func:`tune.table.content_sha256`).
"""

import hashlib
import json
import math
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path

from lowg.core.atomic import atomic_write
from lowg.core.jsonio import dumps
from lowg.rig import ConfigError, ControllerConfig, RigConfig

from .families import FAMILY, PAPER
from .firmware.header import gains_header
from .schedule import GainSchedule
from .table import (
    FORMAT,
    LEARNING,
    LOOP_KEYS,
    RULES,
    content_sha256,
    row_units,
    tabled,
)

__all__ = ["file_sha256", "gain_table", "table_header", "write_gains"]


def file_sha256(path: Path) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def gain_table(schedule: GainSchedule, rig: RigConfig, controller: ControllerConfig, *,
               run_id: str | None) -> dict:
    """The lowg-gains/3 document of a tuned schedule (no provenance yet): the rows (each
    value to 15 significant digits, :func:`tune.table.tabled`), and the shared constants
    (:func:`table_header`); the family is the one whose part's columns the schedule has
    (the paper's: none). ``run_id``: the nightly run's id, None for a ``lowg tune``
    candidate."""
    family = next((f.name for f in FAMILY.values()
                   if f.columns and set(f.columns) <= set(schedule.columns)), PAPER.name)
    units = row_units(family)
    missing = set(units) - {"mass_kg", *schedule.columns}
    extra = set(schedule.columns) - set(units)
    if missing or extra:
        raise ValueError(f"schedule columns differ from the table's: missing {sorted(missing)}, "
                         f"extra {sorted(extra)}")
    rows = [{"mass_kg": tabled(m), **{k: tabled(schedule.columns[k][i]) for k in units
                                      if k != "mass_kg"}}
            for i, m in enumerate(schedule.masses_kg)]
    for r in rows:  # a row whose rates are all zero is a fixed-gain PID with feed-forward
        r["learning"] = LEARNING[0] if r["eta_p"] or r["eta_i"] or r["eta_d"] else LEARNING[1]
    doc = {**table_header(rig, controller, family, run_id), "units": units, "rows": rows}
    doc["content_sha256"] = content_sha256(doc)
    return doc


def table_header(rig: RigConfig, controller: ControllerConfig, family: str,
                 run_id: str | None = None) -> dict:
    """A table's keys but its rows: the format, rig and run id, the shared constants of
    the configured controller, drum and loop of the rig it is tuned for, the rules."""
    ls = controller.rbf_pid
    if ls is None:
        raise ConfigError("[controller.rbf_pid] missing table")
    return {"format": FORMAT, "rig_id": rig.rig_id, "run_id": run_id,
            "controller": {"family": family, **FAMILY[family].constants(rig.loop),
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
                     for k, v in ((k, getattr(rig.loop, k)) for k in LOOP_KEYS)}}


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
