"""The mapping from a rig's log to our signals: the [recording] table of the rig config.

Each signal names a topic and a field path into its messages (``force_n``,
``wrench.force.z``, ``position[0]``), the scale to SI units, and the time of a sample (the
message's log time, or a stamp field such as ``header.stamp``). Where a file carries no
``rig`` metadata record, the rig id, load mass and experiment come from a mapped message
(``rig_info``) or from ``[recording.defaults]``; an experiment that no source names is
inferred from the content with the thresholds of ``[recording.infer]``.
"""

import math
import re
from dataclasses import dataclass, field, replace

from lowg.core.errors import ConfigError
from lowg.core.fields import param, validate

from .container import MAX_CHUNK_BYTES

__all__ = ["EXPERIMENTS", "FieldPath", "InferSettings", "RecordingConfig", "RecordingDefaults",
           "RigInfoMap", "RigLimits", "SignalMap", "TopicWant", "parse_path"]

EXPERIMENTS = ("hold", "friction_sweep", "buffer_excitation", "disturbance", "operation")
LOG_TIME = "log_time"

FieldPath = tuple[str | int, ...]
_PATH = re.compile(r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*|\[\d+\])*")
_STEP = re.compile(r"([A-Za-z_]\w*)|\[(\d+)\]")


def parse_path(text: str) -> FieldPath:
    """``wrench.force.z`` -> ('wrench', 'force', 'z'); ``position[0]`` -> ('position', 0)."""
    if not isinstance(text, str) or not _PATH.fullmatch(text):
        raise ConfigError(f"field {text!r} is not a path (names joined by '.', array "
                          "elements as [index], e.g. wrench.force.z or position[0])")
    return tuple(m[1] if m[1] is not None else int(m[2]) for m in _STEP.finditer(text))


@dataclass(frozen=True)
class SignalMap:
    """Where one signal of ours is logged: topic, field path, scale to SI, time source.

    ``time`` is ``log_time`` (the message's log time) or the path of a stamp field (e.g.
    ``header.stamp``: sec and nanosec). ``type``, if given, is the message type the topic
    must have (e.g. ``geometry_msgs/msg/WrenchStamped``).
    """

    name: str
    topic: str
    field: str
    scale: float = 1.0
    required: bool = True
    hold: bool = False  # sample-and-hold (a topic written on change), else interpolated
    time: str = LOG_TIME
    type: str | None = None

    def __post_init__(self) -> None:
        parse_path(self.field)
        if self.time != LOG_TIME:
            parse_path(self.time)
        if not (math.isfinite(self.scale) and self.scale != 0.0):
            raise ConfigError(f"signal {self.name}: scale = {self.scale!r} is not a finite, "
                              "non-zero number")


@dataclass(frozen=True)
class RigInfoMap:
    """A topic whose message field holds JSON with rig_id, load_mass_kg, experiment."""

    topic: str
    field: str = "data"

    def __post_init__(self) -> None:
        parse_path(self.field)


@dataclass(frozen=True)
class RecordingDefaults:
    """[recording.defaults]: the rig facts for files that carry none of their own."""

    rig_id: str | None = None
    load_mass_kg: float | None = param(None, lo=0.0, lo_open=True, unit="kg")
    experiment: str | None = None
    controller: str | None = None

    def __post_init__(self) -> None:
        validate(self, "recording.defaults")
        if self.experiment is not None and self.experiment not in EXPERIMENTS:
            raise ConfigError(f"[recording.defaults] experiment = {self.experiment!r} is not "
                              f"one of {', '.join(EXPERIMENTS)}")

    def as_dict(self) -> dict[str, str]:
        """The defaults given, as metadata strings."""
        out = {"rig_id": self.rig_id, "experiment": self.experiment,
               "controller": self.controller,
               "load_mass_kg": None if self.load_mass_kg is None else repr(self.load_mass_kg)}
        return {k: v for k, v in out.items() if v is not None}


@dataclass(frozen=True)
class InferSettings:
    """[recording.infer]: what the content must show for an experiment to be inferred."""

    drum_still_rad: float = param(lo=0.0, lo_open=True, hi=10.0, unit="rad")
    load_moving_m: float = param(lo=0.0, lo_open=True, hi=1.0, unit="m")
    load_moving_m_s2: float = param(lo=0.0, lo_open=True, hi=100.0, unit="m/s^2")
    smooth_s: float = param(lo=0.0, lo_open=True, hi=10.0, unit="s")
    plateau_s: float = param(lo=0.0, lo_open=True, hi=100.0, unit="s")
    plateau_tolerance_rad_s: float = param(lo=0.0, lo_open=True, hi=100.0, unit="rad/s")
    min_levels: int = param(lo=2, hi=1000)

    def __post_init__(self) -> None:
        validate(self, "recording.infer")


@dataclass(frozen=True)
class RigLimits:
    """What the reader checks a recording's load mass against, from [rig]: the legal load
    range and gravity (the setpoint tension is m g)."""

    gravity_m_s2: float
    mass_min_kg: float
    mass_max_kg: float


@dataclass(frozen=True)
class TopicWant:
    """What is read from one topic: required and optional field paths, the time source,
    the expected message type, and the signals that ask (for messages)."""

    required: tuple[str, ...]
    optional: tuple[str, ...] = ()
    time: str = LOG_TIME
    type: str | None = None
    signals: tuple[str, ...] = ()

    @property
    def fields(self) -> tuple[str, ...]:
        return (*self.required, *self.optional)


@dataclass(frozen=True)
class RecordingConfig:
    """The [recording] table: the time base, repair limits, the signal mapping, where rig
    facts come from, and the checks of the load mass."""

    sample_time_s: float = param(lo=0.0, lo_open=True, hi=1.0, unit="s")
    max_gap_s: float = param(lo=0.0, hi=10.0, unit="s")
    jitter_tolerance_s: float = param(lo=0.0, hi=1.0, unit="s")
    setpoint_tolerance_fraction: float = param(lo=0.0, lo_open=True, hi=1.0)
    signals: tuple[SignalMap, ...] = ()
    max_chunk_bytes: int = param(MAX_CHUNK_BYTES, lo=1 << 16, hi=1 << 34, unit="bytes")
    infer: InferSettings = None  # type: ignore[assignment]
    rig_info: RigInfoMap | None = None
    defaults: RecordingDefaults = field(default_factory=RecordingDefaults)
    limits: RigLimits | None = None  # from [rig], set by the config loader (for_rig)

    def __post_init__(self) -> None:
        validate(self, "recording")
        if self.infer is None:
            raise ConfigError("[recording.infer] missing table")
        if not self.signals:
            raise ConfigError("[recording] signals is empty: map at least the required signals")
        names = [s.name for s in self.signals]
        dup = next((n for n in names if names.count(n) > 1), None)
        if dup is not None:
            raise ConfigError(f"[recording] signals: {dup} is mapped twice")
        self.wants()  # topics whose signals disagree on time or type are errors here

    def for_rig(self, gravity_m_s2: float, mass_min_kg: float,
                mass_max_kg: float) -> "RecordingConfig":
        """This config with the rig's load range and gravity to check masses against."""
        if self.limits is not None:
            raise ConfigError("[recording] limits is not a key: the load range and gravity "
                              "come from [rig]")
        return replace(self, limits=RigLimits(gravity_m_s2, mass_min_kg, mass_max_kg))

    def wants(self) -> dict[str, TopicWant]:
        """What to read from each mapped topic."""
        out: dict[str, TopicWant] = {}
        for s in self.signals:
            w = out.get(s.topic)
            if w is None:
                w = TopicWant((), (), s.time, s.type)
            elif w.time != s.time or (s.type and w.type and s.type != w.type):
                raise ConfigError(f"[recording] signals on {s.topic} disagree on its "
                                  f"{'time' if w.time != s.time else 'type'}")
            req = (*w.required, s.field) if s.required and s.field not in w.required \
                else w.required
            opt = (*w.optional, s.field) if not s.required and s.field not in w.optional \
                else w.optional
            out[s.topic] = TopicWant(req, tuple(f for f in opt if f not in req), w.time,
                                     w.type or s.type, (*w.signals, s.name))
        return out

    def fields(self) -> dict[str, tuple[tuple[str, ...], tuple[str, ...]]]:
        """(required, optional) field paths of each mapped topic."""
        return {t: (w.required, w.optional) for t, w in self.wants().items()}
