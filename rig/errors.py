"""The error hierarchy of lowg: one root, subclasses that also refine a builtin."""

import errno

__all__ = ["CANNOT_WRITE", "REFUSED", "ConfigError", "LowgError", "RefusedWrite",
           "SimulationError", "WriteError", "cannot_write", "shown", "write_error"]


class LowgError(Exception):
    """Root of every error lowg raises on purpose; the CLI prints it on one line."""

    exit_code = 2


class ConfigError(LowgError, ValueError):
    """A configuration value is missing, of the wrong type or outside its legal range."""


class SimulationError(LowgError, ValueError):
    """A simulation was asked for with inputs that do not fit together."""


class WriteError(LowgError):
    """A file or folder lowg must write could not be written: a full disk or quota, a
    read-only file system, no permission. Exit status 74 (EX_IOERR of sysexits.h): the
    input is not at fault, the place it goes is (docs/nightly.md, exit statuses)."""

    exit_code = 74


# The errno values that only a write gets: the place is at fault, not the data (full, over
# quota or the size limit, read-only). No permission is one too where lowg knows it was
# writing (RefusedWrite), not where it may have been reading.
CANNOT_WRITE = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG})
REFUSED = CANNOT_WRITE | {errno.EACCES, errno.EPERM}


class RefusedWrite(OSError):
    """A write of lowg's (an atomic write, the lock, a table's copy) that the file system
    refused (:data:`REFUSED`), named for the file lowg was writing."""


def cannot_write(exc: BaseException) -> bool:
    """Whether ``exc`` is a write the file system refused."""
    return isinstance(exc, RefusedWrite) or (isinstance(exc, OSError)
                                             and exc.errno in CANNOT_WRITE)


def write_error(exc: OSError, done: str = "") -> WriteError:
    """The one line of a refused write: the path, the cause, and ``done``, what the
    command had changed before it (the deployed table, say)."""
    where = exc.filename if exc.filename is not None else "a file"
    return WriteError(f"{where}: cannot write ({exc.strerror})" + (f"; {done}" if done else ""))


def shown(value: object, limit: int = 60) -> str:
    """``value`` as a message quotes it: its repr (newlines and control characters escaped,
    so the message stays one line), cut to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 3]}..."
