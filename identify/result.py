"""The result of identification: every value with its 95 % interval and where it came from."""

import math
from dataclasses import dataclass, field
from pathlib import Path

from rig import LowgError, RigConfig
from rig.jsonio import read_json, write_json

__all__ = ["FORMAT", "Estimate", "IdentifiedRig", "model_parameters", "read_identified",
           "relative_half_widths", "rig_with"]

FORMAT = "lowg-identified/1"


@dataclass(frozen=True)
class Estimate:
    """One identified parameter. ``identified`` False: not identified, ``note`` says why;
    ``value`` is then the configured value kept, or None where the configuration has no
    single value for it (the buffer's, derived per load)."""

    value: float | None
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
        """Write identified.json atomically (strict JSON)."""
        return write_json(path, self.as_dict())


def _number(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _parameter_problem(entry) -> str | None:
    """What is wrong with one entry of ``parameters``, or None."""
    if not isinstance(entry, dict):
        return "is not an object"
    if not isinstance(entry.get("identified"), bool):
        return "has no true/false 'identified'"
    value, ci = entry.get("value"), entry.get("ci95")
    if not (value is None or _number(value)):
        return f"value {value!r} is not a number or null"
    if entry["identified"] and value is None:
        return "is identified but has no value"
    if ci is not None and not (isinstance(ci, list) and len(ci) == 2 and all(map(_number, ci))
                               and ci[0] <= ci[1]):
        return f"ci95 {ci!r} is not [low, high]"
    if not isinstance(entry.get("unit", ""), str):
        return "unit is not a string"
    return None


def check_identified(doc, path: Path) -> dict:
    """``doc`` if it is a valid lowg-identified/1 document; a LowgError naming the file and
    the key otherwise."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT \
            or not isinstance(doc.get("parameters"), dict):
        raise LowgError(f"{path}: not a {FORMAT} file")
    for name, entry in doc["parameters"].items():
        problem = _parameter_problem(entry)
        if problem:
            raise LowgError(f"{path}: parameters.{name} {problem}")
    harmonics = doc.get("ripple_harmonics", [])
    if not isinstance(harmonics, list):
        raise LowgError(f"{path}: ripple_harmonics is not a list")
    for k, h in enumerate(harmonics):
        if not (isinstance(h, dict) and isinstance(h.get("order"), int) and h["order"] >= 1
                and _number(h.get("amplitude_nm")) and _number(h.get("phase_rad"))):
            raise LowgError(f"{path}: ripple_harmonics[{k}] is not {{order, amplitude_nm, "
                            "phase_rad}")
    buffer = doc.get("buffer", {})
    mass = buffer.get("load_mass_kg") if isinstance(buffer, dict) else "?"
    if not (mass is None or _number(mass)):
        raise LowgError(f"{path}: buffer.load_mass_kg {mass!r} is not a number or null")
    return doc


def read_identified(path: Path) -> dict:
    """A lowg-identified/1 document, checked; a LowgError naming the file and key if it is
    not one."""
    path = Path(path)
    return check_identified(read_json(path), path)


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


def relative_half_widths(doc: dict | None) -> dict[str, float]:
    """The widest identified 95 % interval, as a fraction of its value, of the friction terms
    and of the buffer damping (``rig.stress`` widens its spreads to them)."""
    out = {"friction": 0.0, "damping": 0.0}
    if doc is None:
        return out
    for name, entry in model_parameters(doc).items():
        group = ("friction" if name.startswith("friction.")
                 else "damping" if name == "buffer.damping_n_s_per_rad" else None)
        if group and entry.get("ci95") and entry["value"]:
            lo, hi = entry["ci95"]
            out[group] = max(out[group], (hi - lo) / 2 / abs(entry["value"]))
    return out
