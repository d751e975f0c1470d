"""Benchmark of recording I/O: write, our bulk readers, and the generic decoders.

A simulated friction sweep at 30 kg (default 120 s) is written once as lowg-rig-log/1
(five 1 kHz JSON topics: about 600 thousand messages) and once as the worked example's
rosbag2 bag (lowg/recording/ros2bag.py: seven ROS 2 CDR topics, about 720 thousand
messages). Then timed, in the same run: ``read_topics`` (container walk, chunk splitting,
bulk decoding: msgspec for JSON, the compiled CDR layout program for ROS 2; best of
three), ``read_recording`` (plus alignment), and the generic decoders through the mcap
package's reader (``read_topics_generic``: ``json.loads``, and the mcap project's ROS 2
decoder factory; once each). One process, one core. Run from the repository root::

    .venv/bin/python bench/recording.py [--duration S] [--json]
"""

import argparse
import json
import tempfile
import time
import tomllib
from pathlib import Path

from lowg.core.fields import build
from lowg.pipeline.config import load_config
from lowg.recording import (
    TOPICS,
    RecordingConfig,
    read_recording,
    read_topics,
    read_topics_generic,
)
from lowg.recording.ros2bag import write_bag
from lowg.rig.experiments import simulate_experiment

DOCS = Path(__file__).resolve().parents[1] / "docs" / "recordings.md"


def best_s(fn, repeats: int = 3) -> float:
    """Best wall time of ``repeats`` calls, s."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def ros2_mapping(cfg) -> RecordingConfig:
    """The worked example's [recording] table (docs/recordings.md)."""
    text = DOCS.read_text().split("<!-- ros2-mapping")[1].split("```toml\n")[1].split("```")[0]
    table = {**tomllib.loads(text)["recording"], "infer": cfg.recording.infer}
    return build(RecordingConfig, table, "recording").for_rig(
        cfg.rig.gravity_m_s2, cfg.rig.mass_min_kg, cfg.rig.mass_max_kg)


def rates(path: Path, config: RecordingConfig, topics: list[str] | None = None) -> dict:
    """Timings and messages per second of the bulk and generic paths on one source."""
    wants = config.wants()
    raw = read_topics(path, wants, rig_info=config.rig_info)  # warm: compile or cache load
    n = sum(len(t.log_time_ns) for t in raw.topics.values())
    bulk_s = best_s(lambda: read_topics(path, wants, rig_info=config.rig_info))
    aligned_s = best_s(lambda: read_recording(path, config))
    generic_s = best_s(lambda: read_topics_generic(path, topics or wants), 1)
    return {"messages": n, "bulk_s": bulk_s, "read_recording_s": aligned_s,
            "generic_s": generic_s, "messages_per_s_bulk": n / bulk_s,
            "messages_per_s_generic": n / generic_s, "speedup": generic_s / bulk_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=120.0, help="simulated s")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cfg = load_config()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sweep.mcap"
        t0 = time.perf_counter()
        simulate_experiment(cfg.experiments(), "friction_sweep", 30.0, path,
                            duration_s=args.duration)
        write_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        bag = write_bag(read_topics(path, dict(TOPICS)), {
            "rig_id": cfg.rig.rig_id, "load_mass_kg": 30.0, "experiment": "friction_sweep"},
            Path(tmp) / "bag")
        bag_write_s = time.perf_counter() - t0
        res = {"duration_s": args.duration, "file_mb": path.stat().st_size / 1e6,
               "bag_mb": sum(p.stat().st_size for p in bag.iterdir()) / 1e6,
               "simulate_and_write_s": write_s, "bag_write_s": bag_write_s,
               "json": rates(path, cfg.recording, list(cfg.recording.wants())),
               "ros2": rates(bag, ros2_mapping(cfg))}
    if args.json:
        print(json.dumps(res))
        return
    print(f"{args.duration:g} s friction sweep: lowg-rig-log/1 {res['file_mb']:.1f} MB "
          f"(simulate + write {write_s:.2f} s), rosbag2 {res['bag_mb']:.1f} MB "
          f"(rosbags writer {bag_write_s:.2f} s)")
    for name, r in (("lowg-rig-log/1 JSON", res["json"]), ("ROS 2 bag, CDR", res["ros2"])):
        print(f"  {name}: {r['messages']} messages")
        print(f"    read_topics (bulk)        {r['bulk_s']:8.3f} s  "
              f"{r['messages_per_s_bulk']:10.0f} msg/s")
        print(f"    read_recording (aligned)  {r['read_recording_s']:8.3f} s")
        print(f"    generic decoders          {r['generic_s']:8.3f} s  "
              f"{r['messages_per_s_generic']:10.0f} msg/s")
        print(f"    speed-up                  {r['speedup']:8.1f} x")


if __name__ == "__main__":
    main()
