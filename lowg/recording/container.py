"""The MCAP container: one linear walk over a file's records, every check on the way.

The data section is read record by record with the ``mcap`` package's record classes;
each chunk is decompressed here (zstd, lz4 or none; any other name is damage) and its CRC
checked, and a compiled loop splits it into records. The data-section CRC is checked at
DataEnd; after it, the summary section must run to the footer and the magic, and the file
must end there (a copy of a file appended to it, or any other trailing bytes, is damage).
The summary's CRC and statistics, where written, are checked against what was read.
Message indexes are never needed, so files without them read the same.

A CRC of 0 means the writer computed none (the MCAP spec); such a file reads, and the
reader says what it could not check (``checks``).
"""

import io
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import lz4.frame
import numba
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Metadata, Schema, Statistics

from .result import RecordingError, fail

__all__ = ["MAGIC", "MessageBatch", "WalkInfo", "walk_mcap"]

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_SIZE = 9 + 20  # opcode, length, summary start, summary offset start, summary CRC
_SUMMARY_OPS = frozenset({Opcode.SCHEMA, Opcode.CHANNEL, Opcode.CHUNK_INDEX,
                          Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX, Opcode.STATISTICS,
                          Opcode.SUMMARY_OFFSET})
_MESSAGE_HEAD = 2 + 4 + 8 + 8  # channel, sequence, log time, publish time
# What the mcap record classes raise on bytes that are not a record of their kind.
_PARSE_ERRORS = (struct.error, ValueError, EOFError, UnicodeDecodeError, McapError)


class _Damage(Exception):
    """The file is cut or corrupt at ``pos``: salvage keeps what came before."""

    def __init__(self, what: str, pos: int):
        super().__init__(what)
        self.what, self.pos = what, pos


@dataclass(frozen=True, eq=False)
class MessageBatch:
    """Messages of one chunk (or loose ones), in file order: channel id, log time, and
    where each payload lies in ``buf``."""

    buf: np.ndarray  # uint8
    channel: np.ndarray
    log_time_ns: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray
    chunk: int  # 1-based chunk number, 0 for messages outside chunks


@dataclass
class WalkInfo:
    """What the walk saw: chunks, messages, what was checked, what was lost."""

    chunks: int = 0
    messages: int = 0
    lost: str | None = None
    checks: dict[str, str] = field(default_factory=dict)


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
        if length < 0 or pos + 9 + length > size:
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


# The most a chunk may claim to hold uncompressed, bytes ([recording] max_chunk_bytes):
# writers chunk at about 1 MiB (the mcap library's default and ours; rosbag2's is smaller),
# so 64 times that; a chunk claiming more is refused before it is decompressed (a 131 kB
# file claiming 4 GiB took 4.4 GB of memory).
MAX_CHUNK_BYTES = 64 << 20


def _decompress(chunk: Chunk) -> bytes:
    """The chunk's records, at most its claimed size (already within the cap)."""
    if chunk.compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size)
    if chunk.compression == "lz4":  # bounded too: lz4's own frame size may lie as well
        out = lz4.frame.LZ4FrameDecompressor()
        data = out.decompress(chunk.data, max_length=chunk.uncompressed_size)
        if not out.eof:
            raise ValueError(f"more than the {chunk.uncompressed_size} bytes its header says")
        return data
    if chunk.compression == "":
        return chunk.data
    raise ValueError(f"unknown compression {chunk.compression!r}")


def _parse(cls, body: bytes):
    return cls.read(ReadDataStream(io.BytesIO(body)))


class _Walk:
    def __init__(self, path: Path, fh, size: int, handler, want_chunk, max_chunk_bytes: int):
        self.path, self.fh, self.size = path, fh, size
        self.handler, self.want_chunk = handler, want_chunk
        self.max_chunk_bytes = max_chunk_bytes
        self.info = WalkInfo()
        self.loose: list[tuple[int, int, bytes]] = []
        self.skipped = False
        self.metadata_count = 0

    def read_record(self, pos: int) -> tuple[int, bytes]:
        self.fh.seek(pos)
        head = self.fh.read(9)
        if len(head) < 9:
            raise _Damage("the file ends inside a record header", pos)
        op, length = head[0], int.from_bytes(head[1:], "little")
        if length > self.size - pos - 9:
            raise _Damage(f"a record at byte {pos} runs past the end of the file", pos)
        body = self.fh.read(length)
        return op, head + body

    def data_section(self) -> int:
        """Walk to DataEnd; returns the offset after it."""
        pos, crc = 8, zlib.crc32(MAGIC)
        while True:
            op, record = self.read_record(pos)
            body = record[9:]
            if op == Opcode.DATA_END:
                self.flush_loose()
                try:
                    stored = _parse(DataEnd, body).data_section_crc
                except _PARSE_ERRORS:
                    raise _Damage("its DataEnd record is corrupt", pos) from None
                if stored == 0:
                    self.info.checks["data_section"] = "no CRC written"
                elif stored != crc:
                    raise fail(self.path, "the data section fails its CRC check (corrupt)")
                else:
                    self.info.checks["data_section"] = "CRC checked"
                return pos + len(record)
            crc = zlib.crc32(record, crc)
            if op == Opcode.FOOTER:
                raise _Damage(f"a footer at byte {pos} inside the data section (corrupt)", pos)
            try:
                self.record(op, body, pos)
            except RecordingError:
                raise
            except _PARSE_ERRORS as exc:
                raise _Damage(f"record at byte {pos} is corrupt ({exc or type(exc).__name__})",
                              pos) from None
            pos += len(record)

    def record(self, op: int, body: bytes, pos: int) -> None:
        if op == Opcode.MESSAGE:
            if len(body) < _MESSAGE_HEAD:
                raise ValueError("a message record shorter than its header")
            chan, _, log_time = struct.unpack_from("<HIQ", body)
            self.loose.append((chan, log_time, body[_MESSAGE_HEAD:]))
            return
        self.flush_loose()
        if op == Opcode.SCHEMA:
            self.handler.schema(_parse(Schema, body))
        elif op == Opcode.CHANNEL:
            self.handler.channel(_parse(Channel, body))
        elif op == Opcode.METADATA:
            self.metadata_count += 1
            self.handler.metadata(_parse(Metadata, body))
        elif op == Opcode.CHUNK:
            self.chunk(_parse(Chunk, body), pos)

    def chunk(self, chunk: Chunk, pos: int) -> None:
        self.info.chunks += 1
        number = self.info.chunks
        if not self.want_chunk(chunk):
            self.skipped = True
            return
        if chunk.uncompressed_size > self.max_chunk_bytes:
            raise _Damage(f"chunk {number} claims {chunk.uncompressed_size} bytes uncompressed, "
                          f"more than [recording] max_chunk_bytes = {self.max_chunk_bytes}",
                          pos)
        try:
            data = _decompress(chunk)
        except (zstandard.ZstdError, RuntimeError, ValueError) as exc:
            raise _Damage(f"chunk {number} cannot be decompressed ({exc})", pos) from None
        if len(data) != chunk.uncompressed_size:
            raise _Damage(f"chunk {number} holds {len(data)} bytes, not the "
                          f"{chunk.uncompressed_size} its header says (corrupt)", pos)
        if chunk.uncompressed_crc == 0:
            self.info.checks.setdefault("chunks", "no CRC written")
        elif zlib.crc32(data) != chunk.uncompressed_crc:
            raise _Damage(f"chunk {number} fails its CRC check", pos)
        else:
            self.info.checks["chunks"] = "CRC checked"
        buf = np.frombuffer(data, np.uint8)
        ops, starts, lengths, whole = _split_records(buf)
        if not whole:
            raise _Damage(f"chunk {number} holds a cut record (corrupt)", pos)
        for k in np.nonzero(ops != Opcode.MESSAGE)[0]:
            body = data[starts[k]:starts[k] + lengths[k]]
            if ops[k] == Opcode.SCHEMA:
                self.handler.schema(_parse(Schema, body))
            elif ops[k] == Opcode.CHANNEL:
                self.handler.channel(_parse(Channel, body))
        msg = np.nonzero(ops == Opcode.MESSAGE)[0]
        m_starts, m_lengths = starts[msg], lengths[msg]
        if np.any(m_lengths < _MESSAGE_HEAD):
            raise _Damage(f"chunk {number} holds a message record shorter than its header", pos)
        chan, times = _message_heads(buf, m_starts)
        self.info.messages += len(msg)
        self.handler.messages(MessageBatch(buf, chan, times, m_starts + _MESSAGE_HEAD,
                                           m_lengths - _MESSAGE_HEAD, number))

    def flush_loose(self) -> None:
        if not self.loose:
            return
        loose, self.loose = self.loose, []
        datas = [d for _, _, d in loose]
        lengths = np.fromiter(map(len, datas), np.int64, len(datas))
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        self.info.messages += len(loose)
        self.handler.messages(MessageBatch(
            np.frombuffer(b"".join(datas), np.uint8),
            np.array([c for c, _, _ in loose], np.int64),
            np.array([t for _, t, _ in loose], np.int64), starts, lengths, 0))

    def tail(self, start: int) -> None:
        """Summary section, footer, magic, end of file: nothing else may follow DataEnd."""
        pos, stats = start, None
        while True:
            op, record = self.read_record(pos)
            if op == Opcode.FOOTER:
                break
            if op not in _SUMMARY_OPS:
                raise _Damage(f"a record of opcode 0x{op:02x} at byte {pos} in the summary "
                              "section (corrupt)", start)
            if op == Opcode.STATISTICS:
                try:
                    stats = _parse(Statistics, record[9:])
                except _PARSE_ERRORS:
                    raise _Damage("its statistics record is corrupt", start) from None
            pos += len(record)
        if len(record) != _FOOTER_SIZE:
            raise _Damage(f"its footer at byte {pos} is corrupt", start)
        try:
            footer = _parse(Footer, record[9:])
        except _PARSE_ERRORS:
            raise _Damage(f"its footer at byte {pos} is corrupt", start) from None
        end = pos + _FOOTER_SIZE + len(MAGIC)
        self.fh.seek(pos + _FOOTER_SIZE)
        if self.fh.read(len(MAGIC)) != MAGIC:
            raise _Damage(f"no MCAP magic after its footer at byte {pos} (corrupt)", start)
        if end != self.size:
            raise _Extra(end, self.size - end)
        if footer.summary_start not in (0, start) or (footer.summary_start == 0
                                                      and pos != start):
            raise _Damage(f"its footer puts the summary at byte {footer.summary_start}, "
                          f"not {start} (corrupt)", start)
        if footer.summary_crc:
            self.fh.seek(start)
            summary = self.fh.read(pos + _FOOTER_SIZE - 4 - start)
            if zlib.crc32(summary) != footer.summary_crc:
                raise _Damage("its summary section fails its CRC check", start)
            self.info.checks["summary"] = "CRC checked"
        else:
            self.info.checks["summary"] = "no CRC written" if pos > start else "none"
        if stats is not None and not self.skipped:
            for what, found, said in (("messages", self.info.messages, stats.message_count),
                                      ("chunks", self.info.chunks, stats.chunk_count),
                                      ("metadata records", self.metadata_count,
                                       stats.metadata_count)):
                if found != said:
                    raise fail(self.path, f"holds {found} {what}, its summary says {said} "
                               "(corrupt)")


class _Extra(Exception):
    """Bytes after the file's end (its footer and magic)."""

    def __init__(self, end: int, extra: int):
        super().__init__(end, extra)
        self.end, self.extra = end, extra


def walk_mcap(path: Path, handler, *, salvage: bool = False,
              want_chunk: Callable[[Chunk], bool] = lambda chunk: True,
              max_chunk_bytes: int = MAX_CHUNK_BYTES) -> WalkInfo:
    """Walk the MCAP file ``path``, handing schemas, channels, metadata and message batches
    to ``handler`` (methods schema, channel, metadata, messages) in file order.

    Damage is a :class:`RecordingError`; with ``salvage``, a cut or corrupt file gives
    every intact record before the damage (a chunk that fails its CRC is damage) and
    ``WalkInfo.lost`` says what was lost; a data-section CRC that fails stays an error (which
    bytes are wrong is not known). ``want_chunk`` may skip chunks undecompressed (a time
    window); a chunk that claims more than ``max_chunk_bytes`` uncompressed is damage.
    """
    try:
        size = path.stat().st_size
        fh = path.open("rb")
    except OSError as exc:
        raise fail(path, f"cannot open ({exc.strerror})") from None
    with fh:
        if fh.read(8) != MAGIC:
            raise fail(path, "not an MCAP file (no MCAP magic at the start)")
        fh.seek(max(size - 8, 0))
        if not (size >= 16 and fh.read(8) == MAGIC) and not salvage:
            raise fail(path, "truncated or never finished (no MCAP footer); --salvage reads "
                       "the intact part")
        walk = _Walk(path, fh, size, handler, want_chunk, max_chunk_bytes)
        try:
            end = walk.data_section()
        except _Damage as exc:
            if not salvage:
                raise fail(path, f"truncated or corrupt: {exc.what}; --salvage reads the "
                           f"intact part before byte {exc.pos}") from None
            walk.flush_loose()
            walk.info.lost = (f"read {exc.pos} of {size} bytes ({walk.info.chunks} intact "
                              f"chunks; {exc.what}); lost the last {size - exc.pos} bytes")
            walk.info.checks["data_section"] = "cut before DataEnd: not checked"
            return walk.info
        try:
            walk.tail(end)
        except _Extra as exc:
            what = (f"goes on for {exc.extra} bytes after its end at byte {exc.end} (another "
                    "file appended?)")
            if not salvage:
                raise fail(path, f"{what}; --salvage reads the file before them") from None
            walk.info.lost = f"read {exc.end} of {size} bytes; ignored the last {exc.extra}"
        except _Damage as exc:
            if not salvage:
                raise fail(path, f"corrupt after its data section: {exc.what}; --salvage "
                           "reads the intact data section") from None
            walk.info.lost = (f"{exc.what}; the data section (bytes 0 to {end}) is intact, "
                              f"the last {size - end} bytes are not used")
    return walk.info
