"""The result of identification: every value with its 95 % interval and where it came from."""

import json
from dataclasses import dataclass, field
from pathlib import Path

from rig import LowgError, RigConfig
from rig.atomic import atomic_write

__all__ = ["FORMAT", "Estimate", "IdentifiedRig", "model_parameters", "read_identified",
           "rig_with"]

FORMAT = "lowg-identified/1"


@dataclass(frozen=True)
class Estimate:
    """One identified parameter; ``identified`` False: the configured value, kept."""

    value: float
    ci95: tuple[float, float] | None
    unit: str
    identified: bool
    sources: tuple[str, ...] = ()
    note: str = ""

    def as_dict(self) -> dict:
        d = {"value": self.value, "ci95": list(self.ci95) if self.ci95 else None,
             "unit": self.unit, "identified": self.identified, "sources": list(self.sources)}
        if self.note:
            d["note"] = self.note
        return d

    def covers(self, truth: float) -> bool:
        """Whether the interval holds ``truth``."""
        return self.ci95 is not None and self.ci95[0] <= truth <= self.ci95[1]


@dataclass(frozen=True)
class IdentifiedRig:
    """What the recordings say about the rig (format lowg-identified/1)."""

    parameters: dict[str, Estimate]
    ripple_harmonics: tuple[dict, ...] = ()
    buffer_load_mass_kg: float | None = None
    diagnostics: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"format": FORMAT,
                "parameters": {k: v.as_dict() for k, v in self.parameters.items()},
                "ripple_harmonics": list(self.ripple_harmonics),
                "buffer": {"load_mass_kg": self.buffer_load_mass_kg},
                "diagnostics": self.diagnostics}

    def write(self, path: Path) -> Path:
        """Write identified.json atomically."""
        with atomic_write(path) as fh:
            fh.write(json.dumps(self.as_dict(), indent=2).encode())
        return path


def read_identified(path: Path) -> dict:
    """A lowg-identified/1 document; a LowgError naming the file if it is not one."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LowgError(f"{path}: cannot be read as JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT \
            or not isinstance(doc.get("parameters"), dict):
        raise LowgError(f"{path}: not a {FORMAT} file")
    return doc


def model_parameters(doc: dict) -> dict[str, dict]:
    """The entries of a lowg-identified/1 document that were identified and are parameters
    of the rig model. The ripple's std is a measurement, not a parameter, and stays out."""
    return {k: v for k, v in doc["parameters"].items()
            if v.get("identified") and k != "ripple.std_nm"}


def rig_with(rig: RigConfig, doc: dict, values: dict[str, float] | None = None) -> RigConfig:
    """The rig with a lowg-identified/1 document's model parameters put in (or ``values``
    for them: a draw within the intervals)."""
    identified = {k: v["value"] for k, v in model_parameters(doc).items()}
    return rig.with_identified(identified | (values or {}),
                               tuple(doc.get("ripple_harmonics", ())),
                               doc.get("buffer", {}).get("load_mass_kg"))
