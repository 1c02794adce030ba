"""The compiled TBVC loop of the electric elbow against the Python loop."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from fast_util import fast_logs_equal_simulate

from jointlab import experiments
from jointlab.batch import run_batch, run_one_by_one
from jointlab.control import laws
from jointlab.fast import Unsupported, prepare, simulate_fast

fe = pytest.importorskip("jointlab.fast.electric")
tbvc = pytest.importorskip("jointlab.experiments.tbvc")


def test_the_same_plant_and_laws_are_compiled():
    from jointlab import contact
    from jointlab.dynamics import laws as compiled_laws
    from jointlab.plants import electric as el

    assert fe.electric_step.py_func.__code__ is el.electric_step.__code__
    for name, d in fe._PLANT_PARTS.items():  # the actuator parts the limb plant shares
        assert d.py_func is getattr(el, name)
    assert fe.contact_torque.py_func is contact.contact_torque
    # the TBVC laws the loop inlines, the same the limb's cores inline
    assert compiled_laws.tbvc_step.py_func.__code__ is laws.tbvc_step.__code__
    for name, d in compiled_laws.LAW_PARTS.items():
        assert d.py_func is getattr(laws, name)


def _cases(name: str, sets: dict):
    return experiments.build_cases(name, sets).cases


@pytest.mark.parametrize("name,sets", [
    ("tbvc-torque", {"seed": 5}),  # hand blocks the forearm; sensor noise
    ("tbvc-session", {}),  # a person pushes back (Sum of PersonPush and HandBlock)
    ("tbvc-naive-vs-proposed", {"friction_scale": 2.0, "mass_scale": 1.3}),
])
def test_fast_log_equals_simulate(name, sets):
    logs = fast_logs_equal_simulate(name, sets)
    assert any(np.any(b["tau_ext"] != 0.0) for b in logs)  # the contact models were exercised


def test_noise_follows_the_seed():
    c = _cases("tbvc-torque", {"seed": 1, "tau_des_nm": 5.0})[0]
    a = simulate_fast(c.plant, c.controller, c.reference, c.duration, c.disturbance, c.x0,
                      seed=1)
    c = _cases("tbvc-torque", {"seed": 1, "tau_des_nm": 5.0})[0]
    b = simulate_fast(c.plant, c.controller, c.reference, c.duration, c.disturbance, c.x0,
                      seed=2)
    assert not np.array_equal(a["tau"], b["tau"])
    # noise of 0.05 N m std through a 200 Hz filter: small against the torque itself
    assert np.std(a["tau"][-200:] - b["tau"][-200:]) < 0.1


def test_batch_equals_one_by_one():
    vs = [{"mass_scale": 0.8, "seed": 3}, {"friction_scale": 1.5, "mode": "naive"}]
    a = run_batch("tbvc-torque", vs)
    b = run_one_by_one("tbvc-torque", vs)
    assert a["fast"].all()
    pd.testing.assert_frame_equal(a.drop(columns="fast"), b.drop(columns="fast"),
                                  check_exact=True)


def test_encoder_noise_is_unsupported():
    c = _cases("tbvc-torque", {})[0]
    c.plant.set_sensor_noise(theta_std=1e-4, tau_std=0.05)
    with pytest.raises(Unsupported):
        prepare(c.plant, c.controller, c.reference, c.duration, c.disturbance, c.x0)


def test_the_controller_core_is_compiled_not_copied():
    from jointlab.control import tbvc as tb
    from jointlab.dynamics import laws as compiled_laws

    assert fe.tbvc_update is compiled_laws.tbvc_update  # the one the limb's cores call
    assert fe.tbvc_update.py_func.__code__ is tb.tbvc_update.__code__
    assert compiled_laws.torque_rate_step.py_func is laws.torque_rate_step


def test_tbvc_update_is_pure_and_step_is_its_fold():
    """update(state, meas, ref) leaves the block unchanged and gives the same result twice;
    step() is update() with the state held in the object, reset() its initial state; a
    non-finite measurement resets the state (and gives the safe zero current)."""
    from jointlab.control import TBVC, GravityCompensation
    from jointlab.control.tbvc import TBVCState
    from jointlab.models import GravityModel
    from jointlab.signals import JointState, Reference

    rng = np.random.default_rng(3)
    a = TBVC(GravityCompensation(GravityModel(7.8)), kd_max=40.0)
    b = TBVC(GravityCompensation(GravityModel(7.8)), kd_max=40.0)
    b.reset()
    s = a.initial_state()
    assert s == TBVCState() and np.isnan(s.tau_prev_nm)
    for k in range(200):
        m = JointState(*rng.normal(0.0, [0.5, 1.0, 5.0]))
        if k == 120:
            m = JointState(m.theta, float("nan"), m.tau)
        r = Reference(0.0, float(rng.uniform(-1, 1)), 0.0, float(rng.uniform(0, 10)))
        s1, c1 = a.update(s, m, r)
        s2, c2 = a.update(s, m, r)
        assert (s1, c1) == (s2, c2)
        assert b.step(m, r) == c1
        if k == 120:
            assert c1.u == 0.0 and s1 == TBVCState()
        s = s1
    assert a.last_kd == 0.0  # a's own state never moved
    assert b.last_kd == s.k_d_nms_per_rad > 0.0
    b.reset()
    assert b.last_kd == 0.0
