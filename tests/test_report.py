"""The HTML report (reports/html.py), opened in headless Chromium as a person would."""

import hashlib
import html
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.support.ui import WebDriverWait

from lowg.pipeline.config import DEFAULT_RIG_CONFIG
from lowg.pipeline.nightly import run_nightly
from lowg.reports.html import render_report
from lowg.reports.plots import SCHEDULE
from lowg.rig.experiments import DEFAULT_DURATIONS_S, EPOCH_NS, simulate_experiment
from lowg.tune.table import content_sha256

pytestmark = pytest.mark.slow  # end to end (scripts/test -m 'not slow': the quick loop)

CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1280,1600")
FIGURES = 9  # error, trends, gains over time, friction, ripple, buffer, model check,
# sensitivity, schedule
DRAWN = """return [...document.querySelectorAll('.plotly-graph-div')].filter(
    d => d.classList.contains('js-plotly-plot') && d.querySelector('svg.main-svg')).length"""


SMALL = ["tune.loads_kg=[10.0, 50.0]", "tune.aco_ants=6", "tune.aco_iterations=2",
         "tune.excitation_s=2.0", "tune.validation_s=4.0", "tune.objective_seeds=1",
         "tune.n_jobs=1", "tune.grid_integral_corner_rad_s=[50.0, 100.0]",
         "tune.grid_derivative_time_s=[0.0]", "tune.grid_eta_p=[0.0, 30.0]",
         "tune.grid_eta_i=[5.0]", "tune.grid_eta_d=[100.0]", "tune.grid_dead_zone_n=[0.3]",
         "tune.check_realisations=4", "tune.final_checks=2", "validate.realisations=8",
         'tune.families=["rbf_pid"]']  # the paper's family: its k_p follows the grid's fraction


def _write_json(path: Path, doc) -> None:
    path.write_text(json.dumps(doc, indent=1))


@pytest.fixture(scope="module")
def report_run(cfg, lab_criteria, tmp_path_factory) -> Path:
    """The second nightly run on a short simulated day with one unreadable recording: the
    first (passed, deployed) gives it a history, previous values and a deployed table."""
    day, runs = tmp_path_factory.mktemp("day"), tmp_path_factory.mktemp("runs")
    for k, experiment in enumerate(DEFAULT_DURATIONS_S):
        simulate_experiment(cfg.experiments(), experiment, 30.0, day / f"{experiment}.mcap",
                            duration_s=14.0, seed=k, start_ns=EPOCH_NS + k * 3600 * 10**9)
    (day / "broken.mcap").write_bytes(b"not a recording")
    small = [*SMALL, *lab_criteria]
    code, first = run_nightly(runs, logs=day, overrides=[*small, "tune.grid_kp_fraction=[1.0]"])
    assert code == 0, (first / "log.txt").read_text()
    code, run = run_nightly(runs, logs=day, overrides=[*small, "tune.grid_kp_fraction=[0.75]"])
    assert code == 0, (run / "log.txt").read_text()
    (run / "config.toml").write_text(DEFAULT_RIG_CONFIG.read_text())  # as the runs store will
    render_report(run)
    return run


@pytest.fixture(scope="module")
def failed_run(report_run, lab_criteria) -> Path:
    """A third night on the same day whose stricter criterion (a 0.25 N band) fails."""
    code, run = run_nightly(report_run.parent, logs=Path(json.loads(
        (report_run / "run.json").read_text())["logs"]), overrides=[
        *SMALL, *lab_criteria, "tune.grid_kp_fraction=[0.75]", "validate.fluctuation_n=0.25"])
    assert code == 1
    return run


@pytest.fixture(scope="module")
def sparse_run(report_run, tmp_path_factory) -> Path:
    """The run folder without its optional pieces, and with markup in a recording's error."""
    run = tmp_path_factory.mktemp("sparse") / report_run.name
    shutil.copytree(report_run, run)
    (run / "identify" / "buffer_fit.csv").unlink()
    (run / "report.html").unlink(missing_ok=True)
    (run / "config.toml").unlink()
    context = json.loads((report_run / "context.json").read_text())
    _write_json(run / "context.json", {"history": context["history"][-1:],
                                       "previous_identified": None, "deployed_before": None,
                                       "drift": []})
    doc = json.loads((run / "run.json").read_text())
    doc["inputs"].append({"path": "x.mcap", "read": False, "error": "<img src=x onerror=bad()>"})
    _write_json(run / "run.json", doc)
    identified = json.loads((run / "identify" / "identified.json").read_text())
    del identified["model_check"]  # identified before the check on held-out data existed
    _write_json(run / "identify" / "identified.json", identified)
    return run


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """Headless Chromium through chromedriver, keeping the console log."""
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        pytest.fail("needs Debian's chromium and chromium-driver (apt-get install chromium "
                    "chromium-driver; .ci/run does)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for flag in (*FLAGS, f"--user-data-dir={tmp_path_factory.mktemp('chromium')}"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=opts)
    yield driver
    driver.quit()


def _open(driver, page: Path, n_figures: int) -> list[dict]:
    """Load the page, wait until Plotly has drawn n_figures plots; the console log."""
    driver.get(page.as_uri())
    WebDriverWait(driver, 20).until(lambda d: d.execute_script(DRAWN) >= n_figures)
    return driver.get_log("browser")


def _banner_colour(driver, png: bytes) -> tuple[int, int, int]:
    """The colour the screenshot has inside the verdict banner, beside its text."""
    rect = driver.find_element("class name", "verdict").rect
    ratio = driver.execute_script("return window.devicePixelRatio")
    x, y = (rect["x"] + 3) * ratio, (rect["y"] + rect["height"] / 2) * ratio
    return Image.open(io.BytesIO(png)).convert("RGB").getpixel((round(x), round(y)))


def _figure(driver, key: str) -> dict:
    """A drawn plot's layout and traces, as plotly.js holds them."""
    return driver.execute_script(
        "const d = document.getElementById(arguments[0]); return {layout: d.layout, "
        "data: d._fullData.map(t => ({name: t.name, x: t.x && Array.from(t.x), "
        "y: t.y && Array.from(t.y), visible: t.visible}))}", f"figure-{key}")


def _limits(run: Path) -> tuple[dict, float]:
    """The criteria, and g from the config the run used (its config.toml)."""
    import tomllib

    crit = json.loads((run / "validate" / "validation.json").read_text())["criteria"]
    return crit, tomllib.loads(DEFAULT_RIG_CONFIG.read_text())["rig"]["gravity_m_s2"]


def test_first_screen_and_plots_in_chromium(browser, report_run, tmp_path):
    """The page as a person opens it: every plot drawn with no console error, plotly.js the
    runs folder's one copy; the first screen holds the verdict, the table by load and the
    change list; the error plot its bands and onset, the worst case first."""
    page = report_run / "report.html"
    text = page.read_text()
    asset, = (report_run.parent / "assets").glob("plotly-*.min.js")
    assert f'<script src="../assets/{asset.name}"></script>' in text
    assert "* plotly.js v" not in text  # not inside: one copy per runs folder
    assert page.stat().st_size < 1.5e6
    log = _open(browser, page, FIGURES)
    assert [e for e in log if e["level"] == "SEVERE"] == []
    assert browser.execute_script("return document.querySelectorAll('.js-plotly-plot').length"
                                  ) == FIGURES
    # plotly.js from the runs folder's copy; nothing fetched from the network
    assert browser.execute_script("return Plotly.version") == asset.name[7:-7]
    assert browser.execute_script("return performance.getEntriesByType('resource').filter("
                                  "r => !r.name.startsWith('file:')).length") == 0
    browser.execute_script("console.error('lowg probe')")  # the log check is not vacuous
    assert any("lowg probe" in e["message"] for e in browser.get_log("browser"))

    # the first screen (1280 x 1600): verdict, summary table and change list all in view
    height = browser.execute_script("return window.innerHeight")
    rows = json.loads((report_run / "tune" / "gains.json").read_text())["rows"]
    summary = browser.find_element("id", "summary")
    assert len(summary.find_elements("css selector", "tr")) == 2 + len(rows)
    changes = browser.find_elements("css selector", "#changes + p + ul li")
    assert any(c.text.startswith("k_p (V/(N m)): 10 kg") for c in changes)
    for element in (summary, browser.find_element("class name", "verdict"), changes[-1]):
        assert 0 <= element.rect["y"]
        assert element.rect["y"] + element.rect["height"] < height
    assert "PASSED" in browser.find_element("class name", "verdict").text
    shot = browser.get_screenshot_as_png()
    (tmp_path / "passed.png").write_bytes(shot)
    assert _banner_colour(browser, shot) == (0xe6, 0xf4, 0xea)  # drawn: .verdict.ok

    crit, g = _limits(report_run)
    fig = _figure(browser, "error")
    lines = [s for s in fig["layout"]["shapes"] if s["xref"] == "paper"]
    levels = sorted(round(s["y0"], 9) for s in lines)
    band = round(crit["fluctuation_fraction_at_max_load"] * crit["max_load_kg"] * g, 9)
    assert levels == sorted([crit["fluctuation_n"], -crit["fluctuation_n"], band, -band])
    onset, = (s for s in fig["layout"]["shapes"] if s["xref"] == "x")
    # the first case in the menu is the tuned controller's largest peak against its limit
    val = json.loads((report_run / "validate" / "validation.json").read_text())
    judged = [c for c in val["cases"] if c["judged"] and c["stress"] == "nominal"
              and c["scenario"] != "step"]
    worst = max(judged, key=lambda c: c["metrics"]["peak_error_n"] / (
        min(crit["fluctuation_n"], crit["fluctuation_fraction_at_max_load"] * c["mass_kg"] * g)
        if c["mass_kg"] >= crit["max_load_kg"] else crit["fluctuation_n"]))
    first = fig["layout"]["updatemenus"][0]["buttons"][0]["label"]
    assert first.startswith(f"{worst['mass_kg']:g}kg {worst['scenario']}: peak "
                            f"{worst['metrics']['peak_error_n']:.4g}")
    starts = {"paper": 3.0, "sweep": 1.0}  # [scenarios] step_time_s; the sweep's 1 s at rest
    assert onset["x0"] == pytest.approx(starts[worst["scenario"]], abs=1.5e-3)
    shown = {t["name"] for t in fig["data"] if t["visible"] is True}
    assert shown == {"PID (paper)", "tuned RBF-PID + FF"}

    # the friction model is a step at zero speed: -(Coulomb- + Stribeck-) to +(...)
    p = json.loads((report_run / "identify" / "identified.json").read_text())["parameters"]
    model = next(t for t in _figure(browser, "friction")["data"]
                 if t["name"].startswith("model"))
    at_zero = [y for x, y in zip(model["x"], model["y"], strict=True) if x == 0]
    assert at_zero == pytest.approx([
        -(p["friction.coulomb_neg_nm"]["value"] + p["friction.stribeck_neg_nm"]["value"]),
        p["friction.coulomb_pos_nm"]["value"] + p["friction.stribeck_pos_nm"]["value"]],
        rel=1e-6)
    # the PSD on log axes with the fit band of the run's config shaded
    ripple = _figure(browser, "ripple")["layout"]
    assert ripple["xaxis"]["type"] == ripple["yaxis"]["type"] == "log"
    rect, = (s for s in ripple["shapes"] if s["type"] == "rect")
    assert (rect["x0"], rect["x1"]) == (0.5, 10.0)  # data/rig.toml [identify.ripple] band_hz
    # a flat schedule line on an axis of at least 10 % of its value: the first plotted column
    # the two rows share (the tuner's choice decides which; the dead zone is configured)
    schedule = _figure(browser, "schedule")["layout"]
    plotted = [k for k in SCHEDULE if k in rows[0]]
    i, value = next((i, rows[0][k]) for i, k in enumerate(plotted)
                    if rows[0][k] == rows[1][k] != 0)
    lo, hi = schedule[f"yaxis{i + 1 if i else ''}"]["range"]
    assert (lo, hi) == pytest.approx((0.95 * value, 1.05 * value), rel=1e-12)


def test_failing_run_first_screen(browser, failed_run, tmp_path):
    page = failed_run / "report.html"
    assert [e for e in _open(browser, page, FIGURES) if e["level"] == "SEVERE"] == []
    assert "FAILED" in browser.find_element("class name", "verdict").text
    val = json.loads((failed_run / "validate" / "validation.json").read_text())
    why = browser.find_element("css selector", ".first ul").text
    for mass in sorted({c["mass_kg"] for c in val["cases"] if c["failures"]}):
        assert f"{mass:g} kg:" in why
    assert "beyond 0.25 N" in why
    rows = json.loads((failed_run / "tune" / "gains.json").read_text())["rows"]
    failing_rows = ({f"{c['mass_kg']:g}" for c in val["cases"] if c["failures"]}
                    & {f"{r['mass_kg']:g}" for r in rows})  # the by-load table's loads
    marked = {row.find_element("css selector", "td").text
              for row in browser.find_elements("css selector", "#summary tr")
              if row.find_elements("css selector", "td.fail")}
    assert failing_rows  # the run fails at a row's load (not only halfway)
    assert marked == failing_rows  # each such row, and no other, has a cell marked failing
    shot = browser.get_screenshot_as_png()
    (tmp_path / "failed.png").write_bytes(shot)
    assert _banner_colour(browser, shot) == (0xfd, 0xec, 0xea)  # drawn: .verdict.bad


def test_standalone_holds_plotly_and_fetches_nothing(browser, report_run):
    page = render_report(report_run, standalone=True)
    text = page.read_text()
    assert page == report_run / "report-standalone.html"
    assert text.count("* plotly.js v") == 1
    assert "<script src" not in text
    assert "<link" not in text
    assert [e for e in _open(browser, page, FIGURES) if e["level"] == "SEVERE"] == []
    assert browser.execute_script("return performance.getEntriesByType('resource').length") == 0


def test_report_sections_with_the_run_facts(report_run):
    text = render_report(report_run).read_text()
    at = [text.index(h) for h in ('class="verdict', 'id="changes"', 'id="summary"',
                                  "<h2>Tension error over time", "<h2>Details")]
    assert at == sorted(at)
    verdict = text[at[0]:at[3]]
    run = json.loads((report_run / "run.json").read_text())
    for item in (*run["verdict"]["unidentified"], *run["verdict"]["drift"]):
        assert html.escape(item) in verdict
    broken = next(i for i in run["inputs"] if not i["read"])
    assert html.escape(f"{broken['path']}: {broken['error']}") in verdict
    assert "Beside the last passed run's values." in text
    new = json.loads((report_run / "tune" / "gains.json").read_text())["rows"][0]
    old = json.loads((report_run / "context.json").read_text())["deployed_before"]["rows"][0]
    kp, was = new["kp_v_per_nm"], old["kp_v_per_nm"]
    assert kp != was  # k_p at another fraction of its margin-limited value
    assert f'<td class="changed">{kp:.5g} (was {was:.5g}, {kp - was:+.3g})</td>' in text
    assert f"10 kg {was:.5g} → {kp:.5g}" in verdict
    for section in ("metrics", "margins", "stress", "adaptation", "robustness", "plants",
                    "parameters", "table"):
        assert f'<details id="{section}">' in text  # collapsed by default


def test_no_improvement_figure_where_a_run_never_left_the_band(report_run):
    text = render_report(report_run).read_text()
    val = json.loads((report_run / "validate" / "validation.json").read_text())
    never = [c for c in val["cases"] if c["controller"] == "rbf_pid_ff"
             and c["stress"] == "nominal" and c["metrics"]["settle_1n_s"] == 0]
    assert never  # the tuned controller stays inside 1 N in the paper's case
    metrics = text.split('<details id="metrics">')[1].split("</details>")[0]
    assert metrics.count("tuned never left 1 N") == len(never)
    assert "100.0 %" not in metrics


def test_plants_table_names_each_rows_source(report_run):
    plants = json.loads((report_run / "context.json").read_text())["plants"]
    assert [p["mass_kg"] for p in plants] == [10.0, 50.0]
    text = render_report(report_run).read_text()
    table = text.split('<details id="plants">')[1].split("</details>")[0]
    for row in plants:
        for p in row["parameters"]:
            assert html.escape(f"{p['value']:.5g}: {p['source']}") in table
    assert "friction.coulomb_pos_nm (N m)" in table


def test_diverged_figures_are_words_not_sentinels(report_run, tmp_path):
    """A diverged PID baseline (no metrics) and a tuner's divergence score (1000 N s)."""
    run = tmp_path / report_run.name
    shutil.copytree(report_run, run)
    val = json.loads((run / "validate" / "validation.json").read_text())
    for c in val["cases"]:
        if c["controller"] == "pid" and c["mass_kg"] == 10.0:
            c["metrics"] = dict.fromkeys(c["metrics"])
    _write_json(run / "validate" / "validation.json", val)
    gains = json.loads((run / "tune" / "gains.json").read_text())
    gains["rows"][0]["score_pid_n_s"] = 2000.0
    gains["content_sha256"] = content_sha256(gains)  # as the export writes such a table
    _write_json(run / "tune" / "gains.json", gains)
    text = render_report(run).read_text()
    table = text.split('<details id="table">')[1].split("</details>")[0]
    assert "2000" not in table
    assert "diverged (was" in table
    metrics = text.split('<details id="metrics">')[1].split("</details>")[0]
    assert metrics.count("PID diverged") == 2 * 3  # both improvement columns, 3 scenarios
    summary = text.split('id="summary"')[1].split("</table>")[0]
    assert "/ diverged" in summary


def test_model_check_section_from_a_hand_made_check(browser, report_run, tmp_path):
    """identified.json's model_check and identify/model_check.csv as the lead specified them:
    the fit figures in a table, recorded against predicted overlaid."""
    run = tmp_path / report_run.name
    shutil.copytree(report_run, run)
    doc = json.loads((run / "identify" / "identified.json").read_text())
    recordings = [
        {"recording": "a.mcap", "fit_tension_pct": 97.25, "fit_speed_pct": 91.5,
         "fit_tension_pct_ripple_only": 96.5, "error_over_ripple": 0.92,
         "fit_tension_pct_held_out": 95.125, "whiteness_p": 0.31, "input_correlation_p": 0.62},
        {"recording": "b.mcap", "fit_tension_pct": 88.0, "fit_speed_pct": 85.0,
         "fit_tension_pct_held_out": None, "whiteness_p": 0.07, "input_correlation_p": 0.5}]
    doc["model_check"] = {"floor_pct": 80.0, "max_error_over_ripple": 1.5, "passed": True,
                          "recordings": recordings}
    _write_json(run / "identify" / "identified.json", doc)
    t = [0.0, 0.001, 0.002]
    lines = ["recording,time_s,tension_recorded_n,tension_predicted_n,speed_recorded_rad_s,"
             "speed_predicted_rad_s,decimated"]
    lines += [f"{r},{x},{290 + k},{290.5 + k},{k / 10},{k / 10 + 0.01},false"
              for r in ("a.mcap", "b.mcap") for k, x in enumerate(t)]
    (run / "identify" / "model_check.csv").write_text("\n".join(lines) + "\n")
    text = render_report(run).read_text()
    section = text.split('<section id="model-check">')[1].split("</section>")[0]
    assert ("<td>a.mcap</td><td>97.2 %</td><td>96.5 %</td><td>0.92</td><td>91.5 %</td>"
            "<td>95.1 %</td><td>0.31</td>") in section
    # b.mcap: a check written before the ripple's share was measured
    assert "<td>b.mcap</td><td>88.0 %</td><td>—</td><td>—</td><td>85.0 %</td><td>—</td>" in section
    assert "the floor is 80.0 %, unless the tension's error is within 1.5 times" in section
    assert [e for e in _open(browser, run / "report.html", FIGURES)
            if e["level"] == "SEVERE"] == []
    fig = _figure(browser, "model-check")
    a = [tr for tr in fig["data"] if tr["visible"] is True]
    assert [tr["name"] for tr in a] == ["recorded", "predicted"] * 2
    assert a[0]["y"] == [290, 291, 292]
    assert a[1]["y"] == [290.5, 291.5, 292.5]


def test_report_without_optional_pieces_renders(browser, sparse_run):
    text = render_report(sparse_run).read_text()
    assert "<img src=x" not in text
    assert "x.mcap: &lt;img src=x onerror=bad()&gt;" in text
    buffer = text.split("<h2>Buffer fit</h2>")[1].split("</section>", 1)[0]
    assert "not available" in buffer
    assert "Previous run's values: not available" in text
    assert "Deployed table before this run: not available" in text
    assert "The fit band: not available" in text
    assert "identified before the check on held-out data" in text
    n = text.count('class="plotly-graph-div"')
    assert n == FIGURES - 2  # no buffer fit, no model check
    assert [e for e in _open(browser, sparse_run / "report.html", n) if e["level"] == "SEVERE"] \
        == []
    # one run in the history: its time axis spans days, not milliseconds
    lo, hi = (np.datetime64(x[:19]) for x in _figure(browser, "trends")["layout"]["xaxis"]["range"])
    assert hi - lo == np.timedelta64(2, "D")


def test_empty_folder_says_not_available(tmp_path):
    # Every section of a run folder with no files says so, and nothing claims what no file
    # says (no "every parameter identified", no "no drift").
    import re

    (tmp_path / "run").mkdir()
    text = render_report(tmp_path / "run").read_text()
    sections = re.findall(r'<(section|details) id="([^"]+)"', text)
    assert len(sections) >= 19
    for kind, key in sections:
        body = text.split(f'<{kind} id="{key}"', 1)[1].split(f"</{kind}>", 1)[0]
        assert "not available" in body, key
    assert "every parameter identified" not in text
    assert "no drift" not in text
    assert 'class="plotly-graph-div"' not in text


def test_render_is_deterministic(report_run):
    first = hashlib.sha256(render_report(report_run).read_bytes()).hexdigest()
    assert hashlib.sha256(render_report(report_run).read_bytes()).hexdigest() == first


def test_the_fleet_page_in_chromium_lists_each_rig_and_its_links_resolve(browser, report_run,
                                                                           tmp_path):
    # Issue 25, must-show 6: RUNS/index.html as a browser draws it: a row per rig (one with
    # runs, one with none tonight), and every link opens the report it names.
    from datetime import UTC, datetime

    from lowg.pipeline.rigs import rigs_history
    from lowg.reports.fleet import fleet_rows, write_fleet_page

    rig_id = json.loads((report_run / "run.json").read_text())["rig_id"]
    runs = tmp_path / "runs"
    shutil.copytree(report_run.parent, runs / rig_id, symlinks=True)
    history = rigs_history(runs)
    rows = fleet_rows(history, {rig_id: "deployed", "Z-9": "not run: no recording"},
                      datetime.now(UTC))
    page = write_fleet_page(runs, rows, datetime.now(UTC))
    browser.get(page.as_uri())
    shown = browser.execute_script(
        "return [...document.querySelectorAll('tr[id^=rig-]')].map(r => [r.id, "
        "[...r.querySelectorAll('td')].map(c => c.innerText), "
        "[...r.querySelectorAll('a')].map(a => a.href)])")
    assert [(r[0], r[1][0], r[1][1]) for r in shown] == [  # by rig id
        ("rig-Z-9", "Z-9", "not run: no recording"), (f"rig-{rig_id}", rig_id, "deployed")]
    last, deployed = history[rig_id][-1], next(h for h in history[rig_id] if h["deployed_now"])
    assert (shown[1][1][2], shown[1][1][4]) == (last["run_id"], deployed["run_id"])
    assert shown[0][2] == []
    links = shown[1][2]
    assert len(links) == 2
    for href in links:
        browser.get(href)
        assert browser.title == f"lowg nightly run {href.split('/')[-2]}"
