"""The report's first screen: the verdict and why, the table by load, what changed.

Everything here is read from the run folder's documents (validation.json, gains.json,
identified.json, context.json) and the validation traces; nothing is recomputed.
"""

import math
from dataclasses import dataclass

import numpy as np

from lowg.identify.result import IdentifiedRig, values_of

from ._cells import DIVERGED, NA, e, metric, num, pct, settle, table
from .validate import JUDGED

__all__ = ["Limits", "by_load", "case_key", "changes", "onset", "why", "worst_first"]

BAND, BAND_MAX = "#1a7f37", "#8250df"  # the +-1 N band, the 0.2 % band at the largest load
GAIN_KEYS = {"kp_v_per_nm": "k_p", "ki_v_per_nm_s": "k_i", "kd_v_s_per_nm": "k_d",
             "derivative_filter_s": "derivative filter", "eta_p": "eta_p", "eta_i": "eta_i",
             "eta_d": "eta_d", "dead_zone_n": "dead zone", "ff_accel_v_s2_per_m": "FF accel",
             "ff_velocity_v_s_per_m": "FF velocity"}


def case_key(key: str) -> tuple[float, str]:
    """``"30kg/paper"`` (or ``30kg`` and a scenario) in load order."""
    mass, _, rest = key.partition("kg")
    return float(mass), rest


@dataclass(frozen=True)
class Limits:
    """The validation's criteria and margin limits, and the peak limit of each load (the
    0.2 % of m g at the largest load needs g: the step cases give it exactly, their error
    starting at -m g)."""

    validation: dict
    gravity_m_s2: float | None

    @classmethod
    def of(cls, validation: dict | None, cases: dict) -> "Limits":
        g = [-by[c]["tension_error_n"][0] / case_key(mass)[0]
             for (mass, scenario), by in cases.items() if scenario == "step"
             for c in by if "tension_error_n" in by[c]]
        return cls(validation or {}, float(np.median(g)) if g else None)

    @property
    def criteria(self) -> dict:
        return self.validation.get("criteria") or {}

    def peak_n(self, mass_kg: float, stress: str = "nominal") -> float | None:
        """The largest peak error allowed at this load, N (rig.criteria's rule), in the
        case ``stress`` (the stress set's wider by ``stress_band_factor``)."""
        c = self.criteria
        if "fluctuation_n" not in c:
            return None
        wider = 1.0 if stress in ("nominal", "halfway") else c.get("stress_band_factor", 1.0)
        if mass_kg >= c.get("max_load_kg", math.inf) and self.gravity_m_s2:
            return wider * min(c["fluctuation_n"], c["fluctuation_fraction_at_max_load"]
                               * mass_kg * self.gravity_m_s2)
        return wider * c["fluctuation_n"]

    def max_load_band_n(self) -> float | None:
        c = self.criteria
        if not (self.gravity_m_s2 and "max_load_kg" in c):
            return None
        return c["fluctuation_fraction_at_max_load"] * c["max_load_kg"] * self.gravity_m_s2

    def bands(self, mass_kg: float | None) -> list[tuple[float, str, str]]:
        """(level N, colour, dash) of the bands to draw: +-fluctuation_n, and the 0.2 %
        band of the largest load (drawn on every load's plot, as the rig's requirement)."""
        out = []
        if "fluctuation_n" in self.criteria:
            out.append((self.criteria["fluctuation_n"], BAND, "dash"))
        band = self.max_load_band_n()
        if band is not None:
            out.append((band, BAND_MAX, "dot"))
        return out

    def bands_text(self) -> str:
        c = self.criteria
        parts = []
        if "fluctuation_n" in c:
            parts.append(f"±{c['fluctuation_n']:g} N at every load (green, dashed)")
        band = self.max_load_band_n()
        if band is not None:
            parts.append(f"±{100 * c['fluctuation_fraction_at_max_load']:g} % of m g at "
                         f"{c['max_load_kg']:g} kg, {band:.3g} N (purple, dotted)")
        return ", ".join(parts) or "not available"

    def nominal(self, mass_kg: float, scenario: str, controller: str = JUDGED) -> dict | None:
        return next((c for c in self.validation.get("cases", [])
                     if c["mass_kg"] == mass_kg and c["scenario"] == scenario
                     and c["controller"] == controller
                     and c.get("stress", "nominal") == "nominal"), None)

    def tightness(self, case: dict) -> float:
        """How close a judged case is to its limits (1: at a limit; inf: diverged)."""
        m, c = case["metrics"], self.criteria
        limit = self.peak_n(case["mass_kg"], case.get("stress", "nominal"))
        if m.get("rms_error_n") is None or limit is None:
            return math.inf if m.get("rms_error_n") is None else 0.0
        if case["scenario"] == "step":
            s = m.get("settle_1n_s")
            return max(math.inf if s is None else s / c.get("step_settle_s", math.inf),
                       abs(m.get("steady_error_n") or 0.0) / limit)
        ratio = math.inf if m.get("peak_error_n") is None else m["peak_error_n"] / limit
        if case["scenario"] == "paper":
            s = m.get("settle_1n_s")
            ratio = max(ratio, math.inf if s is None else s / c.get("decay_s", math.inf))
        return ratio

    def case_label(self, mass: str, scenario: str) -> str:
        """The menu label of a case: its judged figure against its limit."""
        case = self.nominal(case_key(mass)[0], scenario)
        if case is None:
            return "not judged"
        m, mass_kg = case["metrics"], case["mass_kg"]
        if m.get("rms_error_n") is None:
            return DIVERGED
        verdict = "pass" if case.get("passed") else "FAIL"
        if scenario == "step":
            limit_s = self.criteria.get("step_settle_s", "?")
            return f"settles in {settle(m)} s of {limit_s} ({verdict})"
        limit = self.peak_n(mass_kg)
        return f"peak {metric(m.get('peak_error_n'))} of {num(limit)} N ({verdict})"


def worst_first(cases: dict, validation: dict | None, limits: Limits) -> list:
    """The traced cases, the one nearest to (or furthest past) its limit first."""
    def score(item) -> float:
        (mass, scenario), _ = item
        case = limits.nominal(case_key(mass)[0], scenario)
        return -limits.tightness(case) if case else 0.0
    return sorted(cases.items(), key=score)


def onset(by_controller: dict, scenario: str) -> float | None:
    """The disturbance's onset, s: the first sample where any controller's error leaves 0
    (every validation case starts at rest); the step's at its start."""
    first = []
    for signals in by_controller.values():
        t, err = signals.get("time_s"), signals.get("tension_error_n")
        if t is None or err is None or not len(t):
            continue
        if scenario == "step":
            return float(t[0])
        moved = np.flatnonzero(err != 0.0)
        if len(moved):
            first.append(float(t[moved[0]]))
    return min(first) if first else None


def _where(case: dict) -> str:
    return f"{case['mass_kg']:g} kg {case.get('stress', 'nominal')} {case['scenario']}"


def why(validation: dict, limits: Limits) -> str:
    """Why the table passed (by how much, against each criterion) or failed (which cases)."""
    if validation.get("passed"):
        return ("<h3>Passed, by these margins</h3><p class=\"muted\">The tightest case of "
                "each criterion; loop margins: the worst the learned gains may reach.</p>") + \
            _headroom(validation, limits)
    return (_reach(validation) + "<h3>Failed: what broke, by load</h3>"
            + _failures(validation, limits))


def _reach(validation: dict) -> str:
    """What the rig can reach with the table (a failed validation's ``reach``): per load
    the band held nominal and in the worst stress case, and the nominal band with the
    ripple, friction or one period of delay taken away; the effect that limits it."""
    reach = validation.get("reach") or []
    if not reach:
        return ""
    names = list(reach[0]["without"])
    rows = [[f"{r['mass_kg']:g} kg", _peak(r["band_nominal_n"]), num(r["limit_n"]),
             _peak(r["band_stress_n"]), e(r["worst_stress_case"]),
             *(_peak(r["without"].get(k)) for k in names), e(r["limited_by"] or "-")]
            for r in reach]
    return ("<h3>What the rig can reach</h3><p class=\"muted\">The band this table holds "
            "(the 95th-percentile 10 ms peak over the realisations, N), nominal and in the "
            "worst stress case, and the nominal band with each effect taken away in turn "
            "(same table, same realisations): the one that narrows it most limits it.</p>"
            + table(["load", "nominal", "limit", "worst stress", "where",
                     *(f"without {k}" for k in names), "limited by"], rows))


def _settled(case: dict) -> float | None:
    """The settling a case is judged on: into its band (validation /3), or into 1 N."""
    m = case["metrics"]
    return m.get("settle_band_s", m.get("settle_1n_s"))


def _headroom(validation: dict, limits: Limits) -> str:
    c, ml = limits.criteria, validation.get("margin_limits") or {}
    judged = [x for x in validation.get("cases", []) if x.get("judged")]
    rows = []

    def add(what: str, cases: list, value, limit, unit: str, *, below: bool = True) -> None:
        """The tightest of ``cases`` by value(case) against limit(case)."""
        pairs = [(value(x), limit(x), x) for x in cases]
        pairs = [p for p in pairs if p[0] is not None and p[1] is not None]
        if not pairs:
            return
        v, lim, x = max(pairs, key=lambda p: (p[0] / p[1]) if below else (p[1] / p[0]))
        spare = lim - v if below else v - lim
        rows.append([what, f"{v:.3g} {unit}", f"{'≤' if below else '≥'} {lim:.3g} {unit}",
                     f"{spare:.3g} {unit}", (x if isinstance(x, str) else _where(x), "note")])

    peak = [x for x in judged if x["scenario"] in ("paper", "sweep")]
    add("peak error", peak, lambda x: x["metrics"].get("peak_error_n"),
        lambda x: limits.peak_n(x["mass_kg"], x.get("stress", "nominal")), "N")
    top = c.get("max_load_kg")
    if limits.max_load_band_n() is not None:
        add(f"peak error at {top:g} kg (0.2 % band)", [x for x in peak if x["mass_kg"] >= top],
            lambda x: x["metrics"].get("peak_error_n"),
            lambda x: limits.peak_n(x["mass_kg"], x.get("stress", "nominal")), "N")
    add("disturbance back inside the band", [x for x in judged if x["scenario"] == "paper"],
        lambda x: _settled(x), lambda x: c.get("decay_s"), "s")
    step = [x for x in judged if x["scenario"] == "step"]
    add("step: inside the band", step, _settled, lambda x: c.get("step_settle_s"), "s")
    add("step: steady error", step, lambda x: abs(x["metrics"].get("steady_error_n") or 0.0),
        lambda x: limits.peak_n(x["mass_kg"], x.get("stress", "nominal")), "N")
    margins = [(m.get("worst") or m.get("start") or {}, m) for m in validation.get("margins", [])]
    for key, name, lim, below in (
            ("gain_margin", "gain margin", "min_gain_margin", False),
            ("phase_margin_deg", "phase margin", "min_phase_margin_deg", False),
            ("delay_margin_periods", "delay margin", "min_delay_margin_periods", False),
            ("sensitivity_peak", "sensitivity peak M_s", "max_sensitivity_peak", True)):
        unit = {"phase_margin_deg": "deg", "delay_margin_periods": "periods"}.get(key, "")
        add(name, [f"{m['mass_kg']:g} kg" for _, m in margins],
            lambda x, key=key: next((w.get(key) for w, m in margins
                                     if f"{m['mass_kg']:g} kg" == x), None),
            lambda x, lim=lim: ml.get(lim), unit, below=below)
    rob = validation.get("robustness") or []
    add("robustness pass rate", [f"{r['mass_kg']:g} kg, {r['scenario']}" for r in rob],
        lambda x: 100 * next(r["pass_rate"] for r in rob
                             if f"{r['mass_kg']:g} kg, {r['scenario']}" == x),
        lambda x: 100 * c["min_pass_rate"] if "min_pass_rate" in c else None, "%", below=False)
    if not rows:
        return NA
    return table(["criterion", "tightest", "limit", "to spare", "where"], rows)


def _failures(validation: dict, limits: Limits) -> str:
    """The failures grouped by load: how many judged cases broke what, the worst one, the
    margins and the robustness; the full list below, collapsed."""
    loads: dict[float, list[str]] = {}
    failing = [x for x in validation.get("cases", []) if x.get("judged") and x.get("failures")]
    judged = [x for x in validation.get("cases", []) if x.get("judged")]
    for mass in sorted({x["mass_kg"] for x in failing}):
        mine = [x for x in failing if x["mass_kg"] == mass]
        worst = max(mine, key=limits.tightness)
        stresses = list(dict.fromkeys(x.get("stress", "nominal") for x in mine))
        scen = list(dict.fromkeys(x["scenario"] for x in mine))
        n = sum(1 for x in judged if x["mass_kg"] == mass)
        loads.setdefault(mass, []).append(
            f"{len(mine)} of {n} judged cases ({', '.join(stresses)}; {', '.join(scen)}); the "
            f"worst: {'; '.join(worst['failures'])} ({worst.get('stress', 'nominal')}, "
            f"{worst['scenario']})")
    for m in validation.get("margins", []):
        if m.get("failures"):
            loads.setdefault(m["mass_kg"], []).append("margins: " + "; ".join(m["failures"]))
    rate = (limits.criteria.get("min_pass_rate") or 0) * 100
    for mass in sorted({r["mass_kg"] for r in validation.get("robustness", [])
                        if not r.get("passed")}):
        bad = [r for r in validation["robustness"] if r["mass_kg"] == mass and not r["passed"]]
        loads.setdefault(mass, []).append(
            "robustness: " + ", ".join(f"{r['scenario']} {100 * r['pass_rate']:.0f} %" for r in bad)
            + f" of {bad[0].get('n', '?')} plants pass (needs {rate:.0f} %)")
    items = "".join(f"<li><b>{mass:g} kg</b>: {e('; '.join(lines))}</li>"
                    for mass, lines in sorted(loads.items()))
    every = validation.get("failures", [])
    return (f"<ul>{items}</ul><details><summary>All {len(every)} failures</summary><ul>"
            + "".join(f"<li>{e(f)}</li>" for f in every) + "</ul></details>")


def by_load(validation: dict | None, limits: Limits) -> str:
    """One row per load: the nominal judged figures, tuned against the paper's PID, the
    learned gains' worst margins, the robustness, the load's verdict."""
    if not validation or not validation.get("cases"):
        return NA
    masses = sorted({x["mass_kg"] for x in validation["cases"]
                     if x.get("stress", "nominal") == "nominal"})
    margins = {m["mass_kg"]: m for m in validation.get("margins", [])}
    rob = validation.get("robustness", [])
    rows = []
    for mass in masses:
        limit = limits.peak_n(mass)
        row = [f"{mass:g}", num(limit)]
        for scenario, key in (("paper", "peak_error_n"), ("sweep", "peak_error_n"),
                              ("paper", "rms_error_n"), ("paper", "settle_1n_s"),
                              ("step", "settle_1n_s")):
            tuned, pid = (limits.nominal(mass, scenario, c) or {"metrics": {}}
                          for c in (JUDGED, "pid"))
            row.append(_pair(tuned["metrics"], pid["metrics"], key))
            if key == "peak_error_n" and limit is not None and (
                    tuned["metrics"].get("peak_error_n") or 0) > limit:
                row[-1] = (row[-1], "fail")
        worst = (margins.get(mass) or {}).get("worst") or {}
        row += [metric(worst.get(k)) for k in ("gain_margin", "phase_margin_deg",
                                               "delay_margin_periods", "sensitivity_peak")]
        rates = [r["pass_rate"] for r in rob if r["mass_kg"] == mass]
        row.append(pct(100 * min(rates)) if rates else "—")
        fails = [f for x in validation["cases"] if x["mass_kg"] == mass and x.get("judged")
                 for f in x.get("failures", [])]
        fails += (margins.get(mass) or {}).get("failures", [])
        fails += [r["scenario"] for r in rob if r["mass_kg"] == mass and not r.get("passed")]
        row.append(("pass", "pass") if not fails else (f"FAIL ({len(fails)})", "fail"))
        rows.append(row)
    head = ["load (kg)", "peak limit (N)", "paper: peak (N)", "sweep: peak (N)",
            "paper: RMS (N)", "paper: settle 1 N (s)", "step: settle 1 N (s)", "gain",
            "phase (deg)", "delay (periods)", "M_s", "robustness: pass rate", "verdict"]
    return (table(head, rows, groups=[("", 2), ("tuned / paper's PID, nominal plant", 5),
                                      ("margins: the learned gains' worst", 4), ("", 2)])
            + '<p class="muted">"never left": the error stayed inside the band; "never": it '
              "did not settle. Half-way loads and the stress set: details below.</p>")


def _pair(tuned: dict, pid: dict, key: str) -> str:
    def one(m: dict) -> str:
        if not m:
            return "—"
        if m.get("rms_error_n") is None:
            return DIVERGED
        return settle(m, key) if key.startswith("settle") else metric(m.get(key))
    return f"{one(tuned)} / {one(pid)}"


def changes(gains: dict | None, identified: IdentifiedRig | None,
            previous: IdentifiedRig | None, context: dict) -> str:
    """What changed against the deployed table: gains, identified values (``previous``: the
    last passed run's document, where the history row has none), judged peaks, each
    old -> new."""
    old = context.get("deployed_before")
    if not old:
        return "<p>No table was deployed before this run: nothing to compare.</p>"
    if not gains:
        return NA
    items = []
    before = {r["mass_kg"]: r for r in old.get("rows", [])}
    units = gains.get("units", {})
    for key, name in GAIN_KEYS.items():
        moved = [(r["mass_kg"], before[r["mass_kg"]][key], r[key]) for r in gains["rows"]
                 if r["mass_kg"] in before and key in r and key in before[r["mass_kg"]]
                 and not math.isclose(r[key], before[r["mass_kg"]][key], rel_tol=1e-9)]
        if moved:
            items.append(f"{name} ({units.get(key, '?')}): " + ", ".join(
                f"{m:g} kg {num(a)} → {num(b)}" for m, a, b in moved))
    learning = [f"{r['mass_kg']:g} kg {before[r['mass_kg']].get('learning')} → "
                f"{r.get('learning')}" for r in gains["rows"] if r["mass_kg"] in before
                and before[r["mass_kg"]].get("learning") != r.get("learning")]
    if learning:
        items.append("learning: " + ", ".join(learning))
    added = sorted({r["mass_kg"] for r in gains["rows"]} - set(before))
    gone = sorted(set(before) - {r["mass_kg"] for r in gains["rows"]})
    for what, masses in (("rows added", added), ("rows no longer in the table", gone)):
        if masses:
            items.append(f"{what}: " + ", ".join(f"{m:g}" for m in masses) + " kg")
    if not items:
        items.append("gains: none changed")
    history = context.get("history") or []
    then = next((h for h in history if h.get("run_id") == old.get("run_id")), None)
    items += _identified_changes(identified, then, previous)
    now = history[-1] if history else None
    if then and now and then.get("metrics") and now.get("metrics"):
        by_load: dict[float, list[str]] = {}
        keys = [k for k in set(then["metrics"]) & set(now["metrics"])
                if not k.endswith("/step")]  # the step's peak is not judged
        for key in sorted(keys, key=case_key):
            mass, scenario = case_key(key)
            by_load.setdefault(mass, []).append(
                f"{scenario.strip('/')} {_peak(then['metrics'][key])} → "
                f"{_peak(now['metrics'][key])}")
        items += [f"judged peak at {m:g} kg (N): " + ", ".join(v) for m, v in by_load.items()]
    else:
        items.append("judged peaks of the deployed table's run: not available")
    return (f'<p class="muted">Deployed: run {e(old.get("run_id") or "(unknown)")}.</p><ul>'
            + "".join(f"<li>{e(i)}</li>" for i in items) + "</ul>")


def _peak(x) -> str:
    return DIVERGED if x is None else f"{x:.3g}"


def _identified_changes(identified: IdentifiedRig | None, then: dict | None,
                        previous: IdentifiedRig | None) -> list[str]:
    """Identified values that moved beyond tonight's 95 % interval since the deployed
    run (or the last passed one), each old -> new; the rest counted."""
    if not identified:
        return []
    old = (then or {}).get("parameters") or ({} if previous is None else
                                             values_of(previous.parameters))
    if not old:
        return ["identified values of the deployed run: not available"]
    out, within = [], 0
    for name, p in identified.parameters.items():
        if not p.identified or name not in old or p.value is None:
            continue
        new, was, ci = p.value, old[name], p.ci95
        beyond = abs(new - was) > (ci[1] - ci[0]) / 2 if ci else new != was
        if beyond:
            out.append(f"{name}: {num(was)} → {num(new)} {p.unit} "
                       f"({100 * (new - was) / abs(was):+.1f} %)" if was else
                       f"{name}: {num(was)} → {num(new)} {p.unit}")
        else:
            within += 1
    out.append(f"{within} other identified values moved within their 95 % intervals"
               if within else "no other identified value")
    return out
