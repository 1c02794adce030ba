"""What a sweep writes: the table (Parquet, CSV), plots of each metric and a summary."""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from jointlab import experiments
from jointlab.batch import claim_columns
from jointlab.errors import JointlabError
from jointlab.figures import save_figure
from jointlab.files import atomic_path, write_text
from jointlab.log import INF_TEXT, unit_of
from jointlab.simulate import TAU_LIMIT, THETA_LIMIT

#: metric thresholds drawn on heat maps (the issue's design limits)
LIMITS = {"gain_margin_db": 6.0, "phase_margin_deg": 45.0}


#: what "diverged" and "unstable linear loop" count, and why they differ
STABILITY_NOTE = (
    f"diverged: the simulation blew up (|theta| > {THETA_LIMIT:g} rad, |tau| > "
    f"{TAU_LIMIT:g} N m or a non-finite command) and was stopped. Unstable linear loop "
    "(closed_loop_stable = 0): the loop linearised at the operating point has a pole "
    "outside the unit circle. A linearly unstable variant need not diverge: its oscillation "
    "grows until something nonlinear bounds it (the hard stops, a limit cycle between them; "
    "valve saturation on the physical plant) or the run ends before it grows past the "
    "limits. Heat maps draw both kinds grey.")


def metric_columns(df: pd.DataFrame, name: str, keys: list[str]) -> list[str]:
    """Float metric columns with at least one finite value (not the experiment's keys: a key
    held with ``--set`` is one value in every row)."""
    skip = {"variant", "diverged", "error", "fast", "claims_hold", *claim_columns(name), *keys,
            *(p.name for p in experiments.get(name).params)}
    out = []
    for c in df.columns:
        if c in skip or not pd.api.types.is_float_dtype(df[c]):
            continue
        if np.isfinite(df[c].to_numpy()).any():
            out.append(c)
    return out


def constant_metrics(df: pd.DataFrame, metrics: list[str]) -> list[str]:
    """The ``metrics`` with one value in every variant (NaN counting as a value): a heat map
    of one of them is one colour, so the grid's figures leave them out (their value is in
    the table)."""
    return [m for m in metrics if df[m].nunique(dropna=False) <= 1]


def spec_summary(df: pd.DataFrame, rows: list[dict]) -> dict[str, Any]:
    """How often a gains file's spec (its ``spec`` rows: metric, op, bound) holds over the
    variants: each item's count and fraction, and the fraction of variants meeting every
    item the table has. A diverged or failed variant (NaN metric) fails each item; an item
    whose metric the table lacks (the margins of a ``--no-margins`` sweep) is listed under
    ``missing`` and left out of ``fraction_all_hold``."""
    from jointlab.design.spec import Spec

    n = len(df)
    items, missing = [], []
    every = np.ones(n, dtype=bool)
    for r in rows:
        sp = Spec(str(r["metric"]), str(r["op"]), float(r["bound"]), bool(r.get("default")))
        if sp.metric not in df:
            missing.append(str(sp))
            continue
        ok = np.array([sp.holds(float(v)) for v in df[sp.metric].to_numpy(dtype=float)],
                      dtype=bool)
        every &= ok
        items.append({"metric": sp.metric, "op": sp.op, "bound": sp.bound,
                      "default": sp.default, "holds": int(ok.sum()), "broken": n - int(ok.sum()),
                      "fraction_holds": float(ok.mean()) if n else 0.0})
    return {"items": items, "missing": missing,
            "holds_all": int(every.sum()) if items else 0,
            "fraction_all_hold": float(every.mean()) if n and items else 0.0}


def summary(df: pd.DataFrame, name: str, keys: list[str], wall_s: float, backend: str,
            max_listed: int = 10, spec: list[dict] | None = None) -> dict[str, Any]:
    """Counts of unstable (diverged) variants, failed runs and each claim's pass rate; with
    ``spec`` (a gains file's spec rows) also how often that spec holds (``spec_summary``)."""
    exp = experiments.get(name)
    n = len(df)
    div = df[df["diverged"]]
    failed = df[(~df["diverged"]) & (df["error"] != "")]
    claims = []
    for c, col in zip(exp.claims, claim_columns(name), strict=True):
        ok = int(df[col].sum())
        claims.append({"metric": c.metric, "bounds": c.bounds(), "paper": c.text,
                       "holds": ok, "broken": n - ok, "fraction_holds": ok / n if n else 0.0})

    lin_mask = (df["closed_loop_stable"] == 0.0) if "closed_loop_stable" in df else \
        pd.Series(False, index=df.index)
    lin, lin_bounded = int(lin_mask.sum()), int((lin_mask & ~df["diverged"]).sum())

    def listed(part: pd.DataFrame) -> list[dict]:
        return [{"variant": int(r["variant"]), **{k: _plain(r[k]) for k in keys}}
                for _, r in part.head(max_listed).iterrows()]

    return {"experiment": name, "backend": backend, "variants": n, "wall_s": wall_s,
            "variants_per_s": n / wall_s if wall_s > 0 else math.inf,
            "unstable": int(len(div)), "unstable_listed": listed(div),
            "linear_unstable": lin,
            "linear_unstable_not_diverged": lin_bounded,
            "stability_note": STABILITY_NOTE,
            "failed": int(len(failed)), "failed_listed": listed(failed),
            "fraction_all_claims_hold": float(df["claims_hold"].mean()) if n else 0.0,
            "broke_a_claim": int((~df["claims_hold"]).sum()), "claims": claims,
            "constant_metrics": constant_metrics(df, metric_columns(df, name, keys)),
            "spec": None if spec is None else spec_summary(df, spec)}


def _plain(v: Any) -> Any:
    return v.item() if hasattr(v, "item") else v


def table_columns(df: pd.DataFrame, name: str) -> dict[str, str]:
    """Column renames for a written table: each ``--set`` key of experiment ``name`` gets
    its unit's suffix (``k_pos`` -> ``k_pos_nm_per_rad``, ``Param.column``); metric
    columns already carry theirs."""
    exp = experiments.get(name)
    keys = {p.name: p.column for p in exp.params}
    return {c: keys[c] for c in df.columns if c in keys and keys[c] != c}


def _csv_frame(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with each float column that holds an infinity as text: ``1e999`` /
    ``-1e999`` (read as a float by pandas, polars and DuckDB, whose sniffer types a column
    of ``inf`` as a date), other values with 17 significant digits, NaN empty."""
    out = df
    for c in df.columns:
        col = df[c]
        if not pd.api.types.is_float_dtype(col) or not np.isinf(col.to_numpy()).any():
            continue
        if out is df:
            out = df.copy()
        out[c] = [("" if math.isnan(v) else INF_TEXT if v == math.inf
                   else "-" + INF_TEXT if v == -math.inf else f"{v:.17g}")
                  for v in col.to_numpy(dtype=float)]
    return out


def write_table(df: pd.DataFrame, out: Path, stem: str = "results", name: str | None = None
                ) -> list[Path]:
    """results.parquet and results.csv (each written atomically); with the experiment's
    ``name``, its keys' columns carry their units (``table_columns``)."""
    out.mkdir(parents=True, exist_ok=True)
    if name is not None:
        df = df.rename(columns=table_columns(df, name))
    pq, csv = out / f"{stem}.parquet", out / f"{stem}.csv"
    with atomic_path(pq) as tmp:
        df.to_parquet(tmp, index=False)
    with atomic_path(csv) as tmp:
        _csv_frame(df).to_csv(tmp, index=False, float_format="%.17g")
    return [pq, csv]


class ChunkWriter:
    """Writes each completed chunk of a sweep to ``out/chunks/`` as it comes (pass it as
    ``run_sweep(on_chunk=...)``), so an interrupted sweep loses at most the chunks running;
    ``partial`` gathers what is done into ``results.partial.{parquet,csv}``, ``finish``
    removes the chunks once the whole table is written."""

    def __init__(self, out: Path, name: str, keys: list[str]) -> None:
        self.dir = out / "chunks"
        self.name, self.keys = name, keys
        self.paths: list[Path] = []
        self.rows = 0

    def __call__(self, part: pd.DataFrame) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        first = int(part["variant"].iloc[0]) if len(part) else 0
        path = self.dir / f"chunk-{first:09d}.parquet"
        with atomic_path(path) as tmp:
            part.to_parquet(tmp, index=False)
        self.paths.append(path)
        self.rows += len(part)

    def partial(self) -> list[Path]:
        """The completed chunks as one table (variant order): results.partial.*"""
        from jointlab.sweep.backends import merge

        if not self.paths:
            return []
        parts = [pd.read_parquet(p) for p in sorted(self.paths)]
        return write_table(merge(parts, self.name, self.keys), self.dir.parent,
                           "results.partial", self.name)

    def finish(self) -> None:
        """Remove the chunks (the full table is written) and any earlier partial table."""
        for p in self.paths:
            p.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            self.dir.rmdir()
        for p in (self.dir.parent / "results.partial.parquet",
                  self.dir.parent / "results.partial.csv"):
            p.unlink(missing_ok=True)


def _limit(metric: str) -> float | None:
    for suffix, v in LIMITS.items():
        if metric.endswith(suffix):
            return v
    return None


def _bounds(name: str) -> dict[str, list]:
    """Each metric's thresholds to draw: its claims' (Claim objects) and the design
    limits (``LIMITS``)."""
    out: dict[str, list] = {}
    for c in experiments.get(name).claims:
        out.setdefault(c.metric, []).append(c)
    return out


def _key_label(name: str, key: str) -> str:
    """A --set key's axis label with its unit: ``k_pos [N m/rad]``."""
    try:
        unit = experiments.get(name).param(key).unit
    except JointlabError:  # not a key of the experiment (a column of the table)
        unit = unit_of(key)
    return f"{key} [{unit or '-'}]"


def _metric_label(metric: str) -> str:
    """``metric [unit]``; a per-case metric (``t90_s_up``) has the unit of its base."""
    base, unit = metric, unit_of(metric)
    while not unit and "_" in base:
        base = base.rsplit("_", 1)[0]
        unit = unit_of(base) if base.count("_") else ""
    return f"{metric} [{unit or '-'}]"


def unstable_mask(df: pd.DataFrame) -> np.ndarray:
    """Variants whose linear loop is unstable (closed_loop_stable = 0) or that diverged:
    drawn grey, left out of the colour scale."""
    bad = df["diverged"].to_numpy(dtype=bool).copy()
    if "closed_loop_stable" in df:
        bad |= df["closed_loop_stable"].to_numpy(dtype=float) == 0.0
    return bad


def plot(df: pd.DataFrame, name: str, grid_keys: list[str], sampled: bool,
         out: Path) -> list[Path]:
    """Heat maps (two grid keys, no samples), lines (one grid key) or histograms (samples);
    every axis with its unit, the claims' thresholds drawn (``figures.draw_claim``)."""
    from jointlab.figures import draw_bounds, draw_claim, use_agg

    use_agg()
    import matplotlib.pyplot as plt

    keys = [k for k in grid_keys if pd.api.types.is_numeric_dtype(df[k])]
    metrics = metric_columns(df, name, grid_keys)
    claims = _bounds(name)
    paths: list[Path] = []
    if sampled or not grid_keys:
        fig = _panels(plt, len(metrics))
        for ax, m in zip(fig.axes, metrics, strict=False):
            x = df[m].to_numpy()
            x = x[np.isfinite(x)]
            # one filled outline, not a rectangle a bin (the same histogram; the 60 bars of
            # each of the arm's 22 panels were half of a 10,000-run sweep's 6 s of figures)
            ax.hist(x, bins=min(60, max(5, int(np.sqrt(len(x))))), color="tab:blue",
                    histtype="stepfilled")
            for c in claims.get(m, []):
                draw_claim(ax, c, axis="x", text=f"claim {c.bounds()}")
            lim = _limit(m)
            if lim is not None:
                draw_bounds(ax, lim, math.inf, f"design limit {lim:g}", axis="x",
                            color="tab:red")
            ax.set_xlabel(_metric_label(m), fontsize=7)
            ax.set_ylabel("variants [-]", fontsize=7)
            ax.set_title(f"n = {len(x)}", fontsize=7)
            ax.tick_params(labelsize=6)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=5, loc="best")
        fig.suptitle(f"{name}: {len(df)} samples")
        paths.append(save_figure(fig, out / "histograms.png"))
    elif len(grid_keys) == 2 and len(keys) == 2:
        ky, kx = keys
        bad = unstable_mask(df)
        const = set(constant_metrics(df, metrics))
        for m in (m for m in metrics if m not in const):
            d = df.copy()
            if m != "closed_loop_stable":
                d.loc[bad, m] = np.nan
            tab = d.pivot_table(index=ky, columns=kx, values=m, aggfunc="mean", dropna=False)
            z = np.ma.masked_invalid(tab.to_numpy(dtype=float))
            fig, ax = plt.subplots(figsize=(6.4, 4.8))
            cmap = plt.get_cmap("viridis").with_extremes(bad="0.75")
            xs, ys = tab.columns.to_numpy(float), tab.index.to_numpy(float)
            im = ax.pcolormesh(xs, ys, z, shading="nearest", cmap=cmap)
            fig.colorbar(im, ax=ax, label=_metric_label(m))
            levels = [v for c in claims.get(m, []) for v in (c.lo, c.hi) if math.isfinite(v)]
            if _limit(m) is not None:
                levels.append(_limit(m))
            levels = sorted({v for v in levels if z.count() and z.min() < v < z.max()})
            if levels and min(z.shape) > 1:
                cs = ax.contour(xs, ys, z, levels=levels, colors="w", linewidths=1.2)
                ax.clabel(cs, fmt="%g", fontsize=7)
            ax.set_xlabel(_key_label(name, kx))
            ax.set_ylabel(_key_label(name, ky))
            grey = ("grey: linear loop unstable, diverged or undefined"
                    if m != "closed_loop_stable" else "1 = stable, 0 = unstable")
            ax.set_title(f"{name}: {m}\n({grey}; white: claim / design thresholds)",
                         fontsize=8)
            paths.append(save_figure(fig, out / f"heatmap_{m}.png"))
    elif len(grid_keys) == 1 and keys:
        k = keys[0]
        fig = _panels(plt, len(metrics))
        d = df.sort_values(k)
        for ax, m in zip(fig.axes, metrics, strict=False):
            ax.plot(d[k], d[m], ".-")
            for c in claims.get(m, []):
                draw_claim(ax, c, text=f"claim {c.bounds()}")
            ax.set_xlabel(_key_label(name, k), fontsize=7)
            ax.set_ylabel(_metric_label(m), fontsize=7)
            ax.tick_params(labelsize=6)
        fig.suptitle(f"{name} over {k}")
        paths.append(save_figure(fig, out / "lines.png"))
    return paths


def _panels(plt, n: int):
    cols = min(4, max(1, n))
    rows = max(1, math.ceil(n / cols))
    fig, axs = plt.subplots(rows, cols, figsize=(3.4 * cols, 2.8 * rows), squeeze=False)
    for ax in axs.ravel()[n:]:
        fig.delaxes(ax)
    return fig


def write_summary(s: dict, out: Path) -> Path:
    """summary.json."""
    return write_text(out / "summary.json", json.dumps(s, indent=2, default=_plain))


__all__ = ["ChunkWriter", "constant_metrics", "metric_columns", "plot", "spec_summary", "summary",
           "table_columns", "write_summary", "write_table"]
