"""The controller export: gains.h, the C99 reference controller and golden vectors.

:func:`write_firmware` makes a self-contained folder from one gain table (gains.json,
lowg-gains/2) for the controller team: the table's header (:func:`gains_header`), the
reference controller and its test program (package data, ``c/``), the golden vectors
(:func:`golden_vectors`) and a Makefile whose ``make test`` builds the controller in double
and in float and replays the vectors through both (docs/controller.md).
"""

import os
import shutil
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

from lowg.core.errors import UsageError
from lowg.core.jsonio import dumps
from lowg.rig import RigConfig, ScenarioConfig, SensorModel, SimSettings

from .golden import GoldenVector, golden_vectors, write_vector
from .header import gains_header

__all__ = ["SOURCES", "FirmwareFolder", "GoldenVector", "gains_header", "golden_vectors",
           "write_firmware"]

SOURCES = ("lowg_controller.h", "lowg_controller.c", "lowg_observer.h", "lowg_observer.c",
           "test_vectors.c", "Makefile", "README.md")


@dataclass(frozen=True)
class FirmwareFolder:
    """What :func:`write_firmware` wrote: the folder, its vectors and their samples."""

    path: Path
    vectors: tuple[str, ...]
    samples: int


def write_firmware(doc: dict, out: Path, *, rig: RigConfig, scenarios: ScenarioConfig,
                   simulator: SimSettings, sensors: SensorModel | None,
                   seed: int) -> FirmwareFolder:
    """Write the firmware folder of the lowg-gains/2 table ``doc`` to ``out`` (replacing a
    firmware folder there, never another folder): gains.json, gains.h, the C sources, the
    Makefile and vectors/<name>.csv, all or nothing. ``rig``, ``scenarios``,
    ``simulator``, ``sensors`` and ``seed`` make the plant side of the golden runs; the
    controller comes from ``doc`` alone."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (
            (out / "gains.h").is_file() and (out / "lowg_controller.c").is_file()))):
        raise UsageError(f"{out}: exists and is not a lowg firmware folder; not replaced")
    vectors = golden_vectors(doc, rig, scenarios, simulator, sensors, seed)
    tmp = out.parent / f".{out.name}.{os.getpid()}.tmp"
    old = out.parent / f".{out.name}.{os.getpid()}.old"
    for d in (tmp, old):
        shutil.rmtree(d, ignore_errors=True)
    try:
        (tmp / "vectors").mkdir(parents=True)
        (tmp / "gains.json").write_text(dumps(doc))
        (tmp / "gains.h").write_text(gains_header(doc))
        for name in SOURCES:
            (tmp / name).write_bytes((files(__package__) / "c" / name).read_bytes())
        source = (f"lowg golden vector of the table {doc['content_sha256']} ({doc['format']}), "
                  f"rig {doc['rig_id']}, run {doc['run_id'] or 'none (a lowg tune candidate)'}")
        for i, v in enumerate(vectors):
            write_vector(tmp / "vectors" / f"{v.name}.csv", v,
                         [source, f"{v.name}: seed {seed + i}"])
        if out.exists():
            out.rename(old)
        tmp.rename(out)
    except BaseException:
        if old.exists() and not out.exists():  # put the folder that was there back
            old.rename(out)
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
    return FirmwareFolder(out, tuple(v.name for v in vectors),
                          sum(len(v.traces["reference_n"]) for v in vectors))
