"""The report's plots: each plot section of the nightly report (reports.html) as an HTML
fragment, its words and its interactive figure (plotly, drawn by the page's one copy of
plotly.js), from the run folder's documents and the validation's traces. Traces are shown
as min/max envelopes of ``MAX_POINTS`` points at float32 (display only: every metric is
computed on the full traces by the validation)."""

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from lowg.identify.result import IdentifiedRig
from lowg.tune.families import FAMILY, PAPER

from ._cells import NA, e, interval, num, pct, table, text
from .details import CONTROLLERS
from .summary import case_key, onset, worst_first
from .validate import JUDGED

__all__ = ["Plots"]

MAX_POINTS = 1200  # per displayed trace: 600 min/max buckets, finer than a plot's pixels
COLOURS = {"pid": "#d62728", "pid_ff": "#ff7f0e", "frozen": "#2ca02c", JUDGED: "#1f77b4"}
SHOWN = ("pid", JUDGED)  # drawn at first; the others one legend click away
GAINS = {"kp_v_per_nm": "k_p (V/(N m))", "ki_v_per_nm_s": "k_i (V/(N m s))",
         "kd_v_s_per_nm": "k_d (V s/(N m))"}
SCHEDULE = ("kp_v_per_nm", "ki_v_per_nm_s", "kd_v_s_per_nm", "eta_p", "eta_i", "eta_d",
            "dead_zone_n", *(k for f in FAMILY.values() for k in f.plotted))  # those it has


class Plots:
    """The report's plot sections, each an HTML fragment (its words and its figure). The
    report (reports.html) holds what they read: ``dir`` (the run folder), ``cases`` (the
    validation's traces by case and controller), ``validation``, ``criteria``
    (reports.summary.Limits), ``gains``, ``identified``, ``context`` and ``npz`` (arrays of
    validate/traces.npz)."""

    def plot(self, fig: go.Figure, key: str, height: int = 420) -> str:
        """The figure as a div drawn by plotly.js (a fixed id: the same bytes each time)."""
        fig.update_layout(template="plotly_white", height=height,
                          margin={"l": 70, "r": 20, "t": 60, "b": 50})
        return fig.to_html(full_html=False, include_plotlyjs=False, div_id=f"figure-{key}",
                           config={"displaylogo": False})

    def tension_error(self) -> str:
        if not self.cases:
            return NA
        fig, groups = go.Figure(), []
        for (mass, scenario), by_controller in worst_first(self.cases, self.validation,
                                                               self.criteria):
            shown = [c for c in CONTROLLERS if "tension_error_n" in by_controller.get(c, {})]
            for c in shown:
                x0, dx, y = _envelope(by_controller[c]["time_s"],
                                      by_controller[c]["tension_error_n"])
                fig.add_trace(go.Scatter(x0=x0, dx=dx, y=y, name=CONTROLLERS[c],
                                         line={"width": 1, "color": COLOURS[c]}))
            label = f"{mass} {scenario}: {self.criteria.case_label(mass, scenario)}"
            groups.append((label, len(shown), self._bands(
                case_key(mass)[0], onset(by_controller, scenario))))
        _dropdown(fig, groups, legend_only=[i for i, t in enumerate(fig.data)
                                            if t.name not in {CONTROLLERS[c] for c in SHOWN}])
        fig.update_layout(xaxis_title="time (s)", yaxis_title="tension error (N)",
                          legend={"orientation": "h", "y": -0.18})
        return ("<p>The cases in the menu, the worst against its limit first. Bands: "
                + e(self.criteria.bands_text())
                + "; the dashed line is the disturbance's onset (the first sample the "
                "error leaves 0: each case starts at rest). The PID + FF and the frozen "
                "controller are one legend click away. Min/max envelope per 600 buckets for "
                "display; metrics use the full 1 kHz traces.</p>\n" + self.plot(fig, "error", 500))

    def _bands(self, mass_kg: float, onset_s: float | None) -> list[dict]:
        """The shapes of one case: the requirement bands, the onset."""
        shapes = []
        for level, colour, dash in self.criteria.bands(mass_kg):
            for sign in (1, -1):
                shapes.append({"type": "line", "xref": "paper", "x0": 0, "x1": 1, "yref": "y",
                               "y0": sign * level, "y1": sign * level,
                               "line": {"color": colour, "width": 1.5, "dash": dash}})
        if onset_s is not None:
            shapes.append({"type": "line", "xref": "x", "x0": onset_s, "x1": onset_s,
                           "yref": "paper", "y0": 0, "y1": 1,
                           "line": {"color": "#555", "width": 1, "dash": "dash"}})
        return shapes

    def trends(self) -> str:
        history = self.context.get("history") or []
        peaks = sorted({k for h in history for k in (h.get("metrics") or {})
                        if not k.endswith("/step")}, key=case_key)  # the step's peak is not judged
        names = list(dict.fromkeys(k for h in history for k in (h.get("parameters") or {})
                                   if k != "ripple.std_nm"))
        if not history or not (peaks or names):
            return NA
        when = [h.get("created_at") for h in history]
        colour = ["#1a7f37" if h.get("passed") else "#c0392b" for h in history]
        ids = [h.get("run_id") for h in history]
        rows = max(len(names), 1)
        fig = make_subplots(rows=rows, cols=2, shared_xaxes=True, horizontal_spacing=0.1,
                            vertical_spacing=min(0.3 / rows, 0.06),
                            specs=[[{"rowspan": rows}, {}], *([[None, {}]] * (rows - 1))],
                            subplot_titles=["judged peak error, nominal plant (N)", *names])
        for key in peaks:
            fig.add_trace(go.Scatter(x=when, y=[(h.get("metrics") or {}).get(key)
                                                for h in history],
                                     mode="lines+markers", name=key, text=ids), row=1, col=1)
        for level, c, dash in self.criteria.bands(None):
            fig.add_hline(y=level, line={"color": c, "dash": dash, "width": 1}, row=1, col=1)
        drift = {d.get("parameter"): d for d in self.context.get("drift") or []}
        for r, name in enumerate(names, 1):
            y = [(h.get("parameters") or {}).get(name) for h in history]
            ci = [(h.get("ci95") or {}).get(name) for h in history]
            plus, minus = ([None if c is None or v is None else side(c, v)
                            for c, v in zip(ci, y, strict=True)]
                           for side in (lambda c, v: c[1] - v, lambda c, v: v - c[0]))
            fig.add_trace(go.Scatter(
                x=when, y=y, mode="lines+markers", showlegend=False, text=ids, name=name,
                line={"color": "#999"}, marker={"size": 7, "color": colour},
                error_y={"type": "data", "array": plus, "arrayminus": minus,
                         "color": "#777", "thickness": 1}), row=r, col=2)
            if name in drift:
                fig.add_hline(y=drift[name]["reference"], line_dash="dash", row=r, col=2)
            _sensible(fig, [v for v in y if v is not None], row=r, col=2)
        _single_run_axis(fig, when)
        fig.update_annotations(font_size=11)
        fig.update_layout(legend={"orientation": "h", "y": -0.04, "x": 0})
        return ("<p>Left: each load's judged peak on the nominal plant in each run, with the "
                "requirement bands. Right: the identified values with their 95 % intervals; "
                "green a passed run, red a failed one, a dashed line the reference of a drift "
                "flag.</p>" + self.plot(fig, "trends", max(420, 130 * rows)))

    def gains_over_time(self) -> str:
        groups, fig = [], make_subplots(rows=3, cols=1, shared_xaxes=True,
                                        subplot_titles=list(GAINS.values()))
        for (mass, scenario), by_controller in self.cases.items():
            rbf = by_controller.get(JUDGED, {})
            if not all(k in rbf for k in GAINS):
                continue
            for row, key in enumerate(GAINS, 1):
                x0, dx, y = _envelope(rbf["time_s"], rbf[key])
                fig.add_trace(go.Scatter(x0=x0, dx=dx, y=y, name=GAINS[key], showlegend=False,
                                         line={"width": 1, "color": "#1f77b4"}), row=row, col=1)
            groups.append((f"{mass} {scenario}", len(GAINS), None))
        if not groups:
            return NA
        _dropdown(fig, groups)
        for row in range(1, 4):  # a gain that never learns is a flat line, not noise
            _sensible(fig, np.concatenate([t.y for t in fig.data[row - 1::3]]), row=row, col=1)
        fig.update_xaxes(title_text="time (s)", row=3, col=1)
        return self.plot(fig, "gains-time", 640)

    def friction(self) -> str:
        df = _csv(self.dir / "identify" / "friction_fit.csv")
        if df is None:
            return NA
        fig = go.Figure()
        for source, d in df.groupby("source", sort=True):
            d = d.iloc[::-(-len(d) // (MAX_POINTS // 2))]
            fig.add_trace(go.Scatter(x=_f4(d["omega_rad_s"]), y=_f4(d["torque_nm"]), name=source,
                                     mode="markers", marker={"size": 3, "opacity": 0.5}))
        for mass, d in df.groupby("load_mass_kg", sort=True):
            x, y = _friction_model(d, _parameters_at(self.identified, float(mass)))
            fig.add_trace(go.Scatter(x=_f4(x), y=_f4(y), name=f"model at {mass:g} kg",
                                     mode="lines", line={"width": 2}))
        fig.update_layout(xaxis_title="drum speed (rad/s)", yaxis_title="friction torque (N m)")
        return ("<p>The fitted friction model drawn as it is: Coulomb (+ Stribeck) jumps at "
                "zero speed, viscous slope beside it; the dots are the torque balance's "
                "samples.</p>" + self.plot(fig, "friction"))

    def ripple(self) -> str:
        df = _csv(self.dir / "identify" / "ripple_spectrum.csv")
        harmonics = self.identified.ripple_harmonics if self.identified else None
        parts = [NA]
        if df is not None:
            df = df[df["frequency_hz"] > 0]  # a log axis has no 0 Hz
            fig = go.Figure(go.Scatter(x=_f4(df["frequency_hz"]), y=_f4(df["psd_nm2_per_hz"]),
                                       name="Welch spectrum", line={"width": 1}))
            band = _ripple_band(self.dir)
            note = ""
            if band:
                fig.add_vrect(x0=band[0], x1=band[1], fillcolor="#1f77b4", opacity=0.12,
                              line_width=0, annotation_text="fit band",
                              annotation_position="top left")
            else:
                note = " The fit band: not available (the run folder has no config.toml)."
            speed = _sliding_speed(_csv(self.dir / "identify" / "friction_fit.csv"))
            for h in harmonics or []:
                if speed:
                    fig.add_vline(x=h["order"] * speed / (2 * np.pi), line_dash="dot",
                                  line_color="#c0392b",
                                  annotation_text=f"order {h['order']}")
            if harmonics and speed:
                note += (f" Harmonics marked at their orders times the median sliding speed, "
                         f"{speed:.3g} rad/s.")
            fig.update_layout(xaxis={"title": "frequency (Hz)", "type": "log"},
                              yaxis={"title": "PSD ((N m)^2/Hz)", "type": "log"})
            parts = [f"<p>The residual torque's Welch spectrum; the noise power is read in the "
                     f"shaded band.{e(note)}</p>", self.plot(fig, "ripple")]
        parts.append("<h3>Harmonics of the drum angle</h3>")
        if harmonics is None:
            parts.append(NA)
        elif not harmonics:
            parts.append("<p>No harmonic was significant.</p>")
        else:
            parts.append(table(
                ["order", "amplitude (N m)", "95 % interval (N m)", "phase (rad)"],
                [[text(h.get("order")), num(h.get("amplitude_nm")),
                  interval(h.get("ci95_amplitude")), num(h.get("phase_rad"))]
                 for h in harmonics]))
        return "\n".join(parts)

    def buffer(self) -> str:
        df = _csv(self.dir / "identify" / "buffer_fit.csv")
        if df is None:
            return '<p class="na">not available (no buffer fit: no buffer excitation?)</p>'
        t, measured, fitted = (df[k].to_numpy() for k in ("time_s", "measured_n", "fitted_n"))
        fig = make_subplots(rows=2, cols=1, shared_xaxes=True, row_heights=[0.7, 0.3],
                            subplot_titles=["tension (N)", "measured - fitted (N)"])
        for y, name in ((measured, "measured"), (fitted, "fitted"),
                        (measured - fitted, "residual")):
            keep = _keep(y)
            fig.add_trace(go.Scatter(x=_f4(t[keep]), y=_f4(y[keep]), name=name,
                                     line={"width": 1}), row=2 if name == "residual" else 1,
                          col=1)
        fig.update_xaxes(title_text="time (s)", row=2, col=1)
        return self.plot(fig, "buffer", 520)

    def model_check(self) -> str:
        check = self.identified.model_check if self.identified else None
        df = _csv(self.dir / "identify" / "model_check.csv")
        if not check:
            return ('<p class="na">not available (identified.json has no model check: '
                    "identified before the check on held-out data existed)</p>")
        floor = check.get("floor_pct")
        verdict = ("passed" if check.get("passed") else "FAILED", "pass" if check.get("passed")
                   else "fail")
        ratio = check.get("max_error_over_ripple")
        head = ["recording", "fit: tension (%)", "a right model's fit: the ripple's (%)",
                "error over the ripple's", "fit: drum speed (%)", "fit: tension, held out (%)",
                "residual whiteness p", "input correlation p"]
        rows = [[r.get("recording"), pct(r.get("fit_tension_pct")),
                 pct(r.get("fit_tension_pct_ripple_only")), num(r.get("error_over_ripple")),
                 pct(r.get("fit_speed_pct")), pct(r.get("fit_tension_pct_held_out")),
                 num(r.get("whiteness_p")), num(r.get("input_correlation_p"))]
                for r in check.get("recordings", [])]
        unless = ("" if ratio is None else f", unless the tension's error is within "
                  f"{e(num(ratio))} times that of the ripple the model does not predict (a right "
                  "model's, measured by replays with the identified ripple noise)")
        parts = [f"<p>The identified model run on the recorded inputs and compared with the "
                 f"recorded outputs (fit = 100 (1 - |y - ŷ| / |y - mean y|)); the floor is "
                 f"{e(pct(floor))}{unless}: <span class=\"{verdict[1]}\">{verdict[0]}</span>."
                 "</p>", table(head, rows)]
        if df is None:
            return "\n".join([*parts, '<p class="na">recorded against predicted: not available '
                                      "(no model_check.csv)</p>"])
        fig = make_subplots(rows=2, cols=1, shared_xaxes=True,
                            subplot_titles=["tension (N)", "drum speed (rad/s)"])
        groups = []
        for recording, d in df.groupby("recording", sort=True):
            t = d["time_s"].to_numpy()
            for row, (rec, pred) in enumerate((("tension_recorded_n", "tension_predicted_n"),
                                               ("speed_recorded_rad_s", "speed_predicted_rad_s")),
                                              1):
                for col, name, colour in ((rec, "recorded", "#222"),
                                          (pred, "predicted", "#1f77b4")):
                    y = d[col].to_numpy()
                    keep = _keep(y)
                    fig.add_trace(go.Scatter(x=_f4(t[keep]), y=_f4(y[keep]), name=name,
                                             showlegend=row == 1, line={"width": 1,
                                                                        "color": colour}),
                                  row=row, col=1)
            groups.append((recording, 4, None))
        _dropdown(fig, groups)
        fig.update_xaxes(title_text="time (s)", row=2, col=1)
        return "\n".join([*parts, self.plot(fig, "model-check", 520)])

    def sensitivity(self) -> str:
        rows = (self.validation or {}).get("margins") or []
        limits = (self.validation or {}).get("margin_limits") or {}
        fig = go.Figure()
        for m in rows:
            key = f"{m['mass_kg']:g}kg/margins"
            curve = self.npz(f"{key}/frequency_hz", f"{key}/sensitivity")
            if curve is not None:
                fig.add_trace(go.Scatter(x=_f4(curve[0]), y=_f4(curve[1]),
                                         name=f"{m['mass_kg']:g} kg", line={"width": 1}))
        if not fig.data:
            return NA
        if "max_sensitivity_peak" in limits:
            fig.add_hline(y=limits["max_sensitivity_peak"], line_dash="dash",
                          annotation_text="M_s limit")
        fig.update_layout(xaxis={"title": "frequency (Hz)", "type": "log"},
                          yaxis_title="|S| = |1/(1 + L)|")
        return ("<p>The sampled loop as configured around each row's starting PID.</p>"
                + self.plot(fig, "sensitivity"))

    def schedule(self) -> str:
        rows = (self.gains or {}).get("rows")
        if not rows:
            return NA
        df, units = pd.DataFrame(rows), self.gains.get("units", {})
        keys = [k for k in SCHEDULE if k in df]
        fig = make_subplots(rows=-(-len(keys) // 4), cols=4,
                            subplot_titles=[f"{k} ({units.get(k, '?')})" for k in keys])
        for i, key in enumerate(keys):
            at = {"row": i // 4 + 1, "col": i % 4 + 1}
            fig.add_trace(go.Scatter(x=df["mass_kg"], y=df[key], mode="lines+markers",
                                     name=key, showlegend=False), **at)
            _sensible(fig, df[key].to_numpy(), **at)
        fig.update_xaxes(title_text="load (kg)")
        family = self.gains.get("controller", {}).get("family", PAPER.name)
        return (f"<p>Controller family: <b>{e(family)}</b>, "
                f"{e(FAMILY[family].summary if family in FAMILY else 'unknown')}.</p>"
                + self.plot(fig, "schedule", 280 * -(-len(keys) // 4)))

def _parameters_at(identified: IdentifiedRig | None, mass_kg: float) -> dict[str, float]:
    """The identified (or kept) values at a load of the day (IdentifiedRig.at_load)."""
    entry = identified.at_load(mass_kg) if identified else {}
    return {k: e.value for k, e in entry.items() if e.value is not None}


def _friction_model(d: pd.DataFrame, values: dict[str, float]) -> tuple[list, list]:
    """The fitted model along the samples' speeds, each direction's branch joined by the
    step at zero speed (Coulomb plus Stribeck of each direction, identify.friction's
    terms)."""
    d = d.sort_values("omega_rad_s", kind="stable")
    neg, pos = d[d["omega_rad_s"] < 0], d[d["omega_rad_s"] > 0]
    step_x, step_y = [], []
    if {"friction.coulomb_pos_nm", "friction.coulomb_neg_nm"} <= values.keys():
        step_x = [0.0, 0.0]
        step_y = [-(values["friction.coulomb_neg_nm"] + values.get("friction.stribeck_neg_nm", 0)),
                  values["friction.coulomb_pos_nm"] + values.get("friction.stribeck_pos_nm", 0)]
    keep_n, keep_p = (max(1, len(b) // (MAX_POINTS // 2)) for b in (neg, pos))
    x = [*neg["omega_rad_s"][::keep_n], *step_x, *pos["omega_rad_s"][::keep_p]]
    y = [*neg["fitted_nm"][::keep_n], *step_y, *pos["fitted_nm"][::keep_p]]
    return x, y


def _ripple_band(run_dir: Path) -> tuple[float, float] | None:
    """The band the ripple's noise power was read in, from the run's resolved config
    (RUN/config.toml, [identify.ripple] band_hz), or None."""
    path = run_dir / "config.toml"
    try:
        band = tomllib.loads(path.read_text())["identify"]["ripple"]["band_hz"]
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, KeyError, TypeError):
        return None
    return (float(band[0]), float(band[1])) if isinstance(band, list) and len(band) == 2 else None


def _sliding_speed(df: pd.DataFrame | None) -> float | None:
    """The median drum speed of the friction fit's sliding samples, rad/s."""
    if df is None:
        return None
    return float(np.median(np.abs(df["omega_rad_s"])))


def _csv(path: Path) -> pd.DataFrame | None:
    """A CSV file as a table; None if it is absent or has no rows."""
    try:
        df = pd.read_csv(path)
    except (FileNotFoundError, pd.errors.EmptyDataError):
        return None
    return df if len(df) else None


def _envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS
              ) -> tuple[float, float, np.ndarray]:
    """A uniformly sampled trace for display as (x0, dx, y): each of max_points/2 buckets
    as its minimum and maximum in time order (peaks kept, times within half a bucket), so
    the page holds no time axis."""
    n = len(y)
    dt = float(t[1] - t[0]) if n > 1 else 1.0
    if n <= max_points:
        return float(t[0]), dt, _f4(y)
    size = -(-n // (max_points // 2))
    pad = np.concatenate([y, np.full(-n % size, y[-1])]).reshape(-1, size)
    lo, hi = pad.argmin(1), pad.argmax(1)
    rows = np.arange(len(pad))
    first = np.where(lo <= hi, pad[rows, lo], pad[rows, hi])
    second = np.where(lo <= hi, pad[rows, hi], pad[rows, lo])
    return float(t[0]) + size * dt / 4, size * dt / 2, _f4(np.column_stack([first, second]).ravel())


def _keep(y: np.ndarray, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices of the minimum and maximum of each of max_points/2 buckets (for a trace
    with its own time axis)."""
    n = len(y)
    if n <= max_points:
        return np.arange(n)
    size = -(-n // (max_points // 2))
    idx = np.minimum(np.arange(-(-n // size) * size).reshape(-1, size), n - 1)
    rows = np.arange(len(idx))
    return np.unique(np.concatenate([idx[rows, y[idx].argmin(1)], idx[rows, y[idx].argmax(1)]]))


def _dropdown(fig: go.Figure, groups: list[tuple[str, int, list | None]],
              legend_only: list[int] = ()) -> None:
    """Show one group of consecutive traces at a time; ``groups``: (label, trace count,
    the layout's shapes for it or None); traces in ``legend_only`` start hidden behind
    their legend entry."""
    n, buttons, start = len(fig.data), [], 0
    hidden = set(legend_only)
    for label, count, shapes in groups:
        visible = [("legendonly" if i in hidden else True) if start <= i < start + count
                   else False for i in range(n)]
        buttons.append({"label": label, "method": "update",
                        "args": [{"visible": visible}, {} if shapes is None
                                 else {"shapes": shapes}]})
        start += count
    first = buttons[0]["args"]
    for trace, visible in zip(fig.data, first[0]["visible"], strict=True):
        trace.visible = visible
    fig.update_layout(**first[1], updatemenus=[{"buttons": buttons, "x": 0, "xanchor": "left",
                                                 "y": 1.12, "yanchor": "bottom"}])


def _sensible(fig: go.Figure, values, **at) -> None:
    """A subplot's y range that shows a flat line as flat: at least 10 % of its value (or
    1 for a line at 0) around it, never a magnified rounding error."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if not len(values):
        return
    lo, hi = float(values.min()), float(values.max())
    span = max(hi - lo, 0.1 * max(abs(lo), abs(hi))) or 1.0
    if hi - lo < span:
        mid = (lo + hi) / 2
        fig.update_yaxes(range=[mid - span / 2, mid + span / 2], **at)


def _single_run_axis(fig: go.Figure, when: list) -> None:
    """A time axis of one run spans a day each side of it, not milliseconds."""
    times = pd.to_datetime([w for w in when if w], utc=True)
    if len(times) and times.max() - times.min() < pd.Timedelta(hours=1):
        centre = times.min()
        fig.update_xaxes(range=[(centre - pd.Timedelta(days=1)).isoformat(),
                                (centre + pd.Timedelta(days=1)).isoformat()])


def _f4(x) -> np.ndarray:
    """Display precision (float32): half the bytes in the page."""
    return np.asarray(x, dtype=np.float32)
