"""The figure rules: PNG >= 150 dpi and SVG for each, units on every axis, one colour per
case across the panels, no trace outside its axes, claim bounds and command limits drawn,
unstable sweep variants grey."""

from __future__ import annotations

import math
import re
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from jointlab import experiments
from jointlab.figures import DPI, envelope, plot_timeseries, svg_path, use_agg
from jointlab.log import Log

use_agg()
import matplotlib.figure  # noqa: E402
from matplotlib.collections import QuadMesh  # noqa: E402


@pytest.fixture
def figures(monkeypatch):
    """Every Figure saved while the test runs (inspected at its first savefig)."""
    seen: list = []
    orig = matplotlib.figure.Figure.savefig

    def spy(self, *a, **kw):
        if not any(f is self for f in seen):
            seen.append(self)
        return orig(self, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    return seen


def png_dpi(path: Path) -> float:
    """The dots per inch a PNG's pHYs chunk gives (0 without one)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    i = 8
    while i < len(data):
        n, kind = struct.unpack(">I4s", data[i:i + 8])
        if kind == b"pHYs":
            ppu_x, _, unit = struct.unpack(">IIB", data[i + 8:i + 17])
            return ppu_x * 0.0254 if unit == 1 else 0.0
        i += 12 + n
    return 0.0


def is_svg(path: Path) -> bool:
    return ET.parse(path).getroot().tag.endswith("svg")


def data_axes(fig):
    """The figure's panels (colour bars left out)."""
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def check_rules(fig) -> None:
    """Units on both axes of every panel; every drawn line inside its panel's y-limits."""
    for ax in data_axes(fig):
        xlab = next((a.get_xlabel() for a in ax.get_shared_x_axes().get_siblings(ax)
                     if a.get_xlabel()), "")  # panels over a shared time axis: the bottom's
        for lab in (xlab, ax.get_ylabel()):
            assert re.search(r"\[[^\]]+\]", lab), f"no unit in {lab!r}"
        lo, hi = ax.get_ylim()
        for line in ax.get_lines():
            if line.get_transform() != ax.transData:
                continue
            y = np.asarray(line.get_ydata(), dtype=float)
            y = y[np.isfinite(y)]
            if y.size:
                assert lo <= y.min() and y.max() <= hi, (
                    f"{ax.get_ylabel()}: a trace leaves the panel ({y.min():g}..{y.max():g} "
                    f"vs limits {lo:g}..{hi:g})")


@pytest.mark.parametrize("name, sets", [
    ("hyd-step", {"plant": "hydraulic-physical", "settle_s": 0.3}),
    ("hyd-gravity-hold", {"positions_rad": (0.0, 0.6), "hold_s": 0.8}),
    ("hyd-drop-ff", {"duration_s": 3.0}),
    ("tbvc-torque", {"tau_des_nm": (3.0, 10.0), "hold_s": 0.8}),
])
def test_every_figure_png_svg_units_and_no_clipping(tmp_path, figures, name, sets):
    res = experiments.run_experiment(name, sets, out_dir=tmp_path)
    pngs = [Path(a) for a in res.artifacts if a.endswith(".png")]
    assert pngs and len(figures) == len(pngs)
    for p in pngs:
        assert png_dpi(p) >= DPI - 0.5, p.name
        assert svg_path(p).is_file() and is_svg(svg_path(p)), p.name
        assert str(svg_path(p)) in res.artifacts
    for fig in figures:
        check_rules(fig)


def _two_cases() -> dict[str, Log]:
    t = np.linspace(0.0, 1.0, 501)
    meta = {"command": "motor current set point [A]", "command_limits": [-1.0, 1.0]}
    return {"slow": Log({"t": t, "theta": t, "tau": np.sin(5 * t), "tau_des": 0 * t,
                         "u": 2.0 * np.sin(6 * t)}, meta),
            "fast": Log({"t": t, "theta": 2 * t, "tau": np.cos(5 * t),
                         "tau_des": 0.5 + 0 * t, "u": 0.5 * np.cos(6 * t)}, meta)}


def test_a_case_has_one_colour_in_every_panel_and_the_legend(tmp_path, figures):
    logs = _two_cases()
    plot_timeseries(logs, [["theta"], ["tau", "tau_des"], ["u"]], tmp_path / "x.png", "x")
    (fig,) = figures
    legend = {t.get_text(): h.get_color() for t, h in
              zip(fig.legends[0].get_texts(), fig.legends[0].legend_handles, strict=True)}
    assert set(legend) == {"slow", "fast"} and legend["slow"] != legend["fast"]
    found = 0
    for ax in data_axes(fig):
        for line in ax.get_lines():
            y = np.asarray(line.get_ydata(), dtype=float)
            for lab, lg in logs.items():
                for c in ("theta", "tau", "tau_des", "u"):
                    if len(y) == len(lg[c]) and np.array_equal(y, lg[c]):
                        assert line.get_color() == legend[lab], (ax.get_ylabel(), lab, c)
                        found += 1
    assert found == 8  # each case's theta, tau, tau_des and u
    check_rules(fig)


def test_saturated_spans_and_limits_drawn_on_the_command_panel(tmp_path, figures):
    plot_timeseries(_two_cases(), [["u"]], tmp_path / "u.png", "u")
    ax = data_axes(figures[0])[0]
    assert ax.get_ylabel() == "u: motor current set point [A]"
    levels = {float(ln.get_ydata()[0]) for ln in ax.get_lines()
              if len(ln.get_ydata()) == 2 and ln.get_ydata()[0] == ln.get_ydata()[1]}
    assert {-1.0, 1.0} <= levels
    spans = [p for p in ax.patches]
    # "slow" (2 sin 6t) is beyond +-1 twice in [0, 1] s; "fast" (0.5 cos 6t) never
    t = np.linspace(0.0, 1.0, 501)
    sat = np.abs(2.0 * np.sin(6 * t)) >= 1.0
    runs = int(np.sum(np.diff(sat.astype(int)) == 1) + sat[0])
    assert len(spans) == runs and runs >= 2


def test_hydraulic_physical_step_saturates_its_valve(tmp_path, figures):
    """On the physical plant the step's valve command passes the rated current: the limits
    come from the plant, and the figure shades the saturated span."""
    res = experiments.run_experiment("hyd-step", {"plant": "hydraulic-physical",
                                                  "settle_s": 0.3}, out_dir=tmp_path)
    lg = res.logs["up"]
    lo, hi = lg.meta["command_limits"]
    assert lo < 0 < hi and np.abs(lg["u"]).max() > hi
    u_ax = [ax for ax in data_axes(figures[0]) if ax.get_ylabel().startswith("u:")][0]
    assert any(p.get_label() == "saturated" for p in u_ax.patches)


def test_envelope_keeps_every_spike():
    x = np.arange(100_000, dtype=float)
    y = np.zeros_like(x)
    y[12_345], y[99_998] = 7.0, -3.0
    xe, ye = envelope(x, y, 1000)
    assert len(xe) <= 1000 and ye.max() == 7.0 and ye.min() == -3.0
    assert np.all(np.diff(xe) >= 0)


def test_electric_log_units_at_the_source(tmp_path):
    import json

    res = experiments.run_experiment("tbvc-torque", {"tau_des_nm": (3.0,), "hold_s": 0.8},
                                     out_dir=tmp_path)
    side = next(Path(a) for a in res.artifacts if a.endswith(".meta.json"))
    units = json.loads(side.read_text())["units"]
    assert units["current_a"] == "A" and units["gear_deflection_rad"] == "rad"
    assert units["motor_velocity_rad_s"] == "rad/s" and units["u"] == "A"
    assert all(units.values()), [k for k, v in units.items() if not v]


def _sweep_frame() -> pd.DataFrame:
    kp, kv = np.meshgrid([1000.0, 2000.0, 3000.0], [50.0, 100.0, 200.0], indexing="ij")
    n = kp.size
    over = np.linspace(0.0, 0.2, n)
    stable = np.ones(n)
    stable[[2, 5]] = 0.0
    over[[2, 5]] = 14.0  # what an unstable variant gives: it must not set the colour scale
    return pd.DataFrame({"variant": np.arange(n), "k_pos": kp.ravel(), "k_vel": kv.ravel(),
                         "overshoot": over, "closed_loop_stable": stable,
                         "diverged": np.zeros(n, bool), "error": [""] * n,
                         "fast": np.ones(n, bool), "claim_t90_s": np.ones(n, bool),
                         "claim_overshoot": over <= 0.05,
                         "claim_steady_error_rad": np.ones(n, bool),
                         "claims_hold": over <= 0.05})


def test_sweep_heat_map_draws_unstable_variants_grey(tmp_path, figures):
    from jointlab.sweep.output import plot, summary

    df = _sweep_frame()
    paths = plot(df, "hyd-step", ["k_pos", "k_vel"], False, tmp_path)
    assert tmp_path / "heatmap_overshoot.png" in paths
    fig = next(f for f in figures if "overshoot" in data_axes(f)[0].get_title())
    ax = data_axes(fig)[0]
    assert ax.get_xlabel() == "k_vel [N m s/rad]" and ax.get_ylabel() == "k_pos [N m/rad]"
    mesh = next(c for c in ax.collections if isinstance(c, QuadMesh))
    z = mesh.get_array()
    grid = np.ma.getmaskarray(z).reshape(3, 3)  # rows k_pos, columns k_vel
    assert grid[0, 2] and grid[1, 2] and grid.sum() == 2
    assert mesh.norm.vmax <= 0.2 + 1e-12  # the 14 of the unstable ones is not on the scale
    check_rules(fig)
    s = summary(df, "hyd-step", ["k_pos", "k_vel"], 1.0, "local")
    assert s["linear_unstable"] == 2 and s["linear_unstable_not_diverged"] == 2
    assert "pole outside the unit circle" in s["stability_note"]


def test_sweep_histograms_draw_the_claims(tmp_path, figures):
    from jointlab.sweep.output import plot

    df = _sweep_frame()
    plot(df, "hyd-step", [], True, tmp_path)
    (fig,) = figures
    by_metric = {ax.get_xlabel().split(" [")[0]: ax for ax in data_axes(fig)}
    ax = by_metric["overshoot"]
    xs = {float(ln.get_xdata()[0]) for ln in ax.get_lines()}
    assert any(math.isclose(x, 0.05) for x in xs)
    check_rules(fig)
