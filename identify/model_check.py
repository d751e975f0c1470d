"""The identified model checked on recordings, as MATLAB's ``compare`` and ``resid`` would.

For every closed-loop recording with load motion (disturbance, friction sweep, operation)
that logs the load's stage velocity or position: the plant of the identified rig at the
recording's load is replayed through the compiled simulator, open loop, with what the rig
did (the voltage the controller computed, ``/rig/controller`` ``u_v``, through the loop's
delay; or, where that is not logged, the applied voltage), the load's recorded motion and
the recorded starting state (current, drum speed, rod angle, the sensors' readings); the
model's deterministic part, its ripple harmonics but not its ripple noise. Then:

- **fit**, NRMSE in % (``compare``'s): 100 (1 - |y - y_hat| / |y - mean y|), for the force
  sensor's reading and the drum speed;
- **residual tests** (``resid``'s) on the drum speed's error averaged over ``decimate_s``:
  its whiteness (Ljung-Box over ``max_lag`` lags) and its correlation with the voltage's
  increments (lags 0..max_lag), as p-values;
- **held out**: with two or more such recordings, each is also predicted by the model
  identified without it;
- beside it, the fit of the configured rig (the config's own values), for comparison.

The check passes when every recording's tension fit reaches ``min_fit_pct``, or its error
is at most ``max_error_over_ripple`` times the ripple's own (below); a failure is the
nightly's "needs review". The tension is what discriminates: the drum's speed follows
the load's prescribed motion whatever the model (97-99 % for any plausible one), while the
tension's fit goes far below zero (worse than its mean) as soon as the model's friction or
buffer is wrong. A right model's error is the unmodelled ripple: the replay holds the
recorded voltage, so (the plant nearly linear) the error is the open-loop response of the
tension to the ripple torque, whatever the controller did about it. Where the ripple is
strong and the loop tight, that response is most of the recorded variation and a right
model's fit sits near zero, either side. So each replay is run again with the identified
ripple noise on (``RIPPLE_SEEDS`` realisations): the mean norm of their difference from the
deterministic replay is the error a right model makes (``ripple_error_n``, and the fit it
reaches, ``fit_tension_pct_ripple_only``), and ``error_over_ripple`` is the model's error
over it. The held-out fits are reported, not gated: a recording that alone shows a
parameter (the only sweep that unwinds) is badly predicted without it, however right the
day's model.
"""

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from lowg.core.fields import param, validate
from lowg.recording import Recording
from lowg.rig import Controller, PIDGains, RigConfig, simulate
from lowg.rig.scenarios import AccelTable, Scenario, StartState
from lowg.rig.simulator import SimSettings

from .signals import derivative

__all__ = ["EXPERIMENTS", "CheckSettings", "check_model", "fit_pct", "replay",
           "residual_tests"]

EXPERIMENTS = ("disturbance", "friction_sweep", "operation")  # closed loop, load moving
RIPPLE_SEEDS = (1, 2, 3, 4)  # the ripple realisations of a replay (the error a right model makes)


@dataclass(frozen=True)
class CheckSettings:
    """The [identify.check] table."""

    min_fit_pct: float = param(lo=-1e9, hi=100.0, unit="%")  # the tension's NRMSE fit
    max_error_over_ripple: float = param(lo=1.0, hi=1e6)  # or its error over the ripple's
    decimate_s: float = param(lo=0.0, lo_open=True, hi=1.0, unit="s")
    max_lag: int = param(lo=1, hi=1000)
    still_rad_s: float = param(lo=0.0, lo_open=True, hi=10.0, unit="rad/s")  # stuck at start

    def __post_init__(self) -> None:
        validate(self, "identify.check")


def _accel(rec: Recording) -> np.ndarray | None:
    """The load's acceleration per period from the stage: its velocity's increments, or its
    position's second derivative; None where the stage logged neither (the accelerometer
    alone would integrate to a drifting height)."""
    d, ts = rec.data, rec.sample_time_s
    if "load_velocity_m_s" in d and np.isfinite(d["load_velocity_m_s"]).all():
        v = d["load_velocity_m_s"].to_numpy()
        return np.append(np.diff(v), 0.0) / ts
    if "load_position_m" in d and np.isfinite(d["load_position_m"]).all():
        return derivative(d["load_position_m"].to_numpy(), ts, 2, 0.015)
    return None


def replay(rec: Recording, rig: RigConfig, simulator: SimSettings, still_rad_s: float,
           ripple_seeds: tuple[int, ...] = ()) -> dict | None:
    """The recording's force sensor reading and drum speed as ``rig``'s plant predicts them
    when it is driven as the recording was; None where the recording cannot be replayed.
    With ``ripple_seeds``, also the force sensor's reading with ``rig``'s ripple noise on,
    one realisation per seed (``tension_rippled_n``, (seeds, samples))."""
    accel = _accel(rec)
    if accel is None or "current_a" not in rec.data:
        return None
    d, ts = rec.data, rec.sample_time_s
    rippled = rig.at_mass(rec.load_mass_kg)
    p = rippled.replace(ripple=dataclasses.replace(rippled.ripple, noise_power=0.0))  # the
    # model's deterministic part: no ripple noise
    computed = ("controller_voltage_v" in d and np.isfinite(d["controller_voltage_v"]).all())
    volts = d["controller_voltage_v" if computed else "voltage_v"].to_numpy()
    loop = p.loop if computed else p.loop.replace(delay_periods=0.0)
    p, rippled = p.replace(loop=loop), rippled.replace(loop=loop)
    omega = d["drum_velocity_rad_s"].to_numpy()
    start = StartState(
        current_a=float(d["current_a"].iloc[0]), drum_velocity_rad_s=float(omega[0]),
        drum_angle_rad=float(p.rod_length_m * d["rod_angle_rad"].iloc[0]
                             / p.motor.drum_radius_m),
        load_velocity_m_s=float(d["load_velocity_m_s"].iloc[0]) if "load_velocity_m_s" in d
        else 0.0,
        force_sensor_n=float(d["tension_n"].iloc[0] - p.weight_n),
        accel_sensor_m_s2=float(d["load_accel_m_s2"].iloc[0]) if "load_accel_m_s2" in d
        else 0.0,
        voltage_v=float(volts[0]), stuck=bool(abs(omega[0]) < still_rad_s))
    n = len(d)
    scenario = Scenario("replay", n * ts, (AccelTable(accel, ts),), start=start,
                        static_until_s=n * ts)
    controller = Controller("replay", PIDGains(0.0, 0.0, 0.0), ts, replay_v=volts)
    r = simulate([p, *[rippled] * len(ripple_seeds)], controller, scenario,
                 [0, *ripple_seeds], signals=["tension_measured_n", "drum_velocity_rad_s"],
                 settings=simulator)
    return {"time_s": r.time_s, "tension_recorded_n": d["tension_n"].to_numpy(),
            "tension_predicted_n": r["tension_measured_n"][0],
            "tension_rippled_n": r["tension_measured_n"][1:],
            "speed_recorded_rad_s": omega, "speed_predicted_rad_s": r["drum_velocity_rad_s"][0],
            "voltage_v": volts}


def fit_pct(recorded: np.ndarray, predicted: np.ndarray) -> float | None:
    """NRMSE fit, %: 100 (1 - |y - y_hat| / |y - mean y|); None where the replay diverged."""
    if not np.all(np.isfinite(predicted)):
        return None
    spread = np.linalg.norm(recorded - recorded.mean())
    return float(100.0 * (1.0 - np.linalg.norm(recorded - predicted) / spread)) if spread \
        else None


def ripple_error(trace: dict) -> dict:
    """The error a right model makes (the ripple's, N: the mean norm of the rippled replays'
    difference from the deterministic one), the fit it reaches, and the model's error over
    it; None each where there is no ripple or the replay diverged."""
    y, y_hat = trace["tension_recorded_n"], trace["tension_predicted_n"]
    rippled = trace["tension_rippled_n"]
    if not (len(rippled) and np.all(np.isfinite(rippled)) and np.all(np.isfinite(y_hat))):
        return {"ripple_error_n": None, "fit_tension_pct_ripple_only": None,
                "error_over_ripple": None}
    ripple_n = float(np.mean(np.linalg.norm(rippled - y_hat, axis=1)))
    spread = np.linalg.norm(y - y.mean())
    return {"ripple_error_n": ripple_n,
            "fit_tension_pct_ripple_only": float(100.0 * (1.0 - ripple_n / spread))
            if spread else None,
            "error_over_ripple": float(np.linalg.norm(y - y_hat) / ripple_n) if ripple_n
            else None}


def _passes(entry: dict, s: CheckSettings) -> bool:
    """A checked recording's tension: its fit at the floor, or its error within
    ``max_error_over_ripple`` of the ripple's."""
    fit, ratio = entry["fit_tension_pct"], entry.get("error_over_ripple")
    return fit is not None and (fit >= s.min_fit_pct or (
        ratio is not None and ratio <= s.max_error_over_ripple))


def _blocks(x: np.ndarray, size: int) -> np.ndarray:
    n = len(x) // size
    return x[:n * size].reshape(n, size).mean(axis=1)


def residual_tests(trace: dict, s: CheckSettings, sample_time_s: float) -> dict:
    """Ljung-Box whiteness of the drum speed's error and its correlation with the voltage's
    increments, over ``max_lag`` lags of the ``decimate_s`` averages: p-values."""
    import scipy.stats  # 0.6 s to import: only where it is used
    size = max(1, round(s.decimate_s / sample_time_s))
    e = _blocks(trace["speed_recorded_rad_s"] - trace["speed_predicted_rad_s"], size)
    du = _blocks(np.diff(trace["voltage_v"], prepend=trace["voltage_v"][0]), size)
    if not np.all(np.isfinite(e)) or len(e) <= 2 * s.max_lag:
        return {"whiteness_p": None, "input_correlation_p": None}
    e, du = e - e.mean(), du - du.mean()
    n, lags = len(e), range(1, s.max_lag + 1)
    rho = np.array([e[k:] @ e[:-k] for k in lags]) / (e @ e)
    q = n * (n + 2) * np.sum(rho**2 / (n - np.array(lags)))
    scale = np.sqrt((e @ e) * (du @ du)) or 1.0
    cross = np.array([e[k:] @ du[:n - k] for k in range(s.max_lag + 1)]) / scale
    return {"whiteness_p": float(scipy.stats.chi2.sf(q, s.max_lag)),
            "input_correlation_p": float(scipy.stats.chi2.sf(n * np.sum(cross**2),
                                                              s.max_lag + 1))}


def check_model(recs: list[Recording], identified: RigConfig, configured: RigConfig,
                simulator: SimSettings, s: CheckSettings,
                refit: Callable[[list[Recording]], RigConfig]) -> tuple[dict, pd.DataFrame]:
    """The model check of a day (its document for identified.json) and the traces for the
    report (decimated to ``decimate_s``). ``refit(recs)`` identifies the rig from other
    recordings (for the held-out predictions)."""
    checkable = [r for r in recs if r.experiment in EXPERIMENTS]
    entries, frames = [], []
    for rec in checkable:
        trace = replay(rec, identified, simulator, s.still_rad_s, RIPPLE_SEEDS)
        if trace is None:
            entries.append({"recording": rec.path.name, "checked": False,
                            "why": "no stage velocity or position, or no current"})
            continue
        entry = {"recording": rec.path.name, "checked": True,
                 "fit_tension_pct": fit_pct(trace["tension_recorded_n"],
                                            trace["tension_predicted_n"]),
                 "fit_speed_pct": fit_pct(trace["speed_recorded_rad_s"],
                                          trace["speed_predicted_rad_s"]),
                 **ripple_error(trace), **residual_tests(trace, s, rec.sample_time_s)}
        configured_trace = replay(rec, configured, simulator, s.still_rad_s)
        entry["fit_speed_pct_configured"] = fit_pct(configured_trace["speed_recorded_rad_s"],
                                                    configured_trace["speed_predicted_rad_s"])
        entry["fit_tension_pct_configured"] = fit_pct(
            configured_trace["tension_recorded_n"], configured_trace["tension_predicted_n"])
        others = [r for r in recs if r is not rec]
        held = (replay(rec, refit(others), simulator, s.still_rad_s)
                if sum(r.experiment in EXPERIMENTS for r in others) else None)
        entry["fit_tension_pct_held_out"] = None if held is None else fit_pct(
            held["tension_recorded_n"], held["tension_predicted_n"])
        entry["fit_speed_pct_held_out"] = None if held is None else fit_pct(
            held["speed_recorded_rad_s"], held["speed_predicted_rad_s"])
        entries.append(entry)
        size = max(1, round(s.decimate_s / rec.sample_time_s))
        frames.append(pd.DataFrame({"recording": rec.path.name, **{
            k: trace[k][::size] for k in ("time_s", "tension_recorded_n", "tension_predicted_n",
                                          "speed_recorded_rad_s", "speed_predicted_rad_s")}}))

    failing = [e["recording"] for e in entries if e["checked"] and not _passes(e, s)]
    doc = {"floor_pct": s.min_fit_pct, "max_error_over_ripple": s.max_error_over_ripple,
           "passed": not failing, "failing": failing, "recordings": entries}
    return doc, (pd.concat(frames) if frames else pd.DataFrame())
