"""Identification of a day's recordings: which recording serves what, and the result.

Friction and ripple come from every recording where the drum turns (friction sweeps,
disturbances, operation), the buffer from braked-drum buffer excitations, each over the
loads of the day. A recording whose content contradicts its ``experiment`` (a braked
excitation whose drum turns, a friction sweep whose drum never does, a hold that moves) is
an error: it would be fitted wrongly. A recording given twice (the same content, or the
same rig and experiment over an overlapping log time) is used once and reported: counted
twice it would narrow every interval by sqrt(2).
"""

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from lowg.core.atomic import atomic_write
from lowg.core.errors import LowgError
from lowg.core.fields import param, validate
from lowg.recording import Recording
from lowg.rig import RigConfig
from lowg.rig.parameters import PARAMETERS
from lowg.rig.simulator import SimSettings

from .buffer import FORCE_LAG, BufferSettings, fit_buffer
from .delay import DelaySettings, fit_delay
from .friction import FrictionSettings, fit_friction, friction_torque, torque_balance
from .model_check import CheckSettings, check_model
from .result import IdentifiedRig, rig_with
from .ripple import RippleSettings, fit_ripple
from .signals import derivative

__all__ = ["IdentifyError", "IdentifySettings", "identify", "unique_recordings",
           "write_outputs"]

class IdentifyError(LowgError, ValueError):
    """The recordings cannot be identified as given (one line, names the file; ``path``:
    the recording at fault, when one is)."""

    def __init__(self, message: str, path: Path | None = None) -> None:
        super().__init__(message)
        self.path = path

    def __reduce__(self):  # raised in a worker process, it arrives with its path
        return type(self), (str(self), self.path)


@dataclass(frozen=True)
class IdentifySettings:
    """The [identify] table."""

    still_rad_s: float = param(lo=0.0, lo_open=True, hi=10.0, unit="rad/s")  # braked drum
    friction: FrictionSettings = None  # type: ignore[assignment]
    ripple: RippleSettings = None  # type: ignore[assignment]
    buffer: BufferSettings = None  # type: ignore[assignment]
    delay: DelaySettings = None  # type: ignore[assignment]
    check: CheckSettings = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        validate(self, "identify")
        for name in ("friction", "ripple", "buffer", "delay", "check"):
            if getattr(self, name) is None:
                raise IdentifyError(f"[identify.{name}] missing table")


def _check(rec: Recording, turning: bool, still_drum: bool) -> None:
    name, exp = rec.path, rec.experiment
    if exp == "buffer_excitation" and not still_drum:
        raise IdentifyError(f"{name}: experiment is buffer_excitation but the drum turns "
                            "(a braked drum does not)", name)
    if exp == "friction_sweep" and not turning:
        raise IdentifyError(f"{name}: experiment is friction_sweep but the drum never turns", name)
    if exp == "hold" and turning:
        raise IdentifyError(f"{name}: experiment is hold but the drum turns", name)


def _content_digest(rec: Recording) -> str:
    """sha256 of a recording's aligned signals and metadata: equal for copies of a file."""
    h = hashlib.sha256(json.dumps([list(rec.data.columns), rec.metadata],
                                  sort_keys=True).encode())
    h.update(np.ascontiguousarray(rec.data.to_numpy()).tobytes())
    return h.hexdigest()


def unique_recordings(recs: list[Recording]) -> tuple[list[Recording], list[dict]]:
    """The recordings with each given once, and the ones left out: a copy of another (the
    same signals and metadata), or a recording of the same rig and experiment whose log
    time overlaps a longer one's (the longer is kept)."""
    digests = [_content_digest(r) for r in recs]
    order = sorted(range(len(recs)), key=lambda i: -recs[i].duration_s)
    kept: list[int] = []
    dropped = []
    for i in order:
        r = recs[i]
        end = r.start_time_ns + round(r.duration_s * 1e9)
        for j in kept:
            o = recs[j]
            if digests[i] == digests[j]:
                why = "the same content"
            elif (o.rig.get("rig_id"), o.experiment) == (r.rig.get("rig_id"), r.experiment) \
                    and r.start_time_ns < o.start_time_ns + round(o.duration_s * 1e9) \
                    and o.start_time_ns < end:
                why = (f"the same rig ({r.rig.get('rig_id')}) and experiment ({r.experiment}) "
                       "over an overlapping log time")
            else:
                continue
            dropped.append({"recording": str(r.path), "same_as": str(o.path), "why": why})
            break
        else:
            kept.append(i)
    return [recs[i] for i in sorted(kept)], dropped


def force_sensor_undone(rec: Recording, lag_s: float, window_s: float) -> Recording:
    """The recording with its tension read back through the force sensor's first-order
    lag, F = F_m + T_f dF_m/dt (the derivative zero-lag, Savitzky-Golay over ``window_s``):
    what the rig's tension was, not what its sensor showed. No lag: the recording as it is."""
    if lag_s == 0 or "tension_n" not in rec.data:
        return rec
    f = rec.data["tension_n"].to_numpy()
    tension = f + lag_s * derivative(f, rec.sample_time_s, 1, window_s)
    return dataclasses.replace(rec, data=rec.data.assign(tension_n=tension))


def identify(recs: list[Recording], rig: RigConfig, s: IdentifySettings,
             simulator: SimSettings | None = None) -> tuple[IdentifiedRig, dict]:
    """Identify friction, ripple and buffer over the loads of the day, and the loop's
    delay; also the fit data for the report's plots. Every recording must be of ``rig``
    (its rig id the config's), or nothing is identified. From ``rig`` (the configured rig):
    the motor, the friction prior, the ripple's hold time, the sensors' lags and the delay
    (each kept where the recordings cannot show it; the force sensor's, identified or
    kept, undone for the torque balance) and the spring model's dK_h/dm, which the
    stiffness's load dependence is compared with and carried by outside the loads seen.
    With ``simulator``, the identified model is also checked on the recordings, each held
    out in turn (:mod:`identify.model_check`)."""
    if not recs:
        raise IdentifyError("no recording to identify")
    foreign = next((r for r in recs if r.rig.get("rig_id") != rig.rig_id), None)
    if foreign is not None:  # one rig's values only (no path: not a recording to leave out)
        raise IdentifyError(f"{foreign.path}: a recording of rig {foreign.rig.get('rig_id')}, "
                            f"not of rig {rig.rig_id} (the config's [rig] rig_id)")
    motor, prior = rig.motor, rig.friction
    recs, duplicates = unique_recordings(recs)
    loop = rig.loop
    braked = [r for r in recs if r.experiment == "buffer_excitation"]
    buffer = fit_buffer(braked, s.buffer, rig.spring_slope_n_per_rad_per_kg,
                        lags_s=(loop.force_sensor_lag_s, loop.accel_sensor_lag_s))
    lag_s = buffer.lags[FORCE_LAG].value  # identified, or the configured one
    sliding, used = [], {}
    for rec in recs:
        tb = torque_balance(force_sensor_undone(rec, lag_s, s.friction.derivative_window_s),
                            motor, s.friction)
        speed = np.abs(tb.omega_rad_s)
        still = bool(np.percentile(speed, 99) < s.still_rad_s)
        turning = bool(tb.segments)
        _check(rec, turning, still)  # a contradicting excitation refused here, fitted or not
        if rec.experiment == "buffer_excitation":
            used[rec.path.name] = "buffer and the sensors' lags"
        elif turning:
            sliding.append(tb)
            used[rec.path.name] = "friction and ripple"
        else:
            used[rec.path.name] = "not used (the drum does not turn)"
    friction = fit_friction(sliding, prior, s.friction, s.ripple.max_order)
    ripple = fit_ripple(sliding, friction.harmonics, s.ripple, rig.ripple.sample_time_s)
    delay = fit_delay(recs, motor, rig.loop.delay_periods, s.delay)
    loads = sorted({r.load_mass_kg for r in recs})

    def at(mass_kg):
        values = {**friction.at(mass_kg), **ripple.at(mass_kg), **buffer.at(mass_kg)}
        return {p.name: values[p.name] for p in PARAMETERS if p.name in values}

    params = at(loads[-1]) | delay | buffer.lags  # the reference load: the heaviest of the day
    if buffer.load_mass_kg is not None:
        params["buffer.stiffness_n_per_rad"] = buffer.at(buffer.load_mass_kg)[
            "buffer.stiffness_n_per_rad"]
    models = [*friction.models.values(), *([ripple.model] if ripple.model else []),
              *([buffer.stiffness] if buffer.stiffness else [])]
    n_sliding = sum(b - a for d in sliding for a, b in d.segments)
    diag = {"recordings": used, "duplicates": duplicates, "sliding_samples": int(n_sliding),
            "buffer": buffer.diagnostics,
            "stribeck_velocity_rad_s": prior.stribeck_velocity_rad_s,
            "ripple_hold_time_s": ripple.spectrum.get("hold_time_s")}
    fit_data = {"sliding": sliding, "spectrum": ripple.spectrum, "friction": friction,
                "buffer": buffer.trace,
                "stribeck_velocity_rad_s": prior.stribeck_velocity_rad_s}
    result = IdentifiedRig(params, tuple(ripple.harmonics), buffer.load_mass_kg, diag,
                           reference_load_mass_kg=loads[-1],
                           loads=tuple((m, at(m)) for m in loads),
                           load_models={m.name: m.as_dict() for m in models if m.groups})
    if simulator is not None:
        def refit(others: list[Recording]) -> RigConfig:
            return rig_with(rig, identify(others, rig, s)[0])

        check, fit_data["model_check"] = check_model(
            recs, rig_with(rig, result), rig, simulator, s.check, refit)
        result = dataclasses.replace(result, model_check=check)
    return result, fit_data


def write_outputs(result: IdentifiedRig, fit_data: dict, out: Path) -> Path:
    """DIR/identified.json and the fit data beside it (friction_fit.csv,
    ripple_spectrum.csv, buffer_fit.csv, model_check.csv), each written atomically."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for d in fit_data["sliding"]:
        at_load = fit_data["friction"].at(d.load_mass_kg)
        for a, b in d.segments:
            step = max(1, (b - a) // 2000)  # a light trace for plots, not for fitting
            w = d.omega_rad_s[a:b:step]
            rows.append(pd.DataFrame({"source": d.source, "load_mass_kg": d.load_mass_kg,
                                      "omega_rad_s": w, "torque_nm": d.y_nm[a:b:step],
                                      "fitted_nm": friction_torque(
                                          w, at_load, fit_data["stribeck_velocity_rad_s"])}))
    tables = {"friction_fit.csv": pd.concat(rows) if rows else pd.DataFrame()}
    spec = fit_data["spectrum"]
    if spec:
        tables["ripple_spectrum.csv"] = pd.DataFrame({"frequency_hz": spec["welch_hz"],
                                                      "psd_nm2_per_hz": spec["welch_nm2_per_hz"]})
    if len(fit_data.get("model_check", ())):
        tables["model_check.csv"] = fit_data["model_check"]
    if fit_data["buffer"]:
        step = max(1, len(fit_data["buffer"]["time_s"]) // 5000)
        tables["buffer_fit.csv"] = pd.DataFrame({k: v[::step]
                                                 for k, v in fit_data["buffer"].items()})
    for name, table in tables.items():
        with atomic_write(out / name) as fh:
            fh.write(table.to_csv(index=False).encode())
    return result.write(out / "identified.json")
