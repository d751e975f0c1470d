"""rosbag2 folders (metadata.yaml beside one or more .mcap parts) and finding recordings.

A bag is read as its parts in the order metadata.yaml lists them (a split bag's
``relative_file_paths``), each part a complete MCAP file. A missing metadata.yaml, a listed
part that is missing, a .mcap file the metadata does not list, another storage (sqlite3)
or whole-file compression, and a part whose message count differs from the metadata's are
errors naming the bag and the part.
"""

import hashlib
from pathlib import Path, PurePosixPath

import yaml

from lowg.core.errors import shown

from .result import fail

__all__ = ["content_sha256", "find_recordings", "is_bag", "parts_of"]

_INFO = "rosbag2_bagfile_information"
# metadata.yaml's limits: a bag of thousands of parts writes tens of kB, nested a few levels.
MAX_METADATA_BYTES = 1 << 20
MAX_METADATA_DEPTH = 32


class _MetadataLoader(yaml.SafeLoader):
    """PyYAML's safe loader within limits: no aliases (rosbag2 writes none, and nine levels
    of them expand to gigabytes) and nesting at most :data:`MAX_METADATA_DEPTH` deep (20 000
    levels was a RecursionError)."""

    depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            raise yaml.YAMLError("an alias (*name): rosbag2 writes none, and aliases may "
                                 "expand without bound")
        self.depth += 1
        try:
            if self.depth > MAX_METADATA_DEPTH:
                raise yaml.YAMLError(f"nested deeper than {MAX_METADATA_DEPTH} levels")
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def is_bag(path: Path) -> bool:
    """A folder is read as a rosbag2 bag."""
    return path.is_dir()


def _mcap_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() == ".mcap")


def bag_info(folder: Path) -> dict:
    """The bag's metadata.yaml, checked: storage mcap, no file compression."""
    meta = folder / "metadata.yaml"
    if not meta.is_file():
        found = len(_mcap_files(folder))
        raise fail(folder, f"no metadata.yaml, so not a complete rosbag2 bag ({found} .mcap "
                   "files in it; a recording that stopped before closing leaves none: "
                   "'ros2 bag reindex' writes it, or read a part as a file)")
    try:
        size = meta.stat().st_size
        if size > MAX_METADATA_BYTES:
            raise fail(meta, f"is {size} bytes, more than a rosbag2 metadata.yaml holds (at "
                       f"most {MAX_METADATA_BYTES} read)")
        doc = yaml.load(meta.read_text(), Loader=_MetadataLoader)  # safe, within limits
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise fail(meta, f"cannot be read as YAML ({str(exc).splitlines()[0]})") from None
    info = doc.get(_INFO) if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise fail(meta, f"has no {_INFO} (not a rosbag2 metadata file)")
    storage = info.get("storage_identifier")
    if storage != "mcap":
        raise fail(meta, f"storage_identifier {storage!r}: only mcap bags are read (convert "
                   "with 'ros2 bag convert')")
    if info.get("compression_mode") not in (None, "", "none"):
        raise fail(meta, f"compression_mode {info['compression_mode']!r}: decompress the bag "
                   "first ('ros2 bag decompress'); MCAP's own chunk compression is read")
    files = info.get("relative_file_paths")
    if not isinstance(files, list) or not files or not all(isinstance(f, str) for f in files):
        raise fail(meta, "relative_file_paths is not a list of file names")
    for name in files:  # a part lies inside its bag: no absolute path, no way up
        parts = PurePosixPath(name).parts
        if (not parts or PurePosixPath(name).is_absolute() or ".." in parts or "\\" in name
                or "\0" in name or any(len(p.encode()) > 255 for p in parts)):
            raise fail(meta, f"relative_file_paths entry {shown(name)} is not the name of a "
                       "file inside the bag")
    return info


def parts_of(source: Path) -> list[Path]:
    """The MCAP files a source is read from: itself, or a bag's parts in order."""
    if not is_bag(source):
        return [source]
    info = bag_info(source)
    parts = [source / name for name in info["relative_file_paths"]]
    for k, part in enumerate(parts):
        if not part.is_file():
            raise fail(source, f"part {k + 1} of {len(parts)}, {part.name}, listed in "
                       "metadata.yaml, is missing")
    listed = {p.resolve() for p in parts}
    extra = [p.name for p in _mcap_files(source) if p.resolve() not in listed]
    if extra:
        raise fail(source, f"holds {extra[0]}, which metadata.yaml does not list")
    return parts


def part_message_counts(source: Path) -> dict[str, int]:
    """metadata.yaml's message count per part (where it gives one)."""
    out = {}
    for entry in bag_info(source).get("files") or []:
        if isinstance(entry, dict) and isinstance(entry.get("message_count"), int):
            out[str(entry.get("path"))] = entry["message_count"]
    return out


def find_recordings(folder: Path) -> tuple[list[Path], list[Path]]:
    """(recordings, other entries) of a day's folder: .mcap files (any case) and bag
    folders (any folder: one without metadata.yaml is named when it is read)."""
    recordings, others = [], []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith("."):
            continue
        if (entry.is_file() and entry.suffix.lower() == ".mcap") or entry.is_dir():
            recordings.append(entry)
        else:
            others.append(entry)
    return recordings, others


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def content_sha256(source: Path) -> str:
    """sha256 of a recording: a file's bytes; a bag's metadata.yaml and parts, in order
    (each as its name and its own sha256)."""
    source = Path(source)
    if not is_bag(source):
        return _file_sha256(source)
    h = hashlib.sha256()
    for f in [source / "metadata.yaml", *parts_of(source)]:
        h.update(f"{f.name}\0{_file_sha256(f)}\n".encode())
    return h.hexdigest()
