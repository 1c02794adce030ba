"""Loop margins of the linear hydraulic loops against first principles."""

from __future__ import annotations

import math

import numpy as np
import pytest

import jointlab.experiments.hydraulic  # noqa: F401
from jointlab import experiments
from jointlab.control import (
    FeedForwardTorque,
    GravityCompensation,
    HydraulicTorqueServo,
    OilDampingFF,
    PositionVelocity,
    TorqueGains,
    TorqueSum,
)
from jointlab.design import margins
from jointlab.experiments.hydraulic_common import build_plant, controller, gravity_model
from jointlab.models import GravityModel


def _params(name: str = "hyd-step", **sets) -> dict:
    """The experiment's params, ideal sensing unless given: these tests check the delay-free
    loops against first principles (the delayed ones: tests/test_margins_delay.py)."""
    return experiments.build_cases(name, {"sensing": "ideal", **sets}).params


def _margins(p: dict) -> dict:
    """The margins of hyd-step's case: its plant and controller at start_rad."""
    return margins.loop_margins(build_plant(p), controller(p, position=True), p["start_rad"])


def _closed_loop_radius(p: dict, scale: float) -> float:
    """Largest |pole| of the whole linear loop with the position gains times ``scale``."""
    sys = build_plant(p).linearize(p["start_rad"])
    g = gravity_model(p)
    th = p["start_rad"]
    slope = g.c_sin * math.cos(th) - g.c_cos * math.sin(th) + g.c_lin
    kt = p["k_torque"]
    K = np.array([[kt * scale * (p["k_pos"] - slope), kt * scale * p["k_vel"] - p["k_od"], kt]])
    A, B = np.asarray(sys.A), np.asarray(sys.B)
    return float(np.abs(np.linalg.eigvals(A - B @ K)).max())


def test_position_gain_margin_is_where_the_loop_goes_unstable():
    p = _params()
    m = _margins(p)
    gm = 10 ** (m["position_loop_gain_margin_db"] / 20)
    assert 6.0 < m["position_loop_gain_margin_db"] < 60.0
    assert _closed_loop_radius(p, 1.0) < 1.0
    assert _closed_loop_radius(p, gm * 0.999) < 1.0 < _closed_loop_radius(p, gm * 1.001)


def test_torque_loop_of_a_heavy_limb_is_the_locked_limb_first_order_lag():
    """With the limb 20x heavier the torque loop is ~ k a k T / (z - (1 - d2 T)): its
    crossover solves |e^{jwT} - a| = K_torque a k T."""
    p = _params(mass_scale=20.0)
    m = _margins(p)
    pp = build_plant(p).params
    T, a = pp.dt, 1.0 - pp.d2_per_s * pp.dt
    g = p["k_torque"] * pp.ak_ctrl_nm_per_s * T
    wT = math.acos((1 + a * a - g * g) / (2 * a))
    f = wT / T / (2 * math.pi)
    assert m["torque_loop_crossover_hz"] == pytest.approx(f, rel=0.02)
    L = g / (complex(math.cos(wT), math.sin(wT)) - a)
    pm = 180.0 + math.degrees(math.atan2(L.imag, L.real))
    assert m["torque_loop_phase_margin_deg"] == pytest.approx(pm, abs=1.0)
    assert math.isinf(m["torque_loop_gain_margin_db"])  # a first-order lag never reaches -180


def test_low_velocity_gain_is_flagged_unstable():
    ok = _margins(_params())
    bad = _margins(_params(k_pos=20000.0, k_vel=20.0))
    assert ok["closed_loop_stable"] == 1.0 and ok["position_loop_phase_margin_deg"] > 45.0
    assert bad["closed_loop_stable"] == 0.0
    assert bad["position_loop_phase_margin_deg"] < 0.0


def test_margins_are_metrics_of_step_and_stiffness():
    r = experiments.run_experiment("hyd-step", {"settle_s": 0.3, "sensing": "ideal"},
                                   plots=False)
    assert r.metrics["position_loop_phase_margin_deg"] == pytest.approx(
        _margins(_params(settle_s=0.3))["position_loop_phase_margin_deg"])
    r = experiments.run_experiment("hyd-stiffness", {"segment_s": 0.3}, plots=False)
    assert set(margins.KEYS) <= set(r.metrics)
    with margins.disabled():
        assert _margins(_params()) == {}


def test_case_margins_are_those_of_the_case_at_its_start_angle():
    p = _params(start_rad=0.8)
    case = experiments.get("hyd-step").build(p)[0]
    assert margins.case_margins(case) == _margins(p)
    assert margins.case_margins(case) != _margins(_params(start_rad=0.3))
    r = experiments.run_experiment("hyd-stiffness", {"segment_s": 0.3, "hold_rad": 0.8},
                                   plots=False)
    case = experiments.get("hyd-stiffness").build(
        experiments.get("hyd-stiffness").resolve({"segment_s": 0.3, "hold_rad": 0.8}))[0]
    m = margins.case_margins(case)
    assert all(r.metrics[k] == m[k] or (math.isnan(m[k]) and math.isnan(r.metrics[k]))
               for k in margins.KEYS)


def test_block_linearisations_compose():
    """d tau_des/d[theta, theta_dot, tau] of each law and of their sum; the servo's gains."""
    g = GravityModel(c_sin=80.0, c_cos=-10.0, c0=3.0, c_lin=2.0)
    th = 0.4
    slope = 80.0 * math.cos(th) + 10.0 * math.sin(th) + 2.0
    assert FeedForwardTorque().linearize(th) == TorqueGains()
    pv = PositionVelocity(4500.0, 250.0).linearize(th)
    assert (pv.theta, pv.theta_dot, pv.tau, pv.position_loop) == (-4500.0, -250.0, 0.0, True)
    assert not PositionVelocity(0.0, 0.0).linearize(th).position_loop
    assert GravityCompensation(g).linearize(th).theta == pytest.approx(slope, rel=1e-15)
    s = TorqueSum((PositionVelocity(4500.0, 250.0), GravityCompensation(g))).linearize(th)
    assert (s.theta, s.theta_dot, s.position_loop) == (slope - 4500.0, -250.0, True)
    servo = HydraulicTorqueServo(90.0, TorqueSum((FeedForwardTorque(),)),
                                 (OilDampingFF(1700.0), OilDampingFF(300.0)))
    lin = servo.linearize(th)
    assert lin.k_tau_des == 90.0 and lin.servo == (0.0, 0.0, -90.0)
    assert lin.feedforward == (0.0, 2000.0, 0.0)
    assert not lin.torque.position_loop


def test_block_linearisation_is_the_slope_of_the_servo_command():
    """The composed gains are the finite-difference slopes of HydraulicTorqueServo.step."""
    from jointlab.signals import JointState, Reference

    p = _params()
    ctl = controller(p, position=True)
    th = 0.5
    lin = ctl.linearize(th)
    law = lin.torque
    total = [lin.servo[i] + lin.feedforward[i] + lin.k_tau_des * (law.theta, law.theta_dot,
                                                                   law.tau)[i]
             for i in range(3)]
    ref = Reference(theta=th)
    x0 = (th, 0.0, 10.0)
    for i, h in enumerate((1e-6, 1e-4, 1e-3)):
        x1 = list(x0)
        x1[i] += h
        du = (ctl.step(JointState(*x1), ref).u - ctl.step(JointState(*x0), ref).u) / h
        assert du == pytest.approx(total[i], rel=1e-5)


def test_margins_do_not_import_experiments():
    import subprocess
    import sys

    code = ("import sys, jointlab.design.margins; "
            "assert not [m for m in sys.modules if m.startswith('jointlab.experiments')]")
    subprocess.run([sys.executable, "-c", code], check=True)
