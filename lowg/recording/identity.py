"""What a recording is of: rig id, load mass, experiment, controller, and where each came
from; the checks of the load mass; the experiment inferred from the content.

A lowg-rig-log/1 file carries a ``rig`` metadata record, which must be complete. A file or
bag without one gets each fact from the first source that has it: the rig_info topic
(a JSON text), then [recording.defaults]; an experiment no source names is inferred. The
load mass must lie in the rig's load range and agree with the setpoint (its load mass,
and its tension at m g) within ``setpoint_tolerance_fraction``.
"""

import json
import math

import numpy as np
import pandas as pd

from lowg.core.errors import shown
from lowg.core.ids import RIG_ID_RULE, is_rig_id

from .mapping import EXPERIMENTS, InferSettings, RecordingConfig
from .result import RawRead, fail

__all__ = ["FORMAT", "check_mass", "infer_experiment", "rig_facts"]

FORMAT = "lowg-rig-log/1"
_KEYS = ("rig_id", "load_mass_kg", "experiment", "controller")
RECORD = "the 'rig' metadata record"


def _rig_record(raw: RawRead, rig: dict[str, str]) -> tuple[dict[str, str], dict[str, str]]:
    if rig.get("format") != FORMAT:
        raise fail(raw.path, f"format {rig.get('format')!r} is not {FORMAT!r}")
    for key in _KEYS:
        if key not in rig:
            raise fail(raw.path, f"'rig' metadata has no {key!r}")
    if rig["experiment"] not in EXPERIMENTS:
        raise fail(raw.path, f"experiment {rig['experiment']!r} is not one of "
                   f"{', '.join(EXPERIMENTS)}")
    return dict(rig), dict.fromkeys(_KEYS, RECORD)


def _rig_info(raw: RawRead, config: RecordingConfig) -> dict[str, str]:
    if config.rig_info is None:
        return {}
    topic = config.rig_info.topic
    texts = raw.texts.get(topic, [])
    if not texts:
        return {}
    docs = []
    for text in dict.fromkeys(texts):  # the same text repeated (latched, periodic) is one
        try:
            doc = json.loads(text)
        except ValueError:
            raise fail(raw.path, f"{topic} (rig_info): {text[:60]!r} is not JSON") from None
        if not isinstance(doc, dict):
            raise fail(raw.path, f"{topic} (rig_info): {text[:60]!r} is not a JSON object")
        docs.append({k: doc[k] for k in _KEYS if k in doc})
    if any(d != docs[0] for d in docs):
        raise fail(raw.path, f"{topic} (rig_info): its messages disagree ({docs[0]} and "
                   f"{next(d for d in docs if d != docs[0])}); one recording is one load")
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in docs[0].items()}


def rig_facts(raw: RawRead, config: RecordingConfig) -> tuple[dict[str, str], dict[str, str]]:
    """(facts, sources): rig_id, load_mass_kg, experiment (absent: to be inferred),
    controller, each with where it came from. The rig id must be one (:mod:`lowg.core.ids`): it
    names folders and reaches terminals and reports."""
    facts, sources = _facts(raw, config)
    if not is_rig_id(facts["rig_id"]):
        raise fail(raw.path, f"rig_id {shown(facts['rig_id'])} ({sources.get('rig_id')}) is "
                   f"not a rig id ({RIG_ID_RULE})")
    return facts, sources


def _facts(raw: RawRead, config: RecordingConfig) -> tuple[dict[str, str], dict[str, str]]:
    rig = raw.metadata.get("rig")
    if rig is not None:
        return _rig_record(raw, rig)
    info = _rig_info(raw, config)
    defaults = config.defaults.as_dict()
    facts, sources = {}, {}
    where = f"rig_info {config.rig_info.topic}" if config.rig_info else None
    for key in _KEYS:
        if key in info:
            facts[key], sources[key] = info[key], where
        elif key in defaults:
            facts[key], sources[key] = defaults[key], "[recording.defaults]"
    for key in ("rig_id", "load_mass_kg"):
        if key not in facts:
            tried = " or ".join(x for x in (where, "[recording.defaults]") if x)
            raise fail(raw.path, f"no 'rig' metadata record, and no {key} from {tried}")
    if "controller" not in facts:
        facts["controller"], sources["controller"] = "unknown", "no source names it"
    if "experiment" in facts and facts["experiment"] not in EXPERIMENTS:
        raise fail(raw.path, f"experiment {facts['experiment']!r} ({sources['experiment']}) is "
                   f"not one of {', '.join(EXPERIMENTS)}")
    return facts, sources


def check_mass(raw: RawRead, facts: dict[str, str], sources: dict[str, str],
               config: RecordingConfig, data: pd.DataFrame) -> None:
    """The load mass is a mass of this rig, and the setpoint says the same."""
    text, source = facts["load_mass_kg"], sources["load_mass_kg"]
    try:
        mass = float(text)
    except ValueError:
        mass = math.nan
    if not (math.isfinite(mass) and mass > 0):
        raise fail(raw.path, f"'rig' load_mass_kg {text!r} ({source}) is not a mass")
    lim = config.limits
    if lim is not None and not lim.mass_min_kg <= mass <= lim.mass_max_kg:
        raise fail(raw.path, f"load_mass_kg {mass:g} kg ({source}) is outside the rig's loads "
                   f"{lim.mass_min_kg:g}..{lim.mass_max_kg:g} kg ([rig] mass_min_kg, "
                   "mass_max_kg)")
    tol = config.setpoint_tolerance_fraction
    by_name = {s.name: s for s in config.signals}
    for name, to_kg, unit in (("setpoint_mass_kg", 1.0, "kg"),
                              ("reference_n", None if lim is None else 1 / lim.gravity_m_s2,
                               "N")):
        if name not in data.columns or to_kg is None:
            continue
        said = float(np.median(data[name].to_numpy()))
        said_kg = said * to_kg
        if abs(said_kg - mass) > tol * mass:
            s = by_name[name]
            at_g = "" if unit == "kg" else f" at {lim.gravity_m_s2:g} m/s^2 is {said_kg:.3g} kg"
            raise fail(raw.path, f"load_mass_kg {mass:g} kg ({source}) contradicts {s.topic} "
                       f"{s.field} {said:.4g} {unit}{at_g}")


def _speed_levels(angle: np.ndarray, sample_time_s: float, s: InferSettings) -> list[float]:
    """The constant drum speeds held for at least plateau_s (rad/s), one per level."""
    n_smooth = max(1, round(s.smooth_s / sample_time_s))
    omega = pd.Series(np.gradient(angle, sample_time_s)).rolling(n_smooth, center=True).mean()
    n_plateau = max(2, round(s.plateau_s / sample_time_s))
    roll = omega.rolling(n_plateau, center=True)
    flat = ((roll.max() - roll.min()) < s.plateau_tolerance_rad_s) & (
        omega.abs() > 2 * s.plateau_tolerance_rad_s)
    values = np.sort(omega[flat].to_numpy())
    if not len(values):
        return []
    breaks = np.nonzero(np.diff(values) > s.plateau_tolerance_rad_s)[0] + 1
    return [float(np.median(c)) for c in np.split(values, breaks) if len(c) >= n_plateau // 4]


def _load_motion(data: pd.DataFrame, s: InferSettings) -> tuple[bool, str]:
    pos = data.get("load_position_m")
    if pos is not None and np.isfinite(pos.to_numpy()).all():
        travel = float(np.ptp(pos.to_numpy()))
        return travel > s.load_moving_m, f"load travel {travel * 1e3:.3g} mm"
    accel = data.get("load_accel_m_s2")
    if accel is None:
        return False, "no load signal"
    std = float(np.std(accel.to_numpy()))
    return std > s.load_moving_m_s2, f"load acceleration std {std:.3g} m/s^2"


def infer_experiment(data: pd.DataFrame, sample_time_s: float,
                     s: InferSettings) -> tuple[str, str]:
    """(experiment, why) from the content: a still drum with a moving load is a buffer
    excitation, with a still load a hold; a drum holding constant speeds at min_levels
    levels, both directions, a friction sweep; anything else operation."""
    if "drum_angle_rad" not in data.columns:
        return "operation", "no drum angle to infer from"
    angle = data["drum_angle_rad"].to_numpy()
    travel = float(np.ptp(angle))
    moving, load = _load_motion(data, s)
    if travel < s.drum_still_rad:
        kind = "buffer_excitation" if moving else "hold"
        return kind, (f"drum still (travel {travel:.3g} rad) and load "
                      f"{'moving' if moving else 'still'} ({load})")
    levels = _speed_levels(angle, sample_time_s, s)
    both = bool(levels) and min(levels) < 0 < max(levels)
    speeds = ", ".join(f"{v:.2f}" for v in levels) or "none"
    if len(levels) >= s.min_levels and both:
        return "friction_sweep", f"drum holds {len(levels)} speeds, both ways ({speeds} rad/s)"
    return "operation", (f"drum turns (travel {travel:.3g} rad) without a staircase of speeds "
                         f"(levels: {speeds} rad/s)")
