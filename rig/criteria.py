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

A judged case is run over several noise realisations (the sensors' noise and the ripple's
random part), and its figure for each metric is a quantile over them (the 95th percentile
by default, ``[validate] quantile``): the order statistic, with a distribution-free 95 %
interval from the binomial law (:func:`case_statistics`). A realisation that diverges fails
the case whatever the others do. In the stress set's cases the peak limit is widened by
``stress_band_factor`` (:meth:`Criteria.widened`).
"""

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .metrics import settling_time_s, steady_error

__all__ = ["METRICS", "SCENARIOS", "Criteria", "broken_together", "case_metrics",
           "case_statistics", "failures", "realisation_seeds", "union_failures"]

SCENARIOS = ("paper", "sweep", "step")  # the judged scenarios, by the names reports use
METRICS = ("peak_error_n", "rms_error_n", "settle_1n_s", "settle_band_s", "settle_fraction_s",
           "steady_error_n")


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

    def widened(self, factor: float) -> "Criteria":
        """These criteria with the peak limit ``factor`` times wider (the stress set's)."""
        return dataclasses.replace(
            self, fluctuation_n=factor * self.fluctuation_n,
            fluctuation_fraction_at_max_load=factor * self.fluctuation_fraction_at_max_load)


def realisation_seeds(seed: int, scenario: str, n: int) -> list[int]:
    """The noise seeds of a judged case's ``n`` realisations, from the configured seed and
    the scenario: the same for every row, stress case and controller (common random
    numbers, so that controllers are compared on the same noise)."""
    ss = np.random.SeedSequence([seed, SCENARIOS.index(scenario)])
    return [int(v) for v in ss.generate_state(n, np.uint32)]


def _order_statistic(values: np.ndarray, k: int) -> float | None:
    """The k-th smallest of ``values`` (1-based), None outside 1..n or where infinite."""
    if not 1 <= k <= len(values):
        return None
    return _finite(np.sort(values)[k - 1])


def case_statistics(runs: Sequence[Mapping[str, float | None]], quantile: float
                    ) -> dict:
    """A judged case's figures over its realisations (each a :func:`case_metrics` dict):
    per metric the ``quantile`` as an order statistic (the ceil(q n)-th smallest; a
    settling that never happens counts as infinite, the steady error by its size) and,
    under ``ci95``, the distribution-free 95 % interval of that quantile (order statistics
    from the binomial law; None where the realisations cannot bound it: with 32 of them the
    95th percentile has no upper bound below the largest); ``realisations`` and how many
    ``diverged``. Any divergence: every figure None."""
    import scipy.stats  # 0.6 s to import: only where it is used
    n = len(runs)
    diverged = sum(r["rms_error_n"] is None for r in runs)
    out: dict = {"realisations": n, "diverged": diverged, "quantile": quantile}
    if diverged:
        return out | dict.fromkeys(METRICS) | {"ci95": {k: [None, None] for k in METRICS}}
    k = max(1, math.ceil(quantile * n))
    lo = int(scipy.stats.binom.ppf(0.025, n, quantile))  # P(B <= lo - 1) <= 2.5 %
    hi = int(scipy.stats.binom.ppf(0.975, n, quantile)) + 1
    out["ci95"] = {}
    for name in METRICS:
        v = np.array([np.inf if r[name] is None else abs(r[name]) if name == "steady_error_n"
                      else r[name] for r in runs], float)
        out[name] = _order_statistic(v, k)
        out["ci95"][name] = [_order_statistic(v, lo), _order_statistic(v, hi)]
    return out


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def case_metrics(error_n: np.ndarray, time_s: np.ndarray, scenario: str, start_s: float,
                 weight_n: float, fraction: float, band_n: float = 1.0
                 ) -> dict[str, float | None]:
    """Peak, RMS, settling into +-1 N, into the case's band +-``band_n`` (the criteria's
    ``fluctuation_n``: 1 N, or the stress set's wider band) and into +-fraction m g, steady
    error of one averaged error trace, N and s (a settling that never happens, or a diverged
    run: None)."""
    if not np.all(np.isfinite(error_n)):
        return dict.fromkeys(METRICS)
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
            "settle_band_s": _finite(settling_time_s(error_n, time_s, band_n, after_s=start_s)),
            "settle_fraction_s": _finite(settling_time_s(error_n, time_s, fraction * weight_n,
                                                         after_s=start_s)),
            "steady_error_n": steady_error(error_n, time_s)}


def failures(m: Mapping[str, float | None], scenario: str, mass_kg: float, weight_n: float,
             c: Criteria) -> list[str]:
    """What a judged run, or a case's figures over its realisations
    (:func:`case_statistics`), breaks: each as a phrase naming the metric and the limit."""
    if m.get("diverged"):
        return [f"diverged in {m['diverged']} of {m['realisations']} realisations"]
    if m["rms_error_n"] is None:
        return ["diverged"]
    limit = c.peak_limit_n(mass_kg, weight_n)
    settle = m.get("settle_band_s", m["settle_1n_s"])  # into the case's band (/2: into 1 N)
    band = f"{c.fluctuation_n:.3g} N"
    out = []
    if scenario == "step":
        if abs(m["steady_error_n"]) > limit:
            out.append(f"steady error {_beyond(m['steady_error_n'], limit)}")
        if settle is None or settle > c.step_settle_s:
            out.append(f"settling into {band} {_s(settle)} beyond {c.step_settle_s:g} s")
        return out
    if m["peak_error_n"] is None or m["peak_error_n"] > limit:
        out.append("peak error none" if m["peak_error_n"] is None
                   else f"peak error {_beyond(m['peak_error_n'], limit)}")
    if scenario == "paper" and (settle is None or settle > c.decay_s):
        out.append(f"disturbance decayed into {band} {_s(settle)} beyond {c.decay_s:g} s")
    return out


def broken_together(figures: Sequence[Mapping]) -> list[int]:
    """The realisations broken in any of a plant's scenarios (each a :func:`case_statistics`
    dict with ``broken_realisations``), in order."""
    return sorted(set().union(*(m.get("broken_realisations", ()) for m in figures)))


def union_failures(figures: Sequence[Mapping], quantile: float) -> list[str]:
    """What a plant's nominal promise breaks over its scenarios together (each a
    :func:`case_statistics` dict with ``broken_realisations``, :meth:`rig.judge.Judge.run`):
    a realisation of the night is broken where any of its scenarios breaks a criterion, and
    as many may be broken as the quantile's order statistic leaves above it (1 of 32 at
    the 95th percentile). Each scenario's figure within its limit does not make that: three
    scenarios each at their 95th percentile may break up to three realisations in 32."""
    n = min((m.get("realisations") or 0) for m in figures) if figures else 0
    if not n or any("broken_realisations" not in m for m in figures):
        return []
    broken = broken_together(figures)
    allowed = n - max(1, math.ceil(quantile * n))
    if len(broken) <= allowed:
        return []
    return [f"{len(broken)} of {n} realisations break a criterion in some scenario, "
            f"{allowed} allowed"]


def _s(t: float | None) -> str:
    return "never" if t is None else f"after {t:.3g} s"


def _beyond(value_n: float, limit_n: float) -> str:
    """'<value> N beyond <limit> N', the value with the digits that tell it from the limit
    (3 significant, up to 6: 1.0004 N beyond 1 N, not 1 N beyond 1 N)."""
    digits = 3
    while digits < 6 and f"{abs(value_n):.{digits}g}" == f"{limit_n:.{digits}g}":
        digits += 1
    return f"{value_n:.{digits}g} N beyond {limit_n:.3g} N"
