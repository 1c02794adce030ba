"""jointlab identify: good logs give the documented JSON, bad logs one line and exit 2."""

import json

import numpy as np
import pytest

from jointlab.cli import main
from jointlab.experiments import run_experiment
from jointlab.log import Log


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("ident")
    run_experiment("ident-valve", {"duration_s": 12}, out_dir=d, plots=False)
    run_experiment("ident-holds", {"holds": 6}, out_dir=d, plots=False)
    run_experiment("ident-drop", {}, out_dir=d, plots=False)
    return d


def _run(capsys, *argv):
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_identify_model_json(logs, capsys, tmp_path):
    rc, out, err = _run(capsys, "identify", str(logs / "ident-valve_valve.csv"), "--json",
                        "--out", str(tmp_path))
    assert rc == 0, err
    d = json.loads(out)
    assert {"A", "B", "params", "stderr", "fit_percent", "fit_time_s"} <= set(d)
    assert d["fit_time_s"] >= 0.0 and "fit_seconds" not in d
    assert np.array(d["A"]).shape == (3, 3) and len(d["B"]) == 3
    # meta valve_ratio: B comes out in the paper's model units
    assert d["B"][2] == pytest.approx(0.000198226, rel=0.03)
    assert d["params"]["inertia_kgm2"] == pytest.approx(4.25, rel=0.03)
    assert d["fit_percent"]["tau_below_10hz_pct"] > 90
    assert (tmp_path / "identify_model.json").is_file()
    assert (tmp_path / "identify_tau.png").is_file()


def test_valve_ratio_option_rescales_b(logs, capsys):
    rc, out, _ = _run(capsys, "identify", str(logs / "ident-valve_valve.csv"), "--json",
                      "--valve-ratio", "1")
    assert rc == 0
    d = json.loads(out)
    assert d["B"][2] == pytest.approx(0.000198226 * 11.7477, rel=0.03)
    assert d["k_od_cancel"] == pytest.approx(1760, rel=0.03)  # in logged units either way


def test_identify_gravity_and_kod(logs, capsys):
    rc, out, err = _run(capsys, "identify", str(logs / "ident-holds_holds.csv"), "--kind",
                        "gravity", "--json")
    assert rc == 0, err
    g = json.loads(out)
    assert g["c_sin_nm"] == pytest.approx(65.28, rel=0.02)
    rc, out, err = _run(capsys, "identify", str(logs / "ident-drop_drop.csv"), "--kind", "kod",
                        "--json", "--servo-dc-gain", str(g["servo_dc_gain"]))
    assert rc == 0, err
    assert json.loads(out)["k_od"] == pytest.approx(1760, rel=0.02)


def _write(tmp_path, cols, name="bad.csv"):
    return str(Log(cols).to_csv(tmp_path / name))


def _good(n=1000):
    t = np.arange(n) * 1e-3
    return {"t": t, "theta": np.sin(t), "theta_dot": np.cos(t), "tau": t, "u": t}


def _missing(c):
    c.pop("theta_dot")
    return c


def _nonuniform(c):
    c["t"] = c["t"].copy()
    c["t"][500:] += 0.0005
    return c


def _nonmonotonic(c):
    c["t"] = c["t"].copy()
    c["t"][300], c["t"][301] = c["t"][301], c["t"][300]
    return c


def _nan(c):
    c["tau"] = c["tau"].copy()
    c["tau"][10] = np.nan
    return c


@pytest.mark.parametrize("breaker, words", [
    (_missing, "missing column"),
    (_nonuniform, "not uniformly sampled"),
    (_nonmonotonic, "not increasing"),
    (_nan, "NaN"),
    (lambda c: {k: v[:50] for k, v in c.items()}, "too short"),
])
def test_bad_logs_one_line_exit_2(tmp_path, capsys, breaker, words):
    path = _write(tmp_path, breaker(_good()))
    rc, out, err = _run(capsys, "identify", path)
    assert rc == 2
    assert words in err and err.count("\n") == 1 and "Traceback" not in err


def test_missing_file_and_bad_options(tmp_path, capsys):
    rc, _, err = _run(capsys, "identify", str(tmp_path / "none.csv"))
    assert rc == 2 and "does not exist" in err
    path = _write(tmp_path, _good(3000), "ok.csv")
    rc, _, err = _run(capsys, "identify", path, "--valve-ratio", "-1")
    assert rc == 2 and "--valve-ratio" in err
    rc, _, err = _run(capsys, "identify", path, "--kind", "kod", "--valve-ratio", "1")
    assert rc == 2 and "k-torque" in err


def test_record_without_linear_dynamics_is_refused(tmp_path, capsys):
    rng = np.random.default_rng(0)
    n = 3000
    cols = {"t": np.arange(n) * 1e-3, **{k: rng.standard_normal(n) for k in
                                         ("theta", "theta_dot", "tau", "u")}}
    rc, _, err = _run(capsys, "identify", _write(tmp_path, cols), "--valve-ratio", "1")
    assert rc == 2 and "diverges" in err and err.count("\n") == 1
