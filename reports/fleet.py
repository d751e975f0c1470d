"""The fleet page, ``RUNS/index.html``: one row per rig of a runs folder, from its history
(the rows ``lowg history --json`` lists) and tonight's result, each rig linking to the
report of its last night and of its deployed table's run. A table of text: no plot, so no
script (the rigs' reports share ``RUNS/<rig_id>/assets``)."""

from datetime import datetime
from pathlib import Path

from lowg.core.atomic import atomic_write
from lowg.rig.judge import BANDED

from ._cells import e, num
from .html import CSS

__all__ = ["band_n", "fleet_rows", "write_fleet_page"]

FLEET_PAGE = "index.html"
_STATUS_CLASS = {"passed": "pass", "validation failed": "fail", "needs review": "fail"}


def band_n(metrics: dict) -> tuple[float | None, float | None]:
    """The band a run's table holds (N): the worst nominal and the worst stress-set 10 ms
    peak of the banded scenarios (paper's case, sweep) over its loads, from its history
    row's metrics; None where it has none."""
    def worst(stress: bool) -> float | None:
        vals = [v for k, v in metrics.items() if k.split("/")[1] in BANDED
                and k.endswith("/stress") == stress]
        return None if not vals or None in vals else max(vals)
    return worst(False), worst(True)


def _age(created_at: str, now: datetime) -> str:
    days = (now - datetime.fromisoformat(created_at)).total_seconds() / 86400.0
    return f"{days * 24:.1f} h" if days < 1 else f"{days:.1f} days"


def fleet_rows(history: dict[str, list[dict]], tonight: dict[str, str], now: datetime
               ) -> list[dict]:
    """Per rig (sorted by id): its last night (run, status, drift), its deployed table's
    run and age, the band that table holds, and ``tonight``'s word on the rig (its verdict
    line's, or the error that ended it), from ``history`` as ``lowg history --json``
    gives it (rows oldest first, ``deployed_now`` marking the deployed one)."""
    rows = []
    for rig_id in sorted(set(history) | set(tonight)):
        runs = history.get(rig_id, [])
        last = runs[-1] if runs else None
        deployed = next((r for r in runs if r["deployed_now"]), None)
        nominal, stress = band_n(deployed["metrics"]) if deployed else (None, None)
        rows.append({
            "rig_id": rig_id, "tonight": tonight.get(rig_id),
            "last_run": last and last["run_id"], "last_status": last and last["status"],
            "last_created_at": last and last["created_at"],
            "drift_accepted": bool(last and last["accepted_drift"]),
            "needs_review": bool(last and last["status"] == "needs review"),
            "deployed_run": deployed and deployed["run_id"],
            "deployed_age": deployed and _age(deployed["created_at"], now),
            "band_nominal_n": nominal, "band_stress_n": stress})
    return rows


def _link(rig_id: str, run_id: str | None, runs_dir: Path) -> str:
    if run_id is None:
        return "—"
    report = runs_dir / rig_id / run_id / "report.html"
    if not report.is_file():
        return e(run_id)
    return f'<a href="{e(f"{rig_id}/{run_id}/report.html")}">{e(run_id)}</a>'


def write_fleet_page(runs_dir: Path, rows: list[dict], now: datetime) -> Path:
    """``RUNS/index.html`` for ``rows`` (:func:`fleet_rows`), written atomically."""
    head = ["rig", "tonight", "last night", "its status", "deployed table's run", "its age",
            "band: nominal (N)", "band: worst stress case (N)", "flags"]
    body = []
    for r in rows:
        cls = _STATUS_CLASS.get(r["last_status"], "")
        flags = ["needs review"] * r["needs_review"] + ["drift accepted"] * r["drift_accepted"]
        cells = [e(r["rig_id"]), e(r["tonight"] or "—"), _link(r["rig_id"], r["last_run"],
                                                                runs_dir),
                 f'<span class="{cls}">{e(r["last_status"] or "no night yet")}</span>',
                 _link(r["rig_id"], r["deployed_run"], runs_dir),
                 e(r["deployed_age"] or "—"), e(num(r["band_nominal_n"])),
                 e(num(r["band_stress_n"])), e(", ".join(flags) or "—")]
        body.append(f'<tr id="rig-{e(r["rig_id"])}">'
                    + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    deployed = sum(r["deployed_run"] is not None for r in rows)
    page = ('<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">\n'
            f"<title>lowg fleet: {e(runs_dir)}</title>\n<style>{CSS}</style>\n</head><body>\n"
            f"<h1>lowg fleet: {len(rows)} rigs, {deployed} with a deployed table</h1>\n"
            f'<p class="facts">{e(runs_dir)}; written {e(now.isoformat(timespec="seconds"))}; '
            "the band is the worst 95th-percentile 10 ms-averaged peak of the paper's case and "
            "the sweep over the deployed table's loads, nominal and over the stress set "
            "(<code>lowg history --json</code> has every run)</p>\n"
            '<div class="scroll"><table><tr>' + "".join(f"<th>{e(h)}</th>" for h in head)
            + "</tr>\n" + "\n".join(body) + "</table></div>\n</body></html>\n")
    path = runs_dir / FLEET_PAGE
    with atomic_write(path) as fh:
        fh.write(page.encode())
    return path
