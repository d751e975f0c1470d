"""Range-checked dataclass fields and a builder from TOML tables.

A field declared with :func:`param` carries its unit and legal range; :func:`validate`
checks an instance, and :func:`build` makes a (nested) dataclass from a mapping,
rejecting unknown and missing keys with a one-line message naming the key.
"""

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any

from .errors import ConfigError

__all__ = ["build", "param", "validate"]


def param(default: Any = dataclasses.MISSING, *, lo: float = -math.inf, hi: float = math.inf,
          unit: str = "", lo_open: bool = False) -> Any:
    """A dataclass field with a legal range ``lo..hi`` (``lo`` excluded when ``lo_open``)."""
    meta = {"lo": lo, "hi": hi, "unit": unit, "lo_open": lo_open}
    return dataclasses.field(default=default, metadata=meta)


def _in_range(value: float, meta: Mapping[str, Any]) -> bool:
    if not math.isfinite(value) and not (value == math.inf and meta["hi"] == math.inf):
        return False
    if meta["lo_open"]:
        return meta["lo"] < value <= meta["hi"]
    return meta["lo"] <= value <= meta["hi"]


def validate(obj: Any, section: str) -> None:
    """Raise :class:`ConfigError` for the first field of ``obj`` outside its range."""
    for f in dataclasses.fields(obj):
        if "lo" not in f.metadata:
            continue
        value = getattr(obj, f.name)
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if v is None:  # an optional value left out
                continue
            if not _in_range(float(v), f.metadata):
                m = f.metadata
                lo = f"({m['lo']:g}" if m["lo_open"] else f"{m['lo']:g}"
                raise ConfigError(
                    f"[{section}] {f.name} = {v!r} is outside {lo}..{m['hi']:g} "
                    f"{m['unit']}".rstrip()
                )


def _convert(value: Any, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if isinstance(value, hint):  # built already, from its own table
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"[{key}] must be a table, got {value!r}")
        return build(hint, value, key)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key} must be an array, got {value!r}")
        item = args[0]
        return tuple(_convert(v, item, f"{key}[{i}]") for i, v in enumerate(value))
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return None if value is None else _convert(value, args[0], key)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key} = {value!r} is not a number")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} = {value!r} is not an integer")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {value!r} is not true or false")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} = {value!r} is not a string")
        return value
    raise TypeError(f"no conversion for {hint!r}")  # a programming error, not a user one


def build(cls: type, table: Mapping[str, Any], section: str) -> Any:
    """Build dataclass ``cls`` from ``table``; unknown or missing keys are errors."""
    hints = typing.get_type_hints(cls)
    names = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise ConfigError(f"[{section}] unknown key {unknown[0]!r}")
    kwargs = {}
    for name, f in names.items():
        key = f"{section}.{name}"
        if name in table:
            kwargs[name] = _convert(table[name], hints[name], key)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"[{section}] missing key {name!r}")
    return cls(**kwargs)
