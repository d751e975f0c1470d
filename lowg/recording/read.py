"""Reading a recording's topics: the container walk, a decoder per channel, the pieces of
each topic put in time order.

Each wanted topic's channel gets a decoder from its message encoding: JSON and ROS 2 CDR
in bulk (json_codec.py, cdr.py), protobuf and the rest through the generic decoders
(generic.py). A rosbag2 folder is its parts in order (bag.py), each walked like a file.
"""

import io
import itertools
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE, make_reader
from mcap.records import Channel, Footer, Metadata, MetadataIndex, Schema, SummaryOffset
from mcap.stream_reader import MAGIC_SIZE, StreamReader, read_magic

from .align import align
from .bag import is_bag, part_message_counts, parts_of
from .cdr import CdrDecoder
from .container import MAX_CHUNK_BYTES, MessageBatch, walk_mcap
from .generic import decode_messages, factories, get_path
from .identity import check_mass, infer_experiment, rig_facts
from .json_codec import JsonDecoder, check_json_schema
from .mapping import RecordingConfig, RigInfoMap, TopicWant, parse_path
from .result import RawRead, Recording, TopicData, fail
from .ros_schema import normalise_type

__all__ = ["read_recording", "read_topics", "summary_metadata"]

_ENCODINGS = ("json", "cdr", "protobuf")


@dataclass
class _Piece:
    order: int  # file order of the chunk
    times: np.ndarray
    values: dict[str, np.ndarray]


class _GenericDecoder:
    """A decoder for encodings without a bulk path (protobuf): message by message."""

    def __init__(self, topic: str, want: TopicWant, generic):
        self.topic, self.want, self.generic = topic, want, generic
        self.stamp = None if want.time == "log_time" else parse_path(want.time)

    def decode(self, path, buf, starts, lengths, times):
        return decode_messages(path, self.topic, self.want, self.generic, buf, starts, lengths,
                               times, stamp=self.stamp)


def _type_matches(schema: Schema, encoding: str, expected: str) -> bool:
    if encoding == "cdr":
        return normalise_type(schema.name) == normalise_type(expected)
    return schema.name == expected


class _Scanner:
    """Takes the walk's records: decoders per channel, pieces per topic, metadata."""

    def __init__(self, wants: Mapping[str, TopicWant], start_ns: int | None,
                 end_ns: int | None, unwindowed: frozenset[str], rig_info: RigInfoMap | None):
        self.wants, self.unwindowed, self.rig_info = wants, unwindowed, rig_info
        self.lo = -(2**63) if start_ns is None else start_ns
        self.hi = 2**63 - 1 if end_ns is None else end_ns
        self.pieces: dict[str, list[_Piece]] = {t: [] for t in wants}
        self.records: dict[str, dict[str, str]] = {}  # metadata records by name
        self.channel_info: dict[str, dict] = {}
        self.texts: list[str] = []
        self.n_pieces = 0

    def part(self, path: Path) -> None:
        """A new file: channel and schema ids start afresh."""
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.decoders: dict[int, object] = {}
        self.info_decoders: dict[int, object] = {}
        self.factories = factories()

    def want_chunk(self, chunk) -> bool:
        outside = chunk.message_end_time < self.lo or chunk.message_start_time >= self.hi
        return not outside or bool(self.unwindowed) or self.rig_info is not None

    def schema(self, schema: Schema) -> None:
        self.schemas[schema.id] = schema

    def metadata(self, record: Metadata) -> None:
        self.records[record.name] = dict(record.metadata)

    def _generic(self, ch: Channel, schema: Schema | None):
        for factory in self.factories:
            try:
                fn = factory.decoder_for(ch.message_encoding, schema)
            except Exception as exc:  # each factory raises its own kinds on a bad schema
                raise fail(self.path, f"{ch.topic} ({schema.name if schema else 'no schema'}):"
                           f" its schema cannot be used ({exc})") from None
            if fn is not None:
                return fn
        return None

    def channel(self, ch: Channel) -> None:
        schema = self.schemas.get(ch.schema_id)
        self.channel_info[ch.topic] = {
            "message_encoding": ch.message_encoding,
            "schema_encoding": schema.encoding if schema else None,
            "type": schema.name if schema else None}
        if self.rig_info is not None and ch.topic == self.rig_info.topic:
            self.info_decoders[ch.id] = self._generic(ch, schema)
        want = self.wants.get(ch.topic)
        if want is None or ch.id in self.decoders:
            return
        self.decoders[ch.id] = self._decoder(ch, schema, want)

    def _decoder(self, ch: Channel, schema: Schema | None, want: TopicWant):
        enc, topic = ch.message_encoding, ch.topic
        if enc not in _ENCODINGS:
            raise fail(self.path, f"{topic}: unknown message encoding {enc!r} (lowg reads "
                       f"{', '.join(_ENCODINGS)})")
        if enc != "json" and (schema is None or schema.encoding not in (
                ("ros2msg", "ros2idl") if enc == "cdr" else ("protobuf",))):
            raise fail(self.path, f"{topic}: unknown message type ({enc} messages with "
                       f"schema encoding {schema.encoding if schema else 'none'!r})")
        if want.type is not None and (schema is None or not _type_matches(schema, enc,
                                                                          want.type)):
            raise fail(self.path, f"{topic} is of type {schema.name if schema else 'unknown'},"
                       f" not {want.type} as the mapping says")
        if enc == "json":
            if schema is not None and schema.encoding == "jsonschema":
                check_json_schema(self.path, topic, _json_schema(self.path, topic, schema),
                                  want)
            return JsonDecoder(topic, want)
        generic = self._generic(ch, schema)
        if enc == "cdr":
            return CdrDecoder(self.path, topic, schema, want, generic)
        if generic is None:
            raise fail(self.path, f"{topic}: no decoder for {schema.name}")
        return _GenericDecoder(topic, want, generic)

    def messages(self, batch: MessageBatch) -> None:
        """Decode the wanted topics among one chunk's messages (in file order)."""
        for cid, dec in self.decoders.items():
            mine = batch.channel == cid
            if dec.topic not in self.unwindowed:
                mine &= (batch.log_time_ns >= self.lo) & (batch.log_time_ns < self.hi)
            sel = np.nonzero(mine)[0]
            if len(sel):
                times, vals = dec.decode(self.path, batch.buf, batch.starts[sel],
                                         batch.lengths[sel], batch.log_time_ns[sel])
                self.pieces[dec.topic].append(_Piece(self.n_pieces, times, vals))
        for cid, fn in self.info_decoders.items():
            for k in np.nonzero(batch.channel == cid)[0]:
                self.texts.append(self._info_text(fn, batch, k))
        self.n_pieces += 1

    def _info_text(self, fn, batch: MessageBatch, k: int) -> str:
        s, n = int(batch.starts[k]), int(batch.lengths[k])
        topic = self.rig_info.topic
        try:
            value = get_path(fn(batch.buf[s:s + n].tobytes()), parse_path(self.rig_info.field))
        except Exception as exc:  # the decoders' own kinds, or a missing field
            raise fail(self.path, f"{topic} (rig_info): field {self.rig_info.field} cannot be "
                       f"read from the message at log time {batch.log_time_ns[k]} ns "
                       f"({type(exc).__name__}: {exc})") from None
        if not isinstance(value, str):
            raise fail(self.path, f"{topic} (rig_info): field {self.rig_info.field} is not a "
                       "string")
        return value


def _json_schema(path: Path, topic: str, schema: Schema) -> dict:
    import msgspec

    try:
        parsed = msgspec.json.decode(schema.data)
    except msgspec.DecodeError:
        raise fail(path, f"{topic}: its jsonschema is not JSON") from None
    return parsed if isinstance(parsed, dict) else {}


def _as_want(spec) -> TopicWant:
    if isinstance(spec, TopicWant):
        return spec
    required, optional = spec
    return TopicWant(tuple(required), tuple(optional))


def read_topics(source: str | Path, fields: Mapping[str, TopicWant | tuple], *,
                salvage: bool = False, start_ns: int | None = None, end_ns: int | None = None,
                unwindowed: Sequence[str] = (), rig_info: RigInfoMap | None = None,
                max_chunk_bytes: int = MAX_CHUNK_BYTES) -> RawRead:
    """Each wanted topic's samples, in time order, from an MCAP file or a rosbag2 folder.

    ``fields`` maps topic -> TopicWant (or (required, optional) field paths); other
    topics and fields are skipped. Messages with log times outside [start_ns, end_ns) are
    left out, except on the ``unwindowed`` topics (those written on change). Chunks may
    come in any time order; within one topic time must not step back.
    """
    source = Path(source)
    wants = {t: _as_want(f) for t, f in fields.items()}
    sc = _Scanner(wants, start_ns, end_ns, frozenset(unwindowed), rig_info)
    parts = parts_of(source)
    counts = part_message_counts(source) if is_bag(source) else {}
    chunks, lost, checks = 0, None, {}
    for part in parts:
        sc.part(part)
        info = walk_mcap(part, sc, salvage=salvage, want_chunk=sc.want_chunk,
                         max_chunk_bytes=max_chunk_bytes)
        chunks += info.chunks
        for key, state in info.checks.items():
            checks[key] = state if checks.get(key, state) == state else "partly " + state
        said = counts.get(part.name)
        if said is not None and info.lost is None and start_ns is None and end_ns is None \
                and info.messages != said:
            raise fail(part, f"holds {info.messages} messages, the bag's metadata.yaml says "
                       f"{said}")
        if info.lost:
            lost = info.lost if len(parts) == 1 else f"{part.name}: {info.lost}"
            break
    topics, reordered = {}, 0
    for topic, ps in sc.pieces.items():
        if ps:
            topics[topic], moved = _merge(source, topic, ps)
            reordered = max(reordered, moved)
    return RawRead(source, topics, sc.records, sc.channel_info, chunks, reordered, lost,
                   checks, {rig_info.topic: sc.texts} if rig_info else {}, tuple(parts))


def _merge(path: Path, topic: str, pieces: list[_Piece]) -> tuple[TopicData, int]:
    """One topic's chunk pieces in time order; a step back in time is a clock jump."""
    for p in pieces:
        back = np.nonzero(np.diff(p.times) < 0)[0]
        if len(back):
            k = back[0]
            raise fail(path, f"{topic}: time steps back by {(p.times[k] - p.times[k + 1]) / 1e6:g}"
                       f" ms after log time {p.times[k]} ns (a clock jump)")
    order = sorted(range(len(pieces)), key=lambda i: (pieces[i].times[0], pieces[i].order))
    starts = np.array([p.times[0] for p in pieces])  # in file order
    moved = int(np.sum(starts[1:] < np.maximum.accumulate(starts)[:-1]))  # behind a later one
    for a, b in itertools.pairwise(order):
        if pieces[b].times[0] < pieces[a].times[-1]:
            raise fail(path, f"{topic}: chunks overlap in time at log time "
                       f"{pieces[b].times[0]} ns (a clock jump)")
    times = np.concatenate([pieces[i].times for i in order])
    keep = np.concatenate([[True], np.diff(times) > 0])
    values = {f: np.concatenate([pieces[i].values[f] for i in order])[keep]
              for f in pieces[0].values}
    return TopicData(times[keep], values, int((~keep).sum())), moved


def read_recording(path: str | Path, config: RecordingConfig, *, salvage: bool = False,
                   start_s: float | None = None, end_s: float | None = None,
                   topics: Sequence[str] | None = None) -> Recording:
    """Read, check and align a recording (an MCAP file or a rosbag2 folder); every repair
    is listed in ``Recording.repairs``, where each rig fact came from in ``sources``.

    ``start_s``/``end_s`` select a window in seconds from the first message of the file;
    ``topics`` selects topics (default every mapped one).
    """
    path = Path(path)
    wanted = config.wants()
    if topics is not None:
        wanted = {t: f for t, f in wanted.items() if t in topics}
    window = (None, None)
    if start_s is not None or end_s is not None:
        first = _first_log_time(path)
        window = (None if start_s is None else first + round(start_s * 1e9),
                  None if end_s is None else first + round(end_s * 1e9))
    held = {s.topic for s in config.signals if s.hold}
    raw = read_topics(path, wanted, salvage=salvage, start_ns=window[0], end_ns=window[1],
                      unwindowed=sorted(held), rig_info=config.rig_info,
                      max_chunk_bytes=config.max_chunk_bytes)
    facts, sources = rig_facts(raw, config)
    data, repairs, start_ns, info = align(raw, config,
                                          [s for s in config.signals if s.topic in wanted])
    check_mass(raw, facts, sources, config, data)
    if "experiment" not in facts:
        facts["experiment"], why = infer_experiment(data, config.sample_time_s, config.infer)
        sources["experiment"] = f"inferred from the content: {why}"
    return Recording(path, data, raw.metadata, repairs, start_ns, config.sample_time_s, info,
                     raw.lost, facts, sources, raw.checks, raw.parts)


def summary_metadata(source: str | Path, max_record_bytes: int = MAX_CHUNK_BYTES
                     ) -> dict[str, dict[str, str]] | None:
    """An MCAP file's metadata records by name (the last of a name, as a scan keeps it),
    read through its summary's metadata index: the footer, the summary offsets, the
    metadata index group and each record it points at, reads whose count and size do not
    grow with the file. None where that cannot tell without a scan: a rosbag2 folder, a
    file without a summary, summary offsets or metadata index, or one whose end does not
    read (the scan then says what is wrong)."""
    source = Path(source)
    if is_bag(source):
        return None

    def records(fh, start: int | None = None, length: int | None = None):
        """The records from ``start`` (here if None), ``length`` bytes of them (else on)."""
        if start is not None:
            fh.seek(start)
        data = io.BytesIO(fh.read(length)) if length is not None else fh
        try:
            yield from StreamReader(data, skip_magic=True,
                                    record_size_limit=max_record_bytes).records
        except EndOfFile:  # the end of the bytes asked for
            return

    try:
        with source.open("rb") as fh:
            read_magic(ReadDataStream(fh, calculate_crc=False))
            fh.seek(-(FOOTER_SIZE + MAGIC_SIZE), io.SEEK_END)
            footer = next(records(fh))
            if not isinstance(footer, Footer) or footer.summary_offset_start == 0:
                return None
            fh.seek(footer.summary_offset_start)
            groups = {}
            for rec in records(fh):
                if not isinstance(rec, SummaryOffset):
                    break
                groups[rec.group_opcode] = rec
            group = groups.get(Opcode.METADATA_INDEX)
            if group is None or group.group_length > max_record_bytes:
                return None
            out = {}
            for index in records(fh, group.group_start, group.group_length):
                meta = next(records(fh, index.offset)) if isinstance(index, MetadataIndex) else None
                if not isinstance(meta, Metadata):
                    return None
                out[meta.name] = dict(meta.metadata)
            return out or None
    except (McapError, struct.error, ValueError, EOFError, OSError, StopIteration):
        return None


def _first_log_time(path: Path) -> int:
    first = parts_of(path)[0]
    with first.open("rb") as fh:
        try:
            summary = make_reader(fh).get_summary()
        except (McapError, struct.error, ValueError):
            summary = None
    if summary is not None and summary.statistics is not None:
        return summary.statistics.message_start_time
    raise fail(path, "a time window needs the file's summary (statistics), which it lacks")
