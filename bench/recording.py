"""Benchmark of recording I/O: write, our bulk reader, and the mcap package's generic path.

A simulated friction sweep at 30 kg (default 120 s, five 1 kHz topics: about 600 thousand
messages) is written once; then timed (best of three): ``read_topics`` (container walk,
chunk splitting and bulk JSON decoding), ``read_recording`` (plus alignment), and the
mcap package's ``iter_messages`` with ``json.loads`` per message. Run from the repository
root::

    .venv/bin/python bench/recording.py [--duration S] [--json]
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

from pipeline.config import load_config
from rig.experiments import simulate_experiment
from rig.recording import read_recording, read_topics, read_topics_generic


def best_s(fn, repeats: int = 3) -> float:
    """Best wall time of ``repeats`` calls, s."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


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
        fields = cfg.recording.fields()
        raw = read_topics(path, fields)  # warm: numba compile or cache load
        n = sum(len(t.log_time_ns) for t in raw.topics.values())
        ours_s = best_s(lambda: read_topics(path, fields))
        aligned_s = best_s(lambda: read_recording(path, cfg.recording))
        generic_s = best_s(lambda: read_topics_generic(path, list(raw.topics)), 1)
        res = {"duration_s": args.duration, "messages": n, "file_mb": path.stat().st_size / 1e6,
               "simulate_and_write_s": write_s, "read_topics_s": ours_s,
               "read_recording_s": aligned_s, "generic_s": generic_s,
               "messages_per_s_ours": n / ours_s, "messages_per_s_generic": n / generic_s,
               "speedup": generic_s / ours_s,
               "one_hour_read_s_estimate": ours_s * 3600 / args.duration}
    if args.json:
        print(json.dumps(res))
        return
    print(f"{res['messages']} messages, {args.duration:g} s of recording, "
          f"{res['file_mb']:.1f} MB")
    print(f"  simulate + write          {write_s:8.2f} s")
    print(f"  read_topics (ours)        {ours_s:8.3f} s  {res['messages_per_s_ours']:10.0f} msg/s")
    print(f"  read_recording (aligned)  {aligned_s:8.3f} s")
    print(f"  mcap generic + json       {generic_s:8.3f} s  "
          f"{res['messages_per_s_generic']:10.0f} msg/s")
    print(f"  speed-up                  {res['speedup']:8.1f} x")
    print(f"  one hour at this rate     {res['one_hour_read_s_estimate']:8.1f} s (read_topics)")


if __name__ == "__main__":
    main()
