"""The error hierarchy of lowg (one root, subclasses that also refine a builtin) and its
exit statuses, the one list of them."""

import enum
import errno
from collections.abc import Iterable

__all__ = ["CANNOT_WRITE", "REFUSED", "SEVERITY", "ConfigError", "DocumentError", "ExitStatus",
           "LowgError", "RefusedWrite", "SimulationError", "UsageError", "WriteError",
           "cannot_write", "shown", "worst", "write_error"]


class ExitStatus(enum.IntEnum):
    """Every status a lowg command ends with (docs/nightly.md, "Exit statuses", is tested
    against this list)."""

    DONE = 0  # for a nightly: validated, passed the review gates, deployed
    VALIDATION_FAILED = 1
    BAD_INPUT = 2  # a LowgError: the line names the file, key or argument
    INTERNAL = 3  # a killed worker, a task past its limit, a bug
    NEEDS_REVIEW = 4  # passed validation, stopped by a review gate
    CANNOT_WRITE = 74  # EX_IOERR of sysexits.h: the file system refused a write
    BUSY = 75  # EX_TEMPFAIL of sysexits.h: another nightly holds the runs folder
    INTERRUPTED = 130  # SIGINT, as a shell reports it (128 + 2)
    PIPE = 141  # stdout closed by its reader, as a shell reports SIGPIPE (128 + 13)


# A night of several rigs ends with the worst of their statuses, the worst first: someone
# must look at lowg, free the disk, fix a file; a table not deployed; a rig that was busy
# (it runs next time); deployed. (A closed pipe is one command's, never a rig's.)
SEVERITY = (ExitStatus.INTERRUPTED, ExitStatus.INTERNAL, ExitStatus.CANNOT_WRITE,
            ExitStatus.BAD_INPUT, ExitStatus.VALIDATION_FAILED, ExitStatus.NEEDS_REVIEW,
            ExitStatus.BUSY, ExitStatus.DONE)


def worst(codes: Iterable[int]) -> int:
    """The worst of some exit statuses (:data:`SEVERITY`; one lowg does not give: worst)."""
    return min(codes, key=lambda c: SEVERITY.index(c) if c in SEVERITY else -1, default=0)


class LowgError(Exception):
    """Root of every error lowg raises on purpose; the CLI prints it on one line."""

    exit_code = ExitStatus.BAD_INPUT


class ConfigError(LowgError, ValueError):
    """A configuration value is missing, of the wrong type or outside its legal range."""


class SimulationError(LowgError, ValueError):
    """A simulation was asked for with inputs that do not fit together, or a controller
    that must not diverge did."""


class DocumentError(LowgError, ValueError):
    """A document lowg reads (identified.json, gains.json, validation.json, run.json, the
    history, the traces) is not valid JSON, not of its format, or damaged: the line names
    the file and the key."""


class UsageError(LowgError):
    """A command's arguments do not fit together, or name a place lowg will not write (a
    file where a folder goes, a folder that is not lowg's)."""


class WriteError(LowgError):
    """A file or folder lowg must write could not be written: a full disk or quota, a
    read-only file system, no permission. Exit status 74 (EX_IOERR of sysexits.h): the
    input is not at fault, the place it goes is (docs/nightly.md, exit statuses)."""

    exit_code = ExitStatus.CANNOT_WRITE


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
