"""The review gates of a nightly run: what a table that passed validation needs before it is
deployed without a person looking at it.

Tonight's identified rig must be the rig the history knows: every identified parameter
within ``[nightly] drift_fraction`` of the median of its **reference runs**, compared like
with like (a value identified at one load with the values identified at that same load,
never a 10 kg friction with a 50 kg one; the loop's delay, the same at every load, from the
day's parameters; the ripple's harmonics order by order); and the identified model's check
on recordings it was not fitted to passed (``model_check`` of identified.json, when there).
Otherwise the run "needs review": tuned, validated and reported, not deployed, unless the
operator accepts the drift (``lowg nightly --accept-drift``), which also makes that run the
first of a new reference.

Reference runs: the last ``drift_runs`` runs that passed every gate (status ``passed``),
not rolled back, from the last run whose drift was accepted on (a rig changed on purpose is
compared with itself from then on).
"""

import statistics

from lowg.identify.result import IdentifiedRig, values_of
from lowg.rig.parameters import PARAMETERS

__all__ = ["drift", "drift_line", "harmonic_amplitudes", "identified_values", "load_values",
           "model_check_failures", "reference_runs"]

# The model's parameters are watched (not the ripple's std, sqrt(noise_power / hold time):
# the same change twice), each change against the parameter's drift scale where its value
# may be near zero (the delay against one period: 0.1 -> 0.2 periods is no doubling that
# matters; 0.25 periods is a quarter of a period either way).
WATCHED = {p.name: p for p in PARAMETERS if p.model}


def identified_values(identified: IdentifiedRig) -> dict[str, float]:
    """The values a lowg-identified document identified, by parameter name (at the
    reference load for the load-dependent ones)."""
    return values_of(identified.parameters)


def load_values(identified: IdentifiedRig) -> dict[str, dict[str, float]]:
    """Each load's identified values, ``{"<kg>": {name: value}}`` (``loads`` of a
    lowg-identified/2 document; a /1 document of one load has none)."""
    return {f"{mass:g}": values_of(params) for mass, params in identified.loads}


def harmonic_amplitudes(identified: IdentifiedRig) -> dict[str, float] | None:
    """The ripple's harmonics, ``{"<order>": amplitude N m}``; None when the day could not
    resolve harmonics (its ripple power has no interval: the sliding spanned under the two
    drum revolutions that tell an angle-locked ripple from friction, docs/identify.md)."""
    found = {str(h["order"]): h["amplitude_nm"] for h in identified.ripple_harmonics}
    power = identified.parameters.get("ripple.noise_power")
    resolved = bool(found) or bool(power and power.identified and power.ci95)
    return found if resolved else None


def reference_runs(history: list[dict], n_runs: int) -> list[dict]:
    """The history rows tonight is compared with (oldest first; see the module's text)."""
    trusted = [h for h in history if h["status"] == "passed" and not h["rolled_back"]]
    start = max((i for i, h in enumerate(trusted) if h["accepted_drift"]), default=0)
    return trusted[start:][-n_runs:]


def _flag(name: str, load: str | None, value: float, past: list[float], fraction: float
          ) -> list[dict]:
    """[the drift flag of one value against its past values] or []."""
    if not past:
        return []
    ref = float(statistics.median(past))
    change = abs(value - ref) / max(abs(ref), WATCHED[name].drift_scale)  # identified: ref > 0
    if change <= fraction:
        return []
    return [{"parameter": name, "load_kg": None if load is None else float(load),
             "value": value, "reference": ref, "runs": len(past), "change_fraction": change,
             "threshold": fraction}]


def _harmonic_flags(now: dict[str, float], window: list[dict], fraction: float,
                    floor_nm: float) -> list[dict]:
    """Harmonics order by order, an order a day did not find counting as amplitude 0: the
    change is measured against the larger amplitude (so a harmonic that appears or vanishes
    is a change of 1), and a difference within ``floor_nm`` (the smallest amplitude
    identification reports) is none."""
    past = [h["harmonics"] for h in window if h["harmonics"] is not None]
    if not past:
        return []
    flags = []
    for order in sorted(set(now).union(*past), key=int):
        a = now.get(order, 0.0)
        ref = float(statistics.median(p.get(order, 0.0) for p in past))
        change = abs(a - ref) / max(a, ref)
        if change > fraction and abs(a - ref) > floor_nm:
            flags.append({"parameter": f"ripple.harmonic.{order}.amplitude_nm", "load_kg": None,
                          "value": a, "reference": ref, "runs": len(past),
                          "change_fraction": change, "threshold": fraction})
    return flags


def drift(identified: IdentifiedRig, history: list[dict], fraction: float, n_runs: int,
          harmonic_floor_nm: float) -> list[dict]:
    """The drift flags of tonight's identified rig against its reference runs (history rows
    of :func:`pipeline.runs.history_row`): ``parameter``, ``load_kg`` (None: not a per-load
    value), ``value``, ``reference`` (the median), ``runs`` (how many), ``change_fraction``,
    ``threshold``."""
    window = reference_runs(history, n_runs)
    if not window:
        return []
    flags: list[dict] = []
    loads = load_values(identified)
    per_load = {name for values in loads.values() for name in values}
    for load, values in loads.items():
        for name, value in values.items():
            if name in WATCHED:
                flags += _flag(name, load, value, [h["loads"][load][name] for h in window
                                                   if name in h["loads"].get(load, {})],
                               fraction)
    for name, value in identified_values(identified).items():
        if name not in per_load and name in WATCHED:
            flags += _flag(name, None, value, [h["parameters"][name] for h in window
                                               if name in h["parameters"]], fraction)
    harmonics = harmonic_amplitudes(identified)
    if harmonics is not None:
        flags += _harmonic_flags(harmonics, window, fraction, harmonic_floor_nm)
    return flags


def drift_line(flag: dict) -> str:
    """One drift flag as a line of the verdict and the terminal."""
    at = "" if flag["load_kg"] is None else f" at {flag['load_kg']:g} kg"
    return (f"{flag['parameter']}{at}: {flag['value']:.4g} is {flag['change_fraction']:.0%} off "
            f"{flag['reference']:.4g}, the median of {flag['runs']} reference run"
            f"{'s' if flag['runs'] > 1 else ''} (threshold {flag['threshold']:.0%})")


def model_check_failures(identified: IdentifiedRig) -> list[str]:
    """Why the identified model's check on held-out recordings failed (identified.json
    ``model_check``, as identify.model_check writes it: ``passed`` false, the ``failing``
    recordings and each one's figures), a line per failing recording; [] when it passed or
    the document has no check."""
    check = identified.model_check
    if not isinstance(check, dict) or check.get("passed") is not False:
        return []
    figures = {e.get("recording"): e for e in check.get("recordings", []) if isinstance(e, dict)}
    lines = []
    for name in check.get("failing", []):
        e = figures.get(name, {})
        fit, ratio = e.get("fit_tension_pct"), e.get("error_over_ripple")
        lines.append(f"model check: {name}: the identified model's tension fit "
                     f"{_pct(fit)} (floor {_pct(check.get('floor_pct'))}), its error "
                     f"{_times(ratio)} the ripple's ({_times(check.get('max_error_over_ripple'))}"
                     " allowed)")
    return lines or [
        "model check: the identified model failed its check on recordings it was not fitted "
        "to (identified.json model_check.passed is false)"]


def _pct(x) -> str:
    return "?" if not isinstance(x, int | float) else f"{x:.3g} %"


def _times(x) -> str:
    return "? times" if not isinstance(x, int | float) else f"{x:.3g} times"
