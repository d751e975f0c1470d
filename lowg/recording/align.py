"""Alignment: every signal on one uniform time base, and each repair counted.

One grid at ``sample_time_s`` from the latest first sample to the earliest last sample of
the streaming topics; streaming signals interpolated linearly, held ones (written on
change) sampled and held. Gaps up to ``max_gap_s`` are filled (longer ones are errors),
duplicates and jitter counted (docs/recordings.md, Reading).
"""

import numpy as np
import pandas as pd

from .mapping import RecordingConfig, SignalMap
from .result import RawRead, Repair, fail

__all__ = ["align"]


def align(raw: RawRead, config: RecordingConfig,
          signals: list[SignalMap]) -> tuple[pd.DataFrame, tuple[Repair, ...], int, dict]:
    """(data with time_s first, repairs, first grid time in ns, per-topic info)."""
    path = raw.path
    for s in signals:
        if s.required and s.topic not in raw.topics:
            raise fail(path, f"missing required topic {s.topic}")
    present = [s for s in signals if s.topic in raw.topics
               and not np.all(np.isnan(raw.topics[s.topic].values[s.field]))]
    ts_ns = round(config.sample_time_s * 1e9)
    streams = [s for s in present if not s.hold]
    if not streams:
        raise fail(path, "no streaming signal (only held ones) to build a time base on")
    t_first = max(int(raw.topics[s.topic].log_time_ns[0]) for s in streams)
    t_last = min(int(raw.topics[s.topic].log_time_ns[-1]) for s in streams)
    if t_last <= t_first:
        raise fail(path, "the topics do not overlap in time")
    n = (t_last - t_first) // ts_ns + 1
    grid_s = np.arange(n) * ts_ns / 1e9  # as the log times below: exact where they agree
    repairs: list[Repair] = []
    if raw.chunks_reordered:
        repairs.append(Repair("chunks_reordered", "*", raw.chunks_reordered,
                              "chunks out of time order merged"))
    held = {s.topic for s in present if s.hold}
    info = {}
    for topic, td in raw.topics.items():
        rel = (td.log_time_ns - t_first) / 1e9
        info[topic] = {"messages": len(rel), "span_s": float(rel[-1] - rel[0])}
        if td.duplicates:
            repairs.append(Repair("duplicates_dropped", topic, td.duplicates))
        if topic in held or len(rel) < 2:
            continue
        dt = np.diff(rel)
        period = float(np.median(dt))
        info[topic]["rate_hz"] = 1.0 / period
        long = np.nonzero((dt > config.max_gap_s) & (rel[:-1] < grid_s[-1]) & (rel[1:] > 0))[0]
        if len(long):
            k = long[0]
            raise fail(path, f"{topic}: a gap of {dt[k]:.4g} s at t = {rel[k]:.3f} s is longer "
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
    return pd.DataFrame(columns), tuple(repairs), t_first, info
