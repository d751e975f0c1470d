"""JSON messages (lowg-rig-log/1 and any other JSON log): decoded in bulk.

A chunk's payloads of one topic are joined into one JSON array and decoded by msgspec into
structs typed from the wanted field paths (nested structs for dotted names, lists for
``[index]``); a stamp path decodes {sec, nanosec} (or nsec, nanos). The field paths are
checked against the channel's JSON schema where it lists properties.
"""

import math
import operator
from collections.abc import Sequence
from pathlib import Path

import msgspec
import numba
import numpy as np

from lowg.core.errors import ConfigError

from .mapping import LOG_TIME, FieldPath, TopicWant, parse_path
from .result import fail, refuse_non_finite

__all__ = ["JsonDecoder", "check_json_schema"]

_NANOS = ("nanosec", "nsec", "nanos")


@numba.njit(cache=True)
def _join_json(buf, starts, lengths):
    """The payloads as one JSON array, and each payload's offset in it."""
    total = 2
    for k in range(starts.shape[0]):
        total += lengths[k] + 1
    out = np.empty(total, np.uint8)
    offsets = np.empty(starts.shape[0], np.int64)
    out[0] = 91  # [
    pos = 1
    for k in range(starts.shape[0]):
        if k > 0:
            out[pos] = 44  # ,
            pos += 1
        offsets[k] = pos
        s, m = starts[k], lengths[k]
        out[pos:pos + m] = buf[s:s + m]
        pos += m
    out[pos] = 93  # ]
    return out[:pos + 1], offsets


class _Stamp(msgspec.Struct, gc=False):
    sec: int
    nanosec: int | None = None
    nsec: int | None = None
    nanos: int | None = None


def _struct_type(name: str, node):
    """A msgspec type for a path tree node (see :func:`_tree`)."""
    if node is None:
        return float
    if node == "stamp":
        return _Stamp
    if all(isinstance(k, int) for k in node):  # an array: its elements' subtrees merged
        subs = list(node.values())
        if all(sub is None for sub in subs):
            return list[float]
        if not all(isinstance(sub, dict) for sub in subs):
            raise ConfigError(f"{name}: elements of one array mapped as different kinds")
        merged: dict = {}
        for sub in subs:
            for key, (child, _) in sub.items():
                merged[key] = [child, True]
        return list[_struct_type(name, merged)]
    spec = []
    for key, (child, optional) in node.items():
        typ = _struct_type(f"{name}_{key}", child)
        spec.append((key, typ, math.nan if typ is float else None) if optional else (key, typ))
    return msgspec.defstruct(f"Msg_{name}", spec, gc=False)


def _tree(leaves: list[tuple[FieldPath, bool, str | None]]) -> dict:
    """The paths as a tree: a name maps to [child, optional], an index to its child; a
    leaf is None (a number) or 'stamp'."""
    root: dict = {}
    for path, optional, leaf in leaves:
        node = root
        for k, step in enumerate(path):
            last = k == len(path) - 1
            if isinstance(step, int):
                child = node.setdefault(step, leaf if last else {})
            else:
                entry = node.setdefault(step, [leaf if last else {}, optional])
                entry[1] = entry[1] and optional
                child = entry[0]
            if not last:
                if not isinstance(child, dict):
                    raise ConfigError(f"field {path!r}: {step} is mapped both as a value and "
                                      "as a struct")
                node = child
    return root


def _getter(path: FieldPath):
    """obj -> the value at path (attributes and indexes), IndexError if out of range."""
    if not any(isinstance(s, int) for s in path):  # attributes only: one C call
        return operator.attrgetter(".".join(path))
    getters = [operator.itemgetter(s) if isinstance(s, int) else operator.attrgetter(s)
               for s in path]

    def get(obj):
        for g in getters:
            obj = g(obj)
        return obj

    return get


def check_json_schema(path: Path, topic: str, schema: dict, want: TopicWant) -> None:
    """Every required field path must be in the channel's JSON schema, where it lists
    properties (a schema without them cannot be checked, and is not)."""
    for text in want.required:
        node = schema
        for step in parse_path(text):
            if not isinstance(node, dict):
                break
            if isinstance(step, int):
                node = node.get("items")
                continue
            props = node.get("properties")
            if props is None:
                break
            if step not in props:
                raise fail(path, f"{topic}: schema has no field {text} (required)")
            node = props[step]


class JsonDecoder:
    """Decodes one topic's JSON payloads in bulk into float arrays (and stamps)."""

    def __init__(self, topic: str, want: TopicWant):
        self.topic, self.want = topic, want
        self.paths = {text: parse_path(text) for text in want.fields}
        stamp = None if want.time == LOG_TIME else parse_path(want.time)
        leaves = [(self.paths[t], t in want.optional, None) for t in want.fields]
        tree = _tree(leaves + ([] if stamp is None else [(stamp, False, "stamp")]))
        root = _struct_type(topic.strip("/").replace("/", "_") or "root", tree)
        self.decoder = msgspec.json.Decoder(list[root])
        self.getters = {text: _getter(p) for text, p in self.paths.items()}
        self.stamp = None if stamp is None else _getter(stamp)

    def decode(self, path: Path, buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray,
               times: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(times in ns, {field path: values}) of these messages."""
        joined, offsets = _join_json(buf, starts, lengths)
        try:
            msgs = self.decoder.decode(joined)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise fail(path, self._explain(exc, joined, offsets, times)) from None
        n = len(msgs)
        out = {}
        for text, get in self.getters.items():
            try:  # every message has the field as a number: at C speed
                values = np.fromiter(map(get, msgs), float, n)
            except (IndexError, AttributeError, TypeError):  # which message, below
                values = self._one_by_one(path, text, get, msgs, times)
            if text in self.want.required and np.isnan(values).any():
                k = int(np.argmax(np.isnan(values)))
                raise fail(path, f"{self.topic} field {text} is missing in the message at log "
                           f"time {times[k]} ns")
            # JSON has no NaN; NaN marks an optional field left out
            refuse_non_finite(path, self.topic, text, values, np.isinf(values), times)
            out[text] = values
        if self.stamp is not None:
            times = self._stamps(path, msgs, times)
        return times, out

    def _one_by_one(self, path: Path, text: str, get, msgs: Sequence, times: np.ndarray
                    ) -> np.ndarray:
        """The values at ``text`` of ``msgs`` one by one: NaN where an optional field is left
        out; a required one out of range named with its message's log time."""
        values = np.empty(len(msgs))
        for k, m in enumerate(msgs):
            try:
                values[k] = get(m)
            except IndexError:
                if text in self.want.required:
                    raise fail(path, f"{self.topic} field {text} is out of range in the "
                               f"message at log time {times[k]} ns") from None
                values[k] = math.nan
            except (AttributeError, TypeError):  # an optional struct left out
                values[k] = math.nan
        return values

    def _stamps(self, path: Path, msgs: Sequence, times: np.ndarray) -> np.ndarray:
        out = np.empty(len(msgs), np.int64)
        for k, m in enumerate(msgs):
            s = self.stamp(m)
            nanos = next((getattr(s, n) for n in _NANOS if getattr(s, n) is not None), None)
            if nanos is None:
                raise fail(path, f"{self.topic} field {self.want.time} has no nanosec in "
                           f"the message at log time {times[k]} ns")
            out[k] = s.sec * 1_000_000_000 + nanos
        return out

    def _explain(self, exc, joined, offsets, times) -> str:
        text = str(exc)
        if " - at `$[" in text:  # a validation error names the message index
            idx = int(text.split("`$[")[1].split("]")[0])
            what = text.split(" - at ")[0]
            where = text.split("`$[")[1].split("]", 1)[1].rstrip("`")
            field_name = where.lstrip(".") or "message"
            kind = ("is not finite (null)" if "got `null`" in what
                    else f"does not match its schema ({what})")
            return f"{self.topic} {field_name} {kind} in the message at log time {times[idx]} ns"
        byte = int(text.split("(byte ")[1].rstrip(")")) if "(byte " in text else 0
        idx = max(int(np.searchsorted(offsets, byte, side="right")) - 1, 0)
        if byte > 0 and joined[byte - 1] == ord("-"):
            byte -= 1
        token = bytes(joined[byte:byte + 9])
        for word in (b"NaN", b"Infinity", b"-Infinity"):
            if token.startswith(word):
                before = bytes(joined[offsets[idx]:byte])
                key = before.rsplit(b'"', 2)[-2].decode() if before.count(b'"') >= 2 else "?"
                return (f"{self.topic} field {key} is not finite ({word.decode()}) in the "
                        f"message at log time {times[idx]} ns")
        return f"{self.topic} message at log time {times[idx]} ns is not valid JSON ({text})"
