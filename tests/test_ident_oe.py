"""Output-error identification with the input delay, on logs with the default (realistic)
sensing: the Sarcos joint's one-period delay, velocity noise, angle and torque counts."""

from __future__ import annotations

import numpy as np
import pytest

from jointlab.errors import JointlabError
from jointlab.experiments import run_experiment
from jointlab.experiments.ident import true_params
from jointlab.ident.frequency import model_response
from jointlab.ident.logs import load_log
from jointlab.ident.output_error import fit_output_error
from jointlab.ident.structured import fit_structured

NAMES = ("inertia_kgm2", "gravity_stiffness_nm_per_rad", "d1_per_s", "d2_per_s",
         "a2d3_nm_per_rad", "ak_nm_per_s")
SET = {"plant": "hydraulic-paper", "duration_s": 8.0}


def _run(name: str, seed: int, **kw):
    res = run_experiment(name, {**SET, "seed": seed, **kw}, plots=False)
    lg = next(iter(res.logs.values()))
    return res, load_log(lg)


@pytest.fixture(scope="module")
def valve():
    return _run("ident-valve", 0)


def test_the_delay_is_found_and_output_error_recovers_the_joint(valve):
    """The log's state lags its command by the sensing's one period: the fit finds it among
    0-3 and every parameter lies within 4 of its own standard errors of the truth."""
    res, rec = valve
    fit, _ = rec.split(0.75)
    r = fit_output_error(fit)
    assert r.delay == 1
    assert min(r.costs, key=r.costs.get) == 1
    truth = true_params(res.params)
    for k in NAMES:
        assert abs(r.model.params[k] - truth[k]) < 4 * r.model.stderr[k], k
    assert res.metrics["delay_samples"] == 1
    assert res.metrics["max_abs_param_error_pct"] < 3.0


def test_equation_error_without_the_delay_is_biased_beyond_its_own_errors(valve):
    """The old fit on the same log: d2 off by many of its own standard errors (the delay),
    which the output error's estimate is not."""
    res, rec = valve
    fit, _ = rec.split(0.75)
    truth = true_params(res.params)
    ee = fit_structured(fit)
    assert abs(ee.params["d2_per_s"] - truth["d2_per_s"]) > 5 * ee.stderr["d2_per_s"]


def test_torque_log_output_error(valve):
    """ident-torque (the paper's stiff servo, tau_ff excited): the same delay and every
    parameter within 4 of its standard errors. With gravity's tangent instead of its sine
    in the simulation, k_g comes out ~1.5 % low on these logs (40 s: 30 standard errors; the linear
    plant does not show it): the sine is what the plant has."""
    res, rec = _run("ident-torque", 0)
    fit = rec.split(0.75)[0]
    r = fit_output_error(fit)
    assert r.delay == 1
    truth = true_params(res.params)
    for k in NAMES:
        assert abs(r.model.params[k] - truth[k]) < 4 * r.model.stderr[k], k
    assert abs(r.tau_theta["a20_nm_per_rad_s"]) < 4 * r.tau_theta["a20_stderr"]


def test_reported_sigma_covers_the_spread_over_seeds():
    """Six seeds of a 4 s ident-valve log, delay fixed at the one found: the reported
    standard error is neither far below nor far above the estimates' spread."""
    est, se = [], []
    for seed in range(6):
        _, rec = _run("ident-valve", seed, duration_s=4.0)
        m = fit_output_error(rec, 1).model
        est.append([m.params[k] for k in NAMES])
        se.append([m.stderr[k] for k in NAMES])
    spread = np.std(est, axis=0, ddof=1)
    sigma = np.mean(se, axis=0)
    ratio = spread / sigma
    # six draws: the sample std is within a factor ~0.45-1.55 of the true one at ~95 %
    assert np.all(ratio < 1.8), dict(zip(NAMES, ratio, strict=True))
    assert np.all(ratio > 0.3), dict(zip(NAMES, ratio, strict=True))


def test_the_delay_is_in_the_model_and_its_response(valve):
    _, rec = valve
    m = fit_output_error(rec.split(0.75)[0], 1).model
    m0 = fit_output_error(rec.split(0.75)[0], 1).model
    assert m.delay == 1 and m.to_json()["delay_samples"] == 1
    import dataclasses

    nodelay = dataclasses.replace(m0, delay=0)
    f = np.array([1.0, 5.0, 20.0])
    z = np.exp(-2j * np.pi * f * m.dt)
    h1 = model_response(m.statespace(), f, 2)
    h0 = model_response(nodelay.statespace(), f, 2)
    assert np.allclose(h1, h0 * z)


def test_bad_options_are_one_line_errors(valve):
    _, rec = valve
    with pytest.raises(JointlabError, match="outputs"):
        fit_output_error(rec, 1, outputs=("angle",))
    with pytest.raises(JointlabError, match="delay"):
        fit_output_error(rec, 99)
    with pytest.raises(JointlabError, match="form"):
        fit_output_error(rec, 1, form="rk4")


def test_kod_takes_the_servo_dc_gain_from_the_model(tmp_path, capsys):
    """``identify --kind kod --model FILE``: the servo DC gain is the model's,
    K a k r / (d2 + K a k r), which for the paper's model is the plant's; without a model
    or a gain it is assumed 1 and K_od comes out low by that gain."""
    import json

    from jointlab.cli import main
    from jointlab.experiments.hydraulic_common import hydraulic_plant
    from jointlab.ident.static import fit_kod, servo_dc_gain

    res = run_experiment("ident-drop", {"duration_s": 3.0}, out_dir=tmp_path, plots=False)
    p = res.params
    plant = hydraulic_plant(p)
    pp = plant.params
    gain = servo_dc_gain(pp.d2_per_s, pp.ak_nm_per_s, pp.valve_ratio, p["k_torque"])
    assert gain == pytest.approx(float(plant.torque_servo_dc_gain(p["k_torque"])), rel=1e-9)
    rec = load_log(res.logs["drop"])
    assert fit_kod(rec, p["k_torque"]).k_od == pytest.approx(
        fit_kod(rec, p["k_torque"], gain).k_od * gain, rel=1e-9)
    from model_util import paper_model

    from jointlab.plants.identified import read_model_file

    model = paper_model(tmp_path / "m")
    mp = read_model_file(model).plant_params
    csv = tmp_path / "ident-drop_drop.csv"
    capsys.readouterr()
    assert main(["identify", str(csv), "--kind", "kod", "--model", str(model), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    want = servo_dc_gain(mp.d2_per_s, mp.ak_nm_per_s, mp.valve_ratio, p["k_torque"])
    assert out["servo_dc_gain"] == pytest.approx(want, rel=1e-9)
    assert out["servo_dc_gain"] == pytest.approx(gain, rel=0.02)  # the fitted model's
    assert main(["identify", str(csv), "--kind", "model", "--model", str(model)]) == 2
    assert "--model is for --kind kod" in capsys.readouterr().err


def test_frequency_fit_with_a_delay_recovers_the_model():
    """Responses of the continuous structure (ZOH at 1 ms, a 1.6 ms delay, an angle term
    in the torque row) with 1 % complex noise: the frequency-domain fit from a start 10 %
    off finds every parameter and the delay within 4 of its standard errors."""
    from jointlab.ident.frequency import (
        FrequencyResponse,
        fit_structured_response,
        structured_response,
    )
    from jointlab.plants.hydraulic_paper import HydraulicPaperParams

    t = HydraulicPaperParams.from_paper()
    th_op = 0.5
    kg = t.mgl_nm * np.cos(th_op)
    x = np.array([kg / t.inertia_kgm2, t.d1_per_s, 1 / t.inertia_kgm2, t.a2d3_nm_per_rad,
                  t.d2_per_s, t.ak_nm_per_s, 1.6e-3, -166.0])
    f = np.geomspace(0.2, 20.0, 60)
    h = structured_response(x, f, 1e-3)
    rng = np.random.default_rng(3)
    h = h * np.exp(0.01 * (rng.standard_normal(h.shape) + 1j * rng.standard_normal(h.shape)))
    frs = [FrequencyResponse(f, h[i], np.ones(f.size)) for i in range(2)]
    truth = {"inertia_kgm2": t.inertia_kgm2, "gravity_stiffness_nm_per_rad": kg,
             "d1_per_s": t.d1_per_s, "d2_per_s": t.d2_per_s,
             "a2d3_nm_per_rad": t.a2d3_nm_per_rad, "ak_nm_per_s": t.ak_nm_per_s}
    start = {k: 1.1 * v for k, v in truth.items()}
    fit = fit_structured_response(frs[0], frs[1], start, 1e-3, th_op, delay_s=1e-3)
    for k, v in truth.items():
        assert abs(fit.params[k] - v) < 4 * fit.stderr[k], k
    assert abs(fit.delay_s - 1.6e-3) < 4 * fit.delay_stderr_s
    assert abs(fit.params["a20_nm_per_rad_s"] + 166.0) < 4 * fit.stderr["a20_nm_per_rad_s"]
    with pytest.raises(JointlabError, match="coherent bins"):
        fit_structured_response(frs[0], frs[1], start, 1e-3, th_op, f_max_hz=0.22)


def test_output_error_on_a_gapped_robot_log(valve):
    """A robot log's skipped cycles (the log as the robot loop writes it): output error
    runs on the joint's grid across the gaps (the command held) and finds the same delay
    and the same joint, within a few standard errors of the gap-free fit."""
    from test_ident_robot import _robot_style

    res, rec = valve
    lg = next(iter(res.logs.values()))
    rng = np.random.default_rng(2)
    n = len(lg)
    skip = np.unique(rng.integers(10, n - 10, 40))
    rob = load_log(_robot_style(lg, skip, np.unique(rng.integers(10, n - 10, 20))))
    assert not rob.uniform
    ref = fit_output_error(rec, 1).model
    r = fit_output_error(rob)
    assert r.delay == 1
    for k in NAMES:
        assert abs(r.model.params[k] - ref.params[k]) < 3 * ref.stderr[k], k


def test_identify_cli_reports_the_delay_and_the_method(valve, tmp_path, capsys):
    """``identify``: output error with the delay found (default), ``--method iv`` (no
    delay unless ``--delay``), a bad --delay is one line; --out writes the free-run
    figure."""
    import json

    from jointlab.cli import main

    res, _ = valve
    csv = tmp_path / "v.csv"
    next(iter(res.logs.values())).to_csv(csv)
    capsys.readouterr()
    assert main(["identify", str(csv), "--json", "--out", str(tmp_path / "o")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == "output error" and out["delay_samples"] == 1
    assert out["delay_estimated"] and set(out["delay_costs"]) == {"0", "1", "2", "3"}
    assert (tmp_path / "o" / "identify_fit.png").is_file()
    assert main(["identify", str(csv), "--json", "--method", "iv"]) == 0
    iv = json.loads(capsys.readouterr().out)
    assert iv["delay_samples"] == 0 and iv["method"].startswith("instrumental")
    assert main(["identify", str(csv), "--json", "--method", "iv", "--delay", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["delay_samples"] == 1
    assert main(["identify", str(csv), "--delay", "99"]) == 2
    err = capsys.readouterr().err
    assert "--delay=99 is out of range [0, 50]" in err and len(err.strip().splitlines()) == 1


def test_a_low_passed_fit_weighs_the_band_and_keeps_its_errors_honest(valve):
    """``lowpass_hz`` (hyd-bode's default 10 Hz): on the paper's plant, whose structure is
    exact, the band-weighted fit still finds the delay and every parameter lies within 4
    of its own standard errors (computed over the filter's longer memory); out-of-range
    corners are one-line errors naming the option."""
    res, rec = valve
    fit, _ = rec.split(0.75)
    r = fit_output_error(fit, (1, 2), lowpass_hz=10.0)
    truth = true_params(res.params)
    assert r.delay == 1
    for k in NAMES:
        assert abs(r.model.params[k] - truth[k]) < 4 * r.model.stderr[k], k
    for bad in (0.0, 600.0):
        with pytest.raises(JointlabError, match="lowpass_hz"):
            fit_output_error(rec, 1, lowpass_hz=bad)
