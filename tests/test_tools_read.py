"""Logs and sweep tables open in the tools people use with no options; CLI habits."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from jointlab.cli import main
from jointlab.errors import JointlabError
from jointlab.log import Log, meta_path
from jointlab.params import Param


def _log() -> Log:
    rng = np.random.default_rng(5)
    n = 40
    return Log({"t": np.arange(n) * 1e-3, "theta": rng.standard_normal(n) * 1e-7,
                "tau": rng.standard_normal(n) * 1e5, "current_a": np.full(n, np.pi),
                "gain_margin_db": np.r_[np.full(n - 1, np.inf), -np.inf]},
               {"plant": "hydraulic-paper", "valve_ratio": 0.1})


def test_log_csv_opens_in_pandas_with_no_options(tmp_path):
    log = _log()
    p = log.to_csv(tmp_path / "run.csv")
    df = pd.read_csv(p)
    assert list(df.columns) == log.names
    for n in log.names:
        assert df[n].dtype == np.float64
        np.testing.assert_allclose(df[n].to_numpy(), log[n], rtol=1e-15)
    assert np.isposinf(df["gain_margin_db"].iloc[0]) and np.isneginf(df["gain_margin_db"].iloc[-1])
    side = json.loads(meta_path(p).read_text())
    assert meta_path(p).name == "run.meta.json" and side["meta"] == log.meta
    assert side["units"] == {"t": "s", "theta": "rad", "tau": "N m", "current_a": "A",
                             "gain_margin_db": "dB"}  # jointlab.log.unit_of
    back = Log.from_csv(p)  # ours still round-trips exactly, metadata included
    assert back.meta == log.meta and back.names == log.names
    for n in log.names:
        assert np.array_equal(back[n], log[n])


def test_old_format_logs_with_hash_lines_still_load(tmp_path):
    p = tmp_path / "v1.csv"
    p.write_text('# jointlab-log v1\n# meta: {"k": 1.5, "plant": "x"}\nt,theta\n0,1.5\n'
                 "0.001,inf\n")
    lg = Log.from_csv(p)
    assert lg.meta == {"k": 1.5, "plant": "x"} and lg["theta"][1] == math.inf


def test_a_broken_sidecar_is_one_line_naming_it(tmp_path):
    p = _log().to_csv(tmp_path / "run.csv")
    meta_path(p).write_text("{not json")
    with pytest.raises(JointlabError, match="run.meta.json"):
        Log.from_csv(p)


def test_log_csv_in_polars_and_duckdb(tmp_path):
    p = _log().to_csv(tmp_path / "run.csv")
    pl = pytest.importorskip("polars", reason="polars not installed (optional check)")
    df = pl.read_csv(p)
    assert df.columns == _log().names and all(str(t) == "Float64" for t in df.dtypes)
    assert df["gain_margin_db"][0] == math.inf
    duckdb = pytest.importorskip("duckdb", reason="duckdb not installed (optional check)")
    rel = duckdb.sql(f"select * from read_csv_auto('{p}')")
    assert {str(t) for t in rel.types} == {"DOUBLE"}


@pytest.fixture(scope="module")
def sweep_csv(tmp_path_factory):
    """A small grid sweep's table: its torque-loop gain margin is inf in every row (ideal
    sensing: without the delay the first-order torque loop never reaches -180 deg)."""
    out = tmp_path_factory.mktemp("sweep")
    assert main(["sweep", "hyd-step", "--grid", "k_pos=1000:5000:2", "--grid",
                 "k_vel=100,300", "--set", "settle_s=0.3", "--set", "sensing=ideal",
                 "--out", str(out), "-q"]) == 0
    return out / "results.csv"


def test_sweep_table_names_carry_units_and_inf_is_a_float(sweep_csv):
    df = pd.read_csv(sweep_csv)
    assert {"k_pos_nm_per_rad", "k_vel_nm_s_per_rad", "settle_s"} <= set(df.columns)
    assert "k_pos" not in df and df["k_pos_nm_per_rad"].tolist() == [1000, 1000, 5000, 5000]
    gm = df["torque_loop_gain_margin_db"]
    assert gm.dtype == np.float64 and np.isposinf(gm).all()
    assert "inf" not in sweep_csv.read_text()  # written 1e999: a float everywhere


def test_sweep_table_in_polars_and_duckdb(sweep_csv):
    pl = pytest.importorskip("polars", reason="polars not installed (optional check)")
    assert str(pl.read_csv(sweep_csv)["torque_loop_gain_margin_db"].dtype) == "Float64"
    duckdb = pytest.importorskip("duckdb", reason="duckdb not installed (optional check)")
    rel = duckdb.sql(f"select * from read_csv_auto('{sweep_csv}')")
    types = dict(zip(rel.columns, map(str, rel.types), strict=True))
    assert types["torque_loop_gain_margin_db"] == "DOUBLE"
    assert not [c for c, t in types.items() if t in ("DATE", "TIME", "TIMESTAMP")]


def test_param_column_names_and_integer_ranges():
    assert Param("k_pos", 1.0, "gain [N m/rad]").column == "k_pos_nm_per_rad"
    assert Param("hold_s", 1.0, "hold [s]").column == "hold_s"
    assert Param("mass_scale", 1.0, "mass / nominal [-]").column == "mass_scale"
    assert Param("seed", 0, "seed", 0, 2**31 - 1, kind="int").allowed() == \
        "an integer in [0, 2147483647]"


@pytest.mark.parametrize("args,needle", [
    (["run", "hyd-stpe"], "did you mean 'hyd-step'?"),
    (["run", "hyd-step", "--set", "k_pso=3"], "did you mean 'k_pos'?"),
    (["run", "hyd-step", "--set", "plant=hydraulic-papr"], "did you mean 'hydraulic-paper'?"),
    (["sweep", "hyd-step", "--grid", "k_vell=1:2:2", "--out", "."], "did you mean 'k_vel'?"),
])
def test_did_you_mean(capsys, args, needle):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_run_help_describes_name(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = capsys.readouterr().out
    assert "experiment to run" in out


def test_run_on_robot_names_every_log(tmp_path, capsys):
    assert main(["run", "hyd-step", "--robot", "inproc://", "--duration", "0.03",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for label in ("up", "down"):
        p = tmp_path / f"hyd-step_{label}.mcap"
        assert p.is_file() and f"wrote {p}" in out
