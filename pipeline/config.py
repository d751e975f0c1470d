"""Loading the rig configuration (data/rig.toml) into typed, validated objects."""

import tomllib
from dataclasses import dataclass
from pathlib import Path

from rig import (
    BufferGeometry,
    BufferOverride,
    ControllerConfig,
    FrictionParams,
    MotorParams,
    RigConfig,
    RippleParams,
    ScenarioConfig,
    SensorModel,
    SimSettings,
)
from rig._fields import build
from rig.errors import ConfigError, LowgError

__all__ = ["DEFAULT_RIG_CONFIG", "LowgConfig", "load_config"]

DEFAULT_RIG_CONFIG = Path(__file__).resolve().parents[1] / "data" / "rig.toml"
RIG_TABLES = {"buffer": BufferGeometry, "buffer_override": BufferOverride, "motor": MotorParams,
              "friction": FrictionParams, "ripple": RippleParams}


@dataclass(frozen=True)
class LowgConfig:
    """Everything data/rig.toml holds, and the file it came from."""

    path: Path
    rig: RigConfig
    controller: ControllerConfig
    scenarios: ScenarioConfig
    simulator: SimSettings
    sensors: SensorModel


def load_config(path: str | Path | None = None) -> LowgConfig:
    """Read and validate a rig config; errors name the file and the key."""
    path = Path(path) if path is not None else DEFAULT_RIG_CONFIG
    try:
        with path.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    try:
        return _from_document(path, doc)
    except LowgError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _from_document(path: Path, doc: dict) -> LowgConfig:
    known = {"rig", "buffer", "buffer_override", "motor", "friction", "ripple", "controller",
             "scenarios", "simulator", "sensors"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise ConfigError(f"unknown table [{unknown[0]}]")
    for table in ("rig", "buffer", "motor", "friction", "ripple", "controller"):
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
    )
