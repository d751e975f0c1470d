"""Recordings: round trip, compatibility with the mcap package, repairs, mapping, windows."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk, DataEnd, Footer, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from lowg.recording import (
    FORMAT,
    SignalMap,
    find_recordings,
    read_recording,
    read_topics,
    read_topics_generic,
    write_recording,
)
from lowg.rig import simulate
from lowg.rig.experiments import EPOCH_NS, simulate_experiment


@pytest.fixture(scope="module")
def sweep_file(cfg, tmp_path_factory):
    """A 6 s simulated friction sweep at 30 kg, seed 5, with the default sensors."""
    path = tmp_path_factory.mktemp("rec") / "sweep.mcap"
    setup = cfg.experiments()
    scen = dataclasses.replace(setup, scenarios=dataclasses.replace(
        setup.scenarios, sweep_ramp_m_s2=0.3))
    return simulate_experiment(scen, "friction_sweep", 30.0, path, duration_s=6.0, seed=5)


def test_round_trip_gives_the_simulated_signals(cfg, sweep_file):
    # Simulate, write, read: the signals come back to float precision (here: exactly) on
    # the recording's time base, as the simulator made them with the same seed.
    rec = read_recording(sweep_file, cfg.recording)
    scen = dataclasses.replace(cfg.scenarios, sweep_ramp_m_s2=0.3).friction_sweep(6.0)
    r = simulate(cfg.rig.at_mass(30.0), cfg.controller.pid_controller(), scen, 5,
                 sensors=cfg.sensors, settings=cfg.simulator)
    assert rec.repairs == ()
    assert len(rec.data) == len(r.time_s)
    np.testing.assert_allclose(rec.data["time_s"], r.time_s, rtol=1e-15, atol=0)
    for ours, sim in (("tension_n", "tension_measured_n"), ("voltage_v", "voltage_v"),
                      ("load_accel_m_s2", "load_accel_measured_m_s2"),
                      ("load_velocity_m_s", "load_velocity_m_s"),
                      ("load_position_m", "load_position_m"), ("reference_n", "reference_n")):
        np.testing.assert_array_equal(rec.data[ours].to_numpy(), r[sim][0], err_msg=ours)
    step = 2 * np.pi / cfg.sensors.encoder_counts_per_rev
    assert np.abs(rec.data["drum_angle_rad"] - r["drum_angle_rad"][0]).max() <= step / 2
    assert rec.start_time_ns == EPOCH_NS
    assert rec.experiment == "friction_sweep"
    assert rec.truth["friction.coulomb_pos_nm"] == cfg.rig.friction.coulomb_pos_nm
    assert rec.truth["buffer.stiffness_n_per_rad"] == (
        cfg.rig.at_mass(30.0).buffer_stiffness_n_per_rad)


def test_our_files_pass_the_mcap_readers_checks(sweep_file):
    # The mcap package's own reader, CRCs on: JSON messages, jsonschema schemas with the
    # spec's fields, the rig and truth metadata records.
    with sweep_file.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {"/rig/tension", "/rig/motor", "/rig/buffer", "/rig/load",
                               "/rig/setpoint", "/rig/controller"}
        for ch in topics.values():
            assert ch.message_encoding == "json"
            assert summary.schemas[ch.schema_id].encoding == "jsonschema"
        motor = json.loads(summary.schemas[topics["/rig/motor"].schema_id].data)
        assert motor["required"] == ["voltage_v", "current_a", "angle_rad", "velocity_rad_s"]
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
        n = sum(1 for _ in reader.iter_messages(topics=["/rig/tension"]))
    assert n == 6000
    with sweep_file.open("rb") as fh:  # the streaming reader checks the data-section CRC
        streamed = sum(1 for _ in NonSeekingReader(fh, validate_crcs=True).iter_messages())
    assert streamed == sum(summary.statistics.channel_message_counts.values())
    assert meta["rig"]["format"] == FORMAT
    assert set(meta["rig"]) == {"format", "rig_id", "load_mass_kg", "experiment",
                                "controller", "notes"}
    assert float(meta["truth"]["friction.viscous_nm_s_per_rad"]) == 0.05


def test_bulk_decoding_equals_the_generic_path(cfg, sweep_file):
    # Our chunk-wise decoding against the mcap package's message-by-message iteration.
    ours = read_topics(sweep_file, cfg.recording.fields())
    generic = read_topics_generic(sweep_file, list(ours.topics))
    for topic, data in generic.items():
        np.testing.assert_array_equal(ours.topics[topic].log_time_ns, data.log_time_ns)
        for name, values in data.values.items():
            np.testing.assert_array_equal(ours.topics[topic].values[name], values)


def _foreign_file(path, topics, *, chunk_size=4096, rig=None):
    """A file written with the mcap package directly: {topic: (times_ns, [dict, ...])}."""
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=chunk_size, compression=CompressionType.LZ4)
        w.start(profile="", library="another logger")
        ids = {}
        for topic in topics:
            sid = w.register_schema(topic, "jsonschema", b'{"type": "object"}')
            ids[topic] = w.register_channel(topic, "json", sid)
        events = sorted((t, topic, k) for topic, (times, _) in topics.items()
                        for k, t in enumerate(times))
        for t, topic, k in events:
            w.add_message(ids[topic], log_time=int(t), publish_time=int(t),
                          data=json.dumps(topics[topic][1][k]).encode())
        w.add_metadata("rig", rig or {"format": FORMAT, "rig_id": "other", "load_mass_kg": "20.0",
                                      "experiment": "operation", "controller": "pid",
                                      "notes": ""})
        w.finish()
    return path


def _sine_topics(n=1500, rename=None, extra_topic=True):
    t = EPOCH_NS + np.arange(n) * 1_000_000
    x = np.sin(np.arange(n) / 50.0)
    force_topic, force_field, unit = (("/rig/tension", "force_n", 1.0) if rename is None
                                      else ("/cell/force", rename, 1e3))
    topics = {
        force_topic: (t, [{force_field: (196.0 + x[k]) / unit, "temp_c": 20} for k in range(n)]),
        "/rig/motor": (t, [{"voltage_v": 10 * x[k], "current_a": x[k], "angle_rad": 0.1 * k,
                            "velocity_rad_s": 0.1} for k in range(n)]),
        "/rig/buffer": (t, [{"angle_rad": 0.01 * x[k]} for k in range(n)]),
        "/rig/load": (t, [{"accel_m_s2": 0.1 * x[k]} for k in range(n)]),
        "/rig/setpoint": (t[:1], [{"tension_n": 196.0, "load_mass_kg": 20.0}]),
    }
    if extra_topic:
        topics["/rig/camera"] = (t[::100], [{"frame": k} for k in range(len(t[::100]))])
    return topics, x


def test_a_file_written_by_the_mcap_package_reads(cfg, tmp_path):
    # Not our writer: lz4 chunks, loose schemas, an unknown topic and an unknown field.
    topics, x = _sine_topics()
    rec = read_recording(_foreign_file(tmp_path / "f.mcap", topics), cfg.recording)
    np.testing.assert_array_equal(rec.data["tension_n"], 196.0 + x)
    np.testing.assert_array_equal(rec.data["rod_angle_rad"], 0.01 * x)
    assert "load_velocity_m_s" not in rec.data  # optional, not logged by this rig
    assert rec.load_mass_kg == 20.0


def test_mapping_reads_other_names_and_units(cfg, tmp_path):
    # A rig that logs the force in kN under /cell/force: only the mapping changes.
    topics, x = _sine_topics(rename="force_kn")
    signals = tuple(SignalMap("tension_n", "/cell/force", "force_kn", scale=1000.0)
                    if s.name == "tension_n" else s for s in cfg.recording.signals)
    mapping = dataclasses.replace(cfg.recording, signals=signals)
    rec = read_recording(_foreign_file(tmp_path / "kn.mcap", topics), mapping)
    np.testing.assert_allclose(rec.data["tension_n"], 196.0 + x, rtol=1e-15)


def test_time_window_and_topic_selection(cfg, sweep_file):
    full = read_recording(sweep_file, cfg.recording)
    part = read_recording(sweep_file, cfg.recording, start_s=1.0, end_s=2.5)
    assert len(part.data) == 1500
    np.testing.assert_array_equal(part.data["tension_n"].to_numpy(),
                                  full.data["tension_n"].to_numpy()[1000:2500])
    only = read_recording(sweep_file, cfg.recording,
                          topics=["/rig/tension", "/rig/motor", "/rig/setpoint"])
    assert set(only.data.columns) == {"time_s", "tension_n", "voltage_v", "current_a",
                                      "drum_angle_rad", "drum_velocity_rad_s", "reference_n",
                                      "setpoint_mass_kg"}


def test_jitter_drops_and_duplicates_are_repaired_within_sensor_noise(cfg, tmp_path):
    # +-20 % timestamp jitter, 1 % of samples dropped, 0.5 % duplicated: each repair is
    # reported with its count, and the repaired signals stay within the sensors' noise of
    # the clean recording (RMS difference below the noise std). On a hold: while the drum
    # turns, the ripple's 5 ms steps put signal content above the sample rate, which no
    # resampling of jittered times can recover.
    clean_file = simulate_experiment(cfg.experiments(), "hold", 30.0, tmp_path / "hold.mcap",
                                     duration_s=5.0, seed=2)
    raw = read_topics(clean_file, cfg.recording.fields())
    rng = np.random.default_rng(11)
    topics, counts = {}, {}
    for topic, data in raw.topics.items():
        t = data.log_time_ns
        if len(t) == 1:
            topics[topic] = (t, data.values)
            continue
        jitter = rng.uniform(-0.2, 0.2, len(t)) * 1e6
        jitter[[0, -1]] = 0.0
        keep = rng.random(len(t)) > 0.01
        keep[[0, -1]] = True
        dup = rng.random(len(t)) < 0.005
        idx = np.sort(np.concatenate([np.nonzero(keep)[0], np.nonzero(keep & dup)[0]]))
        times = (t + np.round(jitter).astype(np.int64))[idx]
        topics[topic] = (times, {f: v[idx] for f, v in data.values.items()
                                 if not np.all(np.isnan(v))})
        counts[topic] = (int((~keep).sum()), int((keep & dup).sum()))
    path = write_recording(tmp_path / "rough.mcap", topics, raw.metadata["rig"],
                           {k: float(v) for k, v in raw.metadata["truth"].items()})
    clean = read_recording(clean_file, cfg.recording)
    rough = read_recording(path, cfg.recording)
    by_kind = {(r.kind, r.topic): r.count for r in rough.repairs}
    for topic, (dropped, duplicated) in counts.items():
        assert by_kind[("duplicates_dropped", topic)] == duplicated
        assert by_kind[("gaps_filled", topic)] == dropped
        assert by_kind[("jitter_resampled", topic)] > 0.9 * (len(raw.topics[topic].log_time_ns)
                                                             - dropped)
    s = cfg.sensors
    noise = {"tension_n": s.force_noise_std_n, "current_a": s.current_noise_std_a,
             "load_accel_m_s2": s.accel_noise_std_m_s2,
             "rod_angle_rad": 2 * np.pi / s.code_disk_counts_per_rev}
    n = min(len(clean.data), len(rough.data))
    for name, std in noise.items():
        diff = rough.data[name].to_numpy()[:n] - clean.data[name].to_numpy()[:n]
        assert np.sqrt(np.mean(diff**2)) < std, name


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    # Atomic writes: an error while writing keeps the previous file byte for byte.
    from lowg.core.atomic import atomic_write

    target = tmp_path / "gains.json"
    target.write_bytes(b"good")

    def fail_half_way():
        with atomic_write(target) as fh:
            fh.write(b"half a fi")
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        fail_half_way()
    assert target.read_bytes() == b"good"
    assert [p.name for p in tmp_path.iterdir()] == ["gains.json"]
    with atomic_write(target) as fh:
        fh.write(b"new")
    assert target.read_bytes() == b"new"
    assert oct(target.stat().st_mode & 0o777) != oct(0o600)


def _shipped_day():
    from lowg.pipeline.config import DEFAULT_RIG_CONFIG

    return sorted((DEFAULT_RIG_CONFIG.parent / "day").glob("*.mcap"))


def test_the_shipped_sample_day_reads(cfg):
    # data/day: one valid recording per experiment, nothing to repair, truth attached.
    files = _shipped_day()
    assert [f.name for f in files] == ["buffer_excitation_30kg.mcap", "disturbance_30kg.mcap",
                                       "friction_sweep_30kg.mcap", "hold_30kg.mcap"]
    for f in files:
        rec = read_recording(f, cfg.recording)
        assert rec.repairs == ()
        assert f.name.startswith(rec.experiment)
        assert rec.load_mass_kg == 30.0
        assert rec.duration_s == pytest.approx(6.0)
        assert rec.truth["load.mass_kg"] == 30.0


def test_every_shipped_recording_has_the_current_layout_and_its_crcs():
    # The writer's layout (issue 15, item 8): metadata (rig, truth) before the first chunk,
    # so that a cut file keeps it; every chunk, the data section and the summary with a
    # CRC (not 0, "none computed"), each as the mcap package computes it.
    files = _shipped_day()
    assert files
    for f in files:
        with f.open("rb") as fh:
            records = list(StreamReader(fh, emit_chunks=True, validate_crcs=True).records)
        kinds = [type(r).__name__ for r in records]
        first_chunk = kinds.index("Chunk")
        assert [r.name for r in records[:first_chunk] if isinstance(r, Metadata)] == [
            "rig", "truth"], f
        chunks = [r for r in records if isinstance(r, Chunk)]
        assert all(c.uncompressed_crc != 0 for c in chunks), f
        data_end = next(r for r in records if isinstance(r, DataEnd))
        assert data_end.data_section_crc != 0, f
        footer = records[-1]
        assert isinstance(footer, Footer)
        assert footer.summary_crc != 0, f
        with f.open("rb") as fh:  # the seeking reader checks the summary CRC
            assert make_reader(fh, validate_crcs=True).get_summary().statistics.chunk_count \
                == len(chunks)


def test_a_duration_too_short_for_a_recording_is_refused(tmp_path):
    # lowg simulate --duration 0.001 (one sample): refused on one line, nothing written.
    out = tmp_path / "short.mcap"
    run = subprocess.run([sys.executable, "-m", "lowg", "simulate", "--experiment",
                          "hold", "--mass", "30", "--duration", "0.001", "--out", str(out)],
                         capture_output=True, text=True, check=False)
    assert run.returncode == 2, run.stderr
    assert run.stderr == (f"lowg: error: {out}: /rig/tension has 1 sample(s); a recording "
                          "needs at least two (a longer duration)\n")
    assert list(tmp_path.iterdir()) == []


def test_a_day_folder_yields_mcap_files_of_any_case_and_bag_folders(tmp_path):
    # The nightly's discovery: *.mcap and *.MCAP files and folders (bags); other files are
    # returned apart so that they can be named; hidden entries (temporaries) are skipped.
    for name in ("a.mcap", "B.MCAP", "notes.txt", ".a.mcap.tmp"):
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "bag").mkdir()
    recordings, others = find_recordings(tmp_path)
    assert [p.name for p in recordings] == ["B.MCAP", "a.mcap", "bag"]
    assert [p.name for p in others] == ["notes.txt"]
