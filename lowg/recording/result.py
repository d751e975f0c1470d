"""What a read hands out: each topic's samples, the repairs, the aligned recording; and the
error every bad recording raises (one line naming the file, topic, field or chunk)."""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from lowg.core.errors import LowgError

__all__ = ["RawRead", "Recording", "RecordingError", "Repair", "TopicData", "fail",
           "refuse_non_finite"]


class RecordingError(LowgError, ValueError):
    """A recording cannot be read: the message names the file and what is wrong."""


def fail(path: Path, what: str) -> RecordingError:
    """The error for ``path``: '<path>: <what>'."""
    return RecordingError(f"{path}: {what}")


def refuse_non_finite(path: Path, topic: str, field: str, values: np.ndarray,
                      bad: np.ndarray, times: np.ndarray) -> None:
    """The error for the first ``bad`` value of a field (NaN or infinite), if any."""
    if bad.any():
        k = int(np.argmax(bad))
        raise fail(path, f"{topic} field {field} is not finite ({values[k]!r}) at log time "
                   f"{times[k]} ns")


@dataclass(frozen=True, eq=False)
class TopicData:
    """One topic's samples in time order: times (ns) and one array per field path."""

    log_time_ns: np.ndarray
    values: dict[str, np.ndarray]
    duplicates: int = 0


@dataclass(frozen=True)
class Repair:
    """One kind of repair the reader made, where, and how many samples or chunks."""

    kind: str  # jitter_resampled, gaps_filled, duplicates_dropped, chunks_reordered, ...
    topic: str
    count: int
    detail: str = ""


@dataclass(frozen=True, eq=False)
class RawRead:
    """What :func:`read_topics` found: topics, metadata, and the state of the container."""

    path: Path
    topics: dict[str, TopicData]
    metadata: dict[str, dict[str, str]]
    channels: dict[str, dict]  # topic -> message_encoding, schema_encoding, schema name
    chunks: int
    chunks_reordered: int
    lost: str | None  # salvage: what could not be read
    checks: dict[str, str] = field(default_factory=dict)  # what the CRCs covered
    texts: dict[str, list[str]] = field(default_factory=dict)  # rig_info: the texts found
    parts: tuple[Path, ...] = ()  # a rosbag2 folder: its .mcap files, in order


@dataclass(frozen=True, eq=False)
class Recording:
    """Signals on one uniform time base, the rig facts, the metadata, and the repairs made.

    ``rig`` holds rig_id, load_mass_kg, experiment and controller (and ``format`` for a
    lowg-rig-log/1 file); ``sources`` says where each came from (the ``rig`` record, the
    rig_info topic, [recording.defaults], or inferred from the content).
    """

    path: Path
    data: pd.DataFrame  # column time_s, then one column per signal, units in the names
    metadata: dict[str, dict[str, str]]
    repairs: tuple[Repair, ...]
    start_time_ns: int
    sample_time_s: float
    topics: dict[str, dict] = field(default_factory=dict)  # per topic: count, rate_hz, span
    lost: str | None = None
    rig: dict[str, str] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    checks: dict[str, str] = field(default_factory=dict)
    parts: tuple[Path, ...] = ()

    @property
    def truth(self) -> dict[str, float]:
        """The ``truth`` record (simulated recordings only), as floats; empty if none."""
        return {k: float(v) for k, v in self.metadata.get("truth", {}).items()}

    @property
    def experiment(self) -> str:
        return self.rig["experiment"]

    @property
    def load_mass_kg(self) -> float:
        return float(self.rig["load_mass_kg"])

    @property
    def duration_s(self) -> float:
        return float(len(self.data) * self.sample_time_s)
