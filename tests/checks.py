"""Checks that several test modules make of a lowg command's result (imported by name:
pytest puts this folder on the path of its test modules)."""

import subprocess

__all__ = ["one_line"]


def one_line(done: subprocess.CompletedProcess, code: int, start: str) -> None:
    """Exit ``code``, no traceback, stderr one line starting with ``start``."""
    assert done.returncode == code, done.stderr
    assert "Traceback" not in done.stderr
    assert len(done.stderr.splitlines()) == 1, done.stderr
    assert done.stderr.startswith(start), done.stderr
