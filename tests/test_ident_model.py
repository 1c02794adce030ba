"""Structured fit, frequency response and unstructured fits on simulated data."""

import numpy as np
import pytest

from jointlab.experiments import run_experiment
from jointlab.ident.arx import fit_arx, fit_state_space
from jointlab.ident.frequency import estimate_response, frequency_response, model_response
from jointlab.ident.logs import load_log
from jointlab.ident.structured import fit_structured, params_from_matrices
from jointlab.plants import make_plant, plant_names
from jointlab.plants.hydraulic_paper import HydraulicPaperParams

TRUE = HydraulicPaperParams.from_paper()


@pytest.fixture(scope="module")
def paper_run():
    """30 s multisine on the valve of the paper's model held at 0.5 rad, sensor noise
    theta 1e-4 rad and tau 0.5 N m (the issue's case); no other sensors (sensing=ideal: the
    record's velocity noise and delay bias this fit, docs/sensing.md)."""
    return run_experiment("ident-valve", {"plant": "hydraulic-paper-linear", "duration_s": 30,
                                          "theta_noise_rad": 1e-4, "tau_noise_nm": 0.5,
                                          "sensing": "ideal"})


def _truth(theta_op):
    A, B = TRUE.matrices()
    return params_from_matrices(A, B, TRUE.dt, theta_op)


def test_structured_fit_recovers_every_parameter_within_2_pct(paper_run):
    rec = load_log(paper_run.logs["valve"])
    m = fit_structured(rec)
    truth = _truth(TRUE.theta_op_rad)
    for k in ("inertia_kgm2", "gravity_stiffness_nm_per_rad", "d1_per_s", "d2_per_s",
              "a2d3_nm_per_rad", "ak_nm_per_s"):
        assert m.params[k] == pytest.approx(truth[k], rel=0.02), k
        # the standard errors are honest: the error is a few of them at most
        assert abs(m.params[k] - truth[k]) < 5 * m.stderr[k] + 1e-3 * abs(truth[k]), k
    assert m.k_od_cancel == pytest.approx(1760.0, rel=0.02)
    # the operating point the data sat at
    assert m.theta_op_rad == pytest.approx(0.5, abs=0.02)


def test_plain_least_squares_is_biased_by_torque_noise(paper_run):
    rec = load_log(paper_run.logs["valve"])
    ls = fit_structured(rec, lag=0)
    assert abs(ls.params["d2_per_s"] / TRUE.d2_per_s - 1) > 0.05


def test_held_out_simulation_fit(paper_run):
    m = paper_run.metrics
    assert m["fit_percent_theta_dot_below_10hz"] > 95
    assert m["fit_percent_tau_below_10hz"] > 95
    assert m["max_abs_param_error_pct"] < 2


def test_closed_loop_response_within_1_db_where_coherent(paper_run):
    rec = load_log(paper_run.logs["valve"])
    rec = rec.slice(2000, len(rec))
    sys = make_plant("hydraulic-paper-linear").linearize()
    for out, idx in (("tau", 2), ("theta_dot", 1)):
        fr = frequency_response(rec, out, reference="u_exc", segment_s=5.0, window="boxcar",
                                overlap=0.0)
        ok = fr.reliable
        assert ok.mean() > 0.8
        # the plant's u is in controller units, the record's in model units
        h = model_response(sys, fr.frequency_hz[ok], idx) / TRUE.valve_ratio
        err_db = 20 * np.log10(np.abs(fr.response[ok] / h))
        assert np.max(np.abs(err_db)) < 1.0, out
        ph = np.angle(fr.response[ok] / h)
        assert np.max(np.abs(ph)) < np.radians(10)


def test_plain_h1_under_feedback_sees_the_controller(paper_run):
    # without the reference, off the excited tones u is -K_torque tau + noise: H1 there is
    # -1/K_torque with high coherence, not the plant (why the closed-loop form exists)
    rec = load_log(paper_run.logs["valve"]).slice(2000, 30000)
    fr = frequency_response(rec, "tau", segment_s=5.0, window="boxcar", overlap=0.0)
    k_model = paper_run.params["k_torque"] * TRUE.valve_ratio  # model units per N m
    off = fr.reliable & (np.abs(fr.response * k_model + 1) < 0.2)
    assert off.sum() > 100


def test_h1_matches_analytic_first_order_response():
    rng = np.random.default_rng(3)
    dt, n = 1e-3, 60000
    u = rng.standard_normal(n)
    a = 0.95  # y_k = a y_{k-1} + (1 - a) u_{k-1}
    from scipy.signal import lfilter

    y = lfilter([0.0, 1 - a], [1.0, -a], u) + 0.01 * rng.standard_normal(n)
    fr = estimate_response(u, y, dt, segment_s=2.0)
    z = np.exp(2j * np.pi * fr.frequency_hz * dt)
    h = (1 - a) / (z - a)
    ok = fr.reliable
    assert ok.mean() > 0.5
    assert np.max(np.abs(20 * np.log10(np.abs(fr.response[ok] / h[ok])))) < 1.0
    # low coherence where output noise dominates is flagged, not hidden
    fr2 = estimate_response(u, y + 2.0 * rng.standard_normal(n), dt, segment_s=2.0)
    assert not fr2.reliable.all() and fr2.frequency_hz.size == fr.frequency_hz.size


def test_unstructured_fits_for_comparison(paper_run):
    rec = load_log(paper_run.logs["valve"])
    fit, held = rec.split(0.75)
    ss = fit_state_space(fit)
    A, B = TRUE.matrices()
    assert np.allclose(ss.A, A, atol=5e-3 * np.abs(A).max())
    assert ss.B[2] == pytest.approx(B[2], rel=0.05)
    assert ss.fit_percent(held)["theta_dot"] > 90
    arx = fit_arx(fit, "theta_dot", na=3, nb=3)
    assert np.isfinite(arx.fit_percent(held))
    assert arx.transfer_function().dt == rec.dt


@pytest.mark.skipif("hydraulic-physical" not in plant_names(),
                    reason="physical plant not registered")
def test_physical_plant_bode_fit_and_parameters():
    # the default (realistic) sensors: output error with the delay found from the data and
    # the torque row's angle term of the linkage (docs/identification.md)
    res = run_experiment("hyd-bode", {"duration_s": 20}, plots=False)
    m = res.metrics
    assert res.params["plant"] == "hydraulic-physical"
    assert m["fit_percent_tau_below_10hz"] >= 90
    assert m["fit_percent_theta_dot_below_10hz"] >= 90
    assert m["max_abs_param_error_pct"] < 10
    assert 4.0 <= m["resonance_hz"] <= 6.0
    assert all(c["holds"] for c in res.claims)
    # the structure with a delay fitted to the responses: the sensing's 1 ms plus the
    # valve's lag; each parameter within 4 of its standard errors
    assert 1e-3 < m["frf_delay_s"] < 3e-3
    for k in ("inertia_kgm2", "gravity_stiffness_nm_per_rad", "d1_per_s", "d2_per_s",
              "a2d3_nm_per_rad", "ak_nm_per_s"):
        assert abs(m[f"frf_{k}_error_pct"]) < 4 * m[f"frf_{k}_stderr_pct"], k


def _open_loop_record(A, B, seed, n=30000, noise=True):
    from jointlab.excitation import Multisine
    from jointlab.ident.structured import simulate_affine
    from jointlab.log import Log

    t = np.arange(n) * 1e-3
    u = Multisine(300 * TRUE.valve_ratio, 0.2, 40.0, n * 1e-3, period_s=5.0).values(t)
    x = simulate_affine(A, B, np.zeros(3), np.zeros(3), u)
    rng = np.random.default_rng(seed)
    th = x[:, 0] + (1e-4 * rng.standard_normal(n) if noise else 0)
    tau = x[:, 2] + (0.5 * rng.standard_normal(n) if noise else 0)
    return load_log(Log({"t": t, "theta": th, "theta_dot": x[:, 1], "tau": tau, "u": u}),
                    valve_ratio=1.0)


def test_standard_errors_match_monte_carlo_spread():
    A, B = TRUE.matrices()
    keys = ("d2_per_s", "a2d3_nm_per_rad", "ak_nm_per_s", "inertia_kgm2")
    est, se = [], []
    for seed in range(12):
        m = fit_structured(_open_loop_record(A, B, seed))
        est.append([m.params[k] for k in keys])
        se.append([m.stderr[k] for k in keys])
    ratio = np.std(est, axis=0, ddof=1) / np.mean(se, axis=0)
    assert np.all((ratio > 0.5) & (ratio < 2.0)), dict(zip(keys, ratio, strict=True))


def test_continuous_form_recovers_continuous_parameters():
    from jointlab.ident.structured import _zoh, params_from_continuous

    Ae, Be = TRUE.matrices()
    a, b = (Ae - np.eye(3)) / TRUE.dt, Be / TRUE.dt  # continuous model with the same params
    Ad, Bd, _ = _zoh(a, b, np.zeros(3), TRUE.dt)
    rec = _open_loop_record(Ad, Bd, 0, noise=False)
    truth = params_from_continuous(a, b, float(np.mean(rec.theta)))
    cont = fit_structured(rec, form="continuous")
    for k in ("inertia_kgm2", "d1_per_s", "d2_per_s", "a2d3_nm_per_rad", "ak_nm_per_s"):
        assert cont.params[k] == pytest.approx(truth[k], rel=0.01), k
    # fitted the paper's (Euler) way, a sampled continuous plant shows more d1, of the order
    # of T a^2 d3 / (2 I) = 0.48 1/s (the torque changes within a step); here +0.35 1/s
    euler = fit_structured(rec, form="euler")
    extra = TRUE.dt * TRUE.a2d3_nm_per_rad / (2 * TRUE.inertia_kgm2)
    assert 0.4 * extra < euler.params["d1_per_s"] - truth["d1_per_s"] < 1.2 * extra
