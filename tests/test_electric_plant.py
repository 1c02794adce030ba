"""The electric-armar6 plant: parameters, statics, energy, limits, the pure step function."""

from dataclasses import replace

import numpy as np
import pytest

from jointlab.errors import JointlabError
from jointlab.plants import PLANTS, make_plant
from jointlab.plants.electric import (
    P_CM,
    P_DT,
    P_JM,
    P_NSUB,
    X_I,
    X_OMM,
    X_THM,
    ElectricArmar6,
    ElectricJointParams,
    actuator_substep,
    electric_step,
    initial_state,
)


def _quiet(**kw) -> ElectricArmar6:
    return ElectricArmar6(replace(ElectricJointParams(), torque_noise_nm=0.0, **kw))


def test_registry_and_paper_numbers():
    assert PLANTS["electric-armar6"].family == "electric"
    p = make_plant("electric-armar6").params
    assert p.gear_ratio == 160.0  # paper 001, Sec. 2.1
    assert p.peak_torque_nm == pytest.approx(160 * 0.07 * 6.0)
    assert p.mgl_nm == pytest.approx(4.0 * 9.81 * 0.20)
    assert p.link_inertia_kgm2 == pytest.approx(0.04 + 4.0 * 0.2 ** 2)
    assert p.motor_inertia_out_kgm2 == pytest.approx(1.3e-5 * 160 ** 2)
    scaled = make_plant("electric-armar6", mass_scale=2.0, friction_scale=0.0).params
    assert scaled.mgl_nm == pytest.approx(2 * p.mgl_nm)
    assert scaled.link_coulomb_nm == 0.0 and scaled.motor_viscous_nms_per_rad == 0.0
    assert make_plant("electric-armar6").safe_command() == 0.0


@pytest.mark.parametrize("kw, name", [({"rotor_inertia_kgm2": -1.0}, "rotor_inertia_kgm2"),
                                      ({"gear_ratio": 0.5}, "gear_ratio"),
                                      ({"n_sub": 1, "dt": 0.01}, "n_sub"),
                                      ({"link_mass_kg": float("nan")}, "link_mass_kg")])
def test_bad_parameters_raise_naming_them(kw, name):
    with pytest.raises(JointlabError, match=name):
        ElectricJointParams(**kw)


def test_bad_option_raises():
    with pytest.raises(JointlabError, match="mass_scale"):
        make_plant("electric-armar6", mass_scale=-1.0)
    with pytest.raises(JointlabError, match="valid"):
        make_plant("electric-armar6", leakage_scale=1.0)


def test_gravity_sign_and_holding_equilibrium():
    pl = _quiet(motor_coulomb_nm=0.0, link_coulomb_nm=0.0)
    assert pl.gravity_torque(np.pi / 2) == pytest.approx(-pl.params.mgl_nm)
    m = pl.reset(1.0)  # tau=None: the torque that holds the forearm
    assert m.tau == pytest.approx(pl.params.mgl_nm * np.sin(1.0))
    i_hold = pl.state[X_I]
    assert i_hold == pytest.approx(m.tau / pl.params.torque_per_amp_nm_per_a)
    for _ in range(1000):
        m = pl.step(i_hold)
    assert abs(m.theta - 1.0) < 1e-9 and abs(m.theta_dot) < 1e-9


def test_energy_conserved_without_losses_and_lost_with_friction():
    pl = _quiet(motor_coulomb_nm=0.0, link_coulomb_nm=0.0, motor_viscous_nms_per_rad=0.0,
                link_viscous_nms_per_rad=0.0, gear_damping_nms_per_rad=0.0)
    pl.reset(1.0, tau=0.0)
    e0 = pl.energy()
    assert e0 == pytest.approx(pl.params.mgl_nm * (1 - np.cos(1.0)))
    es = []
    for _ in range(2000):
        pl.step(0.0)
        es.append(pl.energy())
    assert max(abs(e - e0) for e in es) < 0.01 * e0  # symplectic Euler: bounded error
    lossy = _quiet()
    lossy.reset(1.0, tau=0.0)
    e0 = lossy.energy()
    es = []
    for _ in range(3000):
        lossy.step(0.0)
        es.append(lossy.energy())
    assert max(es) <= e0 * 1.001 and es[-1] < 0.5 * e0


def test_current_and_voltage_limits():
    pl = _quiet()
    pl.reset(0.5)
    for _ in range(300):
        pl.step(100.0)
        assert abs(pl.signals()["current_a"]) <= pl.params.current_max_a + 1e-12
    # back-EMF: at the no-load speed V / (k_t N) the drive can give no more current
    p = pl._p
    x = initial_state(p, 0.0, 48.0 / (0.07 * 160) + 0.1, 0.0)
    y = electric_step(p, x, 6.0, 0.0, 0.0)
    assert y[X_I] <= x[X_I] + 1e-12


def test_sensor_filter_and_noise_deterministic():
    a, b = make_plant("electric-armar6"), make_plant("electric-armar6")
    ma = [a.reset(0.3, seed=4)] + [a.step(0.2) for _ in range(50)]
    mb = [b.reset(0.3, seed=4)] + [b.step(0.2) for _ in range(50)]
    assert [m.tau for m in ma] == [m.tau for m in mb]
    assert np.std([m.tau - a.true_state().tau for m in ma[-1:]]) < 1.0


def test_pure_step_compiles_with_numba_and_agrees():
    fe = pytest.importorskip("jointlab.fast.electric")  # its callees compiled and bound in
    pl = _quiet()
    pl.reset(0.4, 0.2)
    x = pl.state
    fast = fe.electric_step(pl._p, x, 1.0, 0.5, 0.01)
    np.testing.assert_allclose(fast, electric_step(pl._p, x, 1.0, 0.5, 0.01), rtol=0, atol=1e-12)


def _motor_alone(p, cur: float, omm: float, n: int) -> list[float]:
    """The motor's velocity [rad/s] over n sub-steps at the held current cur [A], the gear
    unwound and the link held at rest (tau_s = D omega_m: the drive is N k_t i)."""
    h = p[P_DT] / p[P_NSUB]
    thm, out = 0.0, []
    for _ in range(n):
        cur, thm, omm, _ = actuator_substep(p, h, cur, cur, thm, omm, thm, 0.0)
        out.append(omm)
    return out


def test_the_motor_sticks_below_its_coulomb_torque_and_slips_above():
    """Stick-slip: a drive below C_M leaves the motor exactly at rest (tanh smoothing
    creeps: its viscous band C_M / omega_s gives a velocity for any drive); above C_M the
    motor accelerates at (drive - C_M - D omega_m - B_M omega_m) / J_m."""
    pl = _quiet()
    p = pl._p
    kt = pl.params.torque_per_amp_nm_per_a
    below = 0.9 * p[P_CM] / kt
    assert _motor_alone(p, below, 0.0, 400) == [0.0] * 400
    tanh = _quiet(motor_stick_slip=False)._p
    assert _motor_alone(tanh, below, 0.0, 400)[-1] > 1e-4  # creeps at ~C_M 0.9 / 400 rad/s
    above = 2.0 * p[P_CM] / kt
    v = _motor_alone(p, above, 0.0, 2)
    h = p[P_DT] / p[P_NSUB]
    assert v[0] == pytest.approx(h * (kt * above - p[P_CM]) / p[P_JM], rel=1e-12)
    assert v[1] > v[0] > 0.0
    # the sign is the drive's
    assert _motor_alone(p, -above, 0.0, 1)[0] == pytest.approx(-v[0], rel=1e-12)


def test_stick_slip_stops_a_coasting_motor_in_the_time_its_friction_takes():
    """No drive: a motor coasting at omega_0 stops after J_m omega_0 / C_M s (viscous terms
    off), stays stopped (no reversal, no chatter), and friction never adds energy."""
    pl = _quiet(motor_viscous_nms_per_rad=0.0, gear_damping_nms_per_rad=0.0)
    p = pl._p
    w0 = 0.05
    v = _motor_alone(p, 0.0, w0, 2000)
    h = p[P_DT] / p[P_NSUB]
    t_stop = next(i for i, x in enumerate(v) if x == 0.0) * h
    assert t_stop == pytest.approx(p[P_JM] * w0 / p[P_CM], abs=h)
    assert all(a >= b >= 0.0 for a, b in zip(v, v[1:], strict=False))


def test_a_held_joint_keeps_its_gear_wound_within_the_coulomb_band():
    """Held against gravity at 1 rad, a current set point within C_M / (N k_t) of the one
    that holds the forearm moves nothing: the motor stays stuck, the gear deflection and the
    sensed torque stay where they are (tanh smoothing would creep)."""
    pl = _quiet(link_coulomb_nm=0.0)
    m0 = pl.reset(1.0)
    x0 = pl.state.copy()
    kt = pl.params.torque_per_amp_nm_per_a
    for _ in range(200):
        m = pl.step(x0[X_I] + 0.5 * pl.params.motor_coulomb_nm / kt)
    assert pl.state[X_OMM] == 0.0 and pl.state[X_THM] == x0[X_THM]
    assert m.tau == pytest.approx(m0.tau, abs=1e-9)


def test_the_stick_slip_switch_is_checked():
    with pytest.raises(JointlabError, match="motor_stick_slip"):
        ElectricJointParams(motor_stick_slip=1.0)
