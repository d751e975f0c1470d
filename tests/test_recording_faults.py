"""Damaged recordings (issue 15): truncations, single-byte flips and zeroed blocks of a file
our writer made, at seeded positions. Every case reads the identical, CRC-checked data, or
(with salvage) a stated intact part that equals the start of the original, or is one line
naming the file (exit 2 from ``lowg inspect``); never a traceback, never other data.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lowg.recording import RecordingError, read_recording, read_topics, write_recording
from lowg.rig.experiments import simulate_experiment

REPO = Path(__file__).resolve().parents[1]
SEED = 20261215  # the positions of every damage below


@pytest.fixture(scope="module")
def original(cfg, tmp_path_factory):
    """A 0.5 s simulated hold at 30 kg in 16 KiB chunks (about ten), and how it reads."""
    tmp = tmp_path_factory.mktemp("faults")
    src = simulate_experiment(cfg.experiments(), "hold", 30.0, tmp / "src.mcap",
                              duration_s=0.5, seed=4)
    raw = read_topics(src, cfg.recording.fields())
    topics = {t: (d.log_time_ns, {f: v for f, v in d.values.items() if not np.isnan(v).all()})
              for t, d in raw.topics.items()}
    path = write_recording(tmp / "orig.mcap", topics, {
        k: v for k, v in raw.metadata["rig"].items() if k != "format"},
        {k: float(v) for k, v in raw.metadata["truth"].items()}, chunk_size=16 * 1024)
    rec = read_recording(path, cfg.recording)
    assert rec.checks == {"chunks": "CRC checked", "data_section": "CRC checked",
                          "summary": "CRC checked"}
    return path, rec


def _outcome(path: Path, cfg, whole, *, salvage: bool) -> str:
    """'identical', 'part' (salvage: the start of the original, loss stated) or 'error';
    anything else fails the test."""
    try:
        rec = read_recording(path, cfg.recording, salvage=salvage)
    except RecordingError as exc:
        message = str(exc)
        assert message.startswith(f"{path}: "), message
        assert "\n" not in message, message
        return "error"
    assert rec.metadata == whole.metadata
    assert rec.rig == whole.rig
    if rec.lost is None:
        pd.testing.assert_frame_equal(rec.data, whole.data)
        assert rec.checks == whole.checks  # every CRC was there and held
        return "identical"
    assert salvage
    assert "bytes" in rec.lost
    pd.testing.assert_frame_equal(rec.data, whole.data.iloc[:len(rec.data)])
    return "part"


def _cases(size: int, kind: str, n: int) -> list[tuple[int, int]]:
    rng = np.random.default_rng([SEED, ["cut", "flip", "zero"].index(kind)])
    if kind == "cut":
        return [(int(p), 0) for p in rng.integers(1, size, n)]
    if kind == "flip":
        return [(int(p), int(x)) for p, x in zip(rng.integers(0, size, n),
                                                 rng.integers(1, 256, n), strict=True)]
    return [(int(p), int(x)) for p, x in zip(rng.integers(0, size, n),
                                             rng.integers(1, 512, n), strict=True)]


def _damage(data: bytes, kind: str, pos: int, arg: int) -> bytes:
    if kind == "cut":
        return data[:pos]
    out = bytearray(data)
    if kind == "flip":
        out[pos] ^= arg
    else:
        out[pos:pos + arg] = bytes(len(out[pos:pos + arg]))
    return bytes(out)


@pytest.mark.parametrize(("kind", "n"), [("cut", 60), ("flip", 200), ("zero", 80)])
def test_damaged_files_read_identically_or_fail_on_one_line(cfg, original, tmp_path, kind, n):
    # Seeded positions over the whole file (header, metadata, chunks, indexes, summary,
    # footer). Without salvage nothing but the identical data or an error; with salvage
    # also the start of the original with the loss stated.
    path, whole = original
    data = path.read_bytes()
    seen = {"identical": 0, "part": 0, "error": 0}  # without salvage, then with
    salvage = dict(seen)
    for pos, arg in _cases(len(data), kind, n):
        bad = tmp_path / f"{kind}_{pos}_{arg}.mcap"
        damaged = _damage(data, kind, pos, arg)
        if damaged == data:  # a zeroed block over zeros: no damage
            continue
        bad.write_bytes(damaged)
        strict = _outcome(bad, cfg, whole, salvage=False)
        assert strict != "part"
        salvaged = _outcome(bad, cfg, whole, salvage=True)
        if strict == "identical":
            assert salvaged == "identical"
        seen[strict] += 1
        salvage[salvaged] += 1
        bad.unlink()
    assert seen["error"] > 0.9 * sum(seen.values()), seen  # damage is found, not read past
    if kind == "cut":  # a cut file never reads as whole; salvage keeps a part of most
        assert seen["identical"] == 0
        assert salvage["part"] > 0.8 * n, salvage


def test_inspect_says_one_line_for_each_kind_of_damage(original, tmp_path):
    # Through the command line: one line, exit 2, no traceback; and salvage of a cut says
    # how many bytes of how many it read, the loss consistent with the file's size.
    path, _ = original
    data = path.read_bytes()
    for kind, (pos, arg) in (("cut", (len(data) // 2, 0)), ("flip", (len(data) // 3, 0x40)),
                             ("zero", (len(data) // 4, 64))):
        bad = tmp_path / f"{kind}.mcap"
        bad.write_bytes(_damage(data, kind, pos, arg))
        run = subprocess.run([sys.executable, "-m", "lowg", "inspect", str(bad)],
                             capture_output=True, text=True, check=False, cwd=REPO)
        assert run.returncode == 2, (kind, run.stdout, run.stderr)
        assert "Traceback" not in run.stderr
        assert run.stderr.count("\n") == 1, run.stderr
        assert run.stderr.startswith(f"lowg: error: {bad}: ")
    cut = tmp_path / "cut.mcap"
    run = subprocess.run([sys.executable, "-m", "lowg", "inspect", "--salvage",
                          str(cut)], capture_output=True, text=True, check=False, cwd=REPO)
    assert run.returncode == 0, run.stderr
    line = next(x for x in run.stdout.splitlines() if "salvaged:" in x)
    read, size = (int(w) for w in line.split("read ")[1].split(" bytes")[0].split(" of "))
    lost = int(line.split("lost the last ")[1].split(" bytes")[0])
    assert size == cut.stat().st_size
    assert 0 < read < size
    assert read + lost == size
