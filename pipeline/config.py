"""Loading the rig configuration (data/rig.toml) into typed, validated objects."""

import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from identify.run import IdentifySettings
from reports.validate import ValidateSettings
from rig import (
    BufferGeometry,
    BufferOverride,
    ControllerConfig,
    FrictionParams,
    LoopParams,
    MotorParams,
    RigConfig,
    RippleParams,
    ScenarioConfig,
    SensorModel,
    SimSettings,
)
from rig._fields import build, param, validate
from rig.errors import ConfigError, LowgError
from rig.experiments import ExperimentSetup
from rig.margins import MarginLimits
from rig.recording import RecordingConfig
from rig.stress import StressSettings
from tune.run import TuneSettings

__all__ = ["DEFAULT_RIG_CONFIG", "LowgConfig", "load_config"]

DEFAULT_RIG_CONFIG = Path(__file__).resolve().parents[1] / "data" / "rig.toml"
RIG_TABLES = {"buffer": BufferGeometry, "buffer_override": BufferOverride, "motor": MotorParams,
              "friction": FrictionParams, "ripple": RippleParams, "loop": LoopParams}


@dataclass(frozen=True)
class NightlySettings:
    """The [nightly] table: the demo day and the drift flags."""

    simulated_masses_kg: tuple[float, ...] = param(lo=0.0, lo_open=True, hi=100.0, unit="kg")
    simulated_seed: int = param(lo=0, hi=2**31)
    drift_fraction: float = param(lo=0.0, lo_open=True, hi=100.0)
    drift_runs: int = param(lo=1, hi=10**4)

    def __post_init__(self) -> None:
        validate(self, "nightly")


@dataclass(frozen=True)
class LowgConfig:
    """Everything data/rig.toml holds, and the file it came from."""

    path: Path
    rig: RigConfig
    controller: ControllerConfig
    scenarios: ScenarioConfig
    simulator: SimSettings
    sensors: SensorModel
    recording: RecordingConfig
    identify: IdentifySettings
    tune: TuneSettings
    margins: MarginLimits
    stress: StressSettings
    validate: ValidateSettings
    nightly: NightlySettings

    def experiments(self) -> ExperimentSetup:
        """What simulated experiments need."""
        return ExperimentSetup(self.rig, self.controller, self.scenarios, self.simulator,
                               self.sensors)


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> LowgConfig:
    """Read and validate a rig config; errors name the file and the key.

    ``overrides`` are ``table.key=value`` strings (TOML values) applied before validation,
    e.g. ``friction.coulomb_pos_nm=1.5``.
    """
    path = Path(path) if path is not None else DEFAULT_RIG_CONFIG
    try:
        with path.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    try:
        for item in overrides:
            _override(doc, item)
        return _from_document(path, doc)
    except LowgError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _override(doc: dict, item: str) -> None:
    name, sep, text = item.partition("=")
    keys = name.strip().split(".")
    if not sep or len(keys) < 2:
        raise ConfigError(f"--set {item!r} is not TABLE.KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()  # a bare word is a string
    table = doc
    for key in keys[:-1]:
        table = table.setdefault(key, {})
        if not isinstance(table, dict):
            raise ConfigError(f"--set {item!r}: {key} is not a table")
    table[keys[-1]] = value


def _from_document(path: Path, doc: dict) -> LowgConfig:
    known = {"rig", "buffer", "buffer_override", "motor", "friction", "ripple", "loop",
             "controller", "scenarios", "simulator", "sensors", "recording", "identify", "tune",
             "margins", "stress", "validate", "nightly"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise ConfigError(f"unknown table [{unknown[0]}]")
    for table in ("rig", "buffer", "motor", "friction", "ripple", "controller", "recording",
                  "identify", "tune", "validate", "nightly"):
        if table not in doc:
            raise ConfigError(f"missing table [{table}]")
    parts = {name: build(cls, doc[name], name) for name, cls in RIG_TABLES.items() if name in doc}
    rig = build(RigConfig, {**doc["rig"], **parts}, "rig")
    controller = build(ControllerConfig, doc["controller"], "controller")
    sim_table = doc.get("simulator", {})
    unknown = sorted(set(sim_table) - {"plant_substeps", "divergence_error_n"})
    if unknown:
        raise ConfigError(f"[simulator] unknown key {unknown[0]!r}")
    return LowgConfig(
        path=path,
        rig=rig,
        controller=controller,
        scenarios=build(ScenarioConfig, doc.get("scenarios", {}), "scenarios"),
        simulator=SimSettings(**sim_table),
        sensors=build(SensorModel, doc.get("sensors", {}), "sensors"),
        recording=build(RecordingConfig, doc["recording"], "recording").for_rig(
            rig.gravity_m_s2, rig.mass_min_kg, rig.mass_max_kg),
        identify=build(IdentifySettings, doc["identify"], "identify"),
        tune=build(TuneSettings, doc["tune"], "tune"),
        margins=build(MarginLimits, doc.get("margins", {}), "margins"),
        stress=build(StressSettings, doc.get("stress", {}), "stress"),
        validate=build(ValidateSettings, doc["validate"], "validate"),
        nightly=build(NightlySettings, doc["nightly"], "nightly"),
    )
