"""The limb loop's joint-axis paths (issue 14, Speed): the compiled and array paths call the
single joint's own cores, and give the per-joint path's numbers to the last bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jointlab.control import lltc, tbvc
from jointlab.dynamics import joints as fl
from jointlab.experiments import build_cases, simulate_case
from jointlab.limbs.control import LimbController
from jointlab.limbs.vector import LLTCJoints, TBVCJoints, vector_stack
from jointlab.plants import electric as el
from jointlab.signals import JointState, Reference


def test_limb_cores_are_compiled_not_copied():
    """The limb's compiled sub-steps and torque loops run the single joint's functions."""
    pairs = [(fl.actuator_substep, el.actuator_substep), (fl.link_friction, el.link_friction),
             (fl.sensor_update, el.sensor_update), (fl.spring_torque, el.spring_torque),
             (fl.lltc_update, lltc.lltc_update), (fl.tbvc_update, tbvc.tbvc_update)]
    for compiled, source in pairs:
        assert compiled.py_func.__code__ is source.__code__, source.__name__
    # and the single joint's LLTC is that core too
    assert "lltc_update" in lltc.pi_loop_update.__code__.co_names


def _controller(name: str, sets: dict) -> LimbController:
    return build_cases(name, sets).cases[0].controller


@pytest.mark.parametrize("name,sets,kind", [
    ("arm-gravity-hold", {"n_configs": 1}, LLTCJoints),
    ("arm-gravity-hold", {"n_configs": 1, "k_d": 2.0}, LLTCJoints),
    ("arm-tbvc-contact", {}, TBVCJoints),
    ("arm-active-damping", {}, LLTCJoints)])
def test_vector_controller_is_the_per_joint_controller_bit_for_bit(name, sets, kind):
    """Random measurements and references (a NaN torque at one joint for a while): the
    joint-axis controller's (u, tau_des) equal the per-joint blocks' exactly, state
    included."""
    vec = _controller(name, sets)
    assert isinstance(vec._vec, kind)
    per = LimbController(vec.joints, vec.terms, vectorised=False)
    assert per._vec is None
    n = len(vec.joints)
    rng = np.random.default_rng(3)
    vec.reset()
    per.reset()
    for k in range(300):
        th, tau = rng.uniform(-1.0, 1.0, n), rng.normal(0.0, 20.0, n)
        if 100 <= k < 110:
            tau[n // 2] = math.nan  # a broken torque sensor: zero current, state reset, resume
        meas = JointState(th, rng.normal(0.0, 1.0, n), tau)
        ref = Reference(rng.uniform(-1, 1, n), rng.normal(0, 1, n), rng.normal(0, 1, n),
                        rng.normal(0, 5, n))
        a, b = vec.step(meas, ref), per.step(meas, ref)
        assert np.array_equal(a.u, b.u, equal_nan=True), k
        assert np.array_equal(a.tau_des, b.tau_des, equal_nan=True), k
        if 100 <= k < 110:
            assert a.u[n // 2] == 0.0 and a.tau_des[n // 2] == 0.0
    assert np.all(np.isfinite(a.u)) and np.any(a.u != 0.0)


def test_mixed_or_hydraulic_stacks_keep_the_per_joint_path():
    """A limb whose joints run different loops (the hydraulic leg's servos) is stepped joint
    by joint, and still runs."""
    case = build_cases("leg-quintic", {}).cases[0]
    assert vector_stack(case.controller.joints) is None
    log = simulate_case(case)
    assert np.all(np.isfinite(log[log.names[1]]))


def test_limb_runs_are_the_same_with_either_controller_path():
    """A seeded arm run through the joint-axis controller logs what the per-joint one logs."""
    import dataclasses

    case = dataclasses.replace(build_cases("arm-tbvc-contact", {}).cases[0], seed=5,
                               duration=0.4)
    c = case.controller
    slow = dataclasses.replace(case, controller=LimbController(c.joints, c.terms,
                                                               vectorised=False))
    a, b = simulate_case(case), simulate_case(slow)
    assert a.names == b.names
    for col in a.names:
        assert np.array_equal(a[col], b[col], equal_nan=True), col


def test_copied_and_pickled_controllers_read_their_own_terms():
    """A deep copy (conformance, batch runs) or a pickle (Ray) of a joint-axis controller
    steps on its own copy of the chain terms and gives the original's commands."""
    import copy
    import pickle

    ctrl = _controller("arm-gravity-hold", {"n_configs": 1})
    n = len(ctrl.joints)
    meas = JointState(np.full(n, 0.2), np.zeros(n), np.full(n, 1.0))
    ref = Reference(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n))
    for other in (copy.deepcopy(ctrl), pickle.loads(pickle.dumps(ctrl))):
        assert other.terms[0] is not ctrl.terms[0]
        other.reset()
        ctrl.reset()
        a, b = other.step(meas, ref), ctrl.step(meas, ref)
        assert np.array_equal(a.u, b.u) and np.any(a.tau_des != 0.0)


def test_loop_checks_are_numpys():
    """The compiled divergence and finiteness checks answer as numpy's expressions do,
    NaN and inf included."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = rng.normal(0.0, 3.0, 5)
        y, z = rng.normal(size=5), rng.normal(size=5)
        for bad in (math.nan, math.inf, -math.inf):
            if rng.random() < 0.3:
                [x, y, z][rng.integers(3)][rng.integers(5)] = bad
        assert fl.all_below(x, 4.0) == bool(np.all(np.abs(x) < 4.0))
        assert fl.all_below(x, math.inf) == bool(np.all(np.isfinite(x)))
        assert fl.all_finite(x, y, z) == bool(np.all(np.isfinite(np.r_[x, y, z])))


def test_limb_loop_stops_on_a_non_finite_command(tmp_path, monkeypatch):
    """A controller that commands NaN at one joint stops the limb loop (Diverged), at the
    period it happened."""
    import dataclasses

    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning log to the working directory

    from jointlab.simulate import Diverged

    case = build_cases("arm-gravity-hold", {"n_configs": 1, "settle_s": 0.0,
                                            "hold_s": 0.05}).cases[0]
    inner = case.controller

    class Broken:
        k = 0

        def reset(self):
            inner.reset()
            self.k = 0

        def step(self, meas, ref):
            cmd = inner.step(meas, ref)
            self.k += 1
            if self.k > 20:
                cmd.u[3] = math.nan
            return cmd

    with pytest.raises(Diverged, match=r"0\.02"):
        simulate_case(dataclasses.replace(case, controller=Broken()))
