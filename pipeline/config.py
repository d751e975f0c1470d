"""Loading the rig configuration (data/rig.toml) into typed, validated objects."""

import copy
import functools
import itertools
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path

import tomli_w

from lowg.core.atomic import atomic_write
from lowg.core.errors import ConfigError, LowgError
from lowg.core.fields import build, param, validate
from lowg.identify.run import IdentifySettings
from lowg.recording import RecordingConfig
from lowg.reports.validate import ValidateSettings
from lowg.rig import (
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
from lowg.rig.experiments import ExperimentSetup
from lowg.rig.margins import MarginLimits
from lowg.rig.stress import StressSettings
from lowg.tune.run import TuneSettings
from lowg.tune.table import MAX_ROWS

__all__ = ["DEFAULT_RIG_CONFIG", "DEMO_DAY", "LowgConfig", "load_config"]

# Package data (the repository's data/, installed as lowg.pipeline.data): found the same way in a
# clone's editable install, a regular install and a wheel.
DEFAULT_RIG_CONFIG = Path(files("lowg.pipeline.data") / "rig.toml")
DEMO_DAY = Path(files("lowg.pipeline.data") / "day")  # the small simulated day (data/README.md)
RIG_TABLES = {"buffer": BufferGeometry, "buffer_override": BufferOverride, "motor": MotorParams,
              "friction": FrictionParams, "ripple": RippleParams, "loop": LoopParams}


@dataclass(frozen=True)
class NightlySettings:
    """The [nightly] table: the demo day and the drift gate (pipeline/review.py)."""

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
    # The TOML document with the overrides applied: written into a run folder as config.toml
    # (a complete config that loads to this one).
    document: dict = field(default_factory=dict, compare=False, repr=False)

    def experiments(self) -> ExperimentSetup:
        """What simulated experiments need."""
        return ExperimentSetup(self.rig, self.controller, self.scenarios, self.simulator,
                               self.sensors)

    def write(self, path: Path) -> str:
        """The config as a complete TOML file at ``path`` (atomically), one that loads to
        this config (TOML: its inf stays inf, which JSON has not); the text written."""
        text = tomli_w.dumps(self.document)
        with atomic_write(path) as fh:
            fh.write(text.encode())
        return text


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> LowgConfig:
    """Read and validate a rig config; errors name the file (or the ``--set`` that caused
    them) and the key.

    ``overrides`` are ``table.key=value`` strings (TOML values) applied before validation,
    e.g. ``friction.coulomb_pos_nm=1.5``.
    """
    path = Path(path) if path is not None else DEFAULT_RIG_CONFIG
    doc = _read_toml(path)
    overridden = _overridden(doc, overrides)  # its errors name the --set alone
    try:
        return _from_document(path, overridden)
    except LowgError as exc:
        raise ConfigError(f"{_culprit(path, doc, overrides, str(exc))}: {exc}") from None


def _read_toml(path: Path) -> dict:
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder, not a config file")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a TOML text file (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def _overridden(doc: dict, overrides: Sequence[str]) -> dict:
    """A copy of ``doc`` with the overrides applied, in order."""
    doc = copy.deepcopy(doc)
    for item in overrides:
        _override(doc, item)
    return doc


def _culprit(path: Path, doc: dict, overrides: Sequence[str], message: str) -> str:
    """What to blame for an error: the first ``--set`` after which the config gives it,
    or the file when the file alone does."""
    for k in range(len(overrides) + 1):
        try:
            _from_document(path, _overridden(doc, overrides[:k]))
        except LowgError as exc:
            if str(exc) == message:
                return f"--set {overrides[k - 1]}" if k else str(path)
    return str(path)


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
    cfg = LowgConfig(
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
        document=doc,
    )
    _check_loads(cfg)
    _check_signals(cfg.recording)
    _check_margins(cfg)
    return cfg


def _kg(masses) -> str:
    return "[" + ", ".join(f"{m:g}" for m in masses) + "]"


def _check_loads(cfg: LowgConfig) -> None:
    """The tuned loads make a complete table: at least two, none twice, from the rig's
    smallest load ([rig] mass_min_kg) to at least the largest judged one ([validate]
    max_load_kg, where the 0.2 % criterion applies), within the rig's range."""
    loads, rig = sorted(cfg.tune.loads_kg), cfg.rig
    name = f"[tune] loads_kg = {_kg(cfg.tune.loads_kg)}"
    if len(loads) < 2:
        raise ConfigError(f"{name} needs at least two loads (the table is a schedule over "
                          f"load from {rig.mass_min_kg:g} kg to {cfg.validate.max_load_kg:g} kg)")
    if len(loads) > MAX_ROWS:
        raise ConfigError(f"{name} has {len(loads)} loads, more than a table holds (at most "
                          f"{MAX_ROWS})")
    twice = sorted({a for a, b in itertools.pairwise(loads) if a == b})
    if twice:
        raise ConfigError(f"{name} has {twice[0]:g} kg twice (one row per load)")
    if loads[0] != rig.mass_min_kg:
        raise ConfigError(f"{name} starts at {loads[0]:g} kg: the table must start at the "
                          f"rig's smallest load, [rig] mass_min_kg = {rig.mass_min_kg:g} kg")
    if loads[-1] < cfg.validate.max_load_kg:
        raise ConfigError(f"{name} ends at {loads[-1]:g} kg, below [validate] max_load_kg = "
                          f"{cfg.validate.max_load_kg:g} kg: the largest load's criterion would "
                          "never be judged")
    if loads[-1] > rig.mass_max_kg:
        raise ConfigError(f"{name} goes above [rig] mass_max_kg = {rig.mass_max_kg:g} kg")


def _check_margins(cfg: LowgConfig) -> None:
    """The stress set's longer delay within the delay margin every table keeps: a limit at
    or below it lets the tuner choose a table on the edge of its own validation."""
    dm, extra = cfg.margins.min_delay_margin_periods, cfg.stress.extra_delay_periods
    if not dm > extra:
        raise ConfigError(f"[margins] min_delay_margin_periods = {dm:g} periods must exceed "
                          f"[stress] extra_delay_periods = {extra:g}: a table tuned to that "
                          "margin would be on the stability edge in the stress set's delay case")


# A signal the recording layer can take from elsewhere: the load mass from the rig
# metadata, a mapped rig_info message or [recording.defaults] (docs/recordings.md).
OTHER_SOURCES = ("setpoint_mass_kg",)


@functools.cache
def _lowg_signals() -> tuple[str, ...]:
    """The signals lowg's stages read by name: those the shipped data/rig.toml maps as
    required (a config may map them to other topics, fields and scales), but for the ones
    with other sources."""
    with DEFAULT_RIG_CONFIG.open("rb") as fh:
        signals = tomllib.load(fh)["recording"]["signals"]
    return tuple(s["name"] for s in signals if s.get("required", True)
                 and s["name"] not in OTHER_SOURCES)


def _check_signals(recording: RecordingConfig) -> None:
    names = [s.name for s in recording.signals]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f"[recording] signals maps {twice[0]} twice")
    required = {s.name for s in recording.signals if s.required}
    missing = [n for n in _lowg_signals() if n not in required]
    if missing:
        raise ConfigError(f"[recording] signals does not map {missing[0]} as required (lowg "
                          f"reads {', '.join(_lowg_signals())}; data/rig.toml maps each)")
