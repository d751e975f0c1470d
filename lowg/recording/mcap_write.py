"""Writing an indexed, chunked MCAP file in bulk, with the mcap package's record classes.

The package's Writer spends about 30 us of Python on every message; a recording has a
million. Here the container records (header, schemas, channels, metadata, chunks, chunk
and metadata indexes, statistics, summary offsets, footer) are the package's own, written
the way its Writer.finish writes them, while each chunk's message records and message
indexes are laid out by a compiled loop and numpy, and compressed with zstd.
"""

import itertools
import struct
import zlib
from collections.abc import Mapping, Sequence
from typing import BinaryIO

import numba
import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = ["write_mcap"]

MAGIC = b"\x89MCAP0\r\n"
_MESSAGE_HEAD = 9 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, log, publish time


@numba.njit(cache=True)
def _chunk_records(payload, offsets, chan, seq, times, lo, hi):
    """The message records of messages lo..hi-1 as bytes, and each record's offset."""
    size = 0
    for k in range(lo, hi):
        size += _MESSAGE_HEAD + offsets[k + 1] - offsets[k]
    out = np.empty(size, np.uint8)
    where = np.empty(hi - lo, np.int64)
    pos = 0
    for k in range(lo, hi):
        n = offsets[k + 1] - offsets[k]
        where[k - lo] = pos
        out[pos] = 0x05
        length = np.uint64(22 + n)
        for b in range(8):
            out[pos + 1 + b] = (length >> np.uint64(8 * b)) & np.uint64(0xFF)
        out[pos + 9] = chan[k] & 0xFF
        out[pos + 10] = (chan[k] >> 8) & 0xFF
        s = np.uint64(seq[k])
        for b in range(4):
            out[pos + 11 + b] = (s >> np.uint64(8 * b)) & np.uint64(0xFF)
        t = np.uint64(times[k])
        for b in range(8):
            byte = (t >> np.uint64(8 * b)) & np.uint64(0xFF)
            out[pos + 15 + b] = byte  # log time
            out[pos + 23 + b] = byte  # publish time: the same
        out[pos + 31:pos + 31 + n] = payload[offsets[k]:offsets[k + 1]]
        pos += _MESSAGE_HEAD + n
    return out, where


class _Out:
    """The output stream with its data-section CRC."""

    def __init__(self, fh: BinaryIO):
        self.fh, self.crc, self.pos = fh, 0, 0

    def write(self, data: bytes, *, data_section: bool = True) -> int:
        start = self.pos
        self.fh.write(data)
        if data_section:
            self.crc = zlib.crc32(data, self.crc)
        self.pos += len(data)
        return start

    def record(self, record) -> int:
        rb = RecordBuilder()
        record.write(rb)
        return self.write(rb.end())


def write_mcap(fh: BinaryIO, schemas: Sequence[tuple[str, str, bytes]],
               channels: Sequence[tuple[str, str, int]],
               metadata: Sequence[tuple[str, Mapping[str, str]]], chan: np.ndarray,
               times: np.ndarray, payload: np.ndarray, offsets: np.ndarray, *,
               chunk_size: int = 1 << 20, library: str = "lowg") -> None:
    """Write an MCAP file: zstd chunks, message and chunk indexes, statistics, summary.

    schemas: (name, encoding, data); channels: (topic, message encoding, schema number
    from 1); messages in log-time order: channel number (from 1) and log time (ns) each,
    their payloads concatenated in ``payload`` with ``offsets`` (n + 1) bounding them.
    """
    out = _Out(fh)
    out.write(MAGIC)
    out.record(Header(profile="", library=library))
    schema_recs = [Schema(id=i + 1, name=n, encoding=e, data=d)
                   for i, (n, e, d) in enumerate(schemas)]
    channel_recs = [Channel(id=i + 1, topic=t, message_encoding=e, schema_id=s, metadata={})
                    for i, (t, e, s) in enumerate(channels)]
    for r in (*schema_recs, *channel_recs):
        out.record(r)
    meta_index = []
    for name, data in metadata:
        rb = RecordBuilder()
        Metadata(name=name, metadata=dict(data)).write(rb)
        blob = rb.end()
        meta_index.append(MetadataIndex(offset=out.write(blob), length=len(blob), name=name))
    n = len(times)
    chan = np.asarray(chan, np.int64)
    seq = np.zeros(n, np.int64)  # per-channel message counter
    for c in np.unique(chan):
        sel = chan == c
        seq[sel] = np.arange(int(sel.sum()))
    sizes = _MESSAGE_HEAD + np.diff(offsets)
    chunk_of = (np.cumsum(sizes) - sizes) // chunk_size
    bounds = np.concatenate([[0], np.nonzero(np.diff(chunk_of))[0] + 1, [n]])
    chunk_indexes = []
    for lo, hi in itertools.pairwise(bounds.tolist()):
        records, where = _chunk_records(payload, offsets, chan, seq, times, lo, hi)
        data = records.tobytes()
        packed = zstandard.compress(data)
        chunk = Chunk(compression="zstd", data=packed, message_start_time=int(times[lo]),
                      message_end_time=int(times[hi - 1]), uncompressed_crc=zlib.crc32(data),
                      uncompressed_size=len(data))
        rb = RecordBuilder()
        chunk.write(rb)
        blob = rb.end()
        start = out.write(blob)
        index_offsets = {}
        index_start = out.pos
        for c in np.unique(chan[lo:hi]).tolist():
            sel = np.nonzero(chan[lo:hi] == c)[0]
            pairs = np.column_stack([times[lo:hi][sel], where[sel]]).astype("<u8")
            body = struct.pack("<HI", c, pairs.nbytes) + pairs.tobytes()
            index_offsets[c] = out.write(struct.pack("<BQ", Opcode.MESSAGE_INDEX, len(body))
                                         + body)
        chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time, chunk_start_offset=start,
            chunk_length=len(blob), message_index_offsets=index_offsets,
            message_index_length=out.pos - index_start, compression="zstd",
            compressed_size=len(packed), uncompressed_size=len(data)))
    out.record(DataEnd(data_section_crc=out.crc))
    _summary(out, schema_recs, channel_recs, chunk_indexes, meta_index, Statistics(
        message_count=n, schema_count=len(schema_recs), channel_count=len(channel_recs),
        attachment_count=0, metadata_count=len(meta_index), chunk_count=len(chunk_indexes),
        message_start_time=int(times.min()) if n else 0,
        message_end_time=int(times.max()) if n else 0,
        channel_message_counts={int(c): int(k) for c, k in zip(*np.unique(chan,
                                                                          return_counts=True),
                                                                strict=True)}))


def _summary(out: _Out, schemas, channels, chunk_indexes, meta_index, stats) -> None:
    """Summary section, summary offsets and footer, as mcap's Writer.finish writes them."""
    summary_start = out.pos
    rb = RecordBuilder()
    offsets = []
    for opcode, group in ((Opcode.SCHEMA, schemas), (Opcode.CHANNEL, channels),
                          (Opcode.STATISTICS, [stats]), (Opcode.CHUNK_INDEX, chunk_indexes),
                          (Opcode.METADATA_INDEX, meta_index)):
        group_start = rb.count
        for record in group:
            record.write(rb)
        offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + group_start,
                                     group_length=rb.count - group_start))
    summary_offset_start = summary_start + rb.count
    for o in offsets:
        o.write(rb)
    summary = rb.end()
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start),
                     zlib.crc32(summary))
    out.write(summary, data_section=False)
    rb = RecordBuilder()
    Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
           summary_crc=crc).write(rb)
    out.write(rb.end(), data_section=False)
    out.write(MAGIC, data_section=False)
