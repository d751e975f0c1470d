"""Bad recordings: each one differs from a valid lowg-rig-log/1 file by one fault, and the
reader and ``lowg inspect`` must reject it on one line that names the file and the fault.

The files are written here with the ``mcap`` Writer directly (not with write_recording), so
that every fault can be made; see shared/spec/rig-log-format.md.
"""

import json
import math
import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from lowg.recording import FORMAT, TOPICS, RecordingError, read_recording

REPO = Path(__file__).resolve().parents[1]
T0_NS = 1_767_225_600 * 10**9  # log time of the first sample
PERIOD_NS = 1_000_000  # 1 kHz
REQUIRED_TOPICS = ("/rig/tension", "/rig/motor", "/rig/buffer", "/rig/load", "/rig/setpoint")
RIG_META = {"format": FORMAT, "rig_id": "test-rig", "load_mass_kg": "50.0",
            "experiment": "hold", "controller": "pid", "notes": "written by the error tests"}
FLUSH = object()  # in a message list: end the chunk in progress here (Writer.flush)


@dataclass
class Msg:
    """One message to write: topic, log time (ns) and payload (a dict, or raw bytes)."""

    topic: str
    t_ns: int
    data: dict | bytes


def valid_messages(duration_s: float = 1.0) -> list:
    """The messages of a valid minimal recording: four 1 kHz topics and one setpoint."""
    out: list = [Msg("/rig/setpoint", T0_NS, {"tension_n": 490.5, "load_mass_kg": 50.0})]
    for k in range(round(duration_s * 1000)):
        t, s = T0_NS + k * PERIOD_NS, k / 1000
        out += [
            Msg("/rig/tension", t, {"force_n": round(490.5 + 2 * math.sin(7 * s), 4)}),
            Msg("/rig/motor", t, {"voltage_v": round(3 + 0.1 * math.sin(5 * s), 5),
                                  "current_a": round(1.2 + 0.05 * math.cos(5 * s), 5),
                                  "angle_rad": round(0.2 * s, 6), "velocity_rad_s": 0.2}),
            Msg("/rig/buffer", t, {"angle_rad": round(0.01 * math.sin(3 * s), 6)}),
            Msg("/rig/load", t, {"accel_m_s2": round(0.05 * math.sin(11 * s), 6)}),
        ]
    return out


def schema_bytes(topic: str, fields: tuple[str, ...] | None = None) -> bytes:
    """The topic's jsonschema as the spec has it (or with only ``fields``)."""
    req, opt = TOPICS[topic]
    if fields is not None:
        req, opt = tuple(f for f in req if f in fields), tuple(f for f in opt if f in fields)
    doc = {"title": topic, "type": "object",
           "properties": {f: {"type": "number"} for f in (*req, *opt)}, "required": list(req)}
    return json.dumps(doc).encode()


def write_log(path: Path, *, duration_s: float = 1.0,
              alter: Callable[[list], list] | None = None,
              schema_fields: dict[str, tuple[str, ...]] | None = None,
              rig: dict[str, str] | None = RIG_META, finish: bool = True,
              chunk_size: int = 1 << 20, compression: CompressionType = CompressionType.ZSTD,
              **writer_options) -> Path:
    """Write a valid minimal lowg-rig-log/1 file, or one with a single fault.

    ``alter`` gets the message list in write order and returns the list to write (it may
    hold FLUSH); ``schema_fields`` narrows a topic's schema; ``rig`` is the rig metadata
    (None: no record), written first as a logger knows it at the start; ``finish=False``
    leaves the file as a logger that died would (no DataEnd, summary or footer).
    """
    messages = valid_messages(duration_s)
    if alter is not None:
        messages = alter(messages)
    topics = list(dict.fromkeys(m.topic for m in messages if m is not FLUSH))
    fh = path.open("wb")
    w = Writer(fh, chunk_size=chunk_size, compression=compression, **writer_options)
    w.start(profile="", library="lowg-tests")
    if rig is not None:
        w.add_metadata("rig", dict(rig))
    channels, sequence = {}, dict.fromkeys(topics, 0)
    for topic in topics:
        fields = (schema_fields or {}).get(topic)
        sid = w.register_schema(topic.strip("/").replace("/", "."), "jsonschema",
                                schema_bytes(topic, fields))
        channels[topic] = w.register_channel(topic, "json", sid)
    for m in messages:
        if m is FLUSH:
            w.flush()
            continue
        data = m.data if isinstance(m.data, bytes) else json.dumps(
            m.data, separators=(",", ":")).encode()
        w.add_message(channels[m.topic], log_time=m.t_ns, data=data, publish_time=m.t_ns,
                      sequence=sequence[m.topic])
        sequence[m.topic] += 1
    if finish:
        w.finish()
    fh.flush()
    fh.close()
    return path


def replace_payload(topic: str, t_ns: int, data: dict | bytes) -> Callable[[list], list]:
    """A hook that gives the message of ``topic`` at ``t_ns`` another payload."""

    def alter(messages: list) -> list:
        hits = [m for m in messages if m.topic == topic and m.t_ns == t_ns]
        assert len(hits) == 1
        hits[0].data = data
        return messages

    return alter


def lowg(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lowg", *args], capture_output=True,
                          text=True, check=False, cwd=REPO)


def assert_rejected(path: Path, cfg, *names: str) -> str:
    """read_recording and ``lowg inspect`` both reject ``path`` on one line naming it and
    each of ``names``; returns the reader's message."""
    with pytest.raises(RecordingError) as info:
        read_recording(path, cfg.recording)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    assert "\n" not in message, message
    for name in names:
        assert name in message, f"{name!r} not in {message!r}"
    run = lowg("inspect", str(path))
    assert run.returncode == 2, (run.returncode, run.stderr)
    assert "Traceback" not in run.stderr, run.stderr
    lines = run.stderr.splitlines()
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith("lowg: error: "), lines[0]
    assert str(path) in lines[0], lines[0]
    assert lines[0] == f"lowg: error: {message}"
    return message


def at(t_s: float) -> int:
    """The log time of sample t_s seconds into the file."""
    return T0_NS + round(t_s * 1000) * PERIOD_NS


# ---------------------------------------------------------------------------------------
# The valid file the faults start from


def test_valid_minimal_file_reads(tmp_path, cfg):
    # The helper's unaltered file reads, with every required signal, and inspect accepts it.
    path = write_log(tmp_path / "valid.mcap")
    rec = read_recording(path, cfg.recording)
    assert rec.rig["format"] == FORMAT
    assert set(rec.topics) == set(REQUIRED_TOPICS)
    assert len(rec.data) == 1000
    assert rec.data["tension_n"].iloc[0] == pytest.approx(490.5)
    assert rec.repairs == ()
    run = lowg("inspect", str(path))
    assert run.returncode == 0, run.stderr
    assert run.stderr == ""


# ---------------------------------------------------------------------------------------
# 1. Not an MCAP file


@pytest.mark.parametrize("content", [b"time,force_n\n0.000,490.5\n", b""],
                         ids=["text", "empty"])
def test_not_an_mcap_file(tmp_path, cfg, content):
    # A text (or empty) file with an .mcap name is rejected as not MCAP.
    path = tmp_path / "run.mcap"
    path.write_bytes(content)
    message = assert_rejected(path, cfg, "not an MCAP file")
    assert "magic" in message


# ---------------------------------------------------------------------------------------
# 2. Truncated


def test_truncated_file(tmp_path, cfg):
    # A valid file cut at 60 % is rejected; salvage reads the intact part and says the loss.
    full = write_log(tmp_path / "full.mcap", chunk_size=32 * 1024)
    data = full.read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[:round(0.6 * len(data))])
    size = path.stat().st_size
    message = assert_rejected(path, cfg, "truncated")
    assert "salvage" in message

    whole = read_recording(full, cfg.recording)
    rec = read_recording(path, cfg.recording, salvage=True)
    assert rec.lost is not None
    lost = re.search(r"lost the last (\d+) bytes", rec.lost)
    assert lost, rec.lost
    assert 0 < int(lost[1]) < size
    assert f"read {size - int(lost[1])} of {size} bytes" in rec.lost
    assert 0.2 < rec.duration_s < whole.duration_s
    assert rec.data["time_s"].iloc[-1] < whole.data["time_s"].iloc[-1]
    pd.testing.assert_frame_equal(rec.data, whole.data.iloc[:len(rec.data)])

    run = lowg("inspect", "--salvage", str(path))
    assert run.returncode == 0, run.stderr
    assert "Traceback" not in run.stderr
    assert "lost the last" in run.stdout


# ---------------------------------------------------------------------------------------
# 3. Never finished


def test_never_finished_file(tmp_path, cfg):
    # A file whose writer never called finish() (no DataEnd, summary, footer) is rejected.
    path = write_log(tmp_path / "run.mcap", finish=False, chunk_size=32 * 1024)
    assert path.stat().st_size > 10_000  # several chunks did reach the file
    assert_rejected(path, cfg, "never finished")


# ---------------------------------------------------------------------------------------
# 4. Chunk CRC


def test_chunk_crc_mismatch(tmp_path, cfg):
    # One digit changed inside an uncompressed chunk fails that chunk's CRC.
    path = write_log(tmp_path / "run.mcap", compression=CompressionType.NONE,
                     chunk_size=64 * 1024)
    data = bytearray(path.read_bytes())
    key = b'"force_n":'
    offsets = [m.end() for m in re.finditer(re.escape(key), data)]
    pos = offsets[len(offsets) // 2]
    assert chr(data[pos]).isdigit()
    data[pos] = ord("1") if data[pos] != ord("1") else ord("2")
    path.write_bytes(bytes(data))
    with path.open("rb") as fh:
        chunk_indexes = make_reader(fh).get_summary().chunk_indexes
    number = 1 + next(k for k, c in enumerate(chunk_indexes)
                      if c.chunk_start_offset <= pos < c.chunk_start_offset + c.chunk_length)
    assert number > 1  # not the first chunk, so the number the message gives is checked
    assert_rejected(path, cfg, f"chunk {number} ", "CRC")


# ---------------------------------------------------------------------------------------
# 5. Missing topic, missing field


def test_missing_required_topic(tmp_path, cfg):
    # A file without /rig/buffer (no channel, no messages) names the missing topic.
    path = write_log(tmp_path / "run.mcap",
                     alter=lambda ms: [m for m in ms if m.topic != "/rig/buffer"])
    assert_rejected(path, cfg, "missing required topic", "/rig/buffer")


def test_missing_required_field(tmp_path, cfg):
    # /rig/motor whose schema and messages lack current_a names the topic and field.
    def alter(messages):
        for m in messages:
            if m.topic == "/rig/motor":
                del m.data["current_a"]
        return messages

    path = write_log(tmp_path / "run.mcap", alter=alter,
                     schema_fields={"/rig/motor": ("voltage_v", "angle_rad", "velocity_rad_s")})
    message = assert_rejected(path, cfg, "/rig/motor", "current_a")
    assert "does not match its schema" not in message  # it matches: the schema lacks it too


# ---------------------------------------------------------------------------------------
# 6. Rig metadata


def test_wrong_format(tmp_path, cfg):
    # rig metadata with format lowg-rig-log/2 is rejected, naming the format found.
    path = write_log(tmp_path / "run.mcap", rig={**RIG_META, "format": "lowg-rig-log/2"})
    assert_rejected(path, cfg, "format", "lowg-rig-log/2", FORMAT)


def test_no_rig_metadata(tmp_path, cfg):
    # A file with no rig metadata record at all is rejected, naming the record.
    path = write_log(tmp_path / "run.mcap", rig=None)
    assert_rejected(path, cfg, "'rig' metadata")


# ---------------------------------------------------------------------------------------
# 7. Non-finite values


@pytest.mark.parametrize("payload", [b'{"force_n":NaN}', b'{"force_n":Infinity}',
                                     b'{"force_n":null}', b'{"force_n":-Infinity}'],
                         ids=["nan", "infinity", "null", "minus_infinity"])
def test_non_finite_value(tmp_path, cfg, payload):
    # NaN, Infinity or null as force_n in one /rig/tension message names topic, field, time.
    t_bad = at(0.5)
    path = write_log(tmp_path / "run.mcap", alter=replace_payload("/rig/tension", t_bad, payload))
    message = assert_rejected(path, cfg, "/rig/tension", "finite", f"{t_bad} ns")
    value = payload.split(b":")[1].rstrip(b"}").decode()
    assert f"({value})" in message, message
    assert "force_n" in message, message


# ---------------------------------------------------------------------------------------
# 8. Time stepping back


def test_time_steps_back_within_a_chunk(tmp_path, cfg):
    # /rig/tension whose clock jumps back 100 ms mid-file (all in one chunk) is a clock jump.
    def alter(messages):
        for m in messages:
            if m.topic == "/rig/tension" and m.t_ns >= at(0.5):
                m.t_ns -= 100 * PERIOD_NS
        return messages

    path = write_log(tmp_path / "run.mcap", alter=alter, chunk_size=1 << 22)
    with path.open("rb") as fh:
        assert len(make_reader(fh).get_summary().chunk_indexes) == 1
    assert_rejected(path, cfg, "/rig/tension", "steps back", "clock jump", "99 ms",
                    f"{at(0.499)} ns")


# ---------------------------------------------------------------------------------------
# 9. A gap longer than max_gap_s


def test_gap_longer_than_max_gap(tmp_path, cfg):
    # 0.2 s of /rig/buffer missing is longer than max_gap_s and names the topic and where.
    assert cfg.recording.max_gap_s < 0.2
    path = write_log(tmp_path / "run.mcap", alter=lambda ms: [
        m for m in ms if not (m.topic == "/rig/buffer" and at(0.4) <= m.t_ns < at(0.6))])
    assert_rejected(path, cfg, "/rig/buffer", "gap", "0.201 s", "t = 0.399 s", "max_gap_s")


# ---------------------------------------------------------------------------------------
# 10. A message that does not match its schema


@pytest.mark.parametrize("payload", [{"force_n": "490"}, {"force": 490.5}],
                         ids=["string", "field_missing"])
def test_message_does_not_match_schema(tmp_path, cfg, payload):
    # One /rig/tension message with force_n a string, or without force_n, names topic,
    # field, schema and the message's log time.
    t_bad = at(0.7)
    path = write_log(tmp_path / "run.mcap", alter=replace_payload("/rig/tension", t_bad, payload))
    assert_rejected(path, cfg, "/rig/tension", "force_n", "schema", f"{t_bad} ns")


# ---------------------------------------------------------------------------------------
# Legal files that must read


def test_chunks_out_of_time_order_are_merged(tmp_path, cfg):
    # Chunks of [1, 2) s written before those of [0, 1) s read in time order, as a repair.
    def alter(messages):
        first = [m for m in messages if m.t_ns < at(1.0)]
        second = [m for m in messages if m.t_ns >= at(1.0)]
        return [*second, FLUSH, *first]

    path = write_log(tmp_path / "swapped.mcap", duration_s=2.0, alter=alter,
                     chunk_size=32 * 1024)
    with path.open("rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    starts = [c.message_start_time for c in chunks]
    assert len(chunks) > 4
    assert starts != sorted(starts)
    rec = read_recording(path, cfg.recording)
    reference = read_recording(write_log(tmp_path / "ordered.mcap", duration_s=2.0,
                                         chunk_size=32 * 1024), cfg.recording)
    assert np.all(np.diff(rec.data["time_s"].to_numpy()) > 0)
    assert rec.start_time_ns == T0_NS
    pd.testing.assert_frame_equal(rec.data, reference.data)
    reordered = [r for r in rec.repairs if r.kind == "chunks_reordered"]
    assert len(reordered) == 1
    assert reordered[0].count > 0


def test_file_without_indexes_or_summary_reads(tmp_path, cfg):
    # A file with no message indexes, chunk indexes, statistics or summary reads the same.
    bare = write_log(tmp_path / "bare.mcap", chunk_size=32 * 1024, index_types=IndexType.NONE,
                     use_summary_offsets=False, use_statistics=False, repeat_channels=False,
                     repeat_schemas=False)
    indexed = write_log(tmp_path / "indexed.mcap", chunk_size=32 * 1024)
    with bare.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is None or not (summary.chunk_indexes or summary.statistics)
    assert bare.stat().st_size < indexed.stat().st_size
    rec, ref = read_recording(bare, cfg.recording), read_recording(indexed, cfg.recording)
    pd.testing.assert_frame_equal(rec.data, ref.data)
    assert rec.metadata == ref.metadata
    assert rec.repairs == ref.repairs
    assert rec.start_time_ns == ref.start_time_ns



def test_a_recordings_rig_is_read_from_its_summary_and_without_one_by_a_scan(tmp_path, cfg,
                                                                            caplog):
    # Issue 25, item 5: grouping a day reads each file's rig from the MCAP summary's
    # metadata index. Shown by a file whose data section is damaged past its start: the
    # recording no longer reads, its rig still does (nothing but the summary was read). A
    # file without indexes or summary is scanned (said in verbose mode) to the same rig.
    import logging

    from lowg.pipeline.rigs import rig_of

    path = write_log(tmp_path / "indexed.mcap", duration_s=2.0, chunk_size=32 * 1024)
    data = bytearray(path.read_bytes())
    with path.open("rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    middle = chunks[len(chunks) // 2]
    data[middle.chunk_start_offset + 40:middle.chunk_start_offset + 200] = bytes(160)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    with pytest.raises(RecordingError):
        read_recording(damaged, cfg.recording)
    bare = write_log(tmp_path / "bare.mcap", chunk_size=32 * 1024, index_types=IndexType.NONE,
                     use_summary_offsets=False, use_statistics=False)
    with caplog.at_level(logging.INFO, logger="lowg.pipeline.rigs"):
        assert [rig_of(p, cfg) for p in (path, damaged, bare)] == ["test-rig"] * 3
    scanned = [r.getMessage() for r in caplog.records]
    assert scanned == [f"{bare}: no MCAP summary with a metadata index, its rig read by a "
                       "scan of the file"]


# ---------------------------------------------------------------------------------------
# 11. What follows the file's end, and the load mass (issue 15, items 8 and 9)


def test_a_copy_appended_to_the_file_is_named(tmp_path, cfg):
    # The file twice in one: an error naming where the first ends; salvage reads the first
    # and says what it ignored.
    one = write_log(tmp_path / "one.mcap")
    path = tmp_path / "twice.mcap"
    path.write_bytes(one.read_bytes() * 2)
    size = one.stat().st_size
    message = assert_rejected(path, cfg, f"after its end at byte {size}", "appended")
    assert f"goes on for {size} bytes" in message
    rec = read_recording(path, cfg.recording, salvage=True)
    assert rec.lost == f"read {size} of {2 * size} bytes; ignored the last {size}"
    pd.testing.assert_frame_equal(rec.data, read_recording(one, cfg.recording).data)


@pytest.mark.parametrize(("mass", "names"), [
    ("10.0", ["load_mass_kg 10 kg", "/rig/setpoint load_mass_kg 50"]),
    ("inf", ["'inf'", "not a mass"]), ("-30", ["'-30'", "not a mass"]),
    ("500", ["500 kg", "outside the rig's loads 10..100 kg"])],
    ids=["contradicts_setpoint", "inf", "negative", "implausible"])
def test_a_load_mass_the_rig_cannot_have_is_refused(tmp_path, cfg, mass, names):
    # The metadata's mass must be a mass of this rig ([rig] mass range) and agree with the
    # setpoint's load mass.
    path = write_log(tmp_path / "run.mcap", rig={**RIG_META, "load_mass_kg": mass})
    assert_rejected(path, cfg, "load_mass_kg", *names)


def test_a_load_mass_that_contradicts_the_setpoint_tension_is_refused(tmp_path, cfg):
    # 294 N at 9.8 m/s^2 is 30 kg: metadata and setpoint mass saying 10 kg are both wrong.
    def alter(messages):
        messages[0].data = {"tension_n": 294.0, "load_mass_kg": 10.0}
        return messages

    path = write_log(tmp_path / "run.mcap", alter=alter,
                     rig={**RIG_META, "load_mass_kg": "10.0"})
    assert_rejected(path, cfg, "load_mass_kg 10 kg (the 'rig' metadata record)",
                    "/rig/setpoint tension_n 294 N at 9.8 m/s^2 is 30 kg")
