"""`jointlab sweep`: files written, plots, summary, and one-line errors with exit 2."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import jointlab.experiments.hydraulic  # noqa: F401
from jointlab.cli import main
from jointlab.sweep.output import metric_columns


def test_grid_sweep_writes_table_heat_maps_and_summary(tmp_path, capsys):
    out = tmp_path / "grid"
    rc = main(["sweep", "hyd-step", "--grid", "k_pos=2000:20000:3", "--grid",
               "k_vel=20:250:2", "--set", "settle_s=0.3", "--out", str(out), "-q"])
    assert rc == 0
    df = pd.read_parquet(out / "results.parquet")
    csv = pd.read_csv(out / "results.csv")
    # a key's column carries its unit, as the metrics' do
    assert len(df) == 6 and df["k_pos_nm_per_rad"].tolist() == (
        [2000.0] * 2 + [11000.0] * 2 + [20000.0] * 2)
    assert list(csv.columns) == list(df.columns) and "k_vel_nm_s_per_rad" in csv
    np.testing.assert_array_equal(df["t90_s"].to_numpy(), csv["t90_s"].to_numpy())
    assert (out / "heatmap_t90_s.png").stat().st_size > 1000
    assert (out / "heatmap_position_loop_phase_margin_deg.png").exists()
    s = json.loads((out / "summary.json").read_text())
    # a metric with one value over the grid (the torque loop's margins do not depend on
    # K_pos and K_vel) gets no heat map, and the summary and the output say so
    const = [c for c in df.columns if c in s["constant_metrics"]]
    assert "torque_loop_phase_margin_deg" in const and "t90_s" not in const
    assert all(df[c].nunique(dropna=False) == 1 for c in const)
    assert not (out / "heatmap_torque_loop_phase_margin_deg.png").exists()
    keys = ["k_pos_nm_per_rad", "k_vel_nm_s_per_rad"]  # (the table names them with units)
    varying = [m for m in metric_columns(df, "hyd-step", keys) if m not in const]
    assert {p.name for p in out.glob("heatmap_*.png")} == {f"heatmap_{m}.png" for m in varying}
    assert s["variants"] == 6
    assert s["linear_unstable"] == int((df["closed_loop_stable"] == 0).sum()) >= 1
    t90 = next(c for c in s["claims"] if c["metric"] == "t90_s")
    assert t90["holds"] == int(df["claim_t90_s"].sum())
    text = capsys.readouterr().out
    assert "6 variants on local" in text and "claim t90_s" in text
    assert "one value in every variant (no heat map" in text


def test_monte_carlo_writes_histograms(tmp_path):
    out = tmp_path / "mc"
    rc = main(["sweep", "hyd-step", "--perturb", "mass_scale=0.2", "--perturb",
               "valve_gain_scale=0.3", "--samples", "12", "--seed", "4", "--set",
               "settle_s=0.3", "--no-margins", "--out", str(out), "-q"])
    assert rc == 0
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 12 and df["mass_scale"].between(0.8, 1.2).all()
    assert "torque_loop_phase_margin_deg" not in df
    assert (out / "histograms.png").exists()


@pytest.mark.parametrize("argv,words", [
    (["--grid", "k_pos=1:2"], "START:STOP:N"),
    (["--grid", "k_pos=1:9e9:2"], "k_pos"),
    (["--perturb", "mass_scale=0.2"], "--samples"),
    (["--grid", "bogus=1:2:2"], "valid keys"),
    (["--grid", "k_pos=1:2:2", "--backend", "local", "--address", "x:1"], "--backend ray"),
])
def test_mistakes_are_one_line_errors(tmp_path, capsys, argv, words):
    rc = main(["sweep", "hyd-step", *argv, "--out", str(tmp_path / "x"), "-q"])
    err = capsys.readouterr().err
    assert rc == 2
    assert words in err and err.count("\n") == 1 and "Traceback" not in err


def test_sweep_with_a_gains_file_scores_the_files_spec(tmp_path, capsys):
    """``sweep --gains FILE``: the summary scores the file's own spec (what tune designed
    for), item by item from the table, besides the paper's claims; a spec metric the table
    lacks (margins under --no-margins) is listed as not scored."""
    from jointlab import experiments

    exp = experiments.get("hyd-step")
    gains = {k: {"value": float(exp.param(k).default), "unit": exp.param(k).unit}
             for k in ("k_torque", "k_od", "k_pos", "k_vel")}
    spec = [{"metric": "t90_s", "op": "<=", "bound": 0.06, "default": False},
            {"metric": "overshoot", "op": "<=", "bound": 0.02, "default": False},
            {"metric": "torque_loop_phase_margin_deg", "op": ">=", "bound": 45.0,
             "default": True}]
    f = tmp_path / "gains.json"
    f.write_text(json.dumps({"format": "jointlab-gains", "version": 1, "experiment": "hyd-step",
                             "plant": exp.param("plant").default, "gains": gains,
                             "spec": spec}))
    out = tmp_path / "sw"
    assert main(["sweep", "hyd-step", "--gains", str(f), "--grid", "k_pos=2000:20000:4",
                 "--set", "settle_s=0.3", "--no-margins", "--out", str(out), "-q"]) == 0
    df = pd.read_parquet(out / "results.parquet")
    s = json.loads((out / "summary.json").read_text())["spec"]
    assert s["missing"] == ["torque_loop_phase_margin_deg>=45"]
    t90 = df["t90_s"].to_numpy()
    over = df["overshoot"].to_numpy()
    both = (t90 <= 0.06) & (over <= 0.02)
    assert [c["holds"] for c in s["items"]] == [int((t90 <= 0.06).sum()),
                                                int((over <= 0.02).sum())]
    assert s["holds_all"] == int(both.sum())
    assert s["fraction_all_hold"] == pytest.approx(both.mean())
    text = capsys.readouterr().out
    assert "spec t90_s<=0.06" in text and "the gains file's spec holds" in text
