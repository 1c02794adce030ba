"""The electric loop's margins as it runs (jointlab.design.electric, jointlab.design.freq) and the
LLTC designs robust by design (jointlab.design.lltc): the delay in the loop, the
margins against the physics, and designs that do not move with the last bits."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from jointlab.control.gravity import GravityCompensation
from jointlab.control.lltc import (
    ROBUST_KDT_AS_PER_NM,
    ROBUST_KI_A_PER_NMS,
    ROBUST_KP_A_PER_NM,
    LowLevelTorqueControl,
    PITorqueLoop,
)
from jointlab.design import electric as te
from jointlab.design import freq
from jointlab.design import lltc as D
from jointlab.experiments.tbvc import VelocityTorque, gravity_model
from jointlab.plants.electric import P_K, ElectricArmar6, ElectricJointParams
from jointlab.sensing import SensingParams
from jointlab.signals import StartState
from jointlab.simulate import simulate

ROBUST = PITorqueLoop(kp=ROBUST_KP_A_PER_NM, ki=ROBUST_KI_A_PER_NMS, kdt=ROBUST_KDT_AS_PER_NM)


def _margins(lp: PITorqueLoop, delay: int, cond=te.FRICTION_REMOVED_FLOATING, k_d=0.0):
    p = ElectricArmar6()._p
    return te.margins_over(p, lp, (cond,), (k_d,), delay)


def test_the_delay_is_what_breaks_the_default_loop():
    """Without the delay the default LLTC keeps its documented ~1 dB / ~1 deg at ~107 Hz;
    with the realistic sensors' one period the closed loop is unstable (negative margins)."""
    m0 = _margins(PITorqueLoop(), 0)
    assert 0.0 < m0["torque_loop_gain_margin_db"] < 3.0
    assert 0.0 < m0["torque_loop_phase_margin_deg"] < 5.0
    assert 90.0 < m0["torque_loop_crossover_hz"] < 120.0
    assert m0["closed_loop_stable"] == 1.0
    m1 = _margins(PITorqueLoop(), 1)
    assert m1["closed_loop_stable"] == 0.0
    assert m1["torque_loop_phase_margin_deg"] < 0.0 and m1["torque_loop_delay_margin_ms"] == 0.0


def test_margins_against_their_definitions():
    """Scaling the controller by a moves the gain margin by 20 log10(a) (at k_d = 0 the
    loop is linear in the gains); the modulus margin is 1 / max |S|; a one-period plant
    delay is z^-1 in the response."""
    A, B = te.condition_matrices(ElectricArmar6()._p, te.FRICTION_REMOVED_FLOATING)
    r = te.plant_response(A, B, 1e-3, 1)
    base = te.loop_margins(r, ROBUST)["plant_input"]
    a = 0.5
    half = replace(ROBUST, kp=ROBUST.kp * a, ki=ROBUST.ki * a, kdt=ROBUST.kdt * a)
    m = te.loop_margins(r, half)["plant_input"]
    assert m.gain_margin_db == pytest.approx(base.gain_margin_db - 20 * math.log10(a), abs=1e-6)
    L = te.loop_responses(r.P, te.controller_response(ROBUST, 0.0, r.w, 1e-3))["plant_input"]
    ms, _, _ = freq.sensitivity_peaks(L, r.w, 0.0)
    assert base.modulus_margin == pytest.approx(1.0 / ms, rel=1e-12)
    r0 = te.plant_response(A, B, 1e-3, 0)
    assert np.allclose(r.P, r0.P * np.exp(-1j * r.w * 1e-3)[:, None], rtol=1e-12, atol=0)
    # the closed form of the controller is its state-space form
    for k_d in (0.0, 3.0, 150.0):
        assert np.allclose(te.controller_response(ROBUST, k_d, r.w, 1e-3),
                           te.controller_response_ss(ROBUST, k_d, r.w, 1e-3), rtol=1e-10)


def test_delay_margin_is_the_delay_the_closed_loop_takes():
    """The robust LLTC's delay margin [ms], checked on the poles: whole extra periods below
    it keep the closed loop stable, the first whole period above it does not."""
    A, B = te.condition_matrices(ElectricArmar6()._p, te.FRICTION_REMOVED_FLOATING)
    dm = te.loop_margins(te.plant_response(A, B, 1e-3, 1), ROBUST)["plant_input"].delay_margin_s
    extra = dm / 1e-3
    assert extra >= D.DM_MIN_PERIODS
    below, above = math.floor(extra), math.ceil(extra)
    assert te.stable(te.closed_loop(A, B, ROBUST, 0.0, 1 + below))
    assert not te.stable(te.closed_loop(A, B, ROBUST, 0.0, 1 + above))


def _hold(lp: PITorqueLoop, coulomb: bool) -> float:
    """The torque's std [N m] over the second second of a gravity hold at 0.6 rad (realistic
    sensing: the one-period delay)."""
    prm = ElectricJointParams() if coulomb else ElectricJointParams(motor_coulomb_nm=0.0,
                                                                      link_coulomb_nm=0.0)
    gm = gravity_model({"plant": "electric-armar6", "gravity_model_error": 0.0})
    lg = simulate(ElectricArmar6(prm), LowLevelTorqueControl(lp, GravityCompensation(gm)),
                  VelocityTorque(0.0, 0.0), 2.0, x0=StartState(0.6, 0.0), seed=0)
    return float(np.std(lg["tau"][lg["t"] > 1.0]))


def test_friction_is_not_what_stabilises_the_robust_loop():
    """With the Coulomb terms removed the default LLTC limit-cycles (tens of N m) where the
    motor's stiction kept it quiet (stuck: the loop cannot move it); the robust design holds
    at the sensor noise both ways (0.05 N m strain-gauge noise through its filter)."""
    noise = 0.1
    assert _hold(PITorqueLoop(), coulomb=True) < noise
    assert _hold(PITorqueLoop(), coulomb=False) > 100 * noise
    assert _hold(ROBUST, coulomb=True) < noise
    assert _hold(ROBUST, coulomb=False) < noise


def test_the_elbow_robust_gains_are_their_derivation_and_meet_the_margins():
    pr = D.elbow_problem()
    assert D.check_design(pr, ROBUST.kp, ROBUST.ki, ROBUST.kdt) == []
    d = D.verify(pr, ROBUST.kp, ROBUST.ki, ROBUST.kdt)
    assert D.meets(d, 1e-3)
    # and with the viscous friction removed too (no friction at all)
    p = ElectricJointParams(motor_viscous_nms_per_rad=0.0, link_viscous_nms_per_rad=0.0)
    assert D.meets(D.verify(D.elbow_problem(p), ROBUST.kp, ROBUST.ki, ROBUST.kdt), 1e-3)
    # the gains the design would change: the defaults miss the margins on every condition
    assert not D.meets(D.verify(pr, *(PITorqueLoop().kp, PITorqueLoop().ki,
                                      PITorqueLoop().kdt)), 1e-3)


def _perturbed(params: ElectricJointParams, rel: float) -> ElectricJointParams:
    return replace(params, gear_stiffness_nm_per_rad=params.gear_stiffness_nm_per_rad * (1 + rel),
                   rotor_inertia_kgm2=params.rotor_inertia_kgm2 * (1 - rel))


def test_design_and_margins_do_not_move_with_the_last_bits():
    """ArmL6_Elb2 (the light forearm rotation: a pole and zero at z = 1 that cancel to the
    last bit; its old GM read inf on one CPU and -180 dB on another): the plant moved by
    1e-9 relative moves its margins by < 1e-5 and leaves the recorded design's check clean;
    the elbow's design from scratch on the perturbed plant lands within the check's
    tolerances of the recorded gains."""
    from jointlab.limbs import records
    from jointlab.limbs.robots import load_robot
    robot = load_robot("armar6-arm")
    i = robot.joints.index("ArmL6_Elb2")
    a = robot.actuators[i]
    rng = D.inertia_range(robot.description.text)[i]
    gains = records.committed_lltc()["ArmL6_Elb2"]
    pr0 = D.limb_problem(a.params, rng)  # type: ignore[union-attr]
    pr1 = D.limb_problem(_perturbed(a.params, 1e-9), rng)  # type: ignore[union-attr]
    d0, d1 = D.verify(pr0, *gains), D.verify(pr1, *gains)
    for f in ("gm_db", "pm_deg", "dm_s", "mm"):
        assert abs(getattr(d0, f) - getattr(d1, f)) < 1e-5 * max(1.0, abs(getattr(d0, f))), f
    assert D.check_design(pr1, *gains) == []
    # the elbow designed afresh on a plant 1e-9 away
    e = D.design(D.elbow_problem(_perturbed(ElectricJointParams(), 1e-9)))
    assert e.ki == pytest.approx(ROBUST.ki, rel=D.KI_RTOL)
    assert D.check_design(D.elbow_problem(), e.kp, e.ki, e.kdt) == []


def test_plant_linearisation_keeps_the_sensor_filter_and_the_hold():
    """One period of the plant with the current held: the strain gauge's filter is a state
    (its reading lags the spring torque by the filter's first order), and B drives the
    current only through the held set point."""
    p = ElectricArmar6()._p
    A, B = te.condition_matrices(p, te.FRICTION_REMOVED_FLOATING)
    a_s = ElectricArmar6()._p[18]  # P_AS: the filter's weight of the new sample
    assert A[5, 5] == pytest.approx(1.0 - a_s, rel=1e-6)
    assert B[4] > 0.0 and abs(B[5]) < abs(B[4])
    assert p[P_K] > 0


def test_ideal_sensing_has_no_delay_in_the_loop():
    assert te.sensing_delay(ElectricArmar6(replace(ElectricJointParams(),
                                                   sensing=SensingParams.ideal()))) == 0
    assert te.sensing_delay(ElectricArmar6()) == 1


def test_tune_judges_the_tbvc_gains_on_the_loop_with_the_delay():
    """``jointlab tune``'s margins for a TBVC experiment are this model's: the delay and
    modulus margins are metrics a --spec can bound, the default LLTC's loop is unstable with
    the realistic sensors' delay and stable without it, and torque_loop_* is the worst of
    the two break points."""
    from jointlab.tune.problem import make_problem
    real = make_problem("tbvc-torque", {}, set())
    ideal = make_problem("tbvc-torque", {"sensing": "ideal"}, set())
    g = {x.key: x.start for x in real.gains}
    m_real = real.margins_only([g])[0]
    m_ideal = ideal.margins_only([g])[0]
    assert set(te.KEYS) <= set(m_real)
    assert m_real["closed_loop_stable"] == 0.0 and m_ideal["closed_loop_stable"] == 1.0
    assert m_real["torque_loop_delay_margin_ms"] == 0.0 < m_ideal["torque_loop_delay_margin_ms"]
    for k in ("gain_margin_db", "phase_margin_deg", "delay_margin_ms", "modulus_margin"):
        assert m_ideal[f"torque_loop_{k}"] == min(m_ideal[f"plant_input_loop_{k}"],
                                                  m_ideal[f"sensor_loop_{k}"])


def test_the_mounted_design_check_does_not_move_with_the_last_bits():
    """The mounting's conditions are MuJoCo's linearisation, whose last bits another CPU may
    change: the committed shoulder-1 and elbow gains (both bound by mounted poses) pass
    ``check_design`` with every mounted condition's matrices moved by 1e-9 relative."""
    import numpy as np

    from jointlab.limbs import records

    problems = records.committed_problems()
    gains = records.committed_lltc()
    rng = np.random.default_rng(5)
    for name in ("ArmL2_Sho1", "ArmL5_Elb1"):
        pr = problems[name]
        assert len(pr.extra) > 2  # the design added mounted poses for this joint
        moved = tuple((A * (1 + 1e-9 * rng.standard_normal(A.shape)),
                       B * (1 + 1e-9 * rng.standard_normal(B.shape))) for A, B in pr.extra)
        assert D.check_design(replace(pr, extra=moved), *gains[name]) == [], name
