"""How the report writes values: escaped text, numbers, tables and lists (HTML fragments)."""

import html

__all__ = ["DIVERGED", "NA", "bullets", "change", "e", "interval", "metric", "num", "pct",
           "settle", "table", "text"]

NA = '<p class="na">not available</p>'
DIVERGED = "diverged"


def e(x) -> str:
    return html.escape(str(x))


def text(x) -> str:
    return "not available" if x is None else str(x)


def num(x) -> str:
    return "—" if x is None else f"{x:.5g}"


def metric(x) -> str:
    """A metric; null is a settling time that never happens."""
    return "never" if x is None else f"{x:.4g}"


def settle(metrics: dict, key: str = "settle_1n_s") -> str:
    """A settling time as a person reads it: 0 is a run that never left the band, null one
    that never settles, and a diverged run (no RMS) is that."""
    if metrics.get("rms_error_n") is None:
        return DIVERGED
    x = metrics.get(key)
    return "never" if x is None else "never left" if x == 0 else f"{x:.3g}"


def pct(x) -> str:
    return "—" if x is None else f"{x:.1f} %"


def interval(ci) -> str:
    return "—" if not ci else f"[{ci[0]:.5g}, {ci[1]:.5g}]"


def change(new, old) -> str:
    """The relative change from old to new, in %."""
    if new is None or old is None:
        return "—"
    return "0 %" if new == old else ("—" if old == 0 else f"{100 * (new - old) / abs(old):+.2f} %")


def table(head: list[str], rows: list[list], *, groups: list[tuple[str, int]] = ()) -> str:
    """An HTML table; a cell is text, or (text, CSS class); ``groups``: an upper header
    row of (title, columns spanned). All text is escaped."""
    def cell(c) -> str:
        value, cls = c if isinstance(c, tuple) else (c, "")
        return f'<td class="{cls}">{e(value)}</td>' if cls else f"<td>{e(value)}</td>"
    upper = ("<tr>" + "".join(f'<th colspan="{n}">{e(t)}</th>' for t, n in groups) + "</tr>"
             if groups else "")
    return ('<div class="scroll"><table>' + upper + "<tr>"
            + "".join(f"<th>{e(h)}</th>" for h in head) + "</tr>\n"
            + "\n".join("<tr>" + "".join(cell(c) for c in r) + "</tr>" for r in rows)
            + "</table></div>")


def bullets(title: str, items, *, empty: str | None = "none") -> str:
    """A titled list; an empty one is one line (or nothing, ``empty`` None)."""
    if not items:
        return f'<p class="muted">{e(title)}: {e(empty)}.</p>' if empty else ""
    return f"<h3>{e(title)}</h3><ul>" + "".join(f"<li>{e(i)}</li>" for i in items) + "</ul>"
