"""The report's detail tables (collapsed below the plots): every metric, margin, stress case,
the adaptation's effect, robustness, each row's plant, the identified parameters, the gain
table against the deployed one."""

from lowg.identify.result import IdentifiedRig
from lowg.tune.objective import Objective

from . import validate
from ._cells import DIVERGED, NA, change, e, interval, metric, num, pct, settle, table, text
from .validate import JUDGED

__all__ = ["CONTROLLERS", "LAYERS", "ablation_table", "adaptation_table", "gain_table",
           "margins_table", "metrics_tables", "parameters_table", "plants_table",
           "robustness_table", "stress_table"]

PAPER_DEVIATION_PCT = 60.0  # the paper's improvement over its PID: peak deviation
PAPER_SETTLING_PCT = 50.0  # and settling time
# The validation's controllers (reports.validate.CONTROLLERS) by the names the report uses.
CONTROLLERS = {"pid": "PID (paper)", "pid_ff": "PID + FF", "frozen": "tuned, learning frozen",
               JUDGED: "tuned RBF-PID + FF"}
MARGINS = {"gain_margin": "gain margin", "phase_margin_deg": "phase margin (deg)",
           "delay_margin_periods": "delay margin (periods)", "sensitivity_peak": "M_s"}
METRICS = {"peak_error_n": "peak error (N)", "rms_error_n": "rms error (N)",
           "settle_1n_s": "settle to 1 N (s)", "settle_fraction_s": "settle to fraction (s)",
           "steady_error_n": "steady error (N)"}
# A tuner's score at or above this is a sentinel of divergence, not a figure (tune.objective).
DIVERGED_SCORE_N_S = Objective.divergence_penalty


def _pass(doc: dict) -> tuple[str, str]:
    if doc.get("judged") is False:
        return "not judged", "muted"
    return ("pass", "pass") if doc.get("passed") else ("FAIL", "fail")


def _cells(m: dict) -> list[str]:
    """A case's metrics: a diverged run is that, a settling time reads as settle()."""
    if m.get("rms_error_n") is None:
        return [DIVERGED] * len(METRICS)
    return [settle(m, k) if k.startswith("settle") else metric(m.get(k)) for k in METRICS]


def _improvement(imp: dict, tuned: dict, pid: dict) -> list[str]:
    """The reduction against the PID, where it means one: no % where either run diverged,
    nor a settling "improvement" where either never left the band."""
    if pid.get("rms_error_n") is None:
        return ["PID diverged"] * 2
    if tuned.get("rms_error_n") is None:
        return [DIVERGED] * 2
    settling = pct(imp.get("settling_pct"))
    for who, m in (("tuned", tuned), ("PID", pid)):
        if m.get("settle_1n_s") == 0:
            settling = f"{who} never left 1 N"
            break
    return [pct(imp.get("deviation_pct")), settling]


def metrics_tables(val: dict | None) -> str:
    if not val or not val.get("cases"):
        return NA
    crit = val.get("criteria", {})
    improvement = {(i["mass_kg"], i["scenario"]): i for i in val.get("improvement", [])}
    head = ["scenario", "controller", *METRICS.values(), "verdict", "failures",
            f"deviation vs PID (paper {PAPER_DEVIATION_PCT:g} %)",
            f"settling vs PID (paper {PAPER_SETTLING_PCT:g} %)"]
    parts = ["<p>Criteria: " + e(", ".join(f"{k} {text(x)}" for k, x in crit.items()))
             + ". The nominal plant; only the tuned controller is judged (here and over "
             "the stress set); improvement is its reduction against the paper's PID.</p>"]
    nominal = [c for c in val["cases"] if c.get("stress", "nominal") == "nominal"]
    for mass in sorted({c["mass_kg"] for c in nominal}):
        mine = [c for c in nominal if c["mass_kg"] == mass]
        pid = {c["scenario"]: c["metrics"] for c in mine if c["controller"] == "pid"}
        rows = []
        for c in mine:
            imp = (_improvement(improvement.get((mass, c["scenario"]), {}), c["metrics"],
                                pid.get(c["scenario"], {}))
                   if c["controller"] == JUDGED else ["—", "—"])
            rows.append([c["scenario"], CONTROLLERS.get(c["controller"], c["controller"]),
                         *_cells(c["metrics"]), _pass(c),
                         ("; ".join(c.get("failures", [])), "note"), *imp])
        parts.append(f"<h3>{mass:g} kg</h3>\n" + table(head, rows))
    return "\n".join(parts)


def margins_table(val: dict | None) -> str:
    rows = (val or {}).get("margins")
    if not rows:
        return NA
    limits = val.get("margin_limits") or {}
    head = ["load (kg)", *(f"start: {v}" for v in MARGINS.values()), "crossover (Hz)",
            *(f"learned gains' worst: {v}" for v in MARGINS.values()), "verdict", "failures"]
    body = [[f"{m['mass_kg']:g}", *(metric(m["start"].get(k)) for k in MARGINS),
             metric(m["start"].get("crossover_hz")),
             *(metric((m.get("worst") or {}).get(k)) for k in MARGINS), _pass(m),
             ("; ".join(m.get("failures", [])), "note")] for m in rows]
    return ("<p>The sampled loop as configured (delay, sensor lags) around each row's "
            "starting PID, and the worst over the box the learned gains may reach. Limits: "
            + e(", ".join(f"{k} {v:g}" for k, v in limits.items()))
            + ". An infinite margin shows as never.</p>\n" + table(head, body))


def stress_table(val: dict | None) -> str:
    cases = [c for c in (val or {}).get("cases", [])
             if c.get("judged") and c.get("stress", "nominal") != "nominal"]
    if not cases:
        return NA
    keys = list(dict.fromkeys((c["mass_kg"], c["stress"]) for c in cases))
    by = {(c["mass_kg"], c["stress"], c["scenario"]): c for c in cases}
    head = ["load (kg)", "case", "paper: peak (N)", "paper: settle 1 N (s)",
            "sweep: peak (N)", "step: settle 1 N (s)", "verdict", "failures"]
    rows = []
    for mass, case in keys:
        paper, sweep, step = ((by.get((mass, case, s)) or {}).get("metrics", {})
                              for s in ("paper", "sweep", "step"))
        fails = [f for s in ("paper", "sweep", "step")
                 for f in (by.get((mass, case, s)) or {}).get("failures", [])]
        rows.append([f"{mass:g}", case, metric(paper.get("peak_error_n")), settle(paper),
                     metric(sweep.get("peak_error_n")), settle(step),
                     ("pass", "pass") if not fails else ("FAIL", "fail"),
                     ("; ".join(fails), "note")])
    return ("<p>The tuned controller on each plant of the stress set (and halfway "
            "between rows, the interpolated controller); every case is judged, each on one "
            "realisation of the noise (<code>[validate] seed</code>): a peak near its limit "
            "may pass on one and fail on another (over many: "
            "<code>bench/noise_seeds.py</code>, docs/nightly.md).</p>\n"
            + table(head, rows))


def adaptation_table(val: dict | None, gains: dict | None) -> str:
    entries = (val or {}).get("adaptation")
    if not entries:
        return NA
    head = ["load (kg)", "scenario", "metric", "tuned", "learning frozen",
            "change (tuned - frozen)", "worst over stress: tuned", "frozen"]
    rows, changes = [], []
    for a_load in entries:
        for scenario in ("paper", "sweep"):
            for key in ("peak_error_n", "rms_error_n", "settle_1n_s"):
                a = a_load.get(f"{scenario}_{key}") or {}
                rows.append([f"{a_load['mass_kg']:g}", scenario, METRICS[key],
                             metric(a.get("tuned")), metric(a.get("frozen")),
                             metric(a.get("change")), metric(a.get("worst_tuned")),
                             metric(a.get("worst_frozen"))])
                if key == "peak_error_n" and a.get("change") is not None:
                    changes.append(a["change"])
    fixed = [r["mass_kg"] for r in (gains or {}).get("rows", []) if r.get("learning") == "fixed"]
    if changes and max(abs(c) for c in changes) < 0.01:
        verdict = ("On this plant the adaptation changes the peak error by less than 0.01 N "
                   "at every load: the tuned controller is, in effect, its starting PID with "
                   "feed-forward.")
    elif changes:
        verdict = (f"The adaptation changes the peak error by {min(changes):+.3g} to "
                   f"{max(changes):+.3g} N (negative: better than frozen).")
    else:
        verdict = "No comparison available."
    if fixed:
        verdict += f" Rows with fixed gains (all learning rates 0): {text(fixed)} kg."
    return f"<p>{e(verdict)}</p>\n" + table(head, rows)


# The layers of reports.validate.LAYERS by the names the report uses.
LAYERS = dict(zip(validate.LAYERS, ("PID + FF (paper)", "the row's PID + FF alone",
                                    "the row (+ its observer)"), strict=True))


def ablation_table(val: dict | None) -> str:
    """What each layer of the law buys (validation ``ablation``): per load, the band of
    each layer, nominal and in the row's worst stress case."""
    entries = (val or {}).get("ablation")
    if not entries:
        return NA if not val or entries is None else (
            "<p>The table's law is the paper's: no part beyond its PID + FF to take away.</p>")
    head = ["load (kg)", *(f"nominal: {v}" for v in LAYERS.values()), "worst stress case",
            *(f"there: {v}" for v in LAYERS.values())]
    rows = [[f"{a['mass_kg']:g}", *(metric(a["nominal"].get(k)) for k in LAYERS),
             text(a.get("worst_stress_case")),
             *(metric(a["worst_stress"].get(k)) for k in LAYERS)] for a in entries]
    return ("<p>The band (the 95th-percentile 10 ms peak over the realisations, the worse "
            "of the paper's case and the sweep, N) of the paper's PID + FF, of each row "
            "with its observer taken away (the same PID + FF, tuned with the observer in "
            "the loop) and of the row, on the nominal plant and in the row's worst stress "
            "case. Friction and ripple feed-forward are not built (docs/tune.md).</p>\n"
            + table(head, rows))


def robustness_table(val: dict | None) -> str:
    rob = (val or {}).get("robustness")
    if not rob:
        return NA
    min_rate = (val.get("criteria") or {}).get("min_pass_rate")
    head = ["load (kg)", "scenario", "runs", "pass rate",
            *(f"worst {m}" for m in METRICS.values()), "verdict"]
    rows = [[f"{r['mass_kg']:g}", r["scenario"], text(r.get("n")), pct(100 * r["pass_rate"]),
             *_cells(r.get("worst") or {}), _pass(r)] for r in rob]
    return (f"<p>Draws of the rig within the identified intervals; the minimum pass rate is "
            f"{e(pct(None if min_rate is None else 100 * min_rate))}.</p>\n" + table(head, rows))


def plants_table(plants: list[dict] | None) -> str:
    """Each row's plant (context.json ``plants``, identify.result.describe_plant): the value
    every model parameter had at that load and where it came from."""
    if not plants:
        return ('<p class="na">not available (a run before context.json carried each row\'s '
                "plant)</p>")
    names = list(dict.fromkeys(p["parameter"] for row in plants for p in row["parameters"]))
    by = {(row["mass_kg"], p["parameter"]): p for row in plants for p in row["parameters"]}
    rows = []
    for name in names:
        unit = next((by[(r["mass_kg"], name)].get("unit") for r in plants
                     if (r["mass_kg"], name) in by), "")
        cells = []
        for r in plants:
            p = by.get((r["mass_kg"], name))
            cells.append((f"{num(p['value'])}: {p['source']}", "note") if p else "—")
        rows.append([f"{name} ({unit})" if unit else name, *cells])
    return ("<p>The plant each row was tuned and validated on: the value at that row's load "
            "and where it came from.</p>"
            + table(["parameter", *(f"{r['mass_kg']:g} kg" for r in plants)], rows))


def parameters_table(identified: IdentifiedRig | None, previous: IdentifiedRig | None) -> str:
    """Tonight's identified values beside the last passed run's (``previous``)."""
    params = identified.parameters if identified else None
    if not params:
        return NA
    prev = previous.parameters if previous else {}
    rows = []
    for name, p in params.items():
        q = prev.get(name)
        was, was_ci = (q.value, q.ci95) if q else (None, None)
        note = ("yes", "") if p.identified else (f"no: {p.note}", "fail note")
        rows.append([name, num(p.value), interval(p.ci95), p.unit, note, num(was),
                     interval(was_ci), change(p.value, was)])
    intro = ("<p>Beside the last passed run's values.</p>" if prev else
             "<p>Previous run's values: not available.</p>")
    return intro + "\n" + table(["parameter", "value", "95 % interval", "unit", "identified",
                                 "previous", "previous 95 % interval", "change"], rows)


def _value(key: str, x) -> str:
    """A table value; a tuner's divergence sentinel score is "diverged", not a number."""
    if key.startswith("score_") and x is not None and x >= DIVERGED_SCORE_N_S:
        return DIVERGED
    return num(x)


def _diff(key: str, new, old):
    """A new table value beside the deployed one (a changed cell is marked)."""
    if old is None or new == old:
        return _value(key, new)
    if DIVERGED in (_value(key, new), _value(key, old)):
        return f"{_value(key, new)} (was {_value(key, old)})", "changed"
    return f"{num(new)} (was {num(old)}, {new - old:+.3g})", "changed"


def _short(sha) -> str:
    return sha[:12] if sha else "(no hash)"


def gain_table(gains: dict | None, old_doc: dict | None) -> str:
    if not (gains or {}).get("rows"):
        return NA
    new, units = gains["rows"], gains.get("units", {})
    old = {r["mass_kg"]: r for r in (old_doc or {}).get("rows", [])}
    keys = [k for k in new[0] if k in units and k != "mass_kg" and not k.startswith("rbf_")]
    deployed = [old.get(r["mass_kg"]) or {} for r in new]
    rows = [[f"{k} ({units.get(k, '?')})", *(_diff(k, r.get(k), o.get(k))
                                             for r, o in zip(new, deployed, strict=True))]
            for k in keys]
    if "learning" in new[0]:
        rows.insert(0, ["learning", *(r.get("learning", "?") if r.get("learning") == o.get(
            "learning") or not o else (f"{r.get('learning')} (was {o.get('learning')})",
                                       "changed") for r, o in zip(new, deployed, strict=True))])
    rbf = [k for k in new[0] if k.startswith("rbf_")]
    rows.append(["RBF start net", *(f"{sum(r.get(k) != o.get(k) for k in rbf)} of {len(rbf)} "
                                    "values differ" if o else "no deployed row"
                                    for r, o in zip(new, deployed, strict=True))])
    head = ["parameter (unit)", *(f"{r['mass_kg']:g} kg" for r in new)]
    intro = (f"<p>New table {e(_short(gains.get('content_sha256')))} against the deployed "
             f"{e(_short(old_doc.get('content_sha256')))}; a changed value shows the deployed "
             "one and the difference. A tuner's score of "
             f"{DIVERGED_SCORE_N_S:g} N s or more is its sentinel of a diverged run.</p>"
             if old_doc else
             "<p>Deployed table before this run: not available (the new values alone).</p>")
    gone = sorted(set(old) - {r["mass_kg"] for r in new})
    if gone:
        intro += f"<p>Loads deployed but not in the new table: {e(text(gone))} kg.</p>"
    return intro + "\n" + table(head, rows)
