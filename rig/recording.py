"""Recordings in the rig's format, lowg-rig-log/1 (shared/spec/rig-log-format.md).

The container is read and written with the ``mcap`` package's record classes (chunk
decompression and CRC checks included); the messages of each chunk are split by a
compiled loop and decoded in bulk, one JSON array per topic and chunk, by msgspec into
typed structs. The library's message-by-message paths read and write some 10 to 30
thousand messages a second here; these, several hundred thousand.

Reading has two layers: :func:`read_topics` returns each topic's samples as written (in
time order, duplicates dropped), :func:`read_recording` aligns the configured signals on
one uniform time base and reports every repair it made.
"""

import io
import itertools
import math
import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numba
import numpy as np
import pandas as pd
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, get_chunk_data_stream

from ._fields import param, validate
from ._mcap_write import write_mcap
from .atomic import atomic_write
from .errors import LowgError

__all__ = [
    "EXPERIMENTS",
    "FORMAT",
    "TOPICS",
    "Recording",
    "RecordingConfig",
    "RecordingError",
    "Repair",
    "SignalMap",
    "TopicData",
    "read_recording",
    "read_topics",
    "read_topics_generic",
    "write_recording",
]

FORMAT = "lowg-rig-log/1"
EXPERIMENTS = ("hold", "friction_sweep", "buffer_excitation", "disturbance", "operation")
MAGIC = b"\x89MCAP0\r\n"
# The spec's topics: (required fields, optional fields), all numbers in SI units.
TOPICS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "/rig/tension": (("force_n",), ()),
    "/rig/motor": (("voltage_v", "current_a", "angle_rad", "velocity_rad_s"), ()),
    "/rig/buffer": (("angle_rad",), ()),
    "/rig/load": (("accel_m_s2",), ("velocity_m_s", "position_m")),
    "/rig/setpoint": (("tension_n", "load_mass_kg"), ()),
    "/rig/controller": (("u_v", "u_ff_v", "kp", "ki", "kd"), ()),
}


class RecordingError(LowgError, ValueError):
    """A recording cannot be read: the message names the file and what is wrong."""


@dataclass(frozen=True)
class SignalMap:
    """Where one signal of ours is logged: topic, field, and the scale to SI units."""

    name: str
    topic: str
    field: str
    scale: float = 1.0
    required: bool = True
    hold: bool = False  # sample-and-hold (a topic written on change), else interpolated


@dataclass(frozen=True)
class RecordingConfig:
    """The [recording] table: the time base, repair limits and the signal mapping."""

    sample_time_s: float = param(lo=0.0, lo_open=True, hi=1.0, unit="s")
    max_gap_s: float = param(lo=0.0, hi=10.0, unit="s")
    jitter_tolerance_s: float = param(lo=0.0, hi=1.0, unit="s")
    signals: tuple[SignalMap, ...] = ()

    def __post_init__(self) -> None:
        validate(self, "recording")

    def fields(self) -> dict[str, tuple[tuple[str, ...], tuple[str, ...]]]:
        """(required, optional) fields of each mapped topic."""
        out: dict[str, tuple[list[str], list[str]]] = {}
        for s in self.signals:
            req, opt = out.setdefault(s.topic, ([], []))
            (req if s.required else opt).append(s.field)
        return {t: (tuple(r), tuple(o for o in opt if o not in r)) for t, (r, opt) in out.items()}


@dataclass(frozen=True, eq=False)
class TopicData:
    """One topic's samples in time order: log times (ns) and one array per field."""

    log_time_ns: np.ndarray
    values: dict[str, np.ndarray]
    duplicates: int = 0


@dataclass(frozen=True)
class Repair:
    """One kind of repair the reader made, where, and how many samples or chunks."""

    kind: str  # jitter_resampled, gaps_filled, duplicates_dropped, chunks_reordered, ...
    topic: str
    count: int
    detail: str = ""


@dataclass(frozen=True, eq=False)
class RawRead:
    """What :func:`read_topics` found: topics, metadata, and the state of the container."""

    path: Path
    topics: dict[str, TopicData]
    metadata: dict[str, dict[str, str]]
    channels: dict[str, dict]  # topic -> {"schema": parsed JSON schema or None, ...}
    chunks: int
    chunks_reordered: int
    lost: str | None  # salvage: what could not be read


@dataclass(frozen=True, eq=False)
class Recording:
    """Signals on one uniform time base, the metadata, and the repairs made."""

    path: Path
    data: pd.DataFrame  # column time_s, then one column per signal, units in the names
    metadata: dict[str, dict[str, str]]
    repairs: tuple[Repair, ...]
    start_time_ns: int
    sample_time_s: float
    topics: dict[str, dict] = field(default_factory=dict)  # per topic: count, rate_hz, span
    lost: str | None = None

    @property
    def rig(self) -> dict[str, str]:
        """The ``rig`` metadata record."""
        return self.metadata["rig"]

    @property
    def truth(self) -> dict[str, float]:
        """The ``truth`` record (simulated recordings only), as floats; empty if none."""
        return {k: float(v) for k, v in self.metadata.get("truth", {}).items()}

    @property
    def experiment(self) -> str:
        return self.rig["experiment"]

    @property
    def load_mass_kg(self) -> float:
        return float(self.rig["load_mass_kg"])

    @property
    def duration_s(self) -> float:
        return float(len(self.data) * self.sample_time_s)


# ---------------------------------------------------------------------------------------
# Writing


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
    the start would, so that a cut file keeps them.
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


# ---------------------------------------------------------------------------------------
# Reading: container


@numba.njit(cache=True)
def _split_records(buf):
    """Records of a decompressed chunk: (opcode, start of body, body length) each."""
    n = 0
    pos = 0
    size = buf.shape[0]
    ops = np.empty(size // 9 + 1, np.uint8)
    starts = np.empty(size // 9 + 1, np.int64)
    lengths = np.empty(size // 9 + 1, np.int64)
    while pos + 9 <= size:
        length = 0
        for b in range(8):
            length |= np.int64(buf[pos + 1 + b]) << (8 * b)
        if pos + 9 + length > size:
            return ops[:n], starts[:n], lengths[:n], False
        ops[n] = buf[pos]
        starts[n] = pos + 9
        lengths[n] = length
        n += 1
        pos += 9 + length
    return ops[:n], starts[:n], lengths[:n], pos == size


@numba.njit(cache=True)
def _message_heads(buf, starts):
    """channel id and log time of each message record body."""
    n = starts.shape[0]
    chan = np.empty(n, np.int64)
    times = np.empty(n, np.int64)
    for k in range(n):
        s = starts[k]
        chan[k] = np.int64(buf[s]) | (np.int64(buf[s + 1]) << 8)
        t = np.uint64(0)
        for b in range(8):
            t |= np.uint64(buf[s + 6 + b]) << np.uint64(8 * b)
        times[k] = np.int64(t)
    return chan, times


@numba.njit(cache=True)
def _join_json(buf, starts, lengths):
    """The message payloads as one JSON array, and each payload's offset in it."""
    total = 2
    for k in range(starts.shape[0]):
        total += lengths[k] - 22 + 1
    out = np.empty(total, np.uint8)
    offsets = np.empty(starts.shape[0], np.int64)
    out[0] = 91  # [
    pos = 1
    for k in range(starts.shape[0]):
        if k > 0:
            out[pos] = 44  # ,
            pos += 1
        offsets[k] = pos
        s, m = starts[k] + 22, lengths[k] - 22
        out[pos:pos + m] = buf[s:s + m]
        pos += m
    out[pos] = 93  # ]
    return out[:pos + 1], offsets


class _TopicDecoder:
    """Decodes one topic's JSON payloads in bulk into float arrays."""

    def __init__(self, topic: str, required: Sequence[str], optional: Sequence[str]):
        spec = [(f, float) for f in required] + [(f, float, math.nan) for f in optional]
        struct_type = msgspec.defstruct("Msg" + topic.replace("/", "_"), spec, gc=False)
        self.topic, self.fields = topic, (*required, *optional)
        self.decoder = msgspec.json.Decoder(list[struct_type])

    def decode(self, path: Path, joined: np.ndarray, offsets: np.ndarray,
               times: np.ndarray) -> dict[str, np.ndarray]:
        try:
            msgs = self.decoder.decode(joined)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise RecordingError(self._explain(path, exc, joined, offsets, times)) from None
        n = len(msgs)
        out = {}
        for f in self.fields:
            values = np.fromiter((getattr(m, f) for m in msgs), float, n)
            bad = np.isinf(values)  # JSON has no NaN; NaN marks an optional field left out
            if bad.any():
                k = int(np.argmax(bad))
                raise RecordingError(f"{path}: {self.topic} field {f} is not finite "
                                     f"({values[k]!r}) at log time {times[k]} ns")
            out[f] = values
        return out

    def _explain(self, path, exc, joined, offsets, times) -> str:
        text = str(exc)
        if " - at `$[" in text:  # a validation error names the message index
            idx = int(text.split("`$[")[1].split("]")[0])
            what = text.split(" - at ")[0]
            where = text.split("`$[")[1].split("]", 1)[1].rstrip("`")
            field_name = where.lstrip(".") or "message"
            kind = ("is not finite (null)" if "got `null`" in what
                    else f"does not match its schema ({what})")
            return (f"{path}: {self.topic} {field_name} {kind} in the message at log time "
                    f"{times[idx]} ns")
        byte = int(text.split("(byte ")[1].rstrip(")")) if "(byte " in text else 0
        idx = max(int(np.searchsorted(offsets, byte, side="right")) - 1, 0)
        if byte > 0 and joined[byte - 1] == ord("-"):
            byte -= 1
        token = bytes(joined[byte:byte + 9])
        for word in (b"NaN", b"Infinity", b"-Infinity"):
            if token.startswith(word):
                before = bytes(joined[offsets[idx]:byte])
                key = before.rsplit(b'"', 2)[-2].decode() if before.count(b'"') >= 2 else "?"
                return (f"{path}: {self.topic} field {key} is not finite ({word.decode()}) in "
                        f"the message at log time {times[idx]} ns")
        return (f"{path}: {self.topic} message at log time {times[idx]} ns is not valid JSON "
                f"({text})")


@dataclass
class _Piece:
    order: int  # file order of the chunk
    times: np.ndarray
    values: dict[str, np.ndarray]


def _fail(path: Path, what: str) -> RecordingError:
    return RecordingError(f"{path}: {what}")


def read_topics(path: str | Path, fields: Mapping[str, tuple[Sequence[str], Sequence[str]]],
                *, salvage: bool = False, start_ns: int | None = None,
                end_ns: int | None = None, unwindowed: Sequence[str] = ()) -> RawRead:
    """Each wanted topic's samples, in time order, as written.

    ``fields`` maps topic -> (required, optional) fields; other topics and fields are
    skipped. Messages with log times outside [start_ns, end_ns) are left out, except on
    the ``unwindowed`` topics (those written on change). Chunks may come in any time
    order; within one topic time must not step back.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        fh = path.open("rb")
    except OSError as exc:
        raise _fail(path, f"cannot open ({exc.strerror})") from None
    with fh:
        if fh.read(8) != MAGIC:
            raise _fail(path, "not an MCAP file (no MCAP magic at the start)")
        fh.seek(max(size - 8, 0))
        finished = size >= 16 and fh.read(8) == MAGIC
        if not finished and not salvage:
            raise _fail(path, "truncated or never finished (no MCAP footer); --salvage reads "
                        "the intact part")
        fh.seek(0)
        return _scan(path, fh, size, fields, salvage,
                     _Scanner(path, fields, start_ns, end_ns, frozenset(unwindowed)))


class _Scanner:
    """One linear pass over the file's records, chunk by chunk."""

    def __init__(self, path: Path, fields, start_ns: int | None, end_ns: int | None,
                 unwindowed: frozenset[str]):
        self.path, self.fields, self.unwindowed = path, fields, unwindowed
        self.lo = -(2**63) if start_ns is None else start_ns
        self.hi = 2**63 - 1 if end_ns is None else end_ns
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.decoders: dict[int, _TopicDecoder] = {}
        self.pieces: dict[str, list[_Piece]] = {t: [] for t in fields}
        self.metadata: dict[str, dict[str, str]] = {}
        self.loose: list[Message] = []  # messages outside chunks
        self.n_pieces = 0
        self.n_chunks = 0

    def channel(self, ch: Channel) -> None:
        self.channels[ch.id] = ch
        if ch.topic in self.fields and ch.id not in self.decoders:
            req, opt = self.fields[ch.topic]
            props = (_parse_schema(self.path, ch.topic, self.schemas.get(ch.schema_id))
                     .get("properties"))
            if props is not None:
                for f in req:
                    if f not in props:
                        raise _fail(self.path, f"{ch.topic}: schema has no field {f} (required)")
            self.decoders[ch.id] = _TopicDecoder(ch.topic, req, opt)

    def messages(self, chan: np.ndarray, times: np.ndarray, joined_for) -> None:
        """Decode the wanted topics among these messages (one chunk's, in file order)."""
        for cid, dec in self.decoders.items():
            mine = chan == cid
            if dec.topic not in self.unwindowed:
                mine &= (times >= self.lo) & (times < self.hi)
            sel = np.nonzero(mine)[0]
            if len(sel):
                joined, offsets = joined_for(sel)
                vals = dec.decode(self.path, joined, offsets, times[sel])
                self.pieces[dec.topic].append(_Piece(self.n_pieces, times[sel], vals))
        self.n_pieces += 1

    def flush_loose(self) -> None:
        if not self.loose:
            return
        loose, self.loose = self.loose, []
        chan = np.array([m.channel_id for m in loose], dtype=np.int64)
        times = np.array([m.log_time for m in loose], dtype=np.int64)

        def joined_for(sel):
            datas = [loose[k].data for k in sel]
            offsets = np.cumsum([1] + [len(d) + 1 for d in datas[:-1]])
            return np.frombuffer(b"[" + b",".join(datas) + b"]", np.uint8), offsets

        self.messages(chan, times, joined_for)

    def chunk(self, chunk: Chunk) -> None:
        self.flush_loose()
        self.n_chunks += 1
        outside = chunk.message_end_time < self.lo or chunk.message_start_time >= self.hi
        if outside and not self.unwindowed:
            return
        try:
            stream, length = get_chunk_data_stream(chunk, validate_crc=True)
        except zstandard.ZstdError as exc:
            raise _fail(self.path,
                        f"chunk {self.n_chunks} cannot be decompressed ({exc})") from None
        buf = np.frombuffer(stream.read(length), np.uint8)
        ops, starts, lengths, whole = _split_records(buf)
        if not whole:
            raise _fail(self.path, f"chunk {self.n_chunks} holds a cut record (corrupt)")
        for k in np.nonzero(ops != Opcode.MESSAGE)[0]:
            body = ReadDataStream(io.BytesIO(bytes(buf[starts[k]:starts[k] + lengths[k]])))
            if ops[k] == Opcode.SCHEMA:
                schema = Schema.read(body)
                self.schemas[schema.id] = schema
            elif ops[k] == Opcode.CHANNEL:
                self.channel(Channel.read(body))
        msg = np.nonzero(ops == Opcode.MESSAGE)[0]
        m_starts, m_lengths = starts[msg], lengths[msg]
        chan, times = _message_heads(buf, m_starts)
        self.messages(chan, times, lambda sel: _join_json(buf, m_starts[sel], m_lengths[sel]))

    def channel_info(self) -> dict[str, dict]:
        out = {}
        for ch in self.channels.values():
            schema = self.schemas.get(ch.schema_id)
            out[ch.topic] = {"schema": _parse_schema(self.path, ch.topic, schema) or None,
                             "message_encoding": ch.message_encoding,
                             "schema_encoding": schema.encoding if schema else None}
        return out


def _parse_schema(path: Path, topic: str, schema: Schema | None) -> dict:
    """A channel's JSON schema as a dict ({} when it has none or is not jsonschema)."""
    if schema is None or schema.encoding != "jsonschema":
        return {}
    try:
        parsed = msgspec.json.decode(schema.data)
    except msgspec.DecodeError:
        raise _fail(path, f"{topic}: its jsonschema is not JSON") from None
    return parsed if isinstance(parsed, dict) else {}


_RECORDS = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.METADATA: Metadata,
            Opcode.CHUNK: Chunk, Opcode.DATA_END: DataEnd}


def _records(fh, size: int):
    """(opcode, record or None, end offset) of each data-section record, parsed by the
    library; indexes and summary records are skipped unparsed. The data-section CRC is
    checked at DataEnd."""
    crc = zlib.crc32(MAGIC)
    pos = 8
    while True:
        head = fh.read(9)
        if len(head) < 9:
            raise EOFError("the file ends inside a record header")
        op, length = head[0], int.from_bytes(head[1:], "little")
        if length > size - pos:
            raise EOFError("a record runs past the end of the file")
        body = fh.read(length)
        if op == Opcode.DATA_END:
            record = DataEnd.read(ReadDataStream(io.BytesIO(body)))
            if record.data_section_crc not in (0, crc):
                raise CRCValidationError(record.data_section_crc, crc, record)
            return
        crc = zlib.crc32(body, zlib.crc32(head, crc))
        pos += 9 + length
        cls = _RECORDS.get(op)
        if op == Opcode.MESSAGE:
            record = Message.read(ReadDataStream(io.BytesIO(body)), length)
        elif op == Opcode.FOOTER:
            return
        else:
            record = cls.read(ReadDataStream(io.BytesIO(body))) if cls else None
        yield op, record, pos


def _scan(path, fh, size, fields, salvage, sc: "_Scanner") -> RawRead:
    good_pos, lost = 8, None
    fh.seek(8)
    try:
        for op, record, end in _records(fh, size):
            if op == Opcode.SCHEMA:
                sc.schemas[record.id] = record
            elif op == Opcode.CHANNEL:
                sc.channel(record)
            elif op == Opcode.MESSAGE:
                sc.loose.append(record)
            elif op == Opcode.CHUNK:
                sc.chunk(record)
            elif op == Opcode.METADATA:
                sc.metadata[record.name] = dict(record.metadata)
            good_pos = end
    except CRCValidationError as exc:
        what = ("the data section" if isinstance(exc.record, DataEnd)
                else f"chunk {sc.n_chunks}")
        raise _fail(path, f"{what} fails its CRC check (corrupt)") from None
    except (McapError, struct.error, EOFError) as exc:
        if not salvage:
            raise _fail(path, f"truncated or corrupt after byte {good_pos} ({exc})") from None
        lost = (f"read {good_pos} of {size} bytes ({sc.n_chunks} intact chunks); lost the "
                f"last {size - good_pos} bytes")
    sc.flush_loose()
    topics, reordered = {}, 0
    for topic, ps in sc.pieces.items():
        if ps:
            topics[topic], moved = _merge(path, topic, ps)
            reordered = max(reordered, moved)
    return RawRead(path, topics, sc.metadata, sc.channel_info(), sc.n_chunks, reordered, lost)


def _merge(path: Path, topic: str, pieces: list[_Piece]) -> tuple[TopicData, int]:
    """One topic's chunk pieces in time order; a step back in time is a clock jump."""
    for p in pieces:
        back = np.nonzero(np.diff(p.times) < 0)[0]
        if len(back):
            k = back[0]
            raise _fail(path, f"{topic}: time steps back by {(p.times[k] - p.times[k + 1]) / 1e6:g}"
                        f" ms after log time {p.times[k]} ns (a clock jump)")
    order = sorted(range(len(pieces)), key=lambda i: (pieces[i].times[0], pieces[i].order))
    starts = np.array([p.times[0] for p in pieces])  # in file order
    moved = int(np.sum(starts[1:] < np.maximum.accumulate(starts)[:-1]))  # behind a later one
    for a, b in itertools.pairwise(order):
        if pieces[b].times[0] < pieces[a].times[-1]:
            raise _fail(path, f"{topic}: chunks overlap in time at log time "
                        f"{pieces[b].times[0]} ns (a clock jump)")
    times = np.concatenate([pieces[i].times for i in order])
    keep = np.concatenate([[True], np.diff(times) > 0])
    values = {f: np.concatenate([pieces[i].values[f] for i in order])[keep]
              for f in pieces[0].values}
    return TopicData(times[keep], values, int((~keep).sum())), moved


def read_topics_generic(path: str | Path, topics: Sequence[str]) -> dict[str, TopicData]:
    """The same through the ``mcap`` library's message-by-message path (slow; for tests)."""
    import json

    out: dict[str, tuple[list, list]] = {t: ([], []) for t in topics}
    with Path(path).open("rb") as fh:
        for _, channel, message in make_reader(fh, validate_crcs=True).iter_messages(
                topics=list(topics)):
            t, d = out[channel.topic]
            t.append(message.log_time)
            d.append(json.loads(message.data))
    result = {}
    for topic, (t, d) in out.items():
        if t:
            keys = d[0].keys()
            result[topic] = TopicData(np.array(t, dtype=np.int64),
                                      {k: np.array([m[k] for m in d], float) for k in keys})
    return result


# ---------------------------------------------------------------------------------------
# Reading: alignment


def read_recording(path: str | Path, config: RecordingConfig, *, salvage: bool = False,
                   start_s: float | None = None, end_s: float | None = None,
                   topics: Sequence[str] | None = None) -> Recording:
    """Read, check and align a recording; every repair is listed in ``Recording.repairs``.

    ``start_s``/``end_s`` select a window in seconds from the first message of the file;
    ``topics`` selects topics (default every mapped one).
    """
    path = Path(path)
    wanted = config.fields()
    if topics is not None:
        wanted = {t: f for t, f in wanted.items() if t in topics}
    window = (None, None)
    if start_s is not None or end_s is not None:
        first = _first_log_time(path)
        window = (None if start_s is None else first + round(start_s * 1e9),
                  None if end_s is None else first + round(end_s * 1e9))
    held = {s.topic for s in config.signals if s.hold}
    raw = read_topics(path, wanted, salvage=salvage, start_ns=window[0], end_ns=window[1],
                      unwindowed=sorted(held))
    _check_metadata(raw)
    return _align(raw, config, [s for s in config.signals if s.topic in wanted])


def _first_log_time(path: Path) -> int:
    with path.open("rb") as fh:
        try:
            summary = make_reader(fh).get_summary()
        except (McapError, struct.error, ValueError):
            summary = None
    if summary is not None and summary.statistics is not None:
        return summary.statistics.message_start_time
    raise _fail(path, "a time window needs the file's summary (statistics), which it lacks")


def _check_metadata(raw: RawRead) -> None:
    rig = raw.metadata.get("rig")
    if rig is None:
        raise _fail(raw.path, "no 'rig' metadata record")
    if rig.get("format") != FORMAT:
        raise _fail(raw.path, f"format {rig.get('format')!r} is not {FORMAT!r}")
    for key in ("rig_id", "load_mass_kg", "experiment", "controller"):
        if key not in rig:
            raise _fail(raw.path, f"'rig' metadata has no {key!r}")
    if rig["experiment"] not in EXPERIMENTS:
        raise _fail(raw.path, f"experiment {rig['experiment']!r} is not one of "
                    f"{', '.join(EXPERIMENTS)}")
    try:
        mass = float(rig["load_mass_kg"])
    except ValueError:
        mass = math.nan
    if not mass > 0:
        raise _fail(raw.path, f"'rig' load_mass_kg {rig['load_mass_kg']!r} is not a mass")


def _align(raw: RawRead, config: RecordingConfig, signals: list[SignalMap]) -> Recording:
    path = raw.path
    for s in signals:
        if not s.required:
            continue
        if s.topic not in raw.topics:
            raise _fail(path, f"missing required topic {s.topic}")
        schema = raw.channels.get(s.topic, {}).get("schema") or {}
        if s.field not in schema.get("properties", {s.field: None}):
            raise _fail(path, f"{s.topic}: schema has no field {s.field} (required)")
    present = [s for s in signals if s.topic in raw.topics
               and not np.all(np.isnan(raw.topics[s.topic].values[s.field]))]
    ts_ns = round(config.sample_time_s * 1e9)
    streams = [s for s in present if not s.hold]
    t_first = max(int(raw.topics[s.topic].log_time_ns[0]) for s in streams)
    t_last = min(int(raw.topics[s.topic].log_time_ns[-1]) for s in streams)
    if t_last <= t_first:
        raise _fail(path, "the topics do not overlap in time")
    n = (t_last - t_first) // ts_ns + 1
    grid_s = np.arange(n) * ts_ns / 1e9  # as the log times below: exact where they agree
    repairs: list[Repair] = []
    if raw.chunks_reordered:
        repairs.append(Repair("chunks_reordered", "*", raw.chunks_reordered,
                              "chunks out of time order merged"))
    info = {}
    for topic, td in raw.topics.items():
        rel = (td.log_time_ns - t_first) / 1e9
        info[topic] = {"messages": len(rel), "span_s": float(rel[-1] - rel[0])}
        if td.duplicates:
            repairs.append(Repair("duplicates_dropped", topic, td.duplicates))
        if any(s.topic == topic and s.hold for s in present) or len(rel) < 2:
            continue
        dt = np.diff(rel)
        period = float(np.median(dt))
        info[topic]["rate_hz"] = 1.0 / period
        long = np.nonzero((dt > config.max_gap_s) & (rel[:-1] < grid_s[-1]) & (rel[1:] > 0))[0]
        if len(long):
            k = long[0]
            raise _fail(path, f"{topic}: a gap of {dt[k]:.4g} s at t = {rel[k]:.3f} s is longer "
                        f"than max_gap_s = {config.max_gap_s:g} s")
        gaps = dt > 1.5 * period
        missing = int(np.sum(np.round(dt[gaps] / period) - 1))
        if missing:
            repairs.append(Repair("gaps_filled", topic, missing,
                                  f"{int(gaps.sum())} gaps, longest {dt.max() * 1e3:.3g} ms"))
        phase = rel - rel[0]
        off = np.abs(phase - np.round(phase / period) * period)
        jittered = int(np.sum(off > config.jitter_tolerance_s))
        if jittered:
            repairs.append(Repair("jitter_resampled", topic, jittered,
                                  f"largest offset {off.max() * 1e6:.3g} us"))
    columns = {"time_s": grid_s}
    for s in present:
        td = raw.topics[s.topic]
        rel = (td.log_time_ns - t_first) / 1e9
        v = td.values[s.field] * s.scale
        if s.hold:
            idx = np.searchsorted(rel, grid_s, side="right") - 1
            if idx[0] < 0:
                repairs.append(Repair("held_back", s.topic, int(np.sum(idx < 0)),
                                      f"{s.name} before its first message takes its first value"))
            columns[s.name] = v[np.maximum(idx, 0)]
        else:
            columns[s.name] = np.interp(grid_s, rel, v)
    return Recording(path, pd.DataFrame(columns), raw.metadata, tuple(repairs), t_first,
                     config.sample_time_s, info, raw.lost)
