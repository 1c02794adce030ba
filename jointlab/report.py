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
    tau_des [N m]), the others as one name/value table. A grid cell outside ``bounds``
    ({metric: (lo, hi)}, a claim's) is marked."""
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
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{_fmt(v)}</td></tr>"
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


def write_report(out_dir: Path, sections: list[dict], claims: list[dict],
                 papers: dict[str, str] | None = None) -> Path:
    """Write ``index.html`` (figures and claims table) and ``claims.json`` into out_dir.

    sections: [{"title", "experiment", "variant", "metrics", "figures": [paths]}]; papers:
    {id: title} listed at the top. Claim rows that do not come out as expected are marked.
    """
    out_dir = Path(out_dir)
    write_text(out_dir / "claims.json", json.dumps(json_safe(claims), indent=2, default=str))
    n_ok = sum(c["holds"] for c in claims if c.get("expected", True))
    n_def = sum(1 for c in claims if c.get("expected", True))
    n_as = sum(c.get("as_expected", c["holds"]) for c in claims)
    rows = []
    for c in claims:
        ours = c["ours"]
        ours_s = f"{ours:.4g}" if isinstance(ours, (int, float)) else html.escape(str(ours))
        pv = c.get("paper_value")
        held = "y" if c["holds"] else "n"
        expected = "y" if c.get("as_expected", c["holds"]) else "n"
        rows.append(
            f"<tr class=\"{'ok' if expected == 'y' else 'bad'}\">"
            f"<td>{html.escape(c['experiment'])}</td>"
            f"<td>{html.escape(c.get('variant', 'default'))}</td>"
            f"<td>{html.escape(c['paper'])}</td><td>{'' if pv is None else f'{pv:g}'}</td>"
            f"<td>{html.escape(c['metric'])}</td><td>{ours_s}</td>"
            f"<td>{html.escape(c['bounds'])}</td>"
            f"<td class=\"{held}\">{'yes' if c['holds'] else 'no'}</td>"
            f"<td class=\"{expected}\">{'yes' if expected == 'y' else 'NO'}</td></tr>")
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
table.metrics,table.grid{{display:inline-table;vertical-align:top;margin:4px 12px 8px 0}}
caption{{font-weight:bold;font-size:12px}}figure{{margin:8px 0}}
figcaption{{font-size:11px}}img{{max-width:100%;height:auto}}</style></head>
<body><h1>jointlab: papers reproduced in simulation</h1>
<ul>{paper_list}</ul>
<p>{n_ok} of {n_def} claims hold in the variants meant to reproduce the paper;
{n_as} of {len(claims)} rows come out as expected (variants that show a known contradiction are
expected to fail).</p>
<table class="claims"><tr><th>experiment</th><th>variant</th><th>paper's claim</th>
<th>paper value</th><th>metric</th><th>ours</th><th>tolerance</th><th>holds</th>
<th>as expected</th></tr>
{''.join(rows)}</table>
{''.join(secs)}</body></html>"""
    return write_text(out_dir / "index.html", page)
