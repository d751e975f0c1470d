"""The result of identification: every value with its 95 % interval and where it came from.

identified.json (lowg-identified/2) holds ``parameters`` (pooled, or at the reference
load: the heaviest of the day), ``loads`` (each load of the day with the same parameter
names, from the load models), ``load_models`` (the parameters fitted over several loads:
kind, knots, values and intervals, the per-load estimates and tests), the ripple's
harmonics, the buffer's load and diagnostics. Readers take lowg-identified/1 as well (one
load: no ``loads``, no ``load_models``).
"""

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from lowg.core.errors import DocumentError, shown
from lowg.core.jsonio import is_number, read_json, write_json
from lowg.rig import RigConfig
from lowg.rig.parameters import LOAD_CURVE_NAMES, PARAMETER, PARAMETERS
from lowg.rig.params import LoadCurve

__all__ = ["FORMAT", "FORMATS_READ", "KINDS", "Estimate", "IdentifiedRig", "check_identified",
           "describe_plant", "model_parameters", "read_identified", "relative_half_widths",
           "rig_with", "values_of"]

MAX_ORDER = 1000  # the highest harmonic order of the drum angle identified or read

FORMAT = "lowg-identified/2"
FORMATS_READ = ("lowg-identified/1", FORMAT)
KINDS = ("pooled", "linear", "per_load")  # load models (identify.loads)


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

    @classmethod
    def from_dict(cls, d: dict) -> "Estimate":
        """An entry of identified.json's ``parameters`` (checked: :func:`check_identified`)."""
        return cls(d["value"], tuple(d["ci95"]) if d.get("ci95") else None, d.get("unit", ""),
                   d["identified"], tuple(d.get("sources", ())), d.get("note", ""))

    def covers(self, truth: float) -> bool:
        """Whether the interval holds ``truth``."""
        return self.ci95 is not None and self.ci95[0] <= truth <= self.ci95[1]

    def implausible(self, *, zero_allowed: bool = False) -> str | None:
        """Why no physical rig has this value, or None: a friction, ripple or buffer
        constant is positive, its 95 % interval (if it has one) stays above zero and is no
        wider than it; a quantity that may be zero (``zero_allowed``: the loop's delay) is
        not negative, nor is its interval."""
        if not self.identified or self.value is None:
            return None
        if zero_allowed:
            low = min(self.value, self.ci95[0] if self.ci95 else self.value)
            return None if low >= 0 else f"it came out {self.value:.4g} {self.unit}, below zero"
        if self.ci95 is None:
            return None if self.value > 0 else f"it came out {self.value:.4g} {self.unit}"
        (lo, hi), v = self.ci95, self.value
        if v <= 0 or lo <= 0:
            return f"it came out {v:.4g} {self.unit}, 95 % [{lo:.4g}, {hi:.4g}], not above zero"
        if hi - lo > v:
            return (f"its 95 % interval [{lo:.4g}, {hi:.4g}] {self.unit} is wider than its "
                    f"value {v:.4g}")
        return None

    def checked(self, configured: float | None, kept: str) -> "Estimate":
        """This estimate if it is plausible; else not identified, ``configured`` kept (the
        note says why, and what ``kept``)."""
        why = self.implausible()
        if why is None:
            return self
        return Estimate(configured, None, self.unit, False, self.sources,
                        f"not identified ({why}); {kept}")


@dataclass(frozen=True)
class IdentifiedRig:
    """What the recordings say about the rig (format lowg-identified/2): the parameters at
    the reference load, each load's, and the load models (``LoadModel.as_dict``)."""

    parameters: dict[str, Estimate]
    ripple_harmonics: tuple[dict, ...] = ()
    buffer_load_mass_kg: float | None = None
    diagnostics: dict = field(default_factory=dict)
    reference_load_mass_kg: float | None = None
    loads: tuple[tuple[float, dict[str, Estimate]], ...] = ()
    load_models: dict[str, dict] = field(default_factory=dict)
    model_check: dict | None = None  # identify.model_check: the model on the recordings

    def as_dict(self) -> dict:
        return {"format": FORMAT, "reference_load_mass_kg": self.reference_load_mass_kg,
                **({"model_check": self.model_check} if self.model_check else {}),
                "parameters": {k: v.as_dict() for k, v in self.parameters.items()},
                "loads": [{"load_mass_kg": m, "parameters": {k: v.as_dict()
                                                             for k, v in p.items()}}
                          for m, p in self.loads],
                "load_models": self.load_models,
                "ripple_harmonics": list(self.ripple_harmonics),
                "buffer": {"load_mass_kg": self.buffer_load_mass_kg},
                "diagnostics": self.diagnostics}

    @classmethod
    def from_dict(cls, doc: dict) -> "IdentifiedRig":
        """The typed document of a lowg-identified/1 or /2 dict (checked:
        :func:`check_identified`; a /1 document has no loads and no load models)."""
        def estimates(parameters: dict) -> dict[str, Estimate]:
            return {k: Estimate.from_dict(v) for k, v in parameters.items()}
        return cls(estimates(doc["parameters"]), tuple(doc.get("ripple_harmonics", ())),
                   (doc.get("buffer") or {}).get("load_mass_kg"), doc.get("diagnostics", {}),
                   doc.get("reference_load_mass_kg"),
                   tuple((x["load_mass_kg"], estimates(x["parameters"]))
                         for x in doc.get("loads", [])),
                   doc.get("load_models", {}), doc.get("model_check"))

    def write(self, path: Path) -> Path:
        """Write identified.json atomically (strict JSON)."""
        return write_json(path, self.as_dict())

    def at_load(self, mass_kg: float) -> dict[str, Estimate]:
        """The estimates at a load of the day (its entry of ``loads``), else the document's
        parameters (a load not seen, or a /1 document)."""
        return next((p for m, p in self.loads if m == mass_kg), self.parameters)


def values_of(estimates: Mapping[str, Estimate]) -> dict[str, float]:
    """The values of the estimates that were identified, by parameter name."""
    return {k: e.value for k, e in estimates.items() if e.identified}


def _parameter_problem(entry) -> str | None:
    """What is wrong with one entry of ``parameters``, or None."""
    if not isinstance(entry, dict):
        return "is not an object"
    if not isinstance(entry.get("identified"), bool):
        return "has no true/false 'identified'"
    value, ci = entry.get("value"), entry.get("ci95")
    if not (value is None or is_number(value)):
        return f"value {shown(value)} is not a number or null"
    if entry["identified"] and value is None:
        return "is identified but has no value"
    if ci is not None and not (isinstance(ci, list) and len(ci) == 2 and all(map(is_number, ci))
                               and ci[0] <= ci[1]):
        return f"ci95 {shown(ci)} is not [low, high]"
    if not isinstance(entry.get("unit", ""), str):
        return "unit is not a string"
    return None


def _numbers(x, n: int | None = None) -> bool:
    return isinstance(x, list) and (n is None or len(x) == n) and all(map(is_number, x))


def _load_model_problem(name: str, m) -> str | None:
    """What is wrong with one entry of ``load_models``, or None."""
    if name not in LOAD_CURVE_NAMES:
        return "is not a parameter that can depend on the load"
    if not isinstance(m, dict) or m.get("kind") not in KINDS:
        return f"kind is not one of {', '.join(KINDS)}"
    knots, values, ci = m.get("knots_kg"), m.get("values"), m.get("ci95")
    if not (_numbers(knots) and knots and all(k > 0 for k in knots)
            and all(a < b for a, b in itertools.pairwise(knots))):
        return f"knots_kg {shown(knots)} is not increasing loads, kg"
    if not (_numbers(values, len(knots)) and all(v > 0 for v in values)):
        return f"values {shown(values)} are not one positive number per knot"
    if not (ci is None or (isinstance(ci, list) and len(ci) == len(knots)
            and all(_numbers(c, 2) and 0 < c[0] <= v <= c[1]
                    for c, v in zip(ci, values, strict=True)))):
        return f"ci95 {shown(ci)} is not null or one positive [low, high] around each value"
    slope = m.get("outside_slope_per_kg", 0.0)
    if not (is_number(slope) and slope >= 0):
        return f"outside_slope_per_kg {shown(slope)} is not a number >= 0"
    return None


def _check_parameters(parameters: dict, where: str) -> None:
    """Each entry of a ``parameters`` object valid, or a DocumentError at ``where.<name>``."""
    for name, entry in parameters.items():
        problem = _parameter_problem(entry)
        if problem:
            raise DocumentError(f"{where}.{name} {problem}")


def check_identified(doc, path: Path) -> dict:
    """``doc`` if it is a valid lowg-identified/1 or /2 document; a DocumentError naming the file
    and the key otherwise."""
    if not isinstance(doc, dict) or doc.get("format") not in FORMATS_READ \
            or not isinstance(doc.get("parameters"), dict):
        raise DocumentError(f"{path}: not a {' or '.join(FORMATS_READ)} file")
    _check_parameters(doc["parameters"], f"{path}: parameters")
    loads = doc.get("loads", [])
    if not isinstance(loads, list):
        raise DocumentError(f"{path}: loads is not a list")
    for k, load in enumerate(loads):
        if not (isinstance(load, dict) and is_number(load.get("load_mass_kg"))
                and load["load_mass_kg"] > 0 and isinstance(load.get("parameters"), dict)):
            raise DocumentError(f"{path}: loads[{k}] is not {{load_mass_kg, parameters}}")
        _check_parameters(load["parameters"], f"{path}: loads[{k}].parameters")
    models = doc.get("load_models", {})
    if not isinstance(models, dict):
        raise DocumentError(f"{path}: load_models is not an object")
    for name, model in models.items():
        problem = _load_model_problem(name, model)
        if problem:
            raise DocumentError(f"{path}: load_models.{name} {problem}")
    harmonics = doc.get("ripple_harmonics", [])
    if not isinstance(harmonics, list):
        raise DocumentError(f"{path}: ripple_harmonics is not a list")
    if len(harmonics) > MAX_ORDER:
        raise DocumentError(f"{path}: ripple_harmonics holds {len(harmonics)} harmonics, more "
                            f"than orders 1..{MAX_ORDER} give")
    for k, h in enumerate(harmonics):
        if not (isinstance(h, dict) and isinstance(h.get("order"), int)
                and 1 <= h["order"] <= MAX_ORDER
                and is_number(h.get("amplitude_nm")) and is_number(h.get("phase_rad"))):
            raise DocumentError(f"{path}: ripple_harmonics[{k}] is not {{order, amplitude_nm, "
                                "phase_rad}")
    for key, value in (("buffer.load_mass_kg", (doc.get("buffer") or {}).get("load_mass_kg")
                        if isinstance(doc.get("buffer", {}), dict) else "?"),
                       ("reference_load_mass_kg", doc.get("reference_load_mass_kg"))):
        if not (value is None or (is_number(value) and value > 0)):
            raise DocumentError(f"{path}: {key} {shown(value)} is not a load in kg or null")
    return doc


def read_identified(path: Path) -> IdentifiedRig:
    """A lowg-identified/1 or /2 document, checked, as the typed document; a DocumentError
    naming the file and key if it is not one."""
    path = Path(path)
    return IdentifiedRig.from_dict(check_identified(read_json(path), path))


def model_parameters(doc: IdentifiedRig) -> dict[str, Estimate]:
    """The entries of a lowg-identified document that were identified, are parameters of
    the rig model (:data:`rig.parameters.PARAMETERS`; the ripple's std is a measurement and
    stays out, a name lowg does not know too), and that a rig can have (an older file's
    value or interval reaching to zero or below is left out, its configured value kept)."""
    return {k: e for k, e in doc.parameters.items()
            if e.identified and k in PARAMETER and PARAMETER[k].model
            and e.implausible(zero_allowed=PARAMETER[k].zero_allowed) is None}


def rig_with(rig: RigConfig, doc: IdentifiedRig, values: dict[str, float] | None = None
             ) -> RigConfig:
    """The rig with a lowg-identified document's model parameters put in (or ``values``
    for them: a draw within the intervals), so that ``at_mass(m)`` is the plant of load m:
    the parameters fitted over several loads as load curves through their knots (a draw
    takes the same place in every knot's interval as in the reference load's), the
    stiffness of a single load carried by the spring model's slope."""
    chosen = {k: e.value for k, e in model_parameters(doc).items()} | (values or {})
    curves = []
    for name, model in doc.load_models.items():
        if model["kind"] == "pooled" or name not in chosen:
            continue
        knot_values = model["values"]
        if values and name in values and model["ci95"]:
            lo, hi = doc.parameters[name].ci95
            u = (values[name] - lo) / (hi - lo) if hi > lo else 0.5
            knot_values = [a + u * (b - a) for a, b in model["ci95"]]
        curves.append(LoadCurve(name, tuple(model["knots_kg"]), tuple(knot_values),
                                model.get("outside_slope_per_kg", 0.0)))
    stiffness = chosen.pop("buffer.stiffness_n_per_rad", None)
    load_kg = doc.buffer_load_mass_kg
    if stiffness is not None and load_kg is not None \
            and not any(c.name == "buffer.stiffness_n_per_rad" for c in curves):
        curves.append(LoadCurve("buffer.stiffness_n_per_rad", (load_kg,), (stiffness,),
                                rig.spring_slope_n_per_rad_per_kg))
    return rig.with_identified(chosen, doc.ripple_harmonics, tuple(curves))


def describe_plant(rig: RigConfig, doc: IdentifiedRig, mass_kg: float) -> list[dict]:
    """The plant of load ``mass_kg`` from ``rig_with(rig, doc)``: each model parameter's
    value (SI, its unit) and where it came from (for the report's table of per-row plants)."""
    p = rig.at_mass(mass_kg)
    values = {q.name: q.of(p) for q in PARAMETERS if q.model}
    identified = model_parameters(doc)
    curves = {c.name: c for c in rig.load_curves}
    loads = [m for m, _ in doc.loads]
    kinds = {k: m["kind"].replace("_", "-") for k, m in doc.load_models.items()}
    rows = []
    for name, value in values.items():
        if name in curves:
            source = curves[name].describe(mass_kg)
            if name in kinds:
                source = f"{kinds[name]} load model, {source}"
        elif name in identified:
            source = ("identified, pooled over " + ", ".join(f"{m:g}" for m in loads) + " kg"
                      if len(loads) > 1 else "identified")
        else:
            source = "configured" + (" (geometry)" if name.startswith("buffer.") else "")
        rows.append({"parameter": name, "value": value, "unit": PARAMETER[name].unit,
                     "source": source})
    return rows


def relative_half_widths(doc: IdentifiedRig | None) -> dict[str, float]:
    """The widest identified 95 % interval, as a fraction of its value, of the friction terms
    and of the buffer damping (``rig.stress`` widens its spreads to them)."""
    out = {q.spread: 0.0 for q in PARAMETERS if q.spread}
    if doc is None:
        return out
    for name, entry in model_parameters(doc).items():
        group = PARAMETER[name].spread
        if group and entry.ci95 and entry.value:
            lo, hi = entry.ci95
            out[group] = max(out[group], (hi - lo) / 2 / abs(entry.value))
    return out
