"""The compiled hydraulic loop against the Python plant, controller and simulate loop."""

from __future__ import annotations

import numpy as np
import pytest
from fast_util import fast_logs_equal_simulate

import jointlab.experiments.hydraulic  # noqa: F401  (registers the hydraulic experiments)
from jointlab import experiments
from jointlab.control import laws
from jointlab.control.base import FeedForwardTorque
from jointlab.errors import JointlabError
from jointlab.experiments import simulate_case
from jointlab.fast import Unsupported, prepare, simulate_fast
from jointlab.fast import hydraulic as fh
from jointlab.plants import make_plant
from jointlab.signals import Command, JointState, StartState
from jointlab.simulate import Diverged, simulate
from jointlab.trajectories import Hold, Steps


def test_laws_are_compiled_not_copied():
    for name in ("torque_servo", "oil_damping_ff", "gravity_support", "position_velocity"):
        assert getattr(fh, name).py_func is getattr(laws, name)


def _drive(plant, step, n=30000, seed=3):
    """Random valve commands and pushes that drive the limb into the hard stops."""
    rng = np.random.default_rng(seed)
    kind, pv = fh.plant_vector(plant)
    plant.reset(0.3, 0.0, None)
    x = plant.true_state()
    th, om, tau = x.theta, x.theta_dot, x.tau
    err, contact = 0.0, 0
    u_seq = np.repeat(rng.normal(0.0, 3000.0, n // 500), 500)
    te_seq = np.repeat(rng.normal(0.0, 60.0, n // 250), 250)
    for u, te in zip(u_seq, te_seq, strict=True):
        plant.step(float(u), float(te))
        th, om, tau, ts = step(pv, th, om, tau, float(u), float(te))
        s = plant.true_state()
        scale = max(1.0, abs(s.tau))
        err = max(err, abs(s.theta - th), abs(s.theta_dot - om), abs(s.tau - tau) / scale,
                  abs(plant.signals()["tau_stop"] - ts) / max(1.0, abs(ts)))
        contact += ts != 0.0
    return err, contact


def test_full_plant_step_matches_python_over_long_run_with_stop_contact():
    plant = make_plant("hydraulic-paper", mass_scale=1.3)
    err, contact = _drive(plant, fh.paper_step)
    assert contact > 100  # the run really was in hard-stop contact (sub-stepped branch)
    assert err <= 1e-12


def test_linear_plant_step_matches_python():
    err, contact = _drive(make_plant("hydraulic-paper-linear"), fh.linear_step, n=10000)
    assert contact == 0
    assert err <= 1e-12


@pytest.mark.parametrize("name,sets", [
    ("hyd-step", {}),
    ("hyd-hard-stop", {}),  # stop contact
    ("hyd-gravity-hold", {"positions_rad": "-0.2,0.8", "hold_s": 0.5}),  # hands that let go
    ("hyd-step", {"plant": "hydraulic-paper-linear"}),
])
def test_fast_log_equals_simulate(name, sets):
    b = fast_logs_equal_simulate(name, sets)[-1]
    if name == "hyd-hard-stop":
        assert b["theta"].min() < -0.464 and b["tau_stop"].max() > 0


def test_control_period_multiple_of_plant_period():
    from jointlab.experiments.hydraulic_common import controller

    p = experiments.build_cases("hyd-step").params  # K_od 1700, K_pos 4500, K_vel 250
    ref = Steps((0.0, 0.1), (0.5, 0.55))
    kw = dict(duration=0.6, x0=StartState(0.5, 0.0), control_period=0.003)
    a = simulate(make_plant("hydraulic-paper"), controller(p, position=True), ref, **kw)
    b = simulate_fast(make_plant("hydraulic-paper"), controller(p, position=True), ref, **kw)
    assert len(b) == 200
    for k in a.names:
        assert np.array_equal(a[k], b[k]), k


def test_diverged_is_raised_like_simulate():
    c = experiments.build_cases("hyd-step", {"k_torque": 5000.0}).cases[0]
    with pytest.raises(Diverged) as py:
        simulate_case(c)
    c = experiments.build_cases("hyd-step", {"k_torque": 5000.0}).cases[0]
    with pytest.raises(Diverged) as fast:
        simulate_fast(c.plant, c.controller, c.reference, c.duration, c.disturbance, c.x0)
    assert str(fast.value) == str(py.value)


class _Bang:
    def reset(self):
        pass

    def step(self, meas, ref):
        return Command(u=1.0 if meas.theta < ref.theta else -1.0, tau_des=0.0)


def test_unknown_blocks_are_unsupported():
    plant = make_plant("hydraulic-paper")
    with pytest.raises(Unsupported):
        prepare(plant, _Bang(), Hold(0.5), 1.0)
    noisy = make_plant("hydraulic-paper")
    noisy.set_sensor_noise(theta_std=1e-4)
    from jointlab.control import HydraulicTorqueServo

    with pytest.raises(Unsupported):
        prepare(noisy, HydraulicTorqueServo(90.0, FeedForwardTorque()), Hold(), 1.0)


def test_bad_input_raises_jointlab_error():
    from jointlab.control import HydraulicTorqueServo

    ctrl = HydraulicTorqueServo(90.0, FeedForwardTorque())
    with pytest.raises(JointlabError, match="duration"):
        simulate_fast(make_plant("hydraulic-paper"), ctrl, Hold(), -1.0)
    with pytest.raises(JointlabError, match="control_period"):
        simulate_fast(make_plant("hydraulic-paper"), ctrl, Hold(), 1.0, control_period=0.0015)

    class NanRef:
        def sample(self, t):
            return Hold(float("nan")).sample(t)

    with pytest.raises(JointlabError, match="NaN"):
        simulate_fast(make_plant("hydraulic-paper"), ctrl, NanRef(), 1.0)


def test_torque_servo_holds_the_limb_against_leakage():
    """Physics: tau_des = M g l sin(theta) / DC gain holds the limb still (the closed-loop
    gravity model) and tau settles at the servo's DC gain times tau_des (ideal sensors: the
    physics to 1e-6, below one angle count)."""
    from jointlab.control import HydraulicTorqueServo
    from jointlab.trajectories import TorqueProfile

    plant = make_plant("hydraulic-paper", sensing="ideal")
    th = 0.7
    support = -plant.gravity_torque(th)
    gain = plant.torque_servo_dc_gain(90.0)
    ref = TorqueProfile((0.0,), (support / gain,), theta=th)
    lg = simulate_fast(plant, HydraulicTorqueServo(90.0, FeedForwardTorque()), ref, 3.0,
                       x0=StartState(th, 0.0))
    assert abs(lg["theta"][-1] - th) < 1e-6
    assert lg["tau"][-1] == pytest.approx(support, rel=1e-6)


def test_plant_stack_and_hand_cores_are_compiled_not_copied():
    """The compiled loop and the lanes path run the plant's, the stack's and the hand's own
    functions (compiled, or rebound to the lanes' sin), not copies of them."""
    from jointlab import disturbances
    from jointlab.control import torque_servo as ts
    from jointlab.fast import lanes
    from jointlab.plants import hydraulic_paper as hp

    pairs = [(fh.paper_step, hp.paper_step), (fh.free_step, hp.free_step),
             (fh.contact_step, hp.contact_step), (fh.stop_torque, hp.stop_torque),
             (fh.linear_step, hp.linear_step), (fh.servo_stack, ts.servo_stack),
             (fh.servo_command, ts.servo_command), (fh.spring_damper, disturbances.spring_damper),
             (lanes.free_step, hp.free_step), (lanes.free_step_small, hp.free_step),
             (lanes.servo_stack, ts.servo_stack), (lanes.servo_stack_small, ts.servo_stack)]
    for compiled, source in pairs:
        assert compiled.py_func.__code__ is source.__code__, source.__name__
    assert make_plant("hydraulic-paper").core is hp.paper_step
    assert make_plant("hydraulic-paper-linear").core is hp.linear_step


def test_stack_core_is_the_python_stack_bit_for_bit():
    """servo_command on the stack's vector gives HydraulicTorqueServo.step's (u, tau_des) to
    the last bit, for random gains, gravity models, stacks and states."""
    from jointlab.control import (
        GravityCompensation,
        HydraulicTorqueServo,
        OilDampingFF,
        PositionVelocity,
        TorqueSum,
    )
    from jointlab.models import GravityModel
    from jointlab.signals import Reference

    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(300):
        g = GravityCompensation(GravityModel(*rng.normal(0.0, 30.0, 4)))
        pv = PositionVelocity(float(rng.uniform(0, 2e4)), float(rng.uniform(0, 500)))
        pool = [FeedForwardTorque(), pv, g]
        parts = [pool[i] for i in rng.choice(3, size=int(rng.integers(1, 4)), replace=False)]
        law = parts[0] if len(parts) == 1 else TorqueSum(tuple(parts))
        ffs = tuple(OilDampingFF(float(rng.uniform(0, 3000))) for _ in range(rng.integers(0, 3)))
        ctrl = HydraulicTorqueServo(float(rng.uniform(0, 200)), law, ffs)
        try:
            cv = fh.controller_vector(ctrl)
        except Unsupported:
            assert len(parts) == 3  # three laws out of the stack's order
            continue
        for _ in range(5):
            m = JointState(*rng.normal(0.0, [1.0, 2.0, 80.0]))
            r = Reference(*rng.normal(0.0, [1.0, 2.0, 5.0, 40.0]))
            u, td = fh.servo_command(cv, m.theta, m.theta_dot, m.tau, r.theta, r.theta_dot,
                                     r.tau_ff)
            cmd = ctrl.step(m, r)
            assert (u, td) == (cmd.u, cmd.tau_des)
            checked += 1
    assert checked > 1000


def test_three_laws_out_of_order_are_refused_by_name():
    from jointlab.control import (
        GravityCompensation,
        HydraulicTorqueServo,
        PositionVelocity,
        TorqueSum,
    )
    from jointlab.models import GravityModel

    law = TorqueSum((GravityCompensation(GravityModel(1.0)), PositionVelocity(1.0, 1.0),
                     FeedForwardTorque()))
    with pytest.raises(Unsupported, match="order"):
        fh.controller_vector(HydraulicTorqueServo(90.0, law))
