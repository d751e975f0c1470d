"""Strict JSON: what lowg writes is standard JSON (no NaN or Infinity), what it reads must be.

Python's ``json`` writes ``NaN`` and reads it back by default; other readers (a browser, a
controller's parser) reject it, so one NaN in a run folder can break every later reader.
Writers here refuse non-finite numbers; the reader refuses them with a one-line error
naming the file.
"""

import json
import math
import sys
from pathlib import Path
from typing import Any

from .atomic import atomic_write
from .errors import DocumentError

__all__ = ["dumps", "is_number", "read_json", "write_json"]


def is_number(x: Any) -> bool:
    """Whether a value read from JSON is a finite number a double holds (true and false are
    not; nor is an integer beyond the doubles, which JSON's integers may be: 10**400)."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return False
    return math.isfinite(x) if isinstance(x, float) else abs(x) <= sys.float_info.max


def dumps(doc: Any) -> str:
    """``doc`` as indented, strict JSON text (ValueError on NaN or infinity)."""
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def write_json(path: str | Path, doc: Any) -> Path:
    """Write ``doc`` as strict JSON to ``path`` atomically; nothing is written if it fails."""
    text = dumps(doc)  # before the file is opened: a bad document leaves nothing behind
    with atomic_write(path) as fh:
        fh.write(text.encode())
    return Path(path)


def _reject(constant: str) -> float:
    raise ValueError(f"{constant} is not a JSON number")


def read_json(path: str | Path) -> Any:
    """The strict JSON document in ``path``; a DocumentError naming the file if it is not one."""
    path = Path(path)
    try:
        return json.loads(path.read_bytes(), parse_constant=_reject)
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise DocumentError(f"{path}: cannot be read as JSON ({exc})") from None
