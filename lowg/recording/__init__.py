"""Recordings: lowg-rig-log/1 MCAP files, other rigs' MCAP logs and rosbag2 folders.

Rooms: the container walk (container.py) and rosbag2 folders (bag.py); one decoder module
per encoding (json_codec.py, cdr.py; generic.py for the ecosystem's decoders); the
mapping from a log to our signals (mapping.py); what a recording is of (identity.py);
alignment and repairs (align.py); reading (read.py) and writing (write.py).

:func:`read_topics` returns each topic's samples as written (in time order, duplicates
dropped), :func:`read_recording` aligns the configured signals on one uniform time base,
says where the rig facts came from, and reports every repair it made.
"""

from .bag import content_sha256, find_recordings
from .generic import read_topics_generic
from .identity import FORMAT
from .mapping import (
    EXPERIMENTS,
    InferSettings,
    RecordingConfig,
    RecordingDefaults,
    RigInfoMap,
    SignalMap,
    TopicWant,
)
from .read import read_recording, read_topics, summary_metadata
from .result import RawRead, Recording, RecordingError, Repair, TopicData
from .write import TOPICS, write_recording

__all__ = [
    "EXPERIMENTS",
    "FORMAT",
    "TOPICS",
    "InferSettings",
    "RawRead",
    "Recording",
    "RecordingConfig",
    "RecordingDefaults",
    "RecordingError",
    "Repair",
    "RigInfoMap",
    "SignalMap",
    "TopicData",
    "TopicWant",
    "content_sha256",
    "find_recordings",
    "read_recording",
    "read_topics",
    "read_topics_generic",
    "summary_metadata",
    "write_recording",
]
