"""ROS 2 messages (CDR, ``ros2msg`` or ``ros2idl`` schemas): a bulk decoder over a chunk,
and the well-kept decoders as the generic path and the check.

The schema's definitions are parsed by rosbags' type system. For a type whose wanted
fields can be reached through primitives, strings, fixed arrays, primitive or string
sequences and nested structs (std_msgs/msg/Float64, geometry_msgs/msg/WrenchStamped,
sensor_msgs/msg/JointState, sensor_msgs/msg/Imu and most sensor types), the layout is
compiled into a short program; a compiled loop runs it over every message of a chunk
(the strings and sequences before a field move it, message by message) and records where
each wanted value lies, and numpy gathers the values. Messages the program cannot take
(big-endian or XCDR2 encapsulation, a cut payload) and other types go through the generic
decoders: the mcap project's ROS 2 decoder factory for ``ros2msg`` and rosbags for
``ros2idl`` (which the former does not read).
"""

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
from mcap.records import Schema
from rosbags.interfaces import Nodetype

from .generic import decode_messages
from .mapping import LOG_TIME, FieldPath, TopicWant, parse_path
from .result import fail, refuse_non_finite
from .ros_schema import normalise_type, ros_types

__all__ = ["CdrDecoder"]

_SIZES = {"bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
          "int32": 4, "uint32": 4, "int64": 8, "uint64": 8, "float32": 4, "float64": 8}
_DTYPES = {"bool": "u1", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1",
           "int16": "<i2", "uint16": "<u2", "int32": "<i4", "uint32": "<u4", "int64": "<i8",
           "uint64": "<u8", "float32": "<f4", "float64": "<f8"}
_NUMBERS = frozenset(_SIZES)
_PRIM, _STRING, _SEQ_PRIM, _SEQ_STRING, _ARRAY_PRIM, _ARRAY_STRING = range(6)
_MAX_INLINE = 64  # fixed arrays of structs inlined up to this many elements


def _field_node(types: dict, typename: str, step: str):
    fields = dict(types[typename][1])
    return fields.get(step)


def resolve(types: dict, root: str, path: FieldPath) -> tuple[str, str]:
    """('base', primitive) or ('name', type) of the field at ``path``; KeyError naming the
    step that does not exist."""
    node: tuple = (Nodetype.NAME, root)
    for step in path:
        kind, desc = node
        if isinstance(step, int):
            if kind not in (Nodetype.ARRAY, Nodetype.SEQUENCE):
                raise KeyError(f"[{step}] (not an array)")
            if kind == Nodetype.ARRAY and step >= desc[1]:
                raise KeyError(f"[{step}] (the array has {desc[1]} elements)")
            node = desc[0]
            continue
        if kind != Nodetype.NAME or desc not in types:
            raise KeyError(step)
        node = _field_node(types, desc, step)
        if node is None:
            raise KeyError(step)
    kind, desc = node
    if kind == Nodetype.BASE:
        return "base", desc[0]
    if kind == Nodetype.NAME:
        return "name", desc
    return "array", ""


@dataclass(frozen=True)
class _Program:
    """A compiled layout: ops (kind, primitive size, fixed count) and captures (op,
    element, slot); each slot's numpy dtype."""

    kind: np.ndarray
    size: np.ndarray
    count: np.ndarray
    cap_start: np.ndarray
    cap_end: np.ndarray
    cap_elem: np.ndarray
    cap_slot: np.ndarray
    dtypes: tuple[str, ...]


class _Unsupported(Exception):
    pass


def _compile(types: dict, root: str, wanted: list[FieldPath]) -> _Program | None:
    """The layout program reaching every wanted path, or None if a field before one of
    them has no fixed rule (a sequence of structs, a wide string)."""
    slots = {p: k for k, p in enumerate(wanted)}
    dtypes: list[str] = [""] * len(wanted)
    ops: list[tuple[int, int, int, list[tuple[int, int]]]] = []
    pending = set(wanted)

    def take(path: FieldPath, base: str, elems: bool) -> list[tuple[int, int]]:
        caps = []
        for p in list(pending):
            if elems and len(p) == len(path) + 1 and p[:-1] == path and isinstance(p[-1], int):
                caps.append((p[-1], slots[p]))
            elif not elems and p == path:
                caps.append((0, slots[p]))
            else:
                continue
            dtypes[slots[p]] = _DTYPES[base]
            pending.discard(p)
        return caps

    def walk(typename: str, prefix: FieldPath) -> None:
        for fname, (kind, desc) in types[typename][1]:
            if not pending:
                return
            path = (*prefix, fname)
            if kind == Nodetype.BASE:
                base = desc[0]
                if base == "string":
                    ops.append((_STRING, 0, 0, []))
                elif base in _SIZES:
                    ops.append((_PRIM, _SIZES[base], 0, take(path, base, False)))
                else:
                    raise _Unsupported(base)
            elif kind == Nodetype.NAME:
                walk(desc, path)
            else:
                (sub_kind, sub_desc), n = desc
                fixed = kind == Nodetype.ARRAY
                if sub_kind == Nodetype.BASE and sub_desc[0] == "string":
                    ops.append((_ARRAY_STRING if fixed else _SEQ_STRING, 0, n, []))
                elif sub_kind == Nodetype.BASE and sub_desc[0] in _SIZES:
                    base = sub_desc[0]
                    ops.append((_ARRAY_PRIM if fixed else _SEQ_PRIM, _SIZES[base], n,
                                take(path, base, True)))
                elif sub_kind == Nodetype.NAME and fixed and n <= _MAX_INLINE:
                    for i in range(n):
                        walk(sub_desc, (*path, i))
                else:
                    raise _Unsupported(fname)

    try:
        walk(root, ())
    except _Unsupported:
        return None
    if pending:
        return None
    starts, ends, elems, slot_of = [], [], [], []
    for _, _, _, caps in ops:
        starts.append(len(elems))
        for elem, slot in caps:
            elems.append(elem)
            slot_of.append(slot)
        ends.append(len(elems))
    arr = functools.partial(np.array, dtype=np.int64)
    return _Program(arr([o[0] for o in ops]), arr([o[1] for o in ops]),
                    arr([o[2] for o in ops]), arr(starts), arr(ends), arr(elems),
                    arr(slot_of), tuple(dtypes))


@numba.njit(cache=True)
def _u32(buf, at):
    return (np.int64(buf[at]) | (np.int64(buf[at + 1]) << 8) | (np.int64(buf[at + 2]) << 16)
            | (np.int64(buf[at + 3]) << 24))


@numba.njit(cache=True)
def _run(buf, starts, lengths, kind, size, count, cap_start, cap_end, cap_elem, cap_slot,
         n_slots):
    """Where each captured value lies in buf (-1: element out of range), per message; and
    whether the message is little-endian CDR and long enough for the program."""
    n = starts.shape[0]
    where = np.full((n, n_slots), -1, np.int64)
    ok = np.ones(n, np.bool_)
    for m in range(n):
        base = starts[m] + 4  # CDR alignment counts from after the encapsulation header
        end = starts[m] + lengths[m]
        if lengths[m] < 4 or buf[starts[m]] != 0 or buf[starts[m] + 1] != 1:
            ok[m] = False
            continue
        pos = 0
        for k in range(kind.shape[0]):
            kd, sz = kind[k], size[k]
            if kd == _PRIM:
                pos = (pos + sz - 1) & -sz
                if base + pos + sz > end:
                    ok[m] = False
                    break
                for c in range(cap_start[k], cap_end[k]):
                    where[m, cap_slot[c]] = base + pos
                pos += sz
                continue
            if kd == _SEQ_PRIM or kd == _SEQ_STRING:
                pos = (pos + 3) & -4
                if base + pos + 4 > end:
                    ok[m] = False
                    break
                items = _u32(buf, base + pos)
                pos += 4
            else:
                items = count[k]
            if kd == _STRING:
                items = 1
            if kd == _PRIM or kd == _SEQ_PRIM or kd == _ARRAY_PRIM:
                if items > 0:
                    pos = (pos + sz - 1) & -sz
                if base + pos + items * sz > end:
                    ok[m] = False
                    break
                for c in range(cap_start[k], cap_end[k]):
                    if cap_elem[c] < items:
                        where[m, cap_slot[c]] = base + pos + cap_elem[c] * sz
                pos += items * sz
            else:  # strings: uint32 length (with the NUL), then the bytes
                for _ in range(items):
                    pos = (pos + 3) & -4
                    if base + pos + 4 > end:
                        ok[m] = False
                        break
                    pos += 4 + _u32(buf, base + pos)
                if not ok[m] or base + pos > end:
                    ok[m] = False
                    break
    return where, ok


class CdrDecoder:
    """One topic's CDR messages: the bulk program where it applies, else ``generic``."""

    def __init__(self, path: Path, topic: str, schema: Schema, want: TopicWant,
                 generic: Callable[[bytes], object] | None):
        self.topic, self.want, self.generic = topic, want, generic
        self.typename = normalise_type(schema.name)
        try:
            types = ros_types(schema.name, schema.encoding, schema.data.decode())
        except (ValueError, UnicodeDecodeError) as exc:
            raise fail(path, f"{topic} ({schema.name}): {exc}") from None
        if self.typename not in types:
            raise fail(path, f"{topic}: its schema does not define {schema.name}")
        self.paths = {text: parse_path(text) for text in want.fields}
        self.present = {}
        for text, p in self.paths.items():
            try:
                kind, base = resolve(types, self.typename, p)
            except KeyError as exc:
                if text in want.optional:
                    continue
                raise fail(path, f"{topic} ({schema.name}) has no field {text} ({exc.args[0]} "
                           "is not in its schema)") from None
            if kind != "base" or base not in _NUMBERS:
                raise fail(path, f"{topic} ({schema.name}) field {text} is "
                           f"{base or 'an array'}, not a number")
            self.present[text] = p
        self.stamp: FieldPath | None = None
        wanted = list(self.present.values())
        if want.time != LOG_TIME:
            self.stamp = parse_path(want.time)
            for part in ("sec", "nanosec"):
                try:
                    kind, base = resolve(types, self.typename, (*self.stamp, part))
                except KeyError:
                    raise fail(path, f"{topic} ({schema.name}) field {want.time} is not a "
                               "time stamp (sec, nanosec)") from None
                wanted.append((*self.stamp, part))
        self.program = _compile(types, self.typename, wanted)
        self.slots = {p: k for k, p in enumerate(wanted)}

    def decode(self, path: Path, buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray,
               times: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(times in ns, {field path: values}) of these messages."""
        if self.program is not None:
            p = self.program
            where, ok = _run(buf, starts, lengths, p.kind, p.size, p.count, p.cap_start,
                             p.cap_end, p.cap_elem, p.cap_slot, len(p.dtypes))
            if ok.all():
                return self._gather(path, buf, where, times)
        return decode_messages(path, self.topic, self.want, self.generic, buf, starts,
                               lengths, times, self.present, self.stamp)

    def _gather(self, path, buf, where, times):
        def column(p: FieldPath) -> np.ndarray:
            k = self.slots[p]
            dtype = np.dtype(self.program.dtypes[k])
            at = where[:, k]
            got = at >= 0
            raw = buf[np.where(got, at, 0)[:, None] + np.arange(dtype.itemsize)]
            return np.ascontiguousarray(raw).view(dtype)[:, 0], got

        out = {}
        for text in self.want.fields:
            if text not in self.present:
                out[text] = np.full(len(times), np.nan)
                continue
            values, got = column(self.present[text])
            values = values.astype(float)
            if not got.all():
                k = int(np.argmin(got))
                if text in self.want.required:
                    raise fail(path, f"{self.topic} field {text} is out of range in the "
                               f"message at log time {times[k]} ns")
                values[~got] = np.nan
            refuse_non_finite(path, self.topic, text, values, ~np.isfinite(values) & got, times)
            out[text] = values
        if self.stamp is not None:
            sec, _ = column((*self.stamp, "sec"))
            nanosec, _ = column((*self.stamp, "nanosec"))
            times = sec.astype(np.int64) * 1_000_000_000 + nanosec.astype(np.int64)
        return times, out
