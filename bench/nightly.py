"""Benchmark of the whole default nightly (simulated day, data/rig.toml) on this machine, and
of its runs store on a year of runs.

Runs ``lowg nightly`` in a fresh process on an empty runs folder and prints the wall time
(process start to exit) and each stage's time from run.json; the report's size (the page,
the runs folder's one plotly.js, the standalone page) and its load time in headless
Chromium (navigation until every plot is drawn, the median of five; Debian's chromium and
chromedriver, as the render test uses). Then clones that run folder
(hard links) into ``--store-runs`` finished runs and times opening the store (lock and
recovery): the first open records every run the history lacks (what a rebuild of a damaged
history costs), the second is what every later night pays. Run from the repository root::

    .venv/bin/python bench/nightly.py [--json] [--store-runs 365]
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

from pipeline.runs import open_runs
from reports.html import render_report

DRAWN = """return [...document.querySelectorAll('.plotly-graph-div')].filter(
    d => d.classList.contains('js-plotly-plot') && d.querySelector('svg.main-svg')).length"""


def _load_s(pages: list[Path], repeats: int = 5) -> list[float]:
    """Median seconds from navigation until every plot of each page is drawn."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.support.ui import WebDriverWait

    opts = webdriver.ChromeOptions()
    opts.binary_location = "/usr/bin/chromium"
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--window-size=1280,1600"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)
    out = []
    try:
        for page in pages:
            times = []
            for _ in range(repeats):
                driver.get("about:blank")
                t0 = time.perf_counter()
                driver.get(page.as_uri())
                n = driver.execute_script(
                    "return document.querySelectorAll('.plotly-graph-div').length")
                WebDriverWait(driver, 60, poll_frequency=0.01).until(
                    lambda d, n=n: d.execute_script(DRAWN) >= n)
                times.append(time.perf_counter() - t0)
            out.append(statistics.median(times))
    finally:
        driver.quit()
    return out


def _store(run: Path, runs: Path, n: int) -> dict[str, float]:
    """Seconds to open the store over n clones of ``run``: first (recording them all), then
    again (nothing to do)."""
    start = datetime(2026, 1, 1, 5, 15, tzinfo=UTC)
    for k in range(n):
        stamp = (start + timedelta(days=k)).strftime("%Y%m%dT%H%M%SZ")
        shutil.copytree(run, runs / f"{stamp}-{k:08x}", copy_function=os.link)
    (runs / "history.sqlite").unlink()
    out = {}
    for name in ("rebuild_s", "open_s"):
        t0 = time.perf_counter()
        with open_runs(runs) as store:
            out[name] = time.perf_counter() - t0
            out[f"{name[:-2]}_notes"] = len(store.recovered)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--store-runs", type=int, default=365, help="run folders of the store test")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="lowg-bench-") as tmp:
        t0 = time.perf_counter()
        run = subprocess.run([sys.executable, "-m", "pipeline.cli", "nightly", "--runs", tmp,
                              "--quiet"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if run.returncode not in (0, 1):
            sys.exit(run.stderr.strip())
        folder = next(p for p in Path(tmp).iterdir() if (p / "run.json").is_file())
        doc = json.loads((folder / "run.json").read_text())
        page, alone = folder / "report.html", render_report(folder, standalone=True)
        asset, = (Path(tmp) / "assets").glob("plotly-*.min.js")
        report = {"page_mb": page.stat().st_size / 1e6, "plotly_js_mb": asset.stat().st_size / 1e6,
                  "standalone_mb": alone.stat().st_size / 1e6}
        report["load_s"], report["standalone_load_s"] = _load_s([page, alone])
        store = _store(folder, Path(tmp), args.store_runs)
    out = {"wall_s": wall, "exit_code": run.returncode,
           "stages_s": {k: v["seconds"] for k, v in doc["stages"].items()},
           "report": report, "store": {"runs": args.store_runs + 1, **store}}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"default nightly: {wall:.1f} s wall, exit {run.returncode}")
    for name, seconds in out["stages_s"].items():
        print(f"  {name:10s} {seconds:6.1f} s")
    print(f"  {'other':10s} {wall - sum(out['stages_s'].values()):6.1f} s (start-up, deploy, "
          "history)")
    print(f"report: {report['page_mb']:.2f} MB page + {report['plotly_js_mb']:.2f} MB plotly.js "
          f"once per runs folder, drawn in {report['load_s']:.2f} s; standalone "
          f"{report['standalone_mb']:.2f} MB, drawn in {report['standalone_load_s']:.2f} s "
          "(before issue 14: 7.01 MB, one file, 1.2-2.8 s)")
    print(f"runs store of {args.store_runs + 1} finished runs: opening it with no history "
          f"(rebuilt: {store['rebuild_notes']} line) {store['rebuild_s']:.2f} s; a later open "
          f"({store['open_notes']} lines) {1e3 * store['open_s']:.0f} ms")


if __name__ == "__main__":
    main()
