"""Figures and the HTML report with the claims table."""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from jointlab.errors import json_safe
from jointlab.files import atomic_path, write_text
from jointlab.log import Log


def use_agg() -> None:
    """Select matplotlib's file backend (no screen needed)."""
    import matplotlib

    matplotlib.use("Agg", force=True)


def save_figure(fig, path: str | Path, dpi: int = 90) -> Path:
    """Lay out ``fig``, write it as PNG to ``path``, close it; returns the path."""
    import matplotlib.pyplot as plt

    path = Path(path)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path


LABELS = {"theta": "theta [rad]", "theta_dot": "theta_dot [rad/s]", "tau": "tau [N m]",
          "tau_des": "tau_des [N m]", "u": "u [command]", "tau_ext": "tau_ext [N m]",
          "theta_ref": "theta_ref [rad]", "tau_ff": "tau_ff [N m]"}


def plot_timeseries(logs: dict[str, Log], rows: list[list[str]], path: Path, title: str,
                    t_max: float | None = None) -> Path:
    """One subplot per row; each row lists columns to overlay; one line style per log."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), 1, sharex=True, figsize=(8, 2.1 * len(rows) + 0.6))
    axes = np.atleast_1d(axes)
    for ax, cols in zip(axes, rows, strict=True):
        for label, lg in logs.items():
            t = lg["t"]
            m = t <= t_max if t_max is not None else slice(None)
            for c in cols:
                if c in lg:
                    ls = "--" if c.endswith("_ref") or c in ("tau_des", "tau_ff") else "-"
                    name = f"{label}: {c}" if len(logs) > 1 else c
                    ax.plot(t[m], lg[c][m], ls, lw=1.1, label=name)
        ax.set_ylabel(LABELS.get(cols[0], cols[0]))
        ax.grid(True, alpha=0.3)
        n_lines = len(ax.get_lines())
        if len(cols) > 1 or len(logs) > 1:  # at most 6 legend rows, however many lines
            ax.legend(fontsize=7 if n_lines <= 6 else 5, loc="best",
                      ncol=max(1, -(-n_lines // 6)))
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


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
        mets = "".join(f"<li>{html.escape(k)} = {v:.5g}</li>" if isinstance(v, float) else
                       f"<li>{html.escape(k)} = {html.escape(str(v))}</li>"
                       for k, v in s["metrics"].items())
        figs = "".join(f'<img src="{html.escape(Path(f).name)}" width="640">'
                       for f in s["figures"])
        note = f"<p>{html.escape(s['note'])}</p>" if s.get("note") else ""
        secs.append(f"<h2>{html.escape(s['title'])}</h2>{note}<ul>{mets}</ul>{figs}")
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>jointlab report</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:auto}}
table{{border-collapse:collapse;font-size:13px}}td,th{{border:1px solid #aaa;padding:3px 6px}}
td.y{{background:#cfc}}td.n{{background:#fcc}}tr.bad td{{font-weight:bold}}</style></head>
<body><h1>jointlab: papers reproduced in simulation</h1>
<ul>{paper_list}</ul>
<p>{n_ok} of {n_def} claims hold in the variants meant to reproduce the paper;
{n_as} of {len(claims)} rows come out as expected (variants that show a known contradiction are
expected to fail).</p>
<table><tr><th>experiment</th><th>variant</th><th>paper's claim</th><th>paper value</th>
<th>metric</th><th>ours</th><th>tolerance</th><th>holds</th><th>as expected</th></tr>
{''.join(rows)}</table>
{''.join(secs)}</body></html>"""
    return write_text(out_dir / "index.html", page)
