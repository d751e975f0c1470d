"""The generic path: the ecosystem's decoders, message by message, and the field paths
applied to what they return.

The decoders are mcap decoder factories: the mcap project's ROS 2 (``ros2msg``) and
protobuf factories, rosbags for ``ros2idl`` (cdr.py) and ``json.loads`` for JSON. The
reader falls back to this path for messages the bulk decoders do not take (protobuf, ROS 2
types without a fixed rule), and :func:`read_topics_generic` reads a whole file or bag
through the mcap package's own reader with them: the check the bulk paths are tested
against, message for message.
"""

import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from .bag import parts_of
from .mapping import LOG_TIME, FieldPath, TopicWant, parse_path
from .result import TopicData, fail
from .ros_schema import Ros2IdlDecoderFactory

__all__ = ["decode_messages", "factories", "get_path", "read_topics_generic", "stamp_ns"]

_SECONDS = ("sec", "seconds")
_NANOS = ("nanosec", "nsec", "nanos")


class JsonDecoderFactory(DecoderFactory):
    """mcap decoder factory for JSON messages (json.loads)."""

    def decoder_for(self, message_encoding: str, schema: Schema | None):
        return json.loads if message_encoding == "json" else None


def factories() -> list[DecoderFactory]:
    """A fresh set of decoder factories (they cache per schema id, so one set per file)."""
    return [JsonDecoderFactory(), Ros2DecoderFactory(), Ros2IdlDecoderFactory(),
            ProtobufDecoderFactory()]




def get_path(obj, path: FieldPath):
    """The value at ``path`` in a decoded message (dict keys, attributes, indexes)."""
    for step in path:
        if isinstance(step, int):
            obj = obj[step]
        elif isinstance(obj, Mapping):
            obj = obj[step]
        else:
            obj = getattr(obj, step)
    return obj


def stamp_ns(obj) -> int:
    """A time stamp (sec/seconds and nanosec/nsec/nanos) as ns since the epoch."""
    get = (lambda k: obj.get(k)) if isinstance(obj, Mapping) else (lambda k: getattr(obj, k,
                                                                                       None))
    sec = next((get(k) for k in _SECONDS if get(k) is not None), None)
    nanos = next((get(k) for k in _NANOS if get(k) is not None), None)
    if sec is None or nanos is None:
        raise TypeError("not a time stamp (sec, nanosec)")
    return int(sec) * 1_000_000_000 + int(nanos)


def _number(value) -> float:
    if isinstance(value, bool | int | float | np.number | np.bool_):
        return float(value)
    raise TypeError(f"{type(value).__name__}, not a number")


def decode_messages(path: Path, topic: str, want: TopicWant,
                    decoder: Callable[[bytes], object] | None, buf: np.ndarray,
                    starts: np.ndarray, lengths: np.ndarray, times: np.ndarray,
                    present: Mapping[str, FieldPath] | None = None,
                    stamp: FieldPath | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(times in ns, {field path: values}) of these messages, decoded one by one.

    ``present`` are the field paths the schema has (default: every wanted one); the others
    are NaN. ``stamp`` is the path of the time stamp (None: the log times).
    """
    if decoder is None:
        raise fail(path, f"{topic}: no decoder for its messages")
    if present is None:
        present = {t: parse_path(t) for t in want.fields}
    n = len(times)
    out = {t: np.full(n, math.nan) for t in want.fields}
    stamps = np.empty(n, np.int64) if stamp is not None else times
    raw = buf.tobytes() if isinstance(buf, np.ndarray) else buf
    for k in range(n):
        s = int(starts[k])
        try:
            msg = decoder(raw[s:s + int(lengths[k])])
        except Exception as exc:  # each library raises its own kinds on a bad payload
            raise fail(path, f"{topic}: the message at log time {times[k]} ns cannot be "
                       f"decoded ({type(exc).__name__}: {exc})") from None
        for text, p in present.items():
            try:
                value = _number(get_path(msg, p))
            except (KeyError, AttributeError):
                if text in want.required:
                    raise fail(path, f"{topic} has no field {text} in the message at log "
                               f"time {times[k]} ns") from None
                continue
            except IndexError:
                if text in want.required:
                    raise fail(path, f"{topic} field {text} is out of range in the message "
                               f"at log time {times[k]} ns") from None
                continue
            except TypeError as exc:
                raise fail(path, f"{topic} field {text} is {exc} (message at log time "
                           f"{times[k]} ns)") from None
            if not math.isfinite(value):
                raise fail(path, f"{topic} field {text} is not finite ({value!r}) at log "
                           f"time {times[k]} ns")
            out[text][k] = value
        if stamp is not None:
            try:
                stamps[k] = stamp_ns(get_path(msg, stamp))
            except (KeyError, AttributeError, IndexError, TypeError):
                raise fail(path, f"{topic} field {want.time} is not a time stamp in the "
                           f"message at log time {times[k]} ns") from None
    return stamps, out


def read_topics_generic(source: str | Path, wants: Mapping[str, TopicWant] | Sequence[str],
                        ) -> dict[str, TopicData]:
    """Each wanted topic's samples through the mcap package's reader and the decoder
    factories, message by message (slow; the check). ``wants`` maps topic -> TopicWant;
    a list of topics reads every top-level field of JSON messages."""
    source = Path(source)
    if not isinstance(wants, Mapping):
        wants = {t: None for t in wants}
    found: dict[str, tuple[list, list]] = {t: ([], []) for t in wants}
    for part in parts_of(source):
        with part.open("rb") as fh:
            reader = make_reader(fh, validate_crcs=True, decoder_factories=factories())
            for _, channel, message, decoded in reader.iter_decoded_messages(
                    topics=list(wants)):
                want = wants[channel.topic]
                times, values = found[channel.topic]
                if want is None:
                    times.append(message.log_time)
                    values.append({k: float(v) for k, v in decoded.items()})
                    continue
                stamp = (message.log_time if want.time == LOG_TIME
                         else stamp_ns(get_path(decoded, parse_path(want.time))))
                row = {}
                for text in want.fields:
                    try:
                        row[text] = _number(get_path(decoded, parse_path(text)))
                    except (KeyError, AttributeError, IndexError):
                        row[text] = math.nan
                times.append(stamp)
                values.append(row)
    out = {}
    for topic, (times, values) in found.items():
        if times:
            keys = values[0].keys()
            out[topic] = TopicData(np.array(times, np.int64),
                                   {k: np.array([v[k] for v in values], float) for k in keys})
    return out
