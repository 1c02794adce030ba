"""Gravity, K_od and inertia fits on simulated experiments."""

import numpy as np
import pytest

from jointlab.errors import JointlabError
from jointlab.experiments import run_experiment
from jointlab.ident.logs import load_log
from jointlab.ident.static import fit_gravity, fit_inertia, fit_kod
from jointlab.log import Log
from jointlab.plants.hydraulic_paper import HydraulicPaperParams

TRUE = HydraulicPaperParams.from_paper()


@pytest.fixture(scope="module")
def holds():
    return run_experiment("ident-holds", {})


@pytest.fixture(scope="module")
def drop():
    return run_experiment("ident-drop", {})


def test_gravity_from_holds_within_2_pct(holds):
    g = fit_gravity(load_log(holds.logs["holds"]))
    assert g.model.c_sin == pytest.approx(TRUE.mgl_nm, rel=0.02)
    assert abs(g.model.c_cos) < 0.02 * TRUE.mgl_nm and abs(g.model.c0) < 0.02 * TRUE.mgl_nm
    assert g.hold_theta_rad.size == 12
    # the servo at rest gives only ~92 % of what it is asked for (leakage)
    assert g.servo_dc_gain == pytest.approx(TRUE.servo_dc_gain(90.0), rel=0.01)
    assert holds.metrics["max_model_error_pct"] < 2


def test_gravity_fit_uses_external_torque():
    th = np.repeat(np.linspace(-0.3, 1.4, 6), 2000)
    t = np.arange(th.size) * 1e-3
    te = np.repeat(np.linspace(-10, 10, 6), 2000)
    tau = TRUE.mgl_nm * np.sin(th) - te  # the hand helps hold
    om = np.where(np.arange(th.size) % 2000 < 300, 0.5, 0.0)  # moves between holds
    lg = Log({"t": t, "theta": th, "theta_dot": om, "tau": tau, "u": 0 * t,
              "tau_ext": te})
    g = fit_gravity(load_log(lg, need_valve_ratio=False))
    assert g.model.c_sin == pytest.approx(TRUE.mgl_nm, rel=1e-6)


def test_kod_from_drop_within_2_pct(drop, holds):
    rec = load_log(drop.logs["drop"])
    gain = fit_gravity(load_log(holds.logs["holds"])).servo_dc_gain
    k = fit_kod(rec, 90.0, gain)
    assert k.k_od == pytest.approx(1760.0, rel=0.02)
    # without the DC gain (no leakage assumed) and the paper's simplified regression
    # both come out ~8 % low
    k1 = fit_kod(rec, 90.0)
    assert k1.k_od == pytest.approx(1760.0 * gain, rel=0.02) and k1.notes
    assert 0.85 < k.k_od_simple / 1760.0 < 0.95


def test_inertia_from_noise_free_drop():
    res = run_experiment("ident-drop", {"tau_noise_nm": 0.0, "theta_noise_rad": 0.0,
                                        "sensing": "ideal"})
    fit = fit_inertia(load_log(res.logs["drop"]))
    assert fit.inertia_kgm2 == pytest.approx(TRUE.inertia_kgm2, rel=0.01)
    assert fit.viscous_nms_per_rad == pytest.approx(TRUE.viscous_nms_per_rad, rel=0.05)
    assert fit.gravity.c_sin == pytest.approx(TRUE.mgl_nm, rel=0.01)


def test_static_fits_refuse_records_without_the_needed_motion():
    t = np.arange(3000) * 1e-3
    lg = Log({"t": t, "theta": 0 * t + 0.3, "theta_dot": 0 * t, "tau": 0 * t, "u": 0 * t})
    rec = load_log(lg, valve_ratio=1.0)
    with pytest.raises(JointlabError, match="holds"):
        fit_gravity(rec)
    with pytest.raises(JointlabError, match="drop"):
        fit_kod(rec, 90.0)
    with pytest.raises(JointlabError, match="k_torque"):
        fit_kod(rec, 0.0)
    with pytest.raises(JointlabError, match="motion"):
        fit_inertia(rec)
