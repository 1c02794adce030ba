"""The compiled limb loop (``jointlab.fast.limb_loop``) against the Python limb loop.

The kernel replaces MuJoCo's ``mj_step`` by ``jointlab.dynamics.rbd``'s Euler step and
Pinocchio's g(q) by ``rbd.gravity``: the same operations up to the order of the rigid-body
sums, so the logs agree to ~1e-13 (asserted: 1e-12 rad, 1e-9 of each column's scale for
the torques), never bit for bit; every other block is the same compiled core.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from fast_util import limb_compiled, limb_python

from jointlab import experiments
from jointlab.fast import Unsupported, limb_contact, prepare
from jointlab.fast import limb_loop as ll
from jointlab.limbs.loop import PointForce
from jointlab.simulate import Diverged


def assert_same_log(a, b, rad: float = 1e-12) -> float:
    """Same columns and meta; angles within ``rad`` [rad], other columns within 1e-9 of
    their scale (velocities, torques, currents, contact). Returns the largest angle gap."""
    assert list(a.columns) == list(b.columns)
    assert a.meta == b.meta
    worst = 0.0
    for c in a.columns:
        x, y = np.asarray(a[c]), np.asarray(b[c])
        assert np.array_equal(np.isnan(x), np.isnan(y)), c
        ok = ~np.isnan(x)
        gap = float(np.max(np.abs(x[ok] - y[ok]), initial=0.0))
        if c.endswith("_theta_rad") or c.endswith("_ref_rad"):
            assert gap <= rad, (c, gap)
            worst = max(worst, gap)
        else:
            scale = max(1.0, float(np.max(np.abs(x[ok]), initial=0.0)))
            assert gap <= 1e-9 * scale, (c, gap, scale)
    return worst


def _cases(name: str, sets: dict):
    return experiments.build_cases(name, sets).cases


def test_tbvc_contact_matches_the_python_loop():
    """All 8 joints in TBVC with chain gravity; the hand grasps the forearm (force and
    moment through both Jacobians) and the arm rests in contact."""
    (case,) = _cases("arm-tbvc-contact", {"contact_s": 0.6, "rest_s": 0.6})
    gap = assert_same_log(limb_python(case), limb_compiled(case))
    lg = limb_compiled(case)
    assert lg["contact_force_n"].max() > 10.0  # the grasp happened and pushed back
    assert gap < 1e-12


@pytest.mark.parametrize("sets", [{"mass_scale": 1.4, "omega_des_rad_s": 0.5},
                                  {"payload_kg": 2.0, "kd_max": 20.0},
                                  {"sensing": "ideal"}])  # the kernel's path without sensors
def test_other_robots_gains_and_set_points(sets):
    (case,) = _cases("arm-tbvc-contact", {"contact_s": 0.5, "rest_s": 0.5, **sets})
    assert_same_log(limb_python(case), limb_compiled(case))


def test_backdrive_pushing_hand_matches():
    sets = {"contact_s": 0.4, "push_s": 0.3, "resume_s": 0.6}
    built = experiments.build_cases("arm-backdrive", sets)
    (case,) = built.cases
    a, b = limb_python(case), limb_compiled(case)
    assert_same_log(a, b)
    assert b["contact_force_n"].max() > 1.0
    # a robot-path log has no contact reading in its first row: the metric is the same
    want = built.metrics({"backdrive": b})["contact_force_n"]
    b["contact_force_n"][0] = math.nan
    assert built.metrics({"backdrive": b})["contact_force_n"] == want


def test_lltc_gravity_hold_with_damping_and_noise():
    """LLTC on chain gravity + tau_ff - k_d theta_dot, with the torque sensors' noise drawn
    as the plant draws it; and the mass-error case (the true robot heavier)."""
    cases = _cases("arm-gravity-hold", {"n_configs": 1, "settle_s": 0.1, "hold_s": 0.3,
                                        "k_d": 1.5})
    assert len(cases) == 2
    for case in cases:
        assert case.plant._noisy  # noise on: the sequence must be the plant's
        assert_same_log(limb_python(case), limb_compiled(case))


def test_point_force_on_the_arm():
    case = _cases("arm-gravity-hold", {"n_configs": 1, "settle_s": 0.1, "hold_s": 0.4})[0]
    link = case.plant.description.joints[-1].child
    push = PointForce(link, (0.0, 0.0, 0.05), (5.0, -3.0, 8.0), t_on_s=0.1, t_off_s=0.3)
    from dataclasses import replace

    case = replace(case, disturbance=push)
    a, b = limb_python(case), limb_compiled(case)
    assert_same_log(a, b)
    on = (b["t"] >= 0.1) & (b["t"] < 0.3)
    assert np.allclose(b["contact_force_n"][on], math.sqrt(25 + 9 + 64))
    assert np.all(b["contact_force_n"][~on] == 0.0)


def test_a_run_that_meets_a_stop_is_run_by_mujoco():
    """TBVC drives the elbow from 2.4 rad at 0.3 rad/s into its upper limit (2.51 rad) after
    ~0.37 s: MuJoCo's limit constraint acts there, which the kernel does not model; the
    kernel says so and the run is the Python loop's, bit for bit."""
    (case,) = _cases("arm-tbvc-contact", {"contact_s": 1.0, "rest_s": 0.5,
                                          "moving": "ArmL5_Elb1",
                                          "start_rad": (0.0, 0.4, 0.3, 0.0, 2.4, 0.0, 0.0,
                                                        0.0)})
    job = prepare(case.plant, case.controller, case.reference, case.duration,
                  case.disturbance, case.x0, None, case.seed, {"case": case.label})
    from jointlab.limbs.loop import log_block

    # the Log's own views, as run_job passes them (other layouts: another compile)
    _, out, crow = log_block(8, job.t.size)
    status = ll.run_limb(*job.args, out, crow, np.zeros(2))
    assert status == ll.STOP_ENGAGED
    want = limb_python(case)
    got = limb_compiled(case)
    assert want["ArmL5_Elb1_theta_rad"].max() > case.plant.model.jnt_range[4, 1]
    for c in want.columns:
        assert np.array_equal(want[c], got[c], equal_nan=True), c


def test_a_runaway_state_is_diverged():
    """The kernel's own divergence check (|theta| > 1e3 rad): a wrist spun at 1e7 rad/s
    with the chain's limits taken off (with them, the run would meet a stop and go to
    MuJoCo) is reported as ``simulate_limb`` reports one, at the first period."""
    (case,) = _cases("arm-tbvc-contact", {"contact_s": 0.5, "rest_s": 0.5})
    job = prepare(case.plant, case.controller, case.reference, case.duration,
                  case.disturbance, case.x0, None, case.seed)
    job.args[0].limited[:] = 0
    job.args[ll.A_QD][7] = 1e7  # qd of the last wrist joint [rad/s]
    res = ll.run_job(job)
    assert isinstance(res, Diverged)
    assert "t=0.000 s" in str(res) and "theta=" in str(res)


def test_unsupported_loops_say_so():
    """(The leg's hydraulic joints and servos: tests/test_fast_leg.py.)"""
    (case,) = _cases("arm-tbvc-contact", {"contact_s": 0.5, "rest_s": 0.5})
    from jointlab.limbs.control import LimbController

    per_joint = LimbController(case.controller.joints, case.controller.terms,
                               vectorised=False)
    with pytest.raises(Unsupported, match="vectorised"):
        prepare(case.plant, per_joint, case.reference, 0.1)


def test_quaternion_difference_is_mujocos():
    rng = np.random.default_rng(3)
    for _ in range(200):
        qa, qb = rng.normal(size=4), rng.normal(size=4)
        qa /= np.linalg.norm(qa)
        qb /= np.linalg.norm(qb)
        if _ % 50 == 0:
            qb = qa.copy()  # no rotation: MuJoCo's degenerate axis
        want = np.zeros(3)
        mujoco.mju_subQuat(want, qa, qb)
        got = np.zeros(3)
        limb_contact._quat_sub(qa, qb, got)
        assert np.allclose(got, want, rtol=0, atol=1e-14)


def test_noise_drawn_as_an_array_is_the_scalar_sequence():
    """``prepare`` draws the sensors' noise as one (periods, joints) array; the plant draws
    one value per joint per period: the same numbers (numpy's Generator fills in order)."""
    a = np.random.default_rng(11)
    b = np.random.default_rng(11)
    arr = a.standard_normal((50, 3))
    seq = np.array([[b.standard_normal() for _ in range(3)] for _ in range(50)])
    assert np.array_equal(arr, seq)
