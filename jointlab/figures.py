"""Figure rules in one place: every figure as PNG (>= 150 dpi) and SVG, one colour per case
across the panels, units on every axis, claim thresholds and command limits drawn, no
fixed limits that cut a trace.

The experiments' plot functions build on ``plot_timeseries`` (one panel per row of columns)
and the markers here; ``save_figure`` writes both files.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from jointlab.files import atomic_path
from jointlab.log import Log, command_unit, unit_of

#: resolution of the PNGs [dots per inch]
DPI = 150
#: points a drawn line keeps at most; longer ones are reduced to each bucket's min and max,
#: so spikes stay and the SVG stays small
MAX_POINTS = 1200
#: where a figure's shared legend starts [fraction of the figure's width]
LEGEND_X = 0.86
#: line styles of the columns overlaid in one panel (first: the measurement)
STYLES = ("-", "--", ":", "-.")


def use_agg() -> None:
    """Select matplotlib's file backend (no screen needed)."""
    import matplotlib

    matplotlib.use("Agg", force=True)


def svg_path(png: str | Path) -> Path:
    """The SVG written beside a figure's PNG."""
    return Path(png).with_suffix(".svg")


def save_figure(fig, path: str | Path, dpi: int = DPI, layout: bool = True) -> Path:
    """Lay out ``fig`` (``tight_layout``; ``layout=False``: as it is), write it as PNG to
    ``path`` (``dpi`` >= 150) and as SVG beside it (``svg_path``), close it; returns the
    PNG's path."""
    import matplotlib.pyplot as plt

    path = Path(path).with_suffix(".png")
    # a shared legend (``case_legend``) gets the strip right of the panels; no
    # bbox_inches="tight", which draws every figure twice
    if layout:
        fig.tight_layout(rect=(0.0, 0.0, LEGEND_X - 0.005, 1.0) if fig.legends else None)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=max(dpi, DPI), format="png")
    with atomic_path(svg_path(path)) as tmp, plt.rc_context({"svg.fonttype": "none"}):
        fig.savefig(tmp, format="svg")  # text as text: smaller, faster, editable
    plt.close(fig)
    return path


def case_colours(labels: Iterable[str]) -> dict[str, Any]:
    """One colour per case label (tab10, tab20 beyond 10 cases), in the given order."""
    import matplotlib.pyplot as plt

    labels = list(labels)
    cmap = plt.get_cmap("tab10" if len(labels) <= 10 else "tab20")
    return {lab: cmap(i % cmap.N) for i, lab in enumerate(labels)}


def label(column: str, log: Log | None = None) -> str:
    """An axis label with the unit in brackets: ``tau [N m]``; ``u`` with its plant's
    command and unit from the log's metadata (``u: motor current set point [A]``)."""
    if column == "u" and log is not None and log.meta.get("command"):
        cmd = str(log.meta["command"])
        return f"u: {cmd}" if cmd.rstrip().endswith("]") else f"u: {cmd} [{command_unit(cmd)}]"
    unit = unit_of(column) or "-"
    return f"{column} [{unit}]"


def envelope(x: np.ndarray, y: np.ndarray, n_max: int = MAX_POINTS
             ) -> tuple[np.ndarray, np.ndarray]:
    """At most ``n_max`` points of the line (x, y): each of n_max/2 buckets of samples gives
    its minimum (at the bucket's first x) and its maximum (at its last x), so the drawn line
    keeps every spike. Non-finite samples are dropped first."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(x) <= n_max:
        return x, y
    ok = np.isfinite(y)
    if not ok.all():
        x, y = x[ok], y[ok]
        if len(x) <= n_max:
            return x, y
    starts = np.linspace(0, len(x), n_max // 2 + 1).astype(int)[:-1]
    ends = np.append(starts[1:], len(x)) - 1
    lo, hi = np.minimum.reduceat(y, starts), np.maximum.reduceat(y, starts)
    xs = np.column_stack([x[starts], x[ends]]).ravel()
    ys = np.column_stack([lo, hi]).ravel()
    return xs, ys


def draw_bounds(ax, lo: float, hi: float, text: str, axis: str = "y",
                color: str = "0.2") -> None:
    """A claim's bounds [lo, hi] (either may be infinite) as lines across ``ax`` (a band
    where both are finite), labelled ``text`` in the panel's legend."""
    line = ax.axhline if axis == "y" else ax.axvline
    span = ax.axhspan if axis == "y" else ax.axvspan
    if math.isfinite(lo) and math.isfinite(hi):
        span(lo, hi, color=color, alpha=0.12, lw=0, label=text)
        for v in (lo, hi):
            line(v, color=color, ls="-.", lw=0.8)
        return
    first = True
    for v in (lo, hi):
        if math.isfinite(v):
            line(v, color=color, ls="-.", lw=0.9, label=text if first else None)
            first = False


def draw_claim(ax, claim, scale: float = 1.0, offset: float = 0.0, axis: str = "y",
               text: str | None = None, symmetric: bool = False) -> None:
    """Where ``claim`` (a ``spec.Claim``) is judged: its bounds times ``scale`` plus
    ``offset`` on the panel; ``symmetric``: a bound on a magnitude, drawn at +-."""
    lo, hi = claim.lo * scale + offset, claim.hi * scale + offset
    if scale < 0:
        lo, hi = hi, lo
    text = text or f"claim: {claim.metric} {claim.bounds()}"
    if symmetric:
        b = max(abs(v) for v in (claim.lo, claim.hi) if math.isfinite(v)) * abs(scale)
        draw_bounds(ax, offset - b, offset + b, text, axis)
    else:
        draw_bounds(ax, lo, hi, text, axis)


def mark_saturation(ax, logs: Iterable[Log], t_max: float | None = None) -> int:
    """The command limits of the logs' plant (``meta["command_limits"]``) as red lines
    and the spans where a log's ``u`` is at or beyond them shaded; returns how many samples
    saturate. Without limits a note on the panel says the model has none."""
    logs = list(logs)
    lim = logs[0].meta.get("command_limits")
    unit = command_unit(str(logs[0].meta.get("command", "")))
    if lim is None:
        ax.text(0.01, 0.04, "this plant model has no command limit", transform=ax.transAxes,
                fontsize=7, color="0.35")
        return 0
    lo, hi = float(lim[0]), float(lim[1])
    ax.axhline(lo, color="tab:red", lw=0.8, ls="-.")
    ax.axhline(hi, color="tab:red", lw=0.8, ls="-.",
               label=f"command limit {hi:+.4g} / {lo:+.4g} {unit}")
    n = 0
    for lg in logs:
        m = lg["t"] <= t_max if t_max is not None else slice(None)
        t, u = lg["t"][m], lg["u"][m]
        sat = (u >= hi) | (u <= lo)
        d = np.diff(np.concatenate([[0], sat.astype(np.int8), [0]]))
        for a, b in zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0] - 1, strict=True):
            ax.axvspan(t[a], t[b], color="tab:red", alpha=0.12, lw=0,
                       label=None if n else "saturated")
            n += int(b - a + 1)
    return n


def _legends(fig, axes, logs: dict[str, Log], colours: dict[str, Any]) -> None:
    """Per panel: the line styles of its columns (and any claim/limit marks); the cases'
    colours once for the whole figure (beside the panels) where there are several."""
    for ax in axes:
        handles, names = ax.get_legend_handles_labels()
        if handles:
            ax.legend(handles, names, fontsize=6, loc="best", framealpha=0.7)
    if len(logs) > 1:
        case_legend(fig, colours)


def case_legend(fig, colours: dict[str, Any], title: str = "case") -> None:
    """One legend for the figure, beside its panels: each case's colour (``case_colours``)."""
    from matplotlib.lines import Line2D

    hs = [Line2D([], [], color=c, lw=2) for c in colours.values()]
    fig.legend(hs, list(colours), loc="center left", bbox_to_anchor=(LEGEND_X, 0.5), fontsize=7,
               title=title, title_fontsize=7, ncol=1 if len(colours) <= 16 else 2,
               frameon=False)


Marks = Callable[[dict[str, Any]], None]


def plot_timeseries(logs: dict[str, Log], rows: list[list[str]], path: Path, title: str,
                    t_max: float | None = None, marks: Marks | None = None) -> Path:
    """One panel per row (the row's columns overlaid: solid, dashed, dotted), one colour
    per log across every panel, the command's limits and saturated spans on the ``u``
    panel; ``marks(axes)`` adds claim thresholds (axes by the row's first column). Saved
    with ``save_figure``; returns the PNG's path."""
    import matplotlib.pyplot as plt

    colours = case_colours(logs)
    fig, axes = plt.subplots(len(rows), 1, sharex=True, figsize=(7.2, 1.7 * len(rows) + 0.8))
    axes = list(np.atleast_1d(axes))
    first = next(iter(logs.values()))
    for ax, cols in zip(axes, rows, strict=True):
        present = [c for c in cols if any(c in lg for lg in logs.values())]
        for lab, lg in logs.items():
            t = lg["t"]
            m = t <= t_max if t_max is not None else slice(None)
            for i, c in enumerate(present):
                if c in lg:
                    x, y = envelope(t[m], lg[c][m])
                    ax.plot(x, y, STYLES[i % len(STYLES)], color=colours[lab], lw=1.0)
        if len(present) > 1:  # which style is which column
            for i, c in enumerate(present):
                ax.plot([], [], STYLES[i % len(STYLES)], color="k", lw=1.0, label=c)
        if "u" in present:
            mark_saturation(ax, logs.values(), t_max)
        ax.set_ylabel(label(cols[0], first) if len(present) <= 1 or cols[0] == "u" else
                      f"{' / '.join(present)} [{unit_of(cols[0]) or '-'}]", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    if marks is not None:
        marks({cols[0]: ax for ax, cols in zip(axes, rows, strict=True)})
    _legends(fig, axes, logs, colours)
    fig.suptitle(title, fontsize=9)
    h = fig.get_figheight()  # margins in inches: the stack's layout is known, no tight_layout
    fig.subplots_adjust(left=0.85 / fig.get_figwidth(), bottom=0.5 / h, top=1.0 - 0.45 / h,
                        right=LEGEND_X - 0.01 if fig.legends else 0.98, hspace=0.12)
    return save_figure(fig, path, layout=False)


__all__ = ["DPI", "case_colours", "case_legend", "draw_bounds", "draw_claim", "envelope", "label",
           "mark_saturation", "plot_timeseries", "save_figure", "svg_path", "use_agg"]
