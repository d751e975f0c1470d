"""Output paths checked before any computation: a folder or file that cannot be made there
is one line naming the path, not a traceback after the work."""

from pathlib import Path

from lowg.core.errors import UsageError

__all__ = ["out_file", "out_folder", "out_path"]


def _parents_are_folders(path: Path) -> None:
    for parent in reversed(path.parents):
        if parent.exists() and not parent.is_dir():
            raise UsageError(f"{path}: cannot be written, {parent} is a file, not a folder")


def out_path(path: str | Path) -> Path:
    """``path`` as a file or folder to write: its parents are folders (or can be made)."""
    path = Path(path)
    _parents_are_folders(path)
    return path


def out_folder(path: str | Path) -> Path:
    """``path`` as a folder to write into: an existing folder, or one that can be made."""
    path = Path(path)
    _parents_are_folders(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{path}: is a file, not a folder")
    return path


def out_file(path: str | Path) -> Path:
    """``path`` as a file to write (replaced if it exists): not a folder, in a folder."""
    path = Path(path)
    _parents_are_folders(path)
    if path.is_dir():
        raise UsageError(f"{path}: is a folder, not a file to write")
    return path
