"""The nightly report: one self-contained, offline HTML file from a run folder.

``render_report(run_dir)`` reads only the run folder (docs/nightly.md) and writes
``run_dir/report.html`` atomically, plotly.js embedded once, every plot interactive. Any
piece that is absent (a file, or a null in a document) is shown as "not available"; a
damaged one (not strict JSON, another format, a truncated traces.npz) is a LowgError naming
the file.
"""

import html
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.offline import get_plotlyjs
from plotly.subplots import make_subplots

from identify.result import FORMATS_READ as IDENTIFIED_FORMATS
from rig.atomic import atomic_write
from rig.errors import LowgError
from rig.jsonio import read_json
from tune.table import read_gains

__all__ = ["render_report"]

VALIDATION_FORMATS = ("lowg-validation/1", "lowg-validation/2")
PAPER_DEVIATION_PCT = 60.0  # the paper's improvement over its PID: peak deviation
PAPER_SETTLING_PCT = 50.0  # and settling time
MAX_POINTS = 2000  # per displayed trace
CONTROLLERS = {"pid": "PID (paper)", "pid_ff": "PID + FF", "frozen": "tuned, learning frozen",
               "rbf_pid_ff": "tuned RBF-PID + FF"}
COLOURS = {"pid": "#d62728", "pid_ff": "#ff7f0e", "frozen": "#2ca02c", "rbf_pid_ff": "#1f77b4"}
MARGINS = {"gain_margin": "gain margin", "phase_margin_deg": "phase margin (deg)",
           "delay_margin_periods": "delay margin (periods)", "sensitivity_peak": "M_s"}
METRICS = {"peak_error_n": "peak error (N)", "rms_error_n": "rms error (N)",
           "settle_1n_s": "settle to 1 N (s)", "settle_fraction_s": "settle to fraction (s)",
           "steady_error_n": "steady error (N)"}
GAINS = {"kp_v_per_nm": "k_p (V/(N m))", "ki_v_per_nm_s": "k_i (V/(N m s))",
         "kd_v_s_per_nm": "k_d (V s/(N m))"}
SCHEDULE = ("kp_v_per_nm", "ki_v_per_nm_s", "kd_v_s_per_nm", "eta_p", "eta_i", "eta_d",
            "dead_zone_n")
NA = '<p class="na">not available</p>'
CSS = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1200px; padding: 0 1em;
       color: #222; line-height: 1.4; }
h2 { border-bottom: 1px solid #ccc; margin-top: 2em; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.9em; }
.scroll { overflow-x: auto; }
th, td { border: 1px solid #ddd; padding: 0.2em 0.6em; text-align: right; white-space: nowrap; }
th { background: #f3f3f3; white-space: normal; }
td:first-child, th:first-child, td.note { text-align: left; }
td.note { white-space: normal; }
.pass { color: #1a7f37; font-weight: bold; }
.fail { color: #c0392b; font-weight: bold; }
.muted, .na { color: #777; }
.changed { background: #fff4d6; }
.verdict { font-size: 1.4em; }
nav a { margin-right: 1em; }
"""


def render_report(run_dir: Path) -> Path:
    """Write ``run_dir/report.html`` from the run folder's files; return its path."""
    run_dir = Path(run_dir)
    report = _Report(run_dir)
    sections = [("verdict", "Verdict", report.verdict),
                ("metrics", "Metrics by load", report.metrics),
                ("margins", "Stability margins", report.margins),
                ("stress", "Stress set", report.stress),
                ("adaptation", "What the adaptation adds", report.adaptation),
                ("robustness", "Robustness", report.robustness),
                ("error", "Tension error over time", report.tension_error),
                ("gains-time", "RBF-PID gains over time", report.gains_over_time),
                ("friction", "Friction map", report.friction),
                ("ripple", "Torque ripple", report.ripple),
                ("buffer", "Buffer fit", report.buffer),
                ("schedule", "Gain schedule over load", report.schedule),
                ("parameters", "Identified parameters", report.parameters),
                ("table", "Gain table: new against deployed", report.gain_table),
                ("trend", "Friction and damping over past runs", report.trend)]
    title = f"lowg nightly run {report.run.get('run_id', run_dir.name)}"
    nav = " ".join(f'<a href="#{key}">{_e(name)}</a>' for key, name, _ in sections)
    body = "\n".join(f'<section id="{key}"><h2>{_e(name)}</h2>\n{part()}</section>'
                     for key, name, part in sections)
    page = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">\n'
            f"<title>{_e(title)}</title>\n<style>{CSS}</style>\n"
            f"<script>{get_plotlyjs()}</script>\n</head><body>\n<h1>{_e(title)}</h1>\n"
            f"<nav>{nav}</nav>\n{body}\n</body></html>\n")
    path = run_dir / "report.html"
    with atomic_write(path) as fh:
        fh.write(page.encode())
    return path


class _Report:
    """The run folder's documents and the report's sections, each an HTML fragment."""

    def __init__(self, run_dir: Path) -> None:
        self.dir = run_dir
        self.run = _json(run_dir / "run.json", "lowg-run/1") or {}
        self.validation = _json(run_dir / "validate" / "validation.json", VALIDATION_FORMATS)
        self.identified = _json(run_dir / "identify" / "identified.json", IDENTIFIED_FORMATS)
        gains = run_dir / "tune" / "gains.json"  # through the one reader: intact or refused
        self.gains = read_gains(gains) if gains.is_file() else None
        self.context = _json(run_dir / "context.json") or {}
        self.n_figures = 0

    def plot(self, fig: go.Figure, height: int = 420) -> str:
        """The figure as a div drawn by the embedded plotly.js (a fixed id: same bytes)."""
        self.n_figures += 1
        fig.update_layout(template="plotly_white", height=height,
                          margin={"l": 70, "r": 20, "t": 60, "b": 50})
        return fig.to_html(full_html=False, include_plotlyjs=False,
                           div_id=f"figure-{self.n_figures}", config={"displaylogo": False})

    def verdict(self) -> str:
        v = self.run.get("verdict")
        if not v:
            return NA
        ok = bool(v.get("passed"))
        review = v.get("status") == "needs review"
        parts = [f'<p class="verdict"><span class="{"fail" if review or not ok else "pass"}">'
                 f'{"NEEDS REVIEW" if review else "PASSED" if ok else "FAILED"}</span>: the new '
                 f'gain table {"passed validation and " if review else ""}was '
                 f'{"deployed" if v.get("deployed") else "not deployed"}'
                 f'{" (drift accepted)" if v.get("accepted_drift") else ""}.</p>']
        left_out = [f"{i.get('path')}: {i.get('error', 'not read')}"
                    for i in self.run.get("inputs", []) if not i.get("used", i.get("read", True))]
        for name, items in (("Failures", v.get("failures")),
                            ("Parameters the day could not identify", v.get("unidentified")),
                            ("Drift", v.get("drift")), ("Needs review", v.get("review")),
                            ("Recordings left out", left_out),
                            ("Runs folder: found and repaired", self.run.get("recovered"))):
            parts.append(_bullets(name, items))
        # The report cannot show its own rendering time (run.json has it): leaving it out
        # keeps a re-render (lowg report RUN) byte-identical.
        stages = ", ".join(f"{k} {s.get('seconds', 0):.1f} s"
                           for k, s in self.run.get("stages", {}).items() if k != "report")
        facts = {"rig": self.run.get("rig_id"), "created": self.run.get("created_at"),
                 "recordings": self.run.get("logs") or "simulated day",
                 "config": self.run.get("config"), "seed": self.run.get("seed"),
                 "stages": stages or None}
        parts.append("<p>" + "<br>".join(f"{_e(k)}: {_e(_text(x))}" for k, x in facts.items())
                     + "</p>")
        return "\n".join(parts)

    def metrics(self) -> str:
        val = self.validation
        if not val or not val.get("cases"):
            return NA
        crit = val.get("criteria", {})
        improvement = {(i["mass_kg"], i["scenario"]): i for i in val.get("improvement", [])}
        head = ["scenario", "controller", *METRICS.values(), "verdict", "failures",
                f"deviation vs PID (paper {PAPER_DEVIATION_PCT:g} %)",
                f"settling vs PID (paper {PAPER_SETTLING_PCT:g} %)"]
        parts = ["<p>Criteria: " + _e(", ".join(f"{k} {_text(x)}" for k, x in crit.items()))
                 + ". The nominal plant; only the tuned controller is judged (here and over "
                 "the stress set below); improvement is its reduction against the paper's "
                 "PID.</p>"]
        nominal = [c for c in val["cases"] if c.get("stress", "nominal") == "nominal"]
        for mass in sorted({c["mass_kg"] for c in nominal}):
            rows = []
            for c in (c for c in nominal if c["mass_kg"] == mass):
                imp = (improvement.get((mass, c["scenario"]), {})
                       if c["controller"] == "rbf_pid_ff" else {})
                rows.append([c["scenario"], CONTROLLERS.get(c["controller"], c["controller"]),
                             *(_metric(c["metrics"].get(k)) for k in METRICS), _pass(c),
                             ("; ".join(c.get("failures", [])), "note"),
                             _pct(imp.get("deviation_pct")), _pct(imp.get("settling_pct"))])
            parts.append(f"<h3>{mass:g} kg</h3>\n" + _table(head, rows))
        return "\n".join(parts)

    def margins(self) -> str:
        val = self.validation or {}
        rows = val.get("margins")
        if not rows:
            return NA
        limits = val.get("margin_limits") or {}
        head = ["load (kg)", *(f"start: {v}" for v in MARGINS.values()), "crossover (Hz)",
                *(f"learned gains' worst: {v}" for v in MARGINS.values()), "verdict",
                "failures"]
        table = [[f"{m['mass_kg']:g}", *(_metric(m["start"].get(k)) for k in MARGINS),
                  _metric(m["start"].get("crossover_hz")),
                  *(_metric((m.get("worst") or {}).get(k)) for k in MARGINS), _pass(m),
                  ("; ".join(m.get("failures", [])), "note")] for m in rows]
        intro = ("<p>The sampled loop as configured (delay, sensor lags) around each row's "
                 "starting PID, and the worst over the box the learned gains may reach. "
                 "Limits: " + _e(", ".join(f"{k} {v:g}" for k, v in limits.items()))
                 + ". An infinite margin shows as never.</p>")
        fig = go.Figure()
        for m in rows:
            key = f"{m['mass_kg']:g}kg/margins"
            curve = self.npz(f"{key}/frequency_hz", f"{key}/sensitivity")
            if curve is not None:
                fig.add_trace(go.Scatter(x=_f4(curve[0]), y=_f4(curve[1]),
                                         name=f"{m['mass_kg']:g} kg", line={"width": 1}))
        if not fig.data:
            return intro + "\n" + _table(head, table)
        if "max_sensitivity_peak" in limits:
            fig.add_hline(y=limits["max_sensitivity_peak"], line_dash="dash",
                          annotation_text="M_s limit")
        fig.update_layout(xaxis={"title": "frequency (Hz)", "type": "log"},
                          yaxis_title="|S| = |1/(1 + L)|")
        return intro + "\n" + _table(head, table) + "\n" + self.plot(fig)

    def stress(self) -> str:
        cases = [c for c in (self.validation or {}).get("cases", [])
                 if c.get("judged") and c.get("stress", "nominal") != "nominal"]
        if not cases:
            return NA
        keys = list(dict.fromkeys((c["mass_kg"], c["stress"]) for c in cases))
        by = {(c["mass_kg"], c["stress"], c["scenario"]): c for c in cases}
        head = ["load (kg)", "case", "paper: peak (N)", "paper: settle 1 N (s)",
                "sweep: peak (N)", "step: settle 1 N (s)", "verdict", "failures"]
        rows = []
        for mass, case in keys:
            cs = [by.get((mass, case, s)) or {} for s in ("paper", "sweep", "step")]
            fails = [f for c in cs for f in c.get("failures", [])]
            rows.append([f"{mass:g}", case, _metric(cs[0].get("metrics", {}).get("peak_error_n")),
                         _metric(cs[0].get("metrics", {}).get("settle_1n_s")),
                         _metric(cs[1].get("metrics", {}).get("peak_error_n")),
                         _metric(cs[2].get("metrics", {}).get("settle_1n_s")),
                         ("pass", "pass") if not fails else ("FAIL", "fail"),
                         ("; ".join(fails), "note")])
        return ("<p>The tuned controller on each plant of the stress set (and halfway "
                "between rows, the interpolated controller); every case is judged.</p>\n"
                + _table(head, rows))

    def adaptation(self) -> str:
        entries = (self.validation or {}).get("adaptation")
        if not entries:
            return NA
        head = ["load (kg)", "scenario", "metric", "tuned", "learning frozen",
                "change (tuned - frozen)", "worst over stress: tuned", "frozen"]
        rows, changes = [], []
        for e in entries:
            for scenario in ("paper", "sweep"):
                for metric in ("peak_error_n", "rms_error_n", "settle_1n_s"):
                    a = e.get(f"{scenario}_{metric}") or {}
                    rows.append([f"{e['mass_kg']:g}", scenario, METRICS[metric],
                                 _metric(a.get("tuned")), _metric(a.get("frozen")),
                                 _metric(a.get("change")), _metric(a.get("worst_tuned")),
                                 _metric(a.get("worst_frozen"))])
                    if metric == "peak_error_n" and a.get("change") is not None:
                        changes.append(a["change"])
        fixed = [r["mass_kg"] for r in (self.gains or {}).get("rows", [])
                 if r.get("learning") == "fixed"]
        if changes and max(abs(c) for c in changes) < 0.01:
            verdict = ("On this plant the adaptation changes the peak error by less than "
                       "0.01 N at every load: the tuned controller is, in effect, its "
                       "starting PID with feed-forward.")
        elif changes:
            verdict = (f"The adaptation changes the peak error by {min(changes):+.3g} to "
                       f"{max(changes):+.3g} N (negative: better than frozen).")
        else:
            verdict = "No comparison available."
        if fixed:
            verdict += f" Rows with fixed gains (all learning rates 0): {_text(fixed)} kg."
        return f"<p>{_e(verdict)}</p>\n" + _table(head, rows)

    def npz(self, *keys: str) -> tuple[np.ndarray, ...] | None:
        """Arrays of validate/traces.npz by key; None if the file or a key is absent."""
        path = self.dir / "validate" / "traces.npz"
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as npz:
                if not all(k in npz.files for k in keys):
                    return None
                return tuple(npz[k] for k in keys)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise LowgError(f"{path}: cannot be read as validation traces ({exc})") from None

    def robustness(self) -> str:
        rob = (self.validation or {}).get("robustness")
        if not rob:
            return NA
        min_rate = (self.validation.get("criteria") or {}).get("min_pass_rate")
        head = ["load (kg)", "scenario", "runs", "pass rate",
                *(f"worst {m}" for m in METRICS.values()), "verdict"]
        rows = [[f"{r['mass_kg']:g}", r["scenario"], _text(r.get("n")), _pct(100 * r["pass_rate"]),
                 *(_metric((r.get("worst") or {}).get(k)) for k in METRICS), _pass(r)]
                for r in rob]
        return (f"<p>Draws of the rig within the identified intervals; the minimum pass rate is "
                f"{_e(_pct(None if min_rate is None else 100 * min_rate))}.</p>\n"
                + _table(head, rows))

    def tension_error(self) -> str:
        cases = self.traces()
        if not cases:
            return NA
        fig, groups = go.Figure(), []
        for (mass, scenario), by_controller in cases.items():
            shown = [c for c in CONTROLLERS if "tension_error_n" in by_controller.get(c, {})]
            for c in shown:
                t, e = by_controller[c]["time_s"], by_controller[c]["tension_error_n"]
                keep = _envelope(e)
                fig.add_trace(go.Scatter(x=_f4(t[keep]), y=_f4(e[keep]), name=CONTROLLERS[c],
                                         line={"width": 1, "color": COLOURS[c]}))
            groups.append((f"{mass} {scenario}", len(shown)))
        _dropdown(fig, groups)
        fig.update_layout(xaxis_title="time (s)", yaxis_title="tension error (N)")
        return ("<p>Min/max envelope per bucket for display; metrics use the full 1 kHz "
                "traces.</p>\n" + self.plot(fig, 480))

    def gains_over_time(self) -> str:
        groups, fig = [], make_subplots(rows=3, cols=1, shared_xaxes=True,
                                        subplot_titles=list(GAINS.values()))
        for (mass, scenario), by_controller in self.traces().items():
            rbf = by_controller.get("rbf_pid_ff", {})
            if not all(k in rbf for k in GAINS):
                continue
            for row, key in enumerate(GAINS, 1):
                keep = _envelope(rbf[key])
                fig.add_trace(go.Scatter(x=_f4(rbf["time_s"][keep]), y=_f4(rbf[key][keep]),
                                         name=GAINS[key], showlegend=False,
                                         line={"width": 1, "color": "#1f77b4"}), row=row, col=1)
            groups.append((f"{mass} {scenario}", len(GAINS)))
        if not groups:
            return NA
        _dropdown(fig, groups)
        fig.update_xaxes(title_text="time (s)", row=3, col=1)
        return self.plot(fig, 640)

    def traces(self) -> dict[tuple[str, str], dict[str, dict[str, np.ndarray]]]:
        """validate/traces.npz by (mass label, scenario), then controller, then signal."""
        path = self.dir / "validate" / "traces.npz"
        if not path.is_file():
            return {}
        cases: dict = {}
        try:
            with np.load(path, allow_pickle=False) as npz:
                for key in npz.files:
                    parts = key.split("/")
                    if len(parts) != 4:  # the margins' curves
                        continue
                    mass, scenario, controller, signal = parts
                    cases.setdefault((mass, scenario), {}).setdefault(controller, {})[
                        signal] = npz[key]
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise LowgError(f"{path}: cannot be read as validation traces ({exc})") from None
        return dict(sorted(cases.items(),
                           key=lambda kv: (float(kv[0][0].removesuffix("kg")), kv[0][1])))

    def friction(self) -> str:
        df = _csv(self.dir / "identify" / "friction_fit.csv")
        if df is None:
            return NA
        fig = go.Figure()
        for source, d in df.groupby("source", sort=True):
            d = d.iloc[::-(-len(d) // MAX_POINTS)]
            fig.add_trace(go.Scatter(x=_f4(d["omega_rad_s"]), y=_f4(d["torque_nm"]), name=source,
                                     mode="markers", marker={"size": 3, "opacity": 0.5}))
        fit = df.sort_values("omega_rad_s", kind="stable")
        fit = fit.iloc[::-(-len(fit) // MAX_POINTS)]
        fig.add_trace(go.Scatter(x=_f4(fit["omega_rad_s"]), y=_f4(fit["fitted_nm"]), name="fit",
                                 line={"color": "black", "width": 2}))
        fig.update_layout(xaxis_title="drum speed (rad/s)", yaxis_title="friction torque (N m)")
        return self.plot(fig)

    def ripple(self) -> str:
        df = _csv(self.dir / "identify" / "ripple_spectrum.csv")
        parts = [NA]
        if df is not None:
            fig = go.Figure(go.Scatter(x=_f4(df["frequency_hz"]), y=_f4(df["psd_nm2_per_hz"]),
                                       name="Welch spectrum", line={"width": 1}))
            fig.update_layout(xaxis_title="frequency (Hz)",
                              yaxis={"title": "PSD ((N m)^2/Hz)", "type": "log"})
            parts = [self.plot(fig)]
        harmonics = (self.identified or {}).get("ripple_harmonics")
        parts.append("<h3>Harmonics of the drum angle</h3>")
        if harmonics is None:
            parts.append(NA)
        elif not harmonics:
            parts.append("<p>No harmonic was significant.</p>")
        else:
            parts.append(_table(
                ["order", "amplitude (N m)", "95 % interval (N m)", "phase (rad)"],
                [[_text(h.get("order")), _num(h.get("amplitude_nm")),
                  _interval(h.get("ci95_amplitude")), _num(h.get("phase_rad"))]
                 for h in harmonics]))
        return "\n".join(parts)

    def buffer(self) -> str:
        df = _csv(self.dir / "identify" / "buffer_fit.csv")
        if df is None:
            return '<p class="na">not available (no buffer fit: no buffer excitation?)</p>'
        t, measured, fitted = (df[k].to_numpy() for k in ("time_s", "measured_n", "fitted_n"))
        fig = make_subplots(rows=2, cols=1, shared_xaxes=True, row_heights=[0.7, 0.3],
                            subplot_titles=["tension (N)", "measured - fitted (N)"])
        keep = _envelope(measured)
        for y, name in ((measured, "measured"), (fitted, "fitted")):
            fig.add_trace(go.Scatter(x=_f4(t[keep]), y=_f4(y[keep]), name=name,
                                     line={"width": 1}), row=1, col=1)
        keep = _envelope(measured - fitted)
        fig.add_trace(go.Scatter(x=_f4(t[keep]), y=_f4((measured - fitted)[keep]),
                                 name="residual", line={"width": 1}), row=2, col=1)
        fig.update_xaxes(title_text="time (s)", row=2, col=1)
        return self.plot(fig, 520)

    def schedule(self) -> str:
        rows = (self.gains or {}).get("rows")
        if not rows:
            return NA
        df, units = pd.DataFrame(rows), self.gains.get("units", {})
        keys = [k for k in SCHEDULE if k in df]
        fig = make_subplots(rows=2, cols=4, subplot_titles=[f"{k} ({units.get(k, '?')})"
                                                            for k in keys])
        for i, key in enumerate(keys):
            fig.add_trace(go.Scatter(x=df["mass_kg"], y=df[key], mode="lines+markers",
                                     name=key, showlegend=False), row=i // 4 + 1, col=i % 4 + 1)
        fig.update_xaxes(title_text="load (kg)")
        return self.plot(fig, 560)

    def parameters(self) -> str:
        params = (self.identified or {}).get("parameters")
        if not params:
            return NA
        prev = ((self.context.get("previous_identified") or {}).get("parameters")) or {}
        rows = []
        for name, p in params.items():
            q = prev.get(name) or {}
            note = ("yes", "") if p.get("identified") else (f"no: {p.get('note', '')}", "fail note")
            rows.append([name, _num(p.get("value")), _interval(p.get("ci95")), p.get("unit", ""),
                         note, _num(q.get("value")),
                         _interval(q.get("ci95")), _change(p.get("value"), q.get("value"))])
        intro = ("<p>Beside the last passed run's values.</p>" if prev else
                 "<p>Previous run's values: not available.</p>")
        return intro + "\n" + _table(
            ["parameter", "value", "95 % interval", "unit", "identified", "previous",
             "previous 95 % interval", "change"], rows)

    def gain_table(self) -> str:
        if not (self.gains or {}).get("rows"):
            return NA
        new, units = self.gains["rows"], self.gains.get("units", {})
        old_doc = self.context.get("deployed_before")
        old = {r["mass_kg"]: r for r in (old_doc or {}).get("rows", [])}
        keys = [k for k in new[0] if k in units and k != "mass_kg" and not k.startswith("rbf_")]
        deployed = [old.get(r["mass_kg"]) or {} for r in new]
        rows = [[f"{k} ({units.get(k, '?')})", *(_diff(r.get(k), o.get(k))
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
        intro = (f"<p>New table {_e(_short(self.gains.get('content_sha256')))} against the "
                 f"deployed {_e(_short(old_doc.get('content_sha256')))}; a changed value shows "
                 "the deployed one and the difference.</p>" if old_doc else
                 "<p>Deployed table before this run: not available (the new values alone).</p>")
        gone = sorted(set(old) - {r["mass_kg"] for r in new})
        if gone:
            intro += f"<p>Loads deployed but not in the new table: {_e(_text(gone))} kg.</p>"
        return intro + "\n" + _table(head, rows)

    def trend(self) -> str:
        history = self.context.get("history") or []
        names = list(dict.fromkeys(k for h in history for k in (h.get("parameters") or {})
                                   if "friction" in k or "damping" in k))
        drift = self.context.get("drift") or []
        parts = [NA]
        if names:
            fig = make_subplots(rows=len(names), cols=1, shared_xaxes=True, subplot_titles=names)
            for row, name in enumerate(names, 1):
                runs = [h for h in history if name in (h.get("parameters") or {})]
                fig.add_trace(go.Scatter(
                    x=[h.get("created_at") for h in runs], y=[h["parameters"][name] for h in runs],
                    mode="lines+markers", name=name, showlegend=False, line={"color": "#999"},
                    text=[h.get("run_id") for h in runs],
                    marker={"size": 8, "color": ["#1a7f37" if h.get("passed") else "#c0392b"
                                                 for h in runs]}), row=row, col=1)
                for d in (d for d in drift if d.get("parameter") == name):
                    fig.add_hline(y=d["reference"], line_dash="dash", row=row, col=1)
            parts = ["<p>Green: a passed run, red: a failed one; a dashed line is the reference "
                     "of a drift flag.</p>", self.plot(fig, max(300, 180 * len(names)))]
        parts.append("<h3>Drift flags</h3>")
        parts.append(_table(["parameter", "value", "reference", "change", "threshold"],
                            [[d.get("parameter"), _num(d.get("value")), _num(d.get("reference")),
                              _pct(100 * d["change_fraction"]), _pct(100 * d["threshold"])]
                             for d in drift]) if drift else "<p>None.</p>")
        return "\n".join(parts)


def _json(path: Path, fmt: str | tuple[str, ...] | None = None):
    """A strict JSON object's content (of format ``fmt``, or one of them, when given); None
    if the file is absent, a LowgError naming it if it is damaged."""
    if not path.is_file():
        return None
    doc = read_json(path)
    formats = (fmt,) if isinstance(fmt, str) else fmt
    if not isinstance(doc, dict) or (formats is not None and doc.get("format") not in formats):
        raise LowgError(f"{path}: not a {' or '.join(formats or ('JSON object',))} file")
    return doc


def _csv(path: Path) -> pd.DataFrame | None:
    """A CSV file as a table; None if it is absent or has no rows."""
    try:
        df = pd.read_csv(path)
    except (FileNotFoundError, pd.errors.EmptyDataError):
        return None
    return df if len(df) else None


def _envelope(y: np.ndarray, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices of the minimum and maximum of each of max_points/2 buckets (peaks kept)."""
    n = len(y)
    if n <= max_points:
        return np.arange(n)
    size = -(-n // (max_points // 2))
    idx = np.minimum(np.arange(-(-n // size) * size).reshape(-1, size), n - 1)
    rows = np.arange(len(idx))
    return np.unique(np.concatenate([idx[rows, y[idx].argmin(1)], idx[rows, y[idx].argmax(1)]]))


def _dropdown(fig: go.Figure, groups: list[tuple[str, int]]) -> None:
    """Show one group of consecutive traces at a time; ``groups``: (label, trace count)."""
    n, buttons, start = len(fig.data), [], 0
    for label, count in groups:
        visible = [start <= i < start + count for i in range(n)]
        buttons.append({"label": label, "method": "update", "args": [{"visible": visible}]})
        start += count
    for i, trace in enumerate(fig.data):
        trace.visible = i < groups[0][1]
    fig.update_layout(updatemenus=[{"buttons": buttons, "x": 0, "xanchor": "left", "y": 1.12,
                                    "yanchor": "bottom"}])


def _f4(x) -> np.ndarray:
    """Display precision (float32): half the bytes in the page."""
    return np.asarray(x, dtype=np.float32)


def _table(head: list[str], rows: list[list]) -> str:
    """An HTML table; a cell is text, or (text, CSS class). All text is escaped."""
    def cell(c) -> str:
        text, cls = c if isinstance(c, tuple) else (c, "")
        return f'<td class="{cls}">{_e(text)}</td>' if cls else f"<td>{_e(text)}</td>"
    return ('<div class="scroll"><table><tr>' + "".join(f"<th>{_e(h)}</th>" for h in head)
            + "</tr>\n"
            + "\n".join("<tr>" + "".join(cell(c) for c in r) + "</tr>" for r in rows)
            + "</table></div>")


def _bullets(title: str, items) -> str:
    if not items:
        return f"<p>{_e(title)}: none.</p>"
    return f"<h3>{_e(title)}</h3><ul>" + "".join(f"<li>{_e(i)}</li>" for i in items) + "</ul>"


def _pass(doc: dict) -> tuple[str, str]:
    if doc.get("judged") is False:
        return "not judged", "muted"
    return ("pass", "pass") if doc.get("passed") else ("FAIL", "fail")


def _e(x) -> str:
    return html.escape(str(x))


def _text(x) -> str:
    return "not available" if x is None else str(x)


def _num(x) -> str:
    return "—" if x is None else f"{x:.5g}"


def _metric(x) -> str:
    """A metric; null is a settling time that never happens."""
    return "never" if x is None else f"{x:.4g}"


def _pct(x) -> str:
    return "—" if x is None else f"{x:.1f} %"


def _interval(ci) -> str:
    return "—" if not ci else f"[{ci[0]:.5g}, {ci[1]:.5g}]"


def _change(new, old) -> str:
    """The relative change from old to new, in %."""
    if new is None or old is None:
        return "—"
    return "0 %" if new == old else ("—" if old == 0 else f"{100 * (new - old) / abs(old):+.2f} %")


def _diff(new, old):
    """A new table value beside the deployed one (a changed cell is marked)."""
    if old is None or new == old:
        return _num(new)
    return f"{_num(new)} (was {_num(old)}, {new - old:+.3g})", "changed"


def _short(sha) -> str:
    return sha[:12] if sha else "(no hash)"
