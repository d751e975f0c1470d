"""Writing lowg-rig-log/1 files (shared/spec/rig-log-format.md): JSON messages with
jsonschema schemas, zstd chunks, the ``rig`` and ``truth`` metadata before the messages,
through the bulk container writer (mcap_write.py)."""

from collections.abc import Mapping
from pathlib import Path

import msgspec
import numpy as np

from lowg.core.atomic import atomic_write

from .identity import FORMAT
from .mcap_write import write_mcap
from .result import RecordingError

__all__ = ["ON_CHANGE", "TOPICS", "write_recording"]

# The spec's topics: (required fields, optional fields), all numbers in SI units.
TOPICS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "/rig/tension": (("force_n",), ()),
    "/rig/motor": (("voltage_v", "current_a", "angle_rad", "velocity_rad_s"), ()),
    "/rig/buffer": (("angle_rad",), ()),
    "/rig/load": (("accel_m_s2",), ("velocity_m_s", "position_m")),
    "/rig/setpoint": (("tension_n", "load_mass_kg"), ()),
    "/rig/controller": (("u_v", "u_ff_v", "kp", "ki", "kd"), ()),
}
ON_CHANGE = frozenset({"/rig/setpoint"})  # written on change; the others stream


def _schema_bytes(topic: str) -> bytes:
    req, opt = TOPICS[topic]
    props = {f: {"type": "number"} for f in (*req, *opt)}
    doc = {"title": topic, "type": "object", "properties": props, "required": list(req)}
    return msgspec.json.encode(doc)


def write_recording(path: str | Path, topics: Mapping[str, tuple[np.ndarray, Mapping]],
                    rig: Mapping[str, str], truth: Mapping[str, float] | None = None, *,
                    chunk_size: int = 1 << 20) -> Path:
    """Write a lowg-rig-log/1 file atomically (temporary file, then rename).

    ``topics`` maps a spec topic to (log times in ns, {field: values}); messages are
    written in time order, chunked, zstd, JSON (numbers at repr precision) with jsonschema
    schemas; ``rig`` becomes the ``rig`` metadata record (format added), ``truth`` the
    ``truth`` record. Both are written before the messages, as a logger that knows them at
    the start would, so that a cut file keeps them. A streaming topic needs two samples
    (a time base needs an interval): fewer is an error, and nothing is written.
    """
    path = Path(path)
    names = list(topics)
    payloads, times, chan = [], [], []
    for number, name in enumerate(names, start=1):
        if name not in TOPICS:
            raise RecordingError(f"{path}: {name} is not a topic of {FORMAT}")
        t, values = topics[name]
        req, opt = TOPICS[name]
        missing = [f for f in req if f not in values]
        if missing:
            raise RecordingError(f"{path}: {name} needs field {missing[0]}")
        if name not in ON_CHANGE and len(t) < 2:
            raise RecordingError(f"{path}: {name} has {len(t)} sample(s); a recording needs "
                                 "at least two (a longer duration)")
        cols = [f for f in (*req, *opt) if f in values]
        fmt = "{" + ",".join(f'"{c}":%r' for c in cols) + "}"
        rows = zip(*(np.asarray(values[c], dtype=float).tolist() for c in cols), strict=True)
        payloads.extend((fmt % row).encode() for row in rows)
        times.append(np.asarray(t, dtype=np.int64))
        chan.append(np.full(len(t), number, dtype=np.int64))
    times_all, chan_all = np.concatenate(times), np.concatenate(chan)
    order = np.lexsort((chan_all, times_all))  # time order; within a time, topic order
    ordered = [payloads[k] for k in order.tolist()]
    offsets = np.zeros(len(ordered) + 1, dtype=np.int64)
    np.cumsum(np.fromiter(map(len, ordered), np.int64, len(ordered)), out=offsets[1:])
    buf = np.frombuffer(b"".join(ordered), np.uint8)
    schemas = [(n.strip("/").replace("/", "."), "jsonschema", _schema_bytes(n)) for n in names]
    channels = [(n, "json", k) for k, n in enumerate(names, start=1)]
    metadata = [("rig", {"format": FORMAT, **{k: str(v) for k, v in rig.items()}})]
    if truth is not None:
        metadata.append(("truth", {k: repr(float(v)) for k, v in truth.items()}))
    with atomic_write(path) as fh:
        write_mcap(fh, schemas, channels, metadata, chan_all[order], times_all[order], buf,
                   offsets, chunk_size=chunk_size)
    return path
