"""Atomic file writes: a temporary file beside the target, renamed over it when complete."""

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from .errors import REFUSED, RefusedWrite

__all__ = ["atomic_write", "writing"]


@contextlib.contextmanager
def writing(path: Path) -> Iterator[None]:
    """A write the file system refuses (:data:`REFUSED`) in the block raised as a
    RefusedWrite naming ``path``: a write's own error names no file, mkstemp's the
    temporary one."""
    try:
        yield
    except OSError as exc:
        if exc.errno not in REFUSED or isinstance(exc, RefusedWrite):
            raise
        raise RefusedWrite(exc.errno, exc.strerror, str(path)) from None


@contextlib.contextmanager
def atomic_write(path: str | Path) -> Iterator[BinaryIO]:
    """Open a temporary file for writing; on success it replaces ``path`` in one rename.

    On any error the temporary file is removed and ``path`` is left as it was; a write the
    file system refuses (full, read-only) is an OSError naming ``path``, not the temporary
    file. The file gets the usual permissions (0666 less the umask), not mkstemp's 0600.
    """
    path = Path(path)
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with writing(path), os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
