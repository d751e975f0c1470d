"""The HTML report (reports/html.py), opened in headless Chromium as a person would."""

import hashlib
import html
import io
import json
import shutil
from pathlib import Path

import pytest
from PIL import Image
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.support.ui import WebDriverWait

from pipeline.nightly import run_nightly
from reports.html import render_report
from rig.experiments import DEFAULT_DURATIONS_S, EPOCH_NS, simulate_experiment

CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1280,1600")
FIGURES = 8  # sensitivity, error, gains over time, friction, ripple, buffer, schedule, trend
DRAWN = """return [...document.querySelectorAll('.plotly-graph-div')].filter(
    d => d.classList.contains('js-plotly-plot') && d.querySelector('svg.main-svg')).length"""


SMALL = ["tune.loads_kg=[10.0, 50.0]", "tune.aco_ants=6", "tune.aco_iterations=2",
         "tune.excitation_s=2.0", "tune.validation_s=4.0", "tune.objective_seeds=1",
         "tune.n_jobs=1", "tune.grid_integral_corner_rad_s=[50.0, 100.0]",
         "tune.grid_derivative_time_s=[0.0]", "tune.grid_eta_p=[0.0, 30.0]",
         "tune.grid_eta_i=[5.0]", "tune.grid_eta_d=[100.0]", "tune.grid_dead_zone_n=[0.3]"]


def _write_json(path: Path, doc) -> None:
    path.write_text(json.dumps(doc, indent=1))


@pytest.fixture(scope="module")
def report_run(cfg, tmp_path_factory) -> Path:
    """The second nightly run on a short simulated day with one unreadable recording: the
    first (passed, deployed) gives it a history, previous values and a deployed table."""
    day, runs = tmp_path_factory.mktemp("day"), tmp_path_factory.mktemp("runs")
    for k, experiment in enumerate(DEFAULT_DURATIONS_S):
        simulate_experiment(cfg.experiments(), experiment, 30.0, day / f"{experiment}.mcap",
                            duration_s=14.0, seed=k, start_ns=EPOCH_NS + k * 3600 * 10**9)
    (day / "broken.mcap").write_bytes(b"not a recording")
    code, first = run_nightly(runs, logs=day, overrides=[*SMALL, "tune.grid_kp_fraction=[1.0]"])
    assert code == 0, (first / "log.txt").read_text()
    _, run = run_nightly(runs, logs=day, overrides=[*SMALL, "tune.grid_kp_fraction=[0.75]"])
    return run


@pytest.fixture(scope="module")
def sparse_run(report_run, tmp_path_factory) -> Path:
    """The run folder without its optional pieces, and with markup in a recording's error."""
    run = tmp_path_factory.mktemp("sparse") / report_run.name
    shutil.copytree(report_run, run)
    (run / "identify" / "buffer_fit.csv").unlink()
    (run / "report.html").unlink(missing_ok=True)
    _write_json(run / "context.json", {"history": [], "previous_identified": None,
                                       "deployed_before": None, "drift": []})
    doc = json.loads((run / "run.json").read_text())
    doc["inputs"].append({"path": "x.mcap", "read": False, "error": "<img src=x onerror=bad()>"})
    _write_json(run / "run.json", doc)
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


def _colours(png: bytes) -> int:
    """How many distinct colours a PNG has."""
    return len(Image.open(io.BytesIO(png)).convert("RGB").getcolors(1 << 24))


def test_report_draws_every_plot_without_console_errors(browser, report_run):
    page = render_report(report_run)
    text = page.read_text()
    assert page == report_run / "report.html"
    assert text.count('class="plotly-graph-div"') == FIGURES
    assert text.count("* plotly.js v") == 1  # embedded once, nothing to fetch
    assert "<script src" not in text
    assert "<link" not in text
    log = _open(browser, page, FIGURES)
    assert [e for e in log if e["level"] == "SEVERE"] == []
    assert browser.execute_script(
        "return document.querySelectorAll('.js-plotly-plot').length") == FIGURES
    assert browser.execute_script(DRAWN) == FIGURES
    assert browser.execute_script("return performance.getEntriesByType('resource').length") == 0
    # the log check is not vacuous: an error the page makes is seen
    browser.execute_script("console.error('lowg probe')")
    assert any("lowg probe" in e["message"] for e in browser.get_log("browser"))

    assert _colours(browser.get_screenshot_as_png()) > 20
    plot = browser.find_element("id", "figure-1")
    browser.execute_script("arguments[0].scrollIntoView()", plot)
    assert _colours(plot.screenshot_as_png) > 20


def test_report_sections_in_order_with_the_run_facts(report_run):
    text = render_report(report_run).read_text()
    order = ["Verdict", "Metrics by load", "Stability margins", "Stress set",
             "What the adaptation adds", "Robustness", "Tension error over time",
             "RBF-PID gains over time", "Friction map", "Torque ripple", "Buffer fit",
             "Gain schedule over load", "Identified parameters", "Gain table: new against",
             "Friction and damping over past runs"]
    at = [text.index(f"<h2>{h}") for h in order]
    assert at == sorted(at)
    verdict = text[at[0]:at[1]]
    run = json.loads((report_run / "run.json").read_text())["verdict"]
    assert ("PASSED" if run["passed"] else "FAILED") in verdict
    for item in (*run["failures"], *run["unidentified"], *run["drift"]):
        assert html.escape(item) in verdict
    inputs = json.loads((report_run / "run.json").read_text())["inputs"]
    broken = next(i for i in inputs if not i["read"])
    assert html.escape(f"{broken['path']}: {broken['error']}") in verdict
    assert "Beside the last passed run's values." in text
    new = json.loads((report_run / "tune" / "gains.json").read_text())["rows"][0]
    old = json.loads((report_run / "context.json").read_text())["deployed_before"]["rows"][0]
    kp, was = new["kp_v_per_nm"], old["kp_v_per_nm"]
    assert kp != was  # k_p at another fraction of its margin-limited value
    assert f'<td class="changed">{kp:.5g} (was {was:.5g}, {kp - was:+.3g})</td>' in text
    assert "paper 60 %" in text
    assert "paper 50 %" in text


def test_report_without_optional_pieces_renders(browser, sparse_run):
    text = render_report(sparse_run).read_text()
    assert "<img src=x" not in text
    assert "x.mcap: &lt;img src=x onerror=bad()&gt;" in text
    buffer, _ = text.split("<h2>Buffer fit</h2>")[1].split("</section>", 1)
    assert "not available" in buffer
    assert "Previous run's values: not available" in text
    assert "Deployed table before this run: not available" in text
    n = text.count('class="plotly-graph-div"')
    assert n == FIGURES - 2  # no buffer fit, no history
    assert [e for e in _open(browser, sparse_run / "report.html", n) if e["level"] == "SEVERE"] \
        == []


def test_empty_folder_says_not_available(tmp_path):
    text = render_report(tmp_path).read_text()
    assert text.count("not available") >= 12
    assert 'class="plotly-graph-div"' not in text


def test_render_is_deterministic(report_run):
    first = hashlib.sha256(render_report(report_run).read_bytes()).hexdigest()
    assert hashlib.sha256(render_report(report_run).read_bytes()).hexdigest() == first
