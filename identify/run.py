"""Identification of a day's recordings: which recording serves what, and the result.

Friction and ripple come from every recording where the drum turns (friction sweeps,
disturbances, operation), the buffer from braked-drum buffer excitations. A recording whose
content contradicts its ``experiment`` (a braked excitation whose drum turns, a friction
sweep whose drum never does, a hold that moves) is an error: it would be fitted wrongly.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from rig import FrictionParams, MotorParams
from rig._fields import param, validate
from rig.atomic import atomic_write
from rig.errors import LowgError
from rig.recording import Recording

from .buffer import BufferSettings, fit_buffer
from .friction import FrictionSettings, fit_friction, friction_torque, torque_balance
from .result import IdentifiedRig
from .ripple import RippleSettings, fit_ripple

__all__ = ["IdentifyError", "IdentifySettings", "identify", "write_outputs"]

ORDER = ("friction.coulomb_pos_nm", "friction.coulomb_neg_nm", "friction.viscous_nm_s_per_rad",
         "friction.stribeck_pos_nm", "friction.stribeck_neg_nm", "ripple.noise_power",
         "ripple.std_nm", "buffer.inertia_kg_m",
         "buffer.damping_n_s_per_rad", "buffer.stiffness_n_per_rad")


class IdentifyError(LowgError, ValueError):
    """The recordings cannot be identified as given (one line, names the file; ``path``:
    the recording at fault, when one is)."""

    def __init__(self, message: str, path: Path | None = None) -> None:
        super().__init__(message)
        self.path = path


@dataclass(frozen=True)
class IdentifySettings:
    """The [identify] table."""

    still_rad_s: float = param(lo=0.0, lo_open=True, hi=10.0, unit="rad/s")  # braked drum
    friction: FrictionSettings = None  # type: ignore[assignment]
    ripple: RippleSettings = None  # type: ignore[assignment]
    buffer: BufferSettings = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        validate(self, "identify")
        for name in ("friction", "ripple", "buffer"):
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


def identify(recs: list[Recording], motor: MotorParams, prior: FrictionParams,
             ripple_sample_time_s: float, s: IdentifySettings) -> tuple[IdentifiedRig, dict]:
    """Identify friction, ripple and buffer; also the fit data for the report's plots."""
    sliding, braked, used = [], [], {}
    for rec in recs:
        tb = torque_balance(rec, motor, s.friction)
        speed = np.abs(tb.omega_rad_s)
        still = bool(np.percentile(speed, 99) < s.still_rad_s)
        turning = bool(tb.segments)
        _check(rec, turning, still)
        if rec.experiment == "buffer_excitation":
            braked.append(rec)
            used[rec.path.name] = "buffer"
        elif turning:
            sliding.append(tb)
            used[rec.path.name] = "friction and ripple"
        else:
            used[rec.path.name] = "not used (the drum does not turn)"
    friction, harmonic_fit = fit_friction(sliding, prior, s.friction, s.ripple.max_order)
    ripple, harmonics, spectrum = fit_ripple(sliding, harmonic_fit, s.ripple,
                                             ripple_sample_time_s)
    buffer, load_kg, buffer_diag, buffer_trace = fit_buffer(braked, s.buffer)
    params = {**friction, **ripple, **buffer}
    n_sliding = sum(b - a for d in sliding for a, b in d.segments)
    diag = {"recordings": used, "sliding_samples": int(n_sliding), "buffer": buffer_diag,
            "stribeck_velocity_rad_s": prior.stribeck_velocity_rad_s,
            "ripple_hold_time_s": spectrum.get("hold_time_s")}
    fit_data = {"sliding": sliding, "spectrum": spectrum, "friction": friction,
                "buffer": buffer_trace,
                "stribeck_velocity_rad_s": prior.stribeck_velocity_rad_s}
    return IdentifiedRig({k: params[k] for k in ORDER}, tuple(harmonics), load_kg, diag), fit_data


def write_outputs(result: IdentifiedRig, fit_data: dict, out: Path) -> Path:
    """DIR/identified.json and the fit data beside it (friction_fit.csv,
    ripple_spectrum.csv, buffer_fit.csv), each written atomically."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for d in fit_data["sliding"]:
        for a, b in d.segments:
            step = max(1, (b - a) // 2000)  # a light trace for plots, not for fitting
            w = d.omega_rad_s[a:b:step]
            rows.append(pd.DataFrame({"source": d.source, "omega_rad_s": w,
                                      "torque_nm": d.y_nm[a:b:step],
                                      "fitted_nm": friction_torque(
                                          w, fit_data["friction"],
                                          fit_data["stribeck_velocity_rad_s"])}))
    tables = {"friction_fit.csv": pd.concat(rows) if rows else pd.DataFrame()}
    spec = fit_data["spectrum"]
    if spec:
        tables["ripple_spectrum.csv"] = pd.DataFrame({"frequency_hz": spec["welch_hz"],
                                                      "psd_nm2_per_hz": spec["welch_nm2_per_hz"]})
    if fit_data["buffer"]:
        step = max(1, len(fit_data["buffer"]["time_s"]) // 5000)
        tables["buffer_fit.csv"] = pd.DataFrame({k: v[::step]
                                                 for k, v in fit_data["buffer"].items()})
    for name, table in tables.items():
        with atomic_write(out / name) as fh:
            fh.write(table.to_csv(index=False).encode())
    return result.write(out / "identified.json")
