"""What a gain table must achieve: the validation's criteria, one definition for the
validation stage (which judges) and the tuner (which aims at them).

Metrics of one closed-loop run, on the tension error averaged over a force sensor's
bandwidth (10 ms), from the disturbance on: peak |e|, RMS, settling into +-1 N and into
+-fraction m g, steady error (mean of the last 0.5 s). For the step of the reference to
m g the peak counts from the first time the tension reaches m g (the rise is not an error).
Criteria (defaults from the paper's indicators, data/rig.toml [validate]): the peak within
``fluctuation_n`` at every load and within ``fluctuation_fraction_at_max_load`` of m g at
``max_load_kg`` and above, in the paper's case and the sweep; the paper's case back inside
1 N within ``decay_s``; the step inside 1 N within ``step_settle_s`` with a steady error
inside the same limit.
"""

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .metrics import settling_time_s, steady_error

__all__ = ["SCENARIOS", "Criteria", "case_metrics", "failures"]

SCENARIOS = ("paper", "sweep", "step")  # the judged scenarios, by the names reports use


@dataclass(frozen=True)
class Criteria:
    """The criteria a judged run must meet (the [validate] table's, validated there)."""

    fluctuation_n: float
    fluctuation_fraction_at_max_load: float
    max_load_kg: float
    decay_s: float
    step_settle_s: float

    def peak_limit_n(self, mass_kg: float, weight_n: float) -> float:
        """The largest peak error allowed at this load, N."""
        if mass_kg >= self.max_load_kg:
            return min(self.fluctuation_n, self.fluctuation_fraction_at_max_load * weight_n)
        return self.fluctuation_n


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def case_metrics(error_n: np.ndarray, time_s: np.ndarray, scenario: str, start_s: float,
                 weight_n: float, fraction: float) -> dict[str, float | None]:
    """Peak, RMS, settling into +-1 N and +-fraction m g, steady error of one averaged
    error trace, N and s (a settling that never happens, or a diverged run: None)."""
    if not np.all(np.isfinite(error_n)):
        return {"peak_error_n": None, "rms_error_n": None, "settle_1n_s": None,
                "settle_fraction_s": None, "steady_error_n": None}
    after = time_s >= start_s
    peak_from = after
    if scenario == "step":  # the rise is not an error to judge: from the first arrival on
        arrived = np.nonzero(error_n >= 0.0)[0]
        peak_from = time_s >= (time_s[arrived[0]] if len(arrived) else np.inf)
    e = error_n[after]
    return {"peak_error_n": float(np.max(np.abs(error_n[peak_from]))) if peak_from.any()
            else None,
            "rms_error_n": float(np.sqrt(np.mean(e**2))),
            "settle_1n_s": _finite(settling_time_s(error_n, time_s, 1.0, after_s=start_s)),
            "settle_fraction_s": _finite(settling_time_s(error_n, time_s, fraction * weight_n,
                                                         after_s=start_s)),
            "steady_error_n": steady_error(error_n, time_s)}


def failures(m: Mapping[str, float | None], scenario: str, mass_kg: float, weight_n: float,
             c: Criteria) -> list[str]:
    """What a judged run breaks, each as a phrase naming the metric and the limit."""
    if m["rms_error_n"] is None:
        return ["diverged"]
    limit = c.peak_limit_n(mass_kg, weight_n)
    out = []
    if scenario == "step":
        if abs(m["steady_error_n"]) > limit:
            out.append(f"steady error {_beyond(m['steady_error_n'], limit)}")
        if m["settle_1n_s"] is None or m["settle_1n_s"] > c.step_settle_s:
            out.append(f"settling into 1 N {_s(m['settle_1n_s'])} beyond {c.step_settle_s:g} s")
        return out
    if m["peak_error_n"] is None or m["peak_error_n"] > limit:
        out.append("peak error none" if m["peak_error_n"] is None
                   else f"peak error {_beyond(m['peak_error_n'], limit)}")
    if scenario == "paper" and (m["settle_1n_s"] is None or m["settle_1n_s"] > c.decay_s):
        out.append(f"disturbance decayed into 1 N {_s(m['settle_1n_s'])} beyond {c.decay_s:g} s")
    return out


def _s(t: float | None) -> str:
    return "never" if t is None else f"after {t:.3g} s"


def _beyond(value_n: float, limit_n: float) -> str:
    """'<value> N beyond <limit> N', the value with the digits that tell it from the limit
    (3 significant, up to 6: 1.0004 N beyond 1 N, not 1 N beyond 1 N)."""
    digits = 3
    while digits < 6 and f"{abs(value_n):.{digits}g}" == f"{limit_n:.{digits}g}":
        digits += 1
    return f"{value_n:.{digits}g} N beyond {limit_n:.3g} N"
