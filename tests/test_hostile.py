"""The second fault campaign (issue 23): hostile and unlucky input. Each case ends in one
line naming the file and key, its documented exit status and no traceback, and writes
nothing it should not. Cases of the runs store are in tests/test_faults.py beside it."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from checks import one_line
from mcap.reader import make_reader
from mcap.writer import Writer

from lowg.pipeline.config import DEFAULT_RIG_CONFIG, DEMO_DAY
from lowg.pipeline.nightly import run_nightly
from lowg.tune.export import gain_table
from lowg.tune.firmware.header import gains_header
from lowg.tune.table import content_sha256

# Item 1: strings that would run code once written raw into gains.h's first comment.
INJECTION = ('B-7 */ __attribute__((constructor)) static void f(void){extern int '
             'system(const char*); system("touch pwned");} /*')


def _lowg(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lowg", *args], capture_output=True,
                          text=True, cwd=cwd, check=False)


# Runs lowg as its child and writes that child's peak memory (kB) and processor time (s)
# to a file: this lowg's alone (this process's own children's would count every earlier
# test's). Processor time, not wall time: what the input costs, whatever else the machine
# runs beside the test (the suite runs on two workers).
_MEASURED = ("import resource, subprocess, sys; done = subprocess.run(sys.argv[2:]); "
             "u = resource.getrusage(resource.RUSAGE_CHILDREN); "
             "open(sys.argv[1], 'w').write(f'{u.ru_maxrss} {u.ru_utime + u.ru_stime}'); "
             "sys.exit(done.returncode)")


def _measured(*args: str, cwd: Path) -> tuple[subprocess.CompletedProcess, float, float]:
    """``lowg ARGS``: its result, processor time (s) and peak resident memory (MB)."""
    peak = cwd / "peak_kb.txt"
    done = subprocess.run([sys.executable, "-c", _MEASURED, str(peak), sys.executable, "-m",
                           "lowg", *args], capture_output=True, text=True, cwd=cwd, check=False)
    kb, seconds = map(float, peak.read_text().split())
    peak.unlink()
    return done, seconds, kb / 1024



@pytest.fixture(scope="module")
def table(cfg, hand_schedule):
    """A complete two-row table of the default rig from a run."""
    return gain_table(hand_schedule((10.0, 50.0)), cfg.rig, cfg.controller,
                      run_id="20261221T000000Z-0badcafe")


def _forged(table: dict, key: str, value) -> dict:
    """``table`` with ``key`` set to ``value`` and its hash recomputed, as an attacker can."""
    doc = {**table, key: value}
    doc["content_sha256"] = content_sha256(doc)
    return doc


FORGED = {"rig_id code": ("rig_id", INJECTION, "is not a rig id"),
          "run_id code": ("run_id", INJECTION.replace("B-7", "20261221T000000Z-0badcafe"),
                          "is neither null"),
          "rig_id an object": ("rig_id", {"a": "b"}, "is not a rig id"),
          "run_id a number": ("run_id", 5, "is neither null"),
          "rig_id a newline": ("rig_id", "B-7\nlowg: error: forged", "is not a rig id")}


@pytest.mark.parametrize("case", list(FORGED))
def test_a_table_whose_ids_are_not_ids_is_refused_before_any_file(table, tmp_path, case):
    key, value, said = FORGED[case]
    gains = tmp_path / "gains.json"
    gains.write_text(json.dumps(_forged(table, key, value)))
    done = _lowg("firmware", "--gains", str(gains), "--out", str(tmp_path / "fw"), cwd=tmp_path)
    one_line(done, 2, f"lowg: error: {gains}: {key} ")
    assert said in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gains.json"]  # no fw, no pwned


def test_the_header_is_never_written_from_unchecked_ids(table):
    with pytest.raises(ValueError, match="ids are not checked"):
        gains_header(_forged(table, "rig_id", INJECTION))
    assert gains_header(table).startswith("/* gains.h: the gain table of rig cao2023-sim, run "
                                          "20261221T000000Z-0badcafe.\n")


@pytest.mark.parametrize("rig_id", [INJECTION, "", "a/../b", "é"])
def test_a_config_whose_rig_id_is_not_an_id_is_refused_by_every_command(tmp_path, rig_id):
    text = DEFAULT_RIG_CONFIG.read_text()
    config = tmp_path / "rig.toml"
    config.write_text(text.replace('rig_id = "cao2023-sim"', f"rig_id = {json.dumps(rig_id)}"))
    done = _lowg("tune", "--config", str(config), "--out", str(tmp_path / "tuned"), cwd=tmp_path)
    one_line(done, 2, f"lowg: error: {config}: [rig] rig_id = ")
    assert "cannot name a rig" in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.toml"]


# Items 5 and 6: a rosbag2 folder whose metadata.yaml is hostile.
_META = ("rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n"
         "  relative_file_paths: [{parts}]\n  duration: {{nanoseconds: 1}}\n")
_BOMB = "".join(f"l{k}: &l{k} [{', '.join([f'*l{k - 1}' if k else 'x'] * 9)}]\n"
                for k in range(9))
HOSTILE_BAGS = {
    "a part outside the bag": (_META.format(parts='"../../outside/bag_0.mcap"'),
                               "relative_file_paths entry '../../outside/bag_0.mcap' is not"),
    "a part by absolute path": (_META.format(parts='"/etc/passwd"'),
                                "relative_file_paths entry '/etc/passwd' is not"),
    "a part name of 300 characters": (_META.format(parts='"' + "p" * 300 + '.mcap"'),
                                      "relative_file_paths entry 'ppppp"),
    "an alias bomb of 9 levels": (_BOMB + _META.format(parts='"bag_0.mcap"'),
                                  "cannot be read as YAML (an alias (*name)"),
    "nesting 20 000 deep": ("x: " + "[" * 20000 + "]" * 20000 + "\n",
                            "cannot be read as YAML (nested deeper than 32 levels"),
    "2 MB of metadata": (_META.format(parts='"bag_0.mcap"') + "# " + "x" * 2_000_000 + "\n",
                         "is 2000"),
}


def _hostile_bag(folder: Path, case: str) -> Path:
    """A rosbag2 folder ``folder`` whose metadata.yaml is the hostile one of ``case``."""
    folder.mkdir()
    (folder / "metadata.yaml").write_text(HOSTILE_BAGS[case][0])
    return folder


@pytest.mark.parametrize("case", list(HOSTILE_BAGS))
def test_a_hostile_metadata_yaml_is_one_line_quickly(tmp_path, case):
    bag, said = _hostile_bag(tmp_path / "bag", case), HOSTILE_BAGS[case][1]
    done, seconds, peak_mb = _measured("inspect", str(bag), cwd=tmp_path)
    one_line(done, 2, f"lowg: error: {bag / 'metadata.yaml'}: ")
    assert said in done.stderr
    assert seconds < 5.0
    assert peak_mb < 500.0


@pytest.mark.slow
def test_a_night_leaves_a_hostile_bag_out_and_runs(tmp_path, tiny, capsys):
    logs = tmp_path / "logs"
    shutil.copytree(DEMO_DAY, logs, ignore=shutil.ignore_patterns("__init__.py", "__pycache__"))
    _hostile_bag(logs / "bomb", "an alias bomb of 9 levels")
    code, _ = run_nightly(tmp_path / "runs" / "cao2023-sim", logs=logs, overrides=tiny)
    assert code == 0
    warnings = capsys.readouterr().err.splitlines()
    assert warnings == [f"lowg: warning: {logs / 'bomb'}: left out: {logs / 'bomb'}"
                        f"/metadata.yaml: cannot be read as YAML (an alias (*name): rosbag2 "
                        "writes none, and aliases may expand without bound)"]


def _claiming(src: Path, dst: Path, claim: int) -> None:
    """``src`` with its first chunk claiming ``claim`` bytes uncompressed (MCAP: a record is
    opcode, u64 length, body; a chunk's body starts with its start and end times and then
    the uncompressed size, u64 each)."""
    data = bytearray(src.read_bytes())
    pos = 8  # after the magic
    while data[pos] != 0x06:
        pos += 9 + int.from_bytes(data[pos + 1:pos + 9], "little")
    data[pos + 9 + 16:pos + 9 + 24] = claim.to_bytes(8, "little")
    dst.write_bytes(data)


def test_a_chunk_claiming_gigabytes_is_refused_before_it_is_decompressed(tmp_path):
    # Item 7: the 131 kB file claiming 4 GiB took 17 s and 4.4 GB; [recording]
    # max_chunk_bytes (64 MiB) refuses the claim at once.
    bomb = tmp_path / "bomb.mcap"
    _claiming(DEMO_DAY / "hold_30kg.mcap", bomb, 4 << 30)
    done, seconds, peak_mb = _measured("inspect", str(bomb), cwd=tmp_path)
    one_line(done, 2, f"lowg: error: {bomb}: truncated or corrupt: chunk 1 claims "
                       "4294967296 bytes uncompressed, more than [recording] max_chunk_bytes "
                       "= 67108864")
    assert seconds < 5.0
    assert peak_mb < 500.0


def _with_rig_id(src: Path, dst: Path, rig_id: str) -> None:
    """``src`` copied record by record by the mcap library, its 'rig' metadata naming
    ``rig_id``."""
    with src.open("rb") as fh, dst.open("wb") as out:
        reader = make_reader(fh)
        writer = Writer(out)
        writer.start()
        summary = reader.get_summary()
        schemas = {k: writer.register_schema(s.name, s.encoding, s.data)
                   for k, s in summary.schemas.items()}
        channels = {k: writer.register_channel(c.topic, c.message_encoding,
                                               schemas.get(c.schema_id, 0), c.metadata)
                    for k, c in summary.channels.items()}
        for m in reader.iter_metadata():
            writer.add_metadata(m.name, {**m.metadata, "rig_id": rig_id} if m.name == "rig"
                                else m.metadata)
        for _, channel, message in reader.iter_messages():
            writer.add_message(channels[channel.id], message.log_time, message.data,
                               message.publish_time)
        writer.finish()


@pytest.mark.parametrize("rig_id", ["B-7\n\x1b[31mlowg: error: forged\x1b[0m", ""])
def test_a_recording_whose_rig_id_is_not_an_id_is_one_escaped_line(tmp_path, rig_id):
    # Item 10: a newline and ANSI codes forged a coloured error line; an empty id printed
    # "rig : skipped".
    bad = tmp_path / "bad.mcap"
    _with_rig_id(DEMO_DAY / "hold_30kg.mcap", bad, rig_id)
    done = _lowg("inspect", str(bad), cwd=tmp_path)
    one_line(done, 2, f"lowg: error: {bad}: rig_id {rig_id!r} (")
    assert "\x1b" not in done.stderr
    assert "is not a rig id (letters, digits and . _ -" in done.stderr


def test_a_table_of_thousands_of_rows_is_refused_at_once(table, tmp_path):
    # Item 11: 2 000 rows kept lowg firmware busy past 60 s (8 000 golden vectors); a
    # table holds at most 100 loads.
    many = {**table, "rows": [dict(table["rows"][0], mass_kg=10.0 + 0.01 * k)
                              for k in range(2000)]}
    many["content_sha256"] = content_sha256(many)
    gains = tmp_path / "gains.json"
    gains.write_text(json.dumps(many))
    done, seconds, _ = _measured("firmware", "--gains", str(gains), "--out",
                                 str(tmp_path / "fw"), cwd=tmp_path)
    assert seconds < 5.0
    one_line(done, 2, f"lowg: error: {gains}: rows holds 2000 rows, more than a table of at "
                       "most 100 loads")


@pytest.mark.parametrize("case", list(HOSTILE_BAGS))
def test_a_config_folders_grouping_leaves_a_hostile_bag_out_with_its_line(tmp_path, case):
    # Item 5 with a config folder: the rigs' grouping caught only LowgError, and no rig
    # ran; now the bag is named and left out, the others grouped as usual.
    from lowg.pipeline.config import load_config
    from lowg.pipeline.rigs import _group

    bag, said = _hostile_bag(tmp_path / "bag", case), HOSTILE_BAGS[case][1]
    hold = DEMO_DAY / "hold_30kg.mcap"
    by_rig, unknown = _group([bag, hold], {"cao2023-sim": load_config()})
    assert by_rig == {"cao2023-sim": [hold]}
    ((path, why),) = unknown
    assert path == bag
    assert why.startswith(f"{bag / 'metadata.yaml'}: ")
    assert said in why
