"""Metrics as a lab measures them, with their sensor floor (issue 21, item 6), the report's
two sensing columns, the ``<mimic>`` refusal and the hand's whole wrench (item 8)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from jointlab import experiments
from jointlab.cli import main
from jointlab.experiments.metrics import (
    STILLNESS_WINDOW_S,
    angle_velocity,
    angle_velocity_floor,
    at_floor,
    noise_max_floor,
    step_floors,
    step_metrics,
    stillness_metrics,
)
from jointlab.plants.hydraulic_paper import SARCOS_SENSING
from jointlab.sensing import quantise

Q = SARCOS_SENSING.theta_quantum_rad  # one count of the Sarcos joint's encoder [rad]
DT = 1e-3


def _read(theta: np.ndarray, q: float = Q) -> np.ndarray:
    """An encoder's reading of theta [rad]: rounded to counts of q."""
    return np.array([quantise(float(x), q) for x in theta])


# -- stillness from the encoder angle ------------------------------------------------------------
def test_a_still_joint_reads_at_the_floor_and_a_drift_reads_its_rate():
    t = np.arange(0, 2.0, DT)
    still = stillness_metrics(t, _read(np.full_like(t, 0.3 + 0.49 * Q)), Q)
    assert still["drift_rad"] == 0.0 and still["window_velocity_rad_s"] == 0.0
    assert at_floor(still["window_velocity_rad_s"], still["window_velocity_rad_s_floor"])
    assert still["window_velocity_rad_s_floor"] == pytest.approx(Q / STILLNESS_WINDOW_S)
    # a joint on the edge of a count toggles by one: its drift and velocity read the floor
    edge = (round(0.3 / Q) + 0.5) * Q + 1e-3 * Q * np.sin(2 * np.pi * 3 * t)
    m = stillness_metrics(t, _read(edge), Q)
    assert m["drift_rad"] == pytest.approx(Q) and at_floor(m["drift_rad"], Q)
    assert at_floor(m["window_velocity_rad_s"], m["window_velocity_rad_s_floor"])
    for rate in (2e-3, 0.05, -0.3):  # [rad/s]: within one count over the window of it
        v = angle_velocity(t, _read(0.1 + rate * t))
        assert np.all(np.abs(v - rate) <= Q / STILLNESS_WINDOW_S * (1 + 1e-9))
        assert not at_floor(np.abs(v).max(), angle_velocity_floor(Q)) or abs(rate) < 1e-3


def test_window_errors_and_the_noise_floor():
    t = np.arange(0, 0.05, DT)
    with pytest.raises(ValueError, match="shorter than the window"):
        angle_velocity(t, t)
    with pytest.raises(ValueError, match="window_s"):
        angle_velocity(np.arange(0, 1, DT), np.zeros(1000), 0.0)
    # the largest of n draws: about sigma sqrt(2 ln 2n), so white noise reads at its floor
    rng = np.random.default_rng(1)
    for n in (100, 10_000):
        x = 0.01 * rng.standard_normal(n)
        assert np.abs(x).max() <= noise_max_floor(0.01, n) * 1.1
    assert noise_max_floor(0.01, 1) == pytest.approx(0.01 * math.sqrt(2 * math.log(100)))
    assert not at_floor(math.nan, 1.0) and not at_floor(1.0, None) and at_floor(0.0, 0.0)
    # a hold shorter than the window reads over its own span (the floor follows)
    short = stillness_metrics(t, _read(0.2 + 0.1 * t), Q)
    assert short["window_s"] == pytest.approx(0.049)
    assert short["window_velocity_rad_s"] == pytest.approx(0.1, abs=Q / 0.049)


def test_gravity_hold_reads_still_at_its_floor_and_a_sinking_limb_its_rate():
    sets = {"positions_rad": (0.2, 0.8), "hold_s": 0.6}
    m = experiments.run_experiment("hyd-gravity-hold", sets, plots=False).metrics
    # a stiff servo holds the limb: the angle moves at most a count; the velocity sensor
    # reads only its noise (its largest draw is its floor)
    assert m["max_drift_rad"] <= m["max_drift_rad_floor"] * (1 + 1e-9)
    assert at_floor(m["max_window_velocity_rad_s"], m["max_window_velocity_rad_s_floor"])
    assert m["max_abs_velocity_rad_s"] <= m["max_abs_velocity_rad_s_floor"]
    assert m["max_abs_velocity_rad_s"] > 10 * m["max_window_velocity_rad_s_floor"]
    ideal = experiments.run_experiment("hyd-gravity-hold", sets | {"sensing": "ideal"},
                                       plots=False).metrics
    assert ideal["max_window_velocity_rad_s_floor"] == 0.0
    assert ideal["max_window_velocity_rad_s"] < 1e-9
    # the load-cell model lets the limb sink: the angle's velocity over the window is the
    # velocity sensor's mean over the same window, within a count over it and the noise
    r = experiments.run_experiment("hyd-gravity-hold", {**sets, "positions_rad": (0.8,),
                                                        "gravity_model": "load-cell"},
                                   plots=False)
    assert r.metrics["max_window_velocity_rad_s"] > 0.01 and not r.claims[0]["holds"]
    lg = r.logs["hold0"].window(0.5, np.inf)
    v = angle_velocity(lg["t"], lg["theta"])
    k = len(lg) - len(v)
    mean_om = np.convolve(lg["theta_dot"], np.ones(k) / k, "valid")[:len(v)]
    noise = 5 * SARCOS_SENSING.theta_dot_noise_rad_s / math.sqrt(k)
    assert np.abs(v - mean_om).max() <= Q / STILLNESS_WINDOW_S + noise + 1e-3


# -- overshoot above one count --------------------------------------------------------------
def _second_order(t: np.ndarray, zeta: float, wn: float = 30.0) -> np.ndarray:
    """Unit step response of a second-order system (zeta < 1)."""
    wd = wn * math.sqrt(1 - zeta ** 2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2)
                                         * np.sin(wd * t))


def test_overshoot_of_a_known_response_and_its_floor():
    t = np.arange(0, 3.0, DT)  # the ringing dies out within the first half (rest: the second)
    th0, d, ts = 0.5, 0.1, 0.2
    for zeta in (0.3, 0.5, 0.7):
        true_os = math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))
        x = th0 + d * np.where(t >= ts, _second_order(np.maximum(t - ts, 0), zeta), 0.0)
        theta = _read(x)
        m = step_metrics(t, theta, ts, th0, th0 + d)
        f = step_floors(t, theta, ts, th0, th0 + d, Q, m["settling_time_s"])
        assert abs(m["overshoot"] - true_os) <= Q / d  # within a count of the step
        assert f["overshoot_floor"] == pytest.approx(Q / d)  # settled: no jitter at rest
        assert not at_floor(m["overshoot"], f["overshoot_floor"])
    # no overshoot (critically damped) read by the encoder and jittering at rest: at floor
    rng = np.random.default_rng(3)
    x = th0 + d * np.where(t >= ts, 1 - (1 + 30 * (t - ts)) * np.exp(-30 * (t - ts)), 0.0)
    # a jitter of 0.6 count std (hyd-step's at rest), correlated over ~20 ms
    jitter = np.convolve(rng.standard_normal(len(t)), np.ones(20) / 20, "same") * 2.7 * Q
    theta = _read(x + jitter)
    m = step_metrics(t, theta, ts, th0, th0 + d)
    f = step_floors(t, theta, ts, th0, th0 + d, Q, m["settling_time_s"])
    assert m["overshoot"] > Q / d  # the reading passes the target by more than a count
    assert at_floor(m["overshoot"], f["overshoot_floor"])
    assert f["rest_jitter_rad"] == pytest.approx(float(np.std(theta[-1000:])), rel=0.3)
    # perfect sensing: the floor is zero (no count, no noise: whatever moves at rest is the
    # response's own) and a real overshoot shows
    for y in (x, x + jitter):
        m = step_metrics(t, y, ts, th0, th0 + d)
        f = step_floors(t, y, ts, th0, th0 + d, 0.0, m["settling_time_s"], noisy=False)
        assert f["overshoot_floor"] == 0.0 and f["steady_error_rad_floor"] == 0.0


def test_hyd_step_overshoot_is_at_its_floor_with_the_encoder_and_real_without():
    sets: dict = {}  # (the default 1 s after the step: its second half is at rest)
    m = experiments.run_experiment("hyd-step", sets, plots=False).metrics
    ideal = experiments.run_experiment("hyd-step", sets | {"sensing": "ideal"},
                                       plots=False).metrics
    # the true overshoot (ideal sensing) is under one count of the 0.1 rad step ...
    assert 0 < ideal["overshoot"] < Q / 0.1
    assert ideal["overshoot_floor"] == 0.0  # no sensor, no floor
    assert ideal["steady_error_rad_floor"] == 0.0
    # ... so with the encoder both steps read at their floor (one count + the rest jitter)
    for s in ("up", "down"):
        assert m[f"overshoot_floor_{s}"] >= Q / 0.1
        assert at_floor(m[f"overshoot_{s}"], m[f"overshoot_floor_{s}"])
        assert at_floor(m[f"steady_error_rad_{s}"], m[f"steady_error_rad_floor_{s}"])
    worse = "up" if m["overshoot_up"] >= m["overshoot_down"] else "down"
    assert m["overshoot_floor"] == m[f"overshoot_floor_{worse}"]


def test_claims_carry_floor_and_the_tbvc_velocity_floor():
    exp = experiments.get("hyd-step")
    c = experiments.check_claims(exp, {}, {"overshoot": 0.002, "overshoot_floor": 0.003,
                                           "t90_s": 0.1, "steady_error_rad": 1e-4})
    by = {x["metric"]: x for x in c}
    assert by["overshoot"]["at_floor"] and by["overshoot"]["floor"] == 0.003
    assert by["t90_s"]["floor"] is None and not by["t90_s"]["at_floor"]
    from jointlab.experiments.tbvc import motion_metrics

    b = experiments.build_cases("tbvc-velocity", {"omega_des_rad_s": 0.5, "tau_des_nm": 10.0})
    sigma = b.cases[0].plant.sensing.theta_dot_noise_rad_s
    assert sigma > 0
    lg = experiments.simulate_case(b.cases[0])
    m = motion_metrics(b.params, lg)
    assert m["velocity_rms_error_rel_floor"] == pytest.approx(sigma / 0.5)
    # rms error of a velocity reading: at least the noise's std
    assert m["velocity_rms_error_rad_s"] >= 0.9 * sigma


# -- the report's two columns ---------------------------------------------------------------------
def test_reproduce_shows_both_sensing_columns(tmp_path, monkeypatch):
    import jointlab.reproduce as rp

    runs = [("hyd-gravity-hold", {"positions_rad": (0.4,), "hold_s": 0.4}, "default", (), ""),
            ("hyd-gravity-hold", {"positions_rad": (0.8,), "hold_s": 0.4,
                                  "gravity_model": "load-cell"}, "gravity_model=load-cell",
             ("max_window_velocity_rad_s",), "the limb sinks")]
    monkeypatch.setattr(rp, "_variants", lambda: runs)
    rp.reproduce(tmp_path, progress=False)
    claims = json.loads((tmp_path / "claims.json").read_text())
    assert [c["variant"] for c in claims] == ["default", "gravity_model=load-cell"]
    still, sink = claims
    assert still["holds"] and still["holds_ideal"] and still["at_floor"]
    assert still["ours_ideal"] < 1e-9 and still["floor_ideal"] == 0.0
    assert not sink["holds"] and not sink["holds_ideal"] and sink["as_expected_ideal"]
    page = (tmp_path / "index.html").read_text()
    assert "ours (sensing=ideal)" in page and "at floor" in page
    from jointlab.report import metric_tables

    table = metric_tables({"drift_rad": 1e-4, "drift_rad_floor": 2e-4, "other": 3.0,
                           "other_floor": 1.0})
    assert table.count("at floor") == 1 and "drift_rad</td><td>0.0001 <span" in table
    lines = rp.claim_summary(claims)
    assert lines[1] == "claims with sensing=ideal: 1 of 1 hold; 2 of 2 rows as expected"
    assert "at their sensor floor" in lines[2] and "max_window_velocity_rad_s" in lines[2]


def test_a_run_without_sensing_key_is_its_own_ideal_column(monkeypatch):
    from jointlab import reproduce
    from jointlab.reproduce import ideal_result, takes_sensing, with_ideal

    # every experiment has the key now (the limbs too, issue 21 item 5); a run without one
    # (a plugin's) is still its own ideal column
    assert takes_sensing("hyd-step", {}) and takes_sensing("arm-gravity-hold", {})
    res = experiments.Result("arm-gravity-hold", {}, {}, claims=[])
    monkeypatch.setattr(reproduce, "takes_sensing", lambda name, sets: False)
    assert ideal_result("arm-gravity-hold", {}, res) is res
    rows = [{"metric": "a", "ours": 1.0, "holds": True}]
    with_ideal(rows, [{"metric": "a", "ours": 2.0, "holds": False, "floor": 0.5,
                       "at_floor": False}], False)
    assert rows[0]["ours_ideal"] == 2.0 and rows[0]["sensing_key"] is False
    with pytest.raises(ValueError, match="claims differ"):
        with_ideal(rows, [{"metric": "b", "ours": 0.0, "holds": True}])


# -- <mimic> joints ---------------------------------------------------------------------------
def test_a_mimic_joint_is_refused_in_one_line(tmp_path, capsys):
    from pathlib import Path

    from jointlab.errors import JointlabError
    from jointlab.limbs.urdf import read_description

    data = Path(__file__).parent / "data"
    urdf = (data / "two_link.urdf").read_text().replace(
        '<limit lower="-0.1" upper="2.6" effort="60" velocity="3"/>',
        '<limit lower="-0.1" upper="2.6" effort="60" velocity="3"/>'
        '<mimic joint="shoulder" multiplier="1.0" offset="0"/>')
    assert "<mimic" in urdf
    p = tmp_path / "mimic.urdf"
    p.write_text(urdf)
    with pytest.raises(JointlabError, match="joint 'elbow' mimics joint 'shoulder'"):
        read_description(p)
    rc = main(["run", "arm-gravity-hold", "--set", f"robot={p}", "--set",
               f"actuators={data / 'two_link_actuators.json'}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "'elbow' mimics joint 'shoulder'" in err[0] and "Traceback" not in err[0]


# -- the hand's whole wrench -----------------------------------------------------------------------
def test_the_grasping_hand_wrench_gives_tau_ext_through_the_6d_jacobian():
    """J^T (F, M) = tau_ext: the hand's torques against MuJoCo's own map of a wrench at a
    point (mj_applyFT) and Pinocchio's 6-D Jacobian; the force alone misses the moment's
    part."""
    import mujoco

    from jointlab.experiments.limbs import robot_of
    from jointlab.fast.limb_loop import N_CONTACT
    from jointlab.limbs.loop import CONTACT_COLUMNS

    assert len(CONTACT_COLUMNS) == N_CONTACT
    b = experiments.build_cases("arm-tbvc-contact", {"contact_s": 0.6, "rest_s": 0.5})
    case = b.cases[0]
    plant, hand = case.plant, case.disturbance
    robot = robot_of(b.params)
    q0 = np.asarray(case.x0.theta, float)
    plant.reset(q0, np.zeros_like(q0), None, seed=0)
    hand.reset()
    # grasp now, then move the arm (a rotation and a velocity) so force and moment act
    hand_at = plant.point_state(plant.body_id(hand.link), np.asarray(hand.offset))[0]
    from dataclasses import replace

    hand = replace(hand, plane_point=tuple(hand_at + 0.01 * np.asarray(hand.normal)))
    hand.reset()
    hand.torque(0.0, plant)
    q1 = q0 + 0.03 * np.sin(np.arange(len(q0)) + 1.0)
    plant.reset(q1, 0.2 * np.cos(np.arange(len(q0))), None, seed=0)
    tau = hand.torque(0.1, plant)
    F, M, x = hand.last_force, hand.last_moment, hand.last_point
    assert np.linalg.norm(F) > 1.0 and np.linalg.norm(M) > 0.05
    m, d = plant.model, plant.data
    qfrc = np.zeros(m.nv)
    mujoco.mj_applyFT(m, d, F, M, x, plant.body_id(hand.link), qfrc)
    np.testing.assert_allclose(tau, qfrc[plant._va], atol=1e-9 * max(1.0, np.abs(tau).max()))
    J = robot.model().wrench_jacobian(hand.link, np.asarray(hand.offset), q1)
    np.testing.assert_allclose(J.T @ np.concatenate([F, M]), tau, atol=1e-9)
    assert np.abs(tau - J[:3].T @ F).max() > 0.01  # the moment's share


def test_arm_tbvc_contact_reports_the_moment_and_the_wrench_identity():
    # ideal sensors: the identity is the true state's (with the default sensors the log's
    # angles are a count and a period off the true ones, J at them gives ~6e-5 N m)
    r = experiments.run_experiment("arm-tbvc-contact", {"contact_s": 0.8, "rest_s": 0.6,
                                                        "sensing": "ideal"}, plots=False)
    m, lg = r.metrics, r.logs["contact"]
    assert {"contact_mx_nm", "contact_my_nm", "contact_mz_nm"} <= set(lg.columns)
    assert m["contact_moment_nm"] > 0.1  # the grip's moment is part of the wrench
    assert m["contact_wrench_residual_nm"] < 1e-6  # tau_ext = J^T (F, M)
    assert m["contact_force_only_residual_nm"] > 10 * max(m["contact_wrench_residual_nm"],
                                                          1e-3)


def test_drop_swing_is_read_from_the_angle_not_the_velocity_noise():
    """The velocity sensor's noise (0.01 rad/s) reaches the 0.05 rad/s that ends a swing
    within a drop's 20 s of samples; the angle's velocity over 20 ms (floor 0.0048 rad/s)
    does not, so the swing time with the encoder is the true one (ideal sensing) within a
    window, where the velocity sensor's ended at a noise spike."""
    from jointlab.experiments.hydraulic import SWING_BELOW_RAD_S, SWING_WINDOW_S, swing_time
    from jointlab.experiments.metrics import time_until_below

    sets = {"duration_s": 6.0}
    r = experiments.run_experiment("hyd-drop", sets, plots=False)
    ideal = experiments.run_experiment("hyd-drop", sets | {"sensing": "ideal"}, plots=False)
    assert abs(r.metrics["swing_time_s"] - ideal.metrics["swing_time_s"]) <= SWING_WINDOW_S
    lg = r.logs["drop"]
    by_velocity = time_until_below(lg["t"], lg["theta_dot"], SWING_BELOW_RAD_S)
    assert by_velocity > ideal.metrics["swing_time_s"] + 0.1  # a noise spike
    assert angle_velocity_floor(Q, SWING_WINDOW_S) < 0.2 * SWING_BELOW_RAD_S
    assert swing_time(lg) == r.metrics["swing_time_s"]
    assert r.metrics["peak_abs_torque_nm_floor"] > 0 == ideal.metrics["peak_abs_torque_nm_floor"]
