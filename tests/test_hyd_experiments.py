"""The paper-000 claims, through the experiment runner on the default plant."""

import pytest

from jointlab.experiments import get, run_experiment
from jointlab.plants.hydraulic_paper import PAPER_STOP_RAD


def m(name, **sets):
    return run_experiment(name, sets).metrics


def test_step_t90_overshoot_and_rest():
    r = m("hyd-step")
    for d in ("up", "down"):
        assert 0.085 <= r[f"t90_s_{d}"] <= 0.125
    assert r["overshoot"] < 0.05
    assert r["steady_error_rad"] < 1e-3


def test_step_without_valve_conversion_is_slow_as_the_issue_says():
    r = m("hyd-step", valve_ratio=1.0)
    assert 0.20 <= r["t90_s"] <= 0.26  # "about 230 ms"


def test_step_scales_with_size_and_start():
    # linear-ish loop: t90 nearly independent of the step size and operating point
    a, b = m("hyd-step", step_rad=0.05, start_rad=0.0), m("hyd-step", step_rad=0.2)
    assert a["t90_s"] == pytest.approx(b["t90_s"], abs=0.01)


def test_stiffness_near_servo_gain_times_kpos():
    r = m("hyd-stiffness")
    assert r["stiffness_nm_per_rad"] == pytest.approx(4600, rel=0.15)
    # analytic: the P servo delivers its DC gain of K_pos
    from jointlab.plants.hydraulic_paper import HydraulicPaperParams

    g = HydraulicPaperParams.from_paper().servo_dc_gain(90.0)
    assert r["stiffness_nm_per_rad"] == pytest.approx(g * 4500, rel=0.01)
    r1 = m("hyd-stiffness", valve_ratio=1.0)
    assert r1["stiffness_nm_per_rad"] == pytest.approx(2300, rel=0.05)
    r2 = m("hyd-stiffness", k_pos=2000.0)
    assert r2["stiffness_nm_per_rad"] == pytest.approx(g * 2000, rel=0.02)


def test_drop_ff_vs_drop():
    r = m("hyd-drop-ff")
    assert r["k_od_cancel"] == pytest.approx(1760, rel=0.02)
    assert r["peak_torque_ratio"] <= 0.2
    assert r["swing_time_ratio"] >= 3.0
    assert r["swing_dies_out"] == 1.0
    # at the computed optimum the swing lasts longer still (only friction d1 damps it)
    r_opt = m("hyd-drop-ff", k_od=1760.0)
    assert r_opt["swing_time_s"] > r["swing_time_s"]


def test_gravity_hold_still_and_load_cell_model_drifts():
    # perfect sensors: the velocity itself; realistic ones read a 0.01 rad/s noise floor
    # (docs/sensing.md), there the angle shows the limb still: it drifts at most one count,
    # and its velocity over 0.1 s is at most a count over it (the claim's metric)
    assert m("hyd-gravity-hold", sensing="ideal")["max_abs_velocity_rad_s"] < 0.01
    from jointlab.plants.hydraulic_paper import SARCOS_SENSING

    r = m("hyd-gravity-hold")
    assert r["max_drift_rad"] <= 1.01 * SARCOS_SENSING.theta_quantum_rad
    assert r["max_window_velocity_rad_s"] <= 1.01 * r["max_window_velocity_rad_s_floor"]
    # with the true support torque the P servo's droop (1 - DC gain) makes the limb sink
    assert m("hyd-gravity-hold", gravity_model="load-cell")["max_window_velocity_rad_s"] > 0.05


def test_hard_stop_bounces():
    r = m("hyd-hard-stop")
    assert PAPER_STOP_RAD - 0.010 <= r["min_theta_rad"] < PAPER_STOP_RAD
    assert r["comes_back_rad"] > 0.02 and 0.3 < r["restitution"] < 0.95


def test_push_damps_out_and_backdrive_torque_grows_with_speed():
    r = m("hyd-push")
    assert r["peak_velocity_rad_s"] > 0.3 and abs(r["final_velocity_rad_s"]) < 0.1
    slow, fast = m("hyd-backdrive-slow"), m("hyd-backdrive-fast")
    assert fast["rms_torque_nm"] > 5 * slow["rms_torque_nm"]
    # the servo's effective oil damping a^2 d3 / (K a k c + d2) ~ 18 N m s/rad, both speeds
    assert slow["torque_per_velocity_nms_per_rad"] == pytest.approx(18.0, rel=0.05)


def test_quintic_tracks_within_a_few_mrad():
    r = m("hyd-quintic")
    assert r["max_tracking_error_rad"] < 0.005
    assert r["rms_tau_des_minus_ff_nm"] > 1.0


def test_every_experiment_has_claims_and_keys():
    for name in ("hyd-step", "hyd-stiffness"):
        keys = {p.name for p in get(name).params}
        assert {"plant", "k_torque", "k_od", "k_pos", "k_vel"} <= keys
    keys = {p.name for p in get("hyd-drop-ff").params}  # no position loop: no k_pos, k_vel
    assert {"plant", "k_torque", "k_od"} <= keys and not {"k_pos", "k_vel"} & keys
    assert "step_rad" in {p.name for p in get("hyd-step").params}
