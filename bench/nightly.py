"""Benchmark of the whole default nightly (simulated day, data/rig.toml) on this machine, and
of its runs store on a year of runs.

Runs ``lowg nightly`` in a fresh process on an empty runs folder and prints the wall time
(process start to exit) and each stage's time from run.json; the report's size (the page,
the runs folder's one plotly.js, the standalone page) and its load time in headless
Chromium (navigation until every plot is drawn, the median of five; Debian's chromium and
chromedriver, as the render test uses: where they or selenium, a test extra, are missing,
the load is not timed and the bench says why). Then clones that run folder
(hard links) into ``--store-runs`` finished runs and times opening the rig's store (lock and
recovery): the first open records every run the history lacks (what a rebuild of a damaged
history costs), the second is what every later night pays; and reading that history (what
``lowg history`` pays). Last, what grouping a day by rig costs (pipeline.rigs.rig_of, the
rig id of each recording read from its summary's metadata index, no signal decoded), and
for a 1 MB and a 100 MB recording, from the summary and by a scan. Run from the
repository root::

    .venv/bin/python bench/nightly.py [--json] [--store-runs 365]
"""

import argparse
import importlib.util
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

from lowg.pipeline.config import load_config
from lowg.pipeline.rigs import rig_of
from lowg.pipeline.runs import open_runs, read_history
from lowg.recording import read_topics
from lowg.reports.html import render_report
from lowg.rig.experiments import simulate_experiment

DRAWN = """return [...document.querySelectorAll('.plotly-graph-div')].filter(
    d => d.classList.contains('js-plotly-plot') && d.querySelector('svg.main-svg')).length"""


def _no_browser() -> str | None:
    """Why the pages' load cannot be timed here, or None: selenium (the test extra) and
    Debian's chromium and chromedriver are what the render test uses."""
    if importlib.util.find_spec("selenium") is None:
        return "selenium (the test extra) is not installed"
    missing = [p for p in ("/usr/bin/chromium", "/usr/bin/chromedriver") if not Path(p).exists()]
    return f"no {missing[0]}" if missing else None


def _load_s(pages: list[Path], repeats: int = 5) -> list[float | None]:
    """Median seconds from navigation until every plot of each page is drawn (None for
    each where no browser is here)."""
    if _no_browser() is not None:
        return [None] * len(pages)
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
    """Seconds to open the store over n clones of ``run``, a night each in the n days before
    it: first (recording them all), then again (nothing to do); then reading the history."""
    start = datetime.now(UTC).replace(hour=5, minute=15, second=0) - timedelta(days=n + 1)
    for k in range(n):
        stamp = (start + timedelta(days=k)).strftime("%Y%m%dT%H%M%SZ")
        shutil.copytree(run, runs / f"{stamp}-{k:08x}", copy_function=os.link)
    (runs / "history.sqlite").unlink()
    out = {}
    for name in ("rebuild_s", "open_s"):
        t0 = time.perf_counter()
        with open_runs(runs, runs.name) as store:
            out[name] = time.perf_counter() - t0
            out[f"{name[:-2]}_notes"] = len(store.recovered)
    t0 = time.perf_counter()
    out["history_rows"] = len(read_history(runs))
    out["history_s"] = time.perf_counter() - t0
    return out


def _median_s(run, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _grouping(day: Path, folder: Path) -> dict[str, float]:
    """Seconds per recording to read its rig id, over the day's recordings; then per file
    size: a hold recording of about 1 MB and one of about 100 MB written into ``folder``,
    the rig read from the summary (rig_of) and by a scan of the file (read_topics, the way
    before issue 25), the median of five each."""
    cfg, paths = load_config(), sorted(day.glob("*.mcap"))
    t0 = time.perf_counter()
    for path in paths:
        rig_of(path, cfg)
    out = {"recordings": len(paths), "s_per_recording": (time.perf_counter() - t0) / len(paths),
           "bytes": sum(p.stat().st_size for p in paths), "by_size": []}
    probe = simulate_experiment(cfg.experiments(), "hold", 30.0, folder / "probe.mcap",
                                duration_s=5.0)
    bytes_per_s = probe.stat().st_size / 5.0
    for mb in (1, 100):
        path = simulate_experiment(cfg.experiments(), "hold", 30.0, folder / f"{mb}mb.mcap",
                                   duration_s=round(mb * 1e6 / bytes_per_s, 1))
        out["by_size"].append({
            "mb": path.stat().st_size / 1e6,
            "summary_s": _median_s(lambda p=path: rig_of(p, cfg)),
            "scan_s": _median_s(lambda p=path: read_topics(
                p, {}, max_chunk_bytes=cfg.recording.max_chunk_bytes), 3)})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--store-runs", type=int, default=365, help="run folders of the store test")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="lowg-bench-") as tmp:
        t0 = time.perf_counter()
        run = subprocess.run([sys.executable, "-m", "lowg", "nightly", "--runs", tmp,
                              "--quiet"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if run.returncode not in (0, 1):
            sys.exit(run.stderr.strip())
        rig_runs = Path(tmp) / load_config().rig.rig_id
        folder = next(p for p in rig_runs.iterdir() if (p / "run.json").is_file())
        doc = json.loads((folder / "run.json").read_text())
        page, alone = folder / "report.html", render_report(folder, standalone=True)
        asset, = (rig_runs / "assets").glob("plotly-*.min.js")
        report = {"page_mb": page.stat().st_size / 1e6, "plotly_js_mb": asset.stat().st_size / 1e6,
                  "standalone_mb": alone.stat().st_size / 1e6}
        report["load_s"], report["standalone_load_s"] = _load_s([page, alone])
        grouping = _grouping(folder / "day", Path(tmp))
        store = _store(folder, rig_runs, args.store_runs)
    out = {"wall_s": wall, "exit_code": run.returncode,
           "stages_s": {k: v["seconds"] for k, v in doc["stages"].items()},
           "report": report, "store": {"runs": args.store_runs + 1, **store},
           "grouping": grouping}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"default nightly: {wall:.1f} s wall, exit {run.returncode}")
    for name, seconds in out["stages_s"].items():
        print(f"  {name:10s} {seconds:6.1f} s")
    print(f"  {'other':10s} {wall - sum(out['stages_s'].values()):6.1f} s (start-up, deploy, "
          "history)")
    drawn, alone_drawn = (("not timed", f"not timed: {_no_browser()}")
                          if report["load_s"] is None else
                          (f"drawn in {report['load_s']:.2f} s",
                           f"drawn in {report['standalone_load_s']:.2f} s"))
    print(f"report: {report['page_mb']:.2f} MB page + {report['plotly_js_mb']:.2f} MB plotly.js "
          f"once per runs folder, {drawn}; standalone {report['standalone_mb']:.2f} MB, "
          f"{alone_drawn} (before issue 14: 7.01 MB, one file, 1.2-2.8 s)")
    print(f"runs store of {args.store_runs + 1} finished runs: opening it with no history "
          f"(rebuilt: {store['rebuild_notes']} line) {store['rebuild_s']:.2f} s; a later open "
          f"({store['open_notes']} lines) {1e3 * store['open_s']:.0f} ms; reading its history "
          f"({store['history_rows']} rows) {1e3 * store['history_s']:.0f} ms")
    print(f"grouping a day by rig: {1e3 * grouping['s_per_recording']:.1f} ms per recording "
          f"({grouping['recordings']} recordings, {grouping['bytes'] / 1e6:.1f} MB)")
    for size in grouping["by_size"]:
        print(f"  a {size['mb']:.1f} MB recording: its rig from the summary "
              f"{1e3 * size['summary_s']:.2f} ms, by a scan {1e3 * size['scan_s']:.0f} ms")


if __name__ == "__main__":
    main()
