"""The nightly report: one HTML page from a run folder, every plot interactive, offline.

``render_report(run_dir)`` reads only the run folder (docs/nightly.md) and writes
``run_dir/report.html`` atomically. Its first screen answers "is tonight's table good, what
changed, why" (:mod:`reports.summary`); the plots follow (:mod:`reports.plots`), then the
detail tables, collapsed (:mod:`reports.details`).
plotly.js is one copy per runs folder, ``RUNS/assets/plotly-<version>.min.js`` beside the
run folders, referenced relatively (the page still opens offline); ``standalone=True``
writes ``run_dir/report-standalone.html`` with plotly.js inside, one file to mail. Any piece
that is absent (a file, or a null in a document) is shown as "not available"; a damaged
one (not strict JSON, another format, a truncated traces.npz) is a DocumentError naming the
file.
"""

import contextlib
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from plotly.offline import get_plotlyjs, get_plotlyjs_version

from lowg.core.atomic import atomic_write
from lowg.core.errors import DocumentError
from lowg.core.jsonio import read_json
from lowg.identify.result import IdentifiedRig, check_identified, read_identified
from lowg.tune.table import read_gains

from . import details
from ._cells import NA, bullets, e, num, pct, table, text
from .plots import Plots
from .summary import Limits, by_load, case_key, changes, why
from .validate import FORMATS_READ as VALIDATION_FORMATS

__all__ = ["ASSETS", "render_report"]

ASSETS = "assets"  # beside the run folders: RUNS/assets/plotly-<version>.min.js
CSS = """
body { font-family: sans-serif; margin: 1em auto; max-width: 1240px; padding: 0 1em;
       color: #222; line-height: 1.35; }
h1 { font-size: 1.4em; margin: 0.2em 0; }
h2 { border-bottom: 1px solid #ccc; margin-top: 1.6em; font-size: 1.2em; }
h3 { font-size: 1em; margin: 0.8em 0 0.3em; }
table { border-collapse: collapse; margin: 0.3em 0 0.8em; font-size: 0.85em; }
.scroll { overflow-x: auto; }
th, td { border: 1px solid #ddd; padding: 0.15em 0.5em; text-align: right; white-space: nowrap; }
th { background: #f3f3f3; white-space: normal; }
td:first-child, th:first-child, td.note { text-align: left; }
td.note { white-space: normal; }
ul { margin: 0.2em 0 0.6em; padding-left: 1.4em; }
.pass { color: #1a7f37; font-weight: bold; }
.fail { color: #c0392b; font-weight: bold; }
.muted, .na, .facts { color: #666; }
.facts { font-size: 0.85em; margin: 0 0 0.5em; }
.changed { background: #fff4d6; }
.verdict { font-size: 1.3em; margin: 0.3em 0; padding: 0.3em 0.6em; border-radius: 4px; }
.verdict.ok { background: #e6f4ea; } .verdict.bad { background: #fdecea; }
.first { display: grid; grid-template-columns: 11fr 9fr; gap: 0 1.5em; }
.first > div { min-width: 0; }
details { margin: 0.4em 0; } summary { cursor: pointer; font-weight: bold; }
nav { font-size: 0.85em; margin: 0.6em 0; } nav a { margin-right: 0.8em; }
"""
# A page whose plotly.js is missing (a run folder moved without its runs folder's assets)
# says so instead of showing empty boxes.
MISSING_JS = """<script>if (!window.Plotly) { document.body.insertAdjacentHTML('afterbegin',
'<p class="fail">plotly.js was not found at SRC: the plots cannot be drawn. ' +
'<code>lowg report RUN --standalone</code> writes a page that holds it.</p>'); }</script>"""


def render_report(run_dir: Path, *, standalone: bool = False) -> Path:
    """Write ``run_dir/report.html`` (plotly.js in ``run_dir/../assets/``) or, standalone,
    ``run_dir/report-standalone.html`` (plotly.js inside) from the run folder's files;
    return its path."""
    run_dir = Path(run_dir)
    report = _Report(run_dir)
    plots = [("error", "Tension error over time, worst case first", report.tension_error),
             ("trends", "Judged peaks and identified values over runs", report.trends),
             ("gains-time", "RBF-PID gains over time", report.gains_over_time),
             ("friction", "Friction: the model against the data", report.friction),
             ("ripple", "Torque ripple", report.ripple),
             ("buffer", "Buffer fit", report.buffer),
             ("model-check", "The identified model on held-out data", report.model_check),
             ("sensitivity", "Sensitivity of the loop", report.sensitivity),
             ("schedule", "Gain schedule over load", report.schedule)]
    tables = [("metrics", "Metrics by load", report.metrics),
              ("margins", "Stability margins", report.margins),
              ("stress", "Stress set", report.stress),
              ("adaptation", "What the adaptation adds", report.adaptation),
              ("ablation", "What each layer of the law buys", report.ablation),
              ("robustness", "Robustness", report.robustness),
              ("plants", "Each row's plant", report.plants),
              ("parameters", "Identified parameters", report.parameters),
              ("table", "Gain table: new against deployed", report.gain_table),
              ("drift", "Drift flags", report.drift),
              ("run", "The run", report.facts)]
    title = f"lowg nightly run {report.run.get('run_id', run_dir.name)}"
    nav = " ".join(f'<a href="#{key}">{e(name)}</a>' for key, name, _ in plots + tables)
    body = "\n".join(f'<section id="{key}"><h2>{e(name)}</h2>\n{part()}</section>'
                     for key, name, part in plots)
    body += "\n<h2>Details</h2>\n" + "\n".join(
        f'<details id="{key}"><summary>{e(name)}</summary>\n{part()}</details>'
        for key, name, part in tables)
    if standalone:
        script, missing = f"<script>{get_plotlyjs()}</script>", ""
    else:
        src = _asset(run_dir)
        script, missing = f'<script src="{src}"></script>', MISSING_JS.replace("SRC", src)
    page = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">\n'
            f"<title>{e(title)}</title>\n<style>{CSS}</style>\n{script}\n</head><body>\n"
            f"<h1>{e(title)}</h1>\n{report.first_screen()}\n<nav>{nav}</nav>\n{body}\n"
            f"{missing}\n</body></html>\n")
    path = run_dir / ("report-standalone.html" if standalone else "report.html")
    with atomic_write(path) as fh:
        fh.write(page.encode())
    return path


def _asset(run_dir: Path) -> str:
    """The runs folder's copy of plotly.js (written once per version); its address
    relative to the run folder."""
    name = f"plotly-{get_plotlyjs_version()}.min.js"
    path = run_dir.resolve().parent / ASSETS / name
    js = get_plotlyjs().encode()
    if not path.is_file() or path.stat().st_size != len(js):
        path.parent.mkdir(exist_ok=True)
        with atomic_write(path) as fh:
            fh.write(js)
    return f"../{ASSETS}/{name}"


class _Report(Plots):
    """The run folder's documents and the report's sections, each an HTML fragment."""

    def __init__(self, run_dir: Path) -> None:
        self.dir = run_dir
        self.run = _json(run_dir / "run.json", ("lowg-run/1",)) or {}
        self.validation = _json(run_dir / "validate" / "validation.json",
                                VALIDATION_FORMATS)
        identified = run_dir / "identify" / "identified.json"
        self.identified = read_identified(identified) if identified.is_file() else None
        gains = run_dir / "tune" / "gains.json"  # through the one reader: intact or refused
        self.gains = read_gains(gains) if gains.is_file() else None
        self.context = _json(run_dir / "context.json") or {}
        before = self.context.get("previous_identified")  # the last passed run's
        self.previous = None if before is None else IdentifiedRig.from_dict(
            check_identified(before, run_dir / "context.json: previous_identified"))
        self.cases = self.traces()
        self.criteria = Limits.of(self.validation, self.cases)

    # -- the first screen --------------------------------------------------------------

    def first_screen(self) -> str:
        """Verdict and why, the table by load, what changed, drift and unidentified."""
        v = self.run.get("verdict")
        if not v:
            verdict = f'<div class="verdict bad">Verdict: not available</div>{NA}'
        else:
            review = v.get("status") == "needs review"
            ok = bool(v.get("passed")) and not review
            label = "NEEDS REVIEW" if review else "PASSED" if ok else "FAILED"
            deployed = "deployed" if v.get("deployed") else "not deployed"
            verdict = (f'<div class="verdict {"ok" if ok else "bad"}"><span class="'
                       f'{"pass" if ok else "fail"}">{label}</span>: the new gain table '
                       f'{"passed validation and " if review else ""}was {deployed}'
                       f'{" (drift accepted)" if v.get("accepted_drift") else ""}.</div>')
        reasons = why(self.validation, self.criteria) if self.validation else NA
        left_out = [f"{i.get('path')}: {i.get('error', 'not read')}"
                    for i in self.run.get("inputs", []) if not i.get("used", i.get("read", True))]
        unknown = "not available (no run.json verdict)"  # never claim what no file says
        notes = "".join(bullets(name, items, empty=empty) for name, items, empty in (
            ("Parameters the day could not identify (configured values kept)",
             (v or {}).get("unidentified"), "every parameter identified" if v else unknown),
            ("Drift against past runs", (v or {}).get("drift"), "no drift" if v else unknown),
            ("Needs review: what stopped the deployment", (v or {}).get("review"), None),
            ("Recordings left out", left_out, None),
            ("Runs folder: found and repaired", self.run.get("recovered"), None)))
        changed = changes(self.gains, self.identified, self.previous, self.context)
        return (f'{self.facts_line()}{verdict}<div class="first"><div>{reasons}</div><div>'
                f'<h3 id="changes">What changed against the deployed table</h3>{changed}'
                f"{notes}</div></div>\n"
                f'<h3>By load</h3><div id="summary">'
                f"{by_load(self.validation, self.criteria)}</div>")

    def facts_line(self) -> str:
        r = self.run
        recordings = sum(1 for i in r.get("inputs", []) if i.get("used"))
        parts = [r.get("created_at"), r.get("logs") or "simulated day",
                 f"{recordings} recordings used" if r.get("inputs") else None,
                 f"rig {self.gains['rig_id']}" if self.gains and self.gains.get("rig_id")
                 else None]
        return f'<p class="facts">{e(" · ".join(str(p) for p in parts if p))}</p>'

    def facts(self) -> str:
        # The report cannot show its own rendering time (run.json has it): leaving it out
        # keeps a re-render (lowg report RUN) byte-identical.
        stages = ", ".join(f"{k} {s.get('seconds', 0):.1f} s"
                           for k, s in self.run.get("stages", {}).items() if k != "report")
        facts = {"rig": self.run.get("rig_id"), "created": self.run.get("created_at"),
                 "recordings": self.run.get("logs") or "simulated day",
                 "config": self.run.get("config"), "overrides": self.run.get("overrides"),
                 "seed": self.run.get("seed"), "stages": stages or None,
                 "versions": self.run.get("versions")}
        return table(["what", "value"], [[k, (text(x), "note")] for k, x in facts.items()])

    # -- the validation's traces (the plots read them) ------------------------------------

    def traces(self) -> dict[tuple[str, str], dict[str, dict[str, np.ndarray]]]:
        """validate/traces.npz by (mass label, scenario), then controller, then signal."""
        path = self.dir / "validate" / "traces.npz"
        if not path.is_file():
            return {}
        cases: dict = {}
        with _traces(path) as npz:
            for key in npz.files:
                parts = key.split("/")
                if len(parts) != 4:  # the margins' curves
                    continue
                mass, scenario, controller, signal = parts
                cases.setdefault((mass, scenario), {}).setdefault(controller, {})[signal] = \
                    npz[key]
        return dict(sorted(cases.items(), key=lambda kv: case_key("/".join(kv[0]))))

    def npz(self, *keys: str) -> tuple[np.ndarray, ...] | None:
        """Arrays of validate/traces.npz by key; None if the file or a key is absent, a
        DocumentError naming it if it is damaged."""
        path = self.dir / "validate" / "traces.npz"
        if not path.is_file():
            return None
        with _traces(path) as npz:
            if not all(k in npz.files for k in keys):
                return None
            return tuple(npz[k] for k in keys)

    # -- details -----------------------------------------------------------------------

    def metrics(self) -> str:
        return details.metrics_tables(self.validation)

    def margins(self) -> str:
        return details.margins_table(self.validation)

    def stress(self) -> str:
        return details.stress_table(self.validation)

    def adaptation(self) -> str:
        return details.adaptation_table(self.validation, self.gains)

    def ablation(self) -> str:
        return details.ablation_table(self.validation)

    def robustness(self) -> str:
        return details.robustness_table(self.validation)

    def plants(self) -> str:
        return details.plants_table(self.context.get("plants"))

    def parameters(self) -> str:
        return details.parameters_table(self.identified, self.previous)

    def gain_table(self) -> str:
        return details.gain_table(self.gains, self.context.get("deployed_before"))

    def drift(self) -> str:
        if "drift" not in self.context:
            return NA
        drift = self.context["drift"]
        return table(["parameter", "load", "value", "reference (median)", "runs", "change",
                      "threshold"],
                     [[d.get("parameter"),
                       "every load" if d.get("load_kg") is None else f"{d['load_kg']:g} kg",
                       num(d.get("value")), num(d.get("reference")), d.get("runs"),
                       pct(100 * d["change_fraction"]), pct(100 * d["threshold"])]
                      for d in drift]) if drift else "<p>None.</p>"


@contextlib.contextmanager
def _traces(path: Path) -> Iterator[np.lib.npyio.NpzFile]:
    """validate/traces.npz open; a DocumentError naming it if it is damaged."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            yield npz
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise DocumentError(f"{path}: cannot be read as validation traces ({exc})") from None


def _json(path: Path, formats: tuple[str, ...] = ()):
    """A strict JSON object's content (of one of ``formats`` when given); None if the file
    is absent, a DocumentError naming it if it is damaged."""
    if not path.is_file():
        return None
    doc = read_json(path)
    if not isinstance(doc, dict) or (formats and doc.get("format") not in formats):
        raise DocumentError(f"{path}: not a {' or '.join(formats) or 'JSON object'} file")
    return doc

