"""TBVC and LLTC laws on hand-computed cases, under numba, over a batch, and by property."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jointlab.control import TBVC, laws
from jointlab.control.lltc import LowLevelTorqueControl, PITorqueLoop
from jointlab.errors import JointlabError
from jointlab.signals import JointState, Reference


def test_kd_proposed_naive_cap_and_zero():
    # proposed (Eq. 3): (tau_set - tau_act) / omega_des = (7 - 4) / 0.3
    assert laws.tbvc_kd(1.0, 5.0, 7.0, 4.0, 0.3, 150.0) == pytest.approx(10.0)
    # naive (Eq. 2): tau_des / omega_des
    assert laws.tbvc_kd(0.0, 5.0, 7.0, 4.0, 0.5, 150.0) == pytest.approx(10.0)
    # back-driven: tau_act above tau_set gives |k_d|, never negative (Sec. 3)
    assert laws.tbvc_kd(1.0, 5.0, 7.0, 10.0, 0.3, 150.0) == pytest.approx(10.0)
    assert laws.tbvc_kd(1.0, 5.0, 7.0, 4.0, 0.01, 150.0) == 150.0  # cap
    assert laws.tbvc_kd(1.0, 0.0, 7.0, 7.0, 0.0, 150.0) == 150.0  # omega_des = 0: the cap
    assert laws.tbvc_kd(0.0, 0.0, 7.0, 7.0, -0.0, 150.0) == 150.0


def test_signed_tau_des_follows_direction():
    assert laws.tbvc_signed_tau_des(5.0, -0.5, 1e-3) == -5.0
    assert laws.tbvc_signed_tau_des(-5.0, 0.5, 1e-3) == 5.0
    assert laws.tbvc_signed_tau_des(5.0, 0.5e-3, 1e-3) == pytest.approx(2.5)
    assert laws.tbvc_signed_tau_des(5.0, 0.0, 1e-3) == 0.0


def test_pi_step_and_anti_windup():
    u, integ = laws.pi_step(0.1, 10.0, 2.0, 0.0, 1e-3, 6.0, 0.0)
    assert (u, integ) == pytest.approx((0.22, 0.02))
    u, _ = laws.pi_step(0.1, 10.0, 2.0, 0.0, 1e-3, 6.0, 1.0)  # feed-forward adds
    assert u == pytest.approx(1.22)
    integ = 0.0
    for _ in range(10000):  # a long saturation does not wind the integral up
        u, integ = laws.pi_step(0.1, 10.0, 100.0, integ, 1e-3, 6.0, 0.0)
        assert u == 6.0
    assert integ <= 6.0
    u, _ = laws.pi_step(0.1, 10.0, -10.0, integ, 1e-3, 6.0, 0.0)  # reversal leaves at once
    assert u < 6.0


def test_gain_scale():
    assert laws.lltc_gain_scale(0.0, 10.0) == 1.0
    assert laws.lltc_gain_scale(10.0, 10.0) == pytest.approx(0.5)


def test_tbvc_step_torque_error_is_eq5_and_eq7():
    # tau_gm = 2, tau_des = 5 -> tau_set = 7; tau_act = 4; omega = 0.25 of omega_des = 0.5.
    # With kp = 1, ki = 0, no feed-forward and kd_ref huge, i_set is the torque error.
    args = dict(tau_gm=2.0, tau_des=5.0, omega_des=0.5, tau_act=4.0, omega_act=0.25,
                kd_max=1e3, omega_eps=1e-3, kp=1.0, ki=0.0, kd_ref=1e12, k_ff=0.0, i_max=1e3,
                dt=1e-3, integ=0.0, kdt=0.0, tau_rate=0.0)
    i, _, tau_ref, k_d = laws.tbvc_step(1.0, **args)
    assert k_d == pytest.approx(6.0) and tau_ref == pytest.approx(5.5)
    assert i == pytest.approx((7.0 - 4.0) * (1 - 0.25 / 0.5))  # Eq. 5
    i, _, _, k_d = laws.tbvc_step(0.0, **args)
    assert k_d == pytest.approx(10.0)
    assert i == pytest.approx(5.0 * (1 - 0.25 / 0.5) + 2.0 - 4.0)  # Eq. 7 with tau_act = 4
    # the torque-rate damping subtracts kdt * tau_rate, scaled like the PI gains (s = 0.5)
    args.update(kdt=0.01, tau_rate=50.0, kd_ref=6.0)
    i, _, _, k_d = laws.tbvc_step(1.0, **args)
    assert k_d == pytest.approx(6.0)
    assert i == pytest.approx(0.5 * ((7.0 - 4.0) * (1 - 0.25 / 0.5) - 0.01 * 50.0))


def test_torque_rate_filter_by_hand_and_loop_state():
    # difference (3 - 1) / 1e-3 = 2000 N m/s; alpha = 0.25 moves 100 a quarter of the way
    assert laws.torque_rate_step(100.0, 1.0, 3.0, 0.25, 1e-3) == pytest.approx(575.0)
    assert laws.torque_rate_step(7.0, 2.0, 2.0, 1.0, 1e-3) == 0.0  # alpha 1: the difference
    lp = PITorqueLoop(rate_filter_hz=100.0)
    assert lp.rate_alpha == pytest.approx(1 - math.exp(-2 * math.pi * 0.1))
    assert lp.observe(5.0) == 0.0  # first sample after a reset: no rate
    r = lp.observe(5.001)
    assert r == pytest.approx(lp.rate_alpha * 1.0)
    for k in range(2000):  # a ramp of 2 N m/s is read as 2 N m/s
        r = lp.observe(5.001 + 0.002 * (k + 1))
    assert r == pytest.approx(2.0, rel=1e-6)
    lp.reset()
    assert lp.rate == 0.0 and lp.observe(9.0) == 0.0
    with pytest.raises(JointlabError, match="rate_filter_hz"):
        PITorqueLoop(rate_filter_hz=600.0)
    with pytest.raises(JointlabError, match="kdt"):
        PITorqueLoop(kdt=-1e-3)


def test_laws_compile_with_numba_and_batch():
    numba = pytest.importorskip("numba")
    for name, a in (("tbvc_kd", (1.0, 5.0, 7.0, 4.0, 0.3, 150.0)),
                    ("tbvc_signed_tau_des", (5.0, -0.3, 1e-3)),
                    ("pi_step", (0.1, 10.0, 2.0, 0.5, 1e-3, 6.0, 0.3))):
        f = getattr(laws, name)
        np.testing.assert_allclose(numba.njit(f)(*a), f(*a))
    w = np.array([0.0, 1e-12, 0.3, -0.3, 1.0])
    batch = laws.tbvc_step(1.0, 2.0, 5.0, w, 4.0, 0.1, 150.0, 1e-3, 0.08, 8.0, 10.0, 0.09, 6.0,
                           1e-3, 0.0, 1e-3, 20.0)
    for j, wj in enumerate(w):
        one = laws.tbvc_step(1.0, 2.0, 5.0, float(wj), 4.0, 0.1, 150.0, 1e-3, 0.08, 8.0, 10.0,
                             0.09, 6.0, 1e-3, 0.0, 1e-3, 20.0)
        np.testing.assert_allclose([b[j] for b in batch], one)


omega_st = st.one_of(st.just(0.0), st.just(-0.0), st.floats(-1e-8, 1e-8),
                     st.floats(-3.0, 3.0))


@settings(max_examples=300, deadline=None)
@given(proposed=st.sampled_from([0.0, 1.0]), tau_gm=st.floats(-30, 30),
       tau_des=st.floats(0.0, 40.0), omega_des=omega_st, tau_act=st.floats(-100, 100),
       omega_act=st.floats(-10, 10), integ=st.floats(-6, 6), kd_max=st.floats(1e-3, 1e4),
       rate=st.floats(-1e5, 1e5))
def test_property_commands_finite_bounded_kd_capped(proposed, tau_gm, tau_des, omega_des,
                                                   tau_act, omega_act, integ, kd_max, rate):
    i, integ2, tau_ref, k_d = laws.tbvc_step(proposed, tau_gm, tau_des, omega_des, tau_act,
                                             omega_act, kd_max, 1e-3, 0.8, 16.0, 1.5, 0.09,
                                             6.0, 1e-3, integ, 1e-3, rate)
    assert all(math.isfinite(float(v)) for v in (i, integ2, tau_ref, k_d))
    assert abs(i) <= 6.0 and abs(integ2) <= 6.0
    assert 0.0 <= k_d <= kd_max


@settings(max_examples=25, deadline=None)
@given(w0=st.floats(-1.5, 1.5), w1=st.one_of(st.just(0.0), st.floats(-1.5, 1.5)),
       tau=st.floats(0.0, 15.0), t_switch=st.floats(0.05, 0.4))
def test_property_closed_loop_sign_change(w0, w1, tau, t_switch):
    """omega_des changing sign (or to 0) during the motion: bounded commands, k_d <= cap."""
    from jointlab.control.gravity import GravityCompensation
    from jointlab.models import GravityModel
    from jointlab.plants import make_plant

    pl = make_plant("electric-armar6")
    c = TBVC(GravityCompensation(GravityModel(c_sin=pl.params.mgl_nm)), mode="proposed",
             kd_max=150.0)
    c.reset()
    m = pl.reset(0.5, seed=1)
    for k in range(600):
        w = w0 if k * 1e-3 < t_switch else w1
        cmd = c.step(m, Reference(0.0, w, 0.0, tau))
        assert math.isfinite(cmd.u) and abs(cmd.u) <= 6.0 and math.isfinite(cmd.tau_des)
        assert 0.0 <= c.last_kd <= 150.0
        m = pl.step(cmd.u)
    assert abs(m.theta) < 10.0


def test_controllers_safe_on_nan_and_bad_mode():
    c = TBVC(None)
    assert c.step(JointState(float("nan"), 0.0, 0.0), Reference(0, 0.3, 0, 5.0)).u == 0.0
    ll = LowLevelTorqueControl(PITorqueLoop())
    assert ll.step(JointState(0.0, 0.0, float("inf")), Reference()).u == 0.0
    with pytest.raises(JointlabError, match="mode"):
        TBVC(None, mode="stiff")
    with pytest.raises(JointlabError, match="kd_max"):
        TBVC(None, kd_max=0.0)
    with pytest.raises(JointlabError, match="kp"):
        PITorqueLoop(kp=-1.0)


def test_lltc_tracks_torque_against_the_blocked_arm():
    """Pure LLTC (no TBVC) against the hand: the measured torque reaches the set point (ideal
    sensors: with the one-period delay of realistic sensing these delay-free gains do not,
    docs/sensing.md)."""
    from jointlab.contact import HandBlock
    from jointlab.plants import make_plant
    from jointlab.simulate import simulate
    from jointlab.trajectories import Hold

    pl = make_plant("electric-armar6", torque_noise_nm=0.0, sensing="ideal")
    c = LowLevelTorqueControl(PITorqueLoop(k_ff=1 / pl.params.torque_per_amp_nm_per_a))
    lg = simulate(pl, c, Hold(tau_ff=8.0), 1.5, HandBlock(angle_rad=0.0),
                  JointState(0.0, 0.0, 0.0))
    assert np.mean(lg["tau"][-200:]) == pytest.approx(8.0, abs=0.02)


def test_tbvc_step_compiles_with_its_pieces_jitted():
    import types

    numba = pytest.importorskip("numba")
    pieces = ("tbvc_signed_tau_des", "tbvc_kd", "lltc_gain_scale", "pi_step", "active_damping")
    g = {**vars(laws), **{n: numba.njit(getattr(laws, n)) for n in pieces}}
    fast = numba.njit(types.FunctionType(laws.tbvc_step.__code__, g))
    a = (1.0, 2.0, 5.0, 0.3, 4.0, 0.1, 150.0, 1e-3, 0.08, 8.0, 10.0, 0.09, 6.0, 1e-3, 0.5,
         1e-3, 30.0)
    np.testing.assert_allclose(fast(*a), laws.tbvc_step(*a))
