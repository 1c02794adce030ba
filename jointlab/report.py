"""The HTML report: the claims table, each experiment's metrics (grids as tables) and its
figures (PNG shown, SVG linked)."""

from __future__ import annotations

import html
import json
import math
import re
from pathlib import Path

from jointlab.errors import json_safe
from jointlab.figures import svg_path
from jointlab.files import write_text

#: a metric of one case of a grid: base name, omega_des [rad/s], tau_des [N m], mode
_NUM = r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?"
_GRID_KEY = re.compile(rf"^(?P<base>.+)_w(?P<w>{_NUM})_t(?P<t>{_NUM})$")


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else html.escape(str(v))


def metric_tables(metrics: dict, bounds: dict[str, tuple[float, float]] | None = None
                  ) -> str:
    """The metrics as HTML: those of one case of an omega_des x tau_des grid (key
    ``<metric>_w<omega>_t<tau>``) as one table per metric (rows omega_des [rad/s], columns
    tau_des [N m]), the others as one name/value table (a value at its ``<metric>_floor``
    marked "at floor"). A grid cell outside ``bounds`` ({metric: (lo, hi)}, a claim's) is
    marked."""
    bounds = bounds or {}
    grids: dict[str, dict[tuple[float, float], object]] = {}
    plain = []
    for k, v in metrics.items():
        m = _GRID_KEY.match(k)
        if m:
            grids.setdefault(m["base"], {})[(float(m["w"]), float(m["t"]))] = v
        else:
            plain.append((k, v))
    parts = []
    if plain:
        from jointlab.experiments.metrics import at_floor

        mark = ' <span class="floor">at floor</span>'
        rows = "".join(
            f"<tr><td>{html.escape(k)}</td><td>{_fmt(v)}"
            f"{mark if at_floor(v, metrics.get(k + '_floor')) else ''}</td></tr>"
            for k, v in plain)
        parts.append(f'<table class="metrics"><tr><th>metric</th><th>value</th></tr>'
                     f"{rows}</table>")
    for base, cells in grids.items():
        ws = sorted({w for w, _ in cells})
        ts = sorted({t for _, t in cells})
        lo, hi = bounds.get(base, (-math.inf, math.inf))
        head = "".join(f"<th>{t:g}</th>" for t in ts)
        body = []
        for w in ws:
            tds = []
            for t in ts:
                v = cells.get((w, t))
                bad = isinstance(v, float) and not (lo <= v <= hi)
                tds.append(f'<td{" class=n" if bad else ""}>{"" if v is None else _fmt(v)}'
                           "</td>")
            body.append(f"<tr><th>{w:g}</th>{''.join(tds)}</tr>")
        parts.append(f'<table class="grid"><caption>{html.escape(base)}</caption>'
                     f"<tr><th>omega_des [rad/s] \\ tau_des [N m]</th>{head}</tr>"
                     f"{''.join(body)}</table>")
    return "".join(parts)


def _value_cells(ours, holds: bool, floor, at_floor: bool, note: str = "") -> str:
    """Two cells of a claim row: our value (with its floor, marked "at floor" when it is no
    larger) and whether the claim holds."""
    ours_s = f"{ours:.4g}" if isinstance(ours, (int, float)) else html.escape(str(ours))
    if at_floor:
        ours_s += f' <span class="floor">at floor ({floor:.2g})</span>'
    elif isinstance(floor, (int, float)) and floor > 0:
        ours_s += f' <span class="fl">(floor {floor:.2g})</span>'
    held = "y" if holds else "n"
    return (f"<td>{ours_s}{html.escape(note)}</td>"
            f"<td class=\"{held}\">{'yes' if holds else 'no'}</td>")


#: the reason a row that does not hold carries when neither its claim nor its variant states
#: one (a number that fails is a bug until explained)
UNEXPLAINED = ("no reason stated: a claim that does not hold is a bug until someone can say "
               "why")


def _why(c: dict) -> str:
    """The reason shown beside a claim row that does not hold or is meant to fail (its
    ``why``; a failing row without one says so)."""
    failing = not c["holds"] or not c.get("holds_ideal", True) or not c.get("expected", True)
    if not failing:
        return ""
    return c.get("why") or UNEXPLAINED


def write_report(out_dir: Path, sections: list[dict], claims: list[dict],
                 papers: dict[str, str] | None = None) -> Path:
    """Write ``index.html`` (figures and claims table) and ``claims.json`` into out_dir.

    sections: [{"title", "experiment", "variant", "metrics", "figures": [paths]}]; papers:
    {id: title} listed at the top. Claim rows that do not come out as expected are marked.
    Claims with ``ours_ideal`` / ``holds_ideal`` (``reproduce.with_ideal``) get the
    sensing=ideal column beside the default's; a value at its sensor floor is marked.
    """
    out_dir = Path(out_dir)
    # every row that does not hold (or is meant to fail) carries its reason, in the file too
    rows_json = [{**c, "why": _why(c)} for c in claims]
    write_text(out_dir / "claims.json", json.dumps(json_safe(rows_json), indent=2,
                                                   default=str))
    n_ok = sum(c["holds"] for c in claims if c.get("expected", True))
    n_def = sum(1 for c in claims if c.get("expected", True))
    n_as = sum(c.get("as_expected", c["holds"]) for c in claims)
    ideal = bool(claims) and all("holds_ideal" in c for c in claims)
    rows = []
    for c in claims:
        pv = c.get("paper_value")
        ok = c.get("as_expected", c["holds"]) and c.get("as_expected_ideal", True)
        expected = "y" if c.get("as_expected", c["holds"]) else "n"
        cells = _value_cells(c["ours"], c["holds"], c.get("floor"), c.get("at_floor", False))
        if ideal:
            same = "" if c.get("sensing_key", True) else " (no sensors: one run)"
            cells += _value_cells(c["ours_ideal"], c["holds_ideal"], c.get("floor_ideal"),
                                  c.get("at_floor_ideal", False), same)
            e_i = "y" if c.get("as_expected_ideal", c["holds_ideal"]) else "n"
            exp_cell = (f"<td class=\"{'y' if expected == e_i == 'y' else 'n'}\">"
                        f"{'yes' if expected == 'y' else 'NO'} / "
                        f"{'yes' if e_i == 'y' else 'NO'}</td>")
        else:
            exp_cell = f"<td class=\"{expected}\">{'yes' if expected == 'y' else 'NO'}</td>"
        rows.append(
            f"<tr class=\"{'ok' if ok else 'bad'}\">"
            f"<td>{html.escape(c['experiment'])}</td>"
            f"<td>{html.escape(c.get('variant', 'default'))}</td>"
            f"<td>{html.escape(c['paper'])}</td><td>{'' if pv is None else f'{pv:g}'}</td>"
            f"<td>{html.escape(c['metric'])}</td><td>{html.escape(c['bounds'])}</td>"
            f"{cells}{exp_cell}<td class=\"why\">{html.escape(_why(c))}</td></tr>")
    if ideal:
        n_ok_i = sum(c["holds_ideal"] for c in claims if c.get("expected", True))
        n_as_i = sum(c.get("as_expected_ideal", c["holds_ideal"]) for c in claims)
        summary_ideal = (f"<p>With <code>--set sensing=ideal</code> (the plants' own "
                         f"measurement, second column): {n_ok_i} of {n_def} claims hold; "
                         f"{n_as_i} of {len(claims)} rows as expected.</p>")
        head = ("<th>ours (default sensing)</th><th>holds</th><th>ours (sensing=ideal)</th>"
                "<th>holds</th><th>as expected (default / ideal)</th>")
    else:
        summary_ideal = ""
        head = "<th>ours</th><th>holds</th><th>as expected</th>"
    n_floor = sum(bool(c.get("at_floor")) for c in claims)
    paper_list = "".join(f"<li>paper {html.escape(k)}: <i>{html.escape(v)}</i></li>"
                         for k, v in (papers or {}).items())
    secs = []
    for s in sections:
        mets = metric_tables(s["metrics"], s.get("bounds"))
        figs = "".join(
            f'<figure><img src="{html.escape(Path(f).name)}" width="720" '
            f'alt="{html.escape(Path(f).stem)}"><figcaption><a href="'
            f'{html.escape(svg_path(f).name)}">{html.escape(svg_path(f).name)}</a> (vector)'
            "</figcaption></figure>" for f in s["figures"])
        note = f"<p>{html.escape(s['note'])}</p>" if s.get("note") else ""
        secs.append(f"<h2>{html.escape(s['title'])}</h2>{note}{mets}{figs}")
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>jointlab report</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:auto}}
table{{border-collapse:collapse;font-size:13px}}td,th{{border:1px solid #aaa;padding:3px 6px}}
td.y{{background:#cfc}}td.n{{background:#fcc}}tr.bad td{{font-weight:bold}}
td.why{{font-weight:normal!important;font-size:12px;max-width:320px}}
span.floor{{background:#ffd;font-size:11px}}span.fl{{color:#666;font-size:11px}}
table.metrics,table.grid{{display:inline-table;vertical-align:top;margin:4px 12px 8px 0}}
caption{{font-weight:bold;font-size:12px}}figure{{margin:8px 0}}
figcaption{{font-size:11px}}img{{max-width:100%;height:auto}}</style></head>
<body><h1>jointlab: papers reproduced in simulation</h1>
<ul>{paper_list}</ul>
<p>{n_ok} of {n_def} claims hold in the variants meant to reproduce the paper;
{n_as} of {len(claims)} rows come out as expected (variants that show a known contradiction are
expected to fail).</p>{summary_ideal}
<p>{n_floor} value(s) with the default sensing are <b>at floor</b>: no larger than what the
sensor reads of nothing (the metric's <code>_floor</code> companion: one encoder count, the
noise's largest draw; docs/sensing.md), so they say the effect is below what the sensor
resolves, not how large it is.</p>
<table class="claims"><tr><th>experiment</th><th>variant</th><th>paper's claim</th>
<th>paper value</th><th>metric</th><th>tolerance</th>{head}
<th>why it does not hold (or is meant to fail)</th></tr>
{''.join(rows)}</table>
{''.join(secs)}</body></html>"""
    return write_text(out_dir / "index.html", page)
