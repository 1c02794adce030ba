"""Chain oscillation and active damping (issue 21 item 7): arm-active-damping's cases differ
only by the velocity term, the band amplitude metric, a compliant mounting, and the planar
two-link counterexample to "a chain cannot oscillate when each joint alone does not"."""

from __future__ import annotations

import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from jointlab.control.lltc import PITorqueLoop
from jointlab.control.tbvc import ActiveDamping
from jointlab.errors import JointlabError
from jointlab.experiments import build_cases
from jointlab.limbs import oscillation as osc
from jointlab.limbs.actuators import ElectricActuator
from jointlab.limbs.chain import LimbPlant, compile_mujoco
from jointlab.limbs.urdf import lock_joints
from jointlab.plants.electric import ElectricJointParams

DT = 1e-3
#: the medium actuator (the single elbow's: J_m 0.333 kg m^2, gear 1e4 N m/rad)
MEDIUM = ElectricActuator(ElectricJointParams())


#: the elbow's PI as tuned when the counterexample was found, kp [A/(N m)], ki [A/(N m s)]
#: (numbers, not the library's defaults: those may be redesigned)
KP, KI = 0.8, 16.0


def _pi(scale: float) -> PITorqueLoop:
    """That PI (no rate damping) times ``scale``."""
    return PITorqueLoop(kp=KP * scale, ki=KI * scale, kdt=0.0, i_max=6.0, dt=DT,
                        k_ff=1.0 / (160 * 0.07))


# -- arm-active-damping: the velocity term is the only change ---------------------------------
@pytest.fixture(scope="module")
def damping_cases():
    built = build_cases("arm-active-damping", {"linear": 0, "k_d": 3.0})
    return {c.label: c for c in built.cases}


def _parts(ctrl):
    """Per joint: (the LLTC's loop, its adaptive k_d, the torque law's ActiveDamping k_d)."""
    out = []
    for c in ctrl.joints:
        kd_law = [law.k_d for law in c.torque.laws if isinstance(law, ActiveDamping)]
        assert len(kd_law) == 1
        out.append((c.loop, c.k_d, kd_law[0]))
    return out


def test_damped_chain_differs_from_the_chain_only_by_k_d(damping_cases):
    chain, damped = (_parts(damping_cases[k].controller) for k in ("chain", "chain_damped"))
    assert len(chain) == len(damped) == 8
    for (lp0, a0, kd0), (lp1, a1, kd1) in zip(chain, damped, strict=True):
        assert lp0 == lp1  # kp, ki, kdt, kd_ref, k_ff, limits: every gain the same
        assert a0 == a1 == 0.0  # no k_d-adaptive gain scale in either
        assert (kd0, kd1) == (0.0, 3.0)
    # the same plant (the mounted arm) in both
    p0, p1 = damping_cases["chain"].plant, damping_cases["chain_damped"].plant
    assert p0.description.text == p1.description.text
    assert p0.description.springs == p1.description.springs != ()


def test_the_arm_stands_on_its_mounting_and_the_controller_does_not_know(damping_cases):
    case = damping_cases["chain"]
    m = case.plant.model
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, osc.MOUNT_JOINT)
    assert m.nv == case.plant.n + 1
    assert m.jnt_stiffness[j] == osc.ARMAR6_MOUNT.stiffness_nm_per_rad
    assert m.dof_damping[m.jnt_dofadr[j]] > 0.0
    # the controller's model is the rigid arm: 8 coordinates
    assert case.controller.terms[0].model.model.nv == 8


# -- the band amplitude ------------------------------------------------------------------------
def test_a_payload_stays_at_the_wrist_in_the_locked_plants():
    """With payload_kg the locked plants (the others welded) carry the payload where the
    chain does, at the last link's origin: each locked joint's inertia is the chain's M_ii
    at q0 (rigid base). ``LimbPlant``'s own payload_kg would sit on the locked joint's link."""
    built = build_cases("arm-active-damping", {"linear": 0, "payload_kg": 5.0,
                                               "mount_stiffness_nm_per_rad": 0.0,
                                               "mass_scale": 1.25})
    cases = {c.label: c for c in built.cases}
    chain = cases["chain"].plant
    q0 = np.array(built.params["start_rad"] or (0.0, 0.4, 0.3, 0.0, 1.0, 0.0, 0.0, 0.0))

    def inertia(plant, q) -> np.ndarray:
        m, d = plant.model, mujoco.MjData(plant.model)
        d.qpos[plant._qa] = q
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        return M

    M = inertia(chain, q0)
    from jointlab.limbs.robots import load_robot
    arm_kg = compile_mujoco(load_robot("armar6-arm").description).body_mass.sum()
    # the arm's links scaled, the payload itself not
    assert chain.model.body_mass.sum() == pytest.approx(arm_kg * 1.25 + 5.0, rel=1e-9)
    for i, name in enumerate(chain.joints):
        locked = cases[f"locked_{name}"].plant
        assert inertia(locked, q0[i:i + 1])[0, 0] == pytest.approx(M[i, i], rel=1e-9), name


def test_band_rms_reads_a_sinusoid_in_its_band_and_ignores_drift_and_other_bands():
    t = np.arange(1100) * DT
    a = 0.37
    ring = a * np.sin(2 * math.pi * 7.3 * t + 0.4)
    drift = 0.5 - 0.8 * t + 0.6 * t ** 2
    hf = 0.2 * np.sin(2 * math.pi * 310.0 * t)
    x = ring + drift + hf
    got = osc.band_rms(x, DT, (3.0, 100.0), detrend=3)
    assert got == pytest.approx(a / math.sqrt(2), rel=0.03)
    assert osc.peak_hz(x, DT, (3.0, 100.0), detrend=3) == pytest.approx(7.3, abs=1.0)
    # out of the band: the 310 Hz line reads there, not in 3-100 Hz
    assert osc.band_rms(drift + hf, DT, (3.0, 100.0), detrend=3) < 0.01 * a
    assert osc.band_rms(x, DT, (200.0, 400.0), detrend=3) == pytest.approx(
        0.2 / math.sqrt(2), rel=0.03)
    # twice the amplitude, twice the reading
    assert osc.band_rms(2 * ring, DT, (3.0, 100.0)) == pytest.approx(2 * got, rel=0.03)


def test_band_rms_refuses_bad_input():
    x = np.zeros(100)
    with pytest.raises(JointlabError, match="band_hz"):
        osc.band_rms(x, DT, (50.0, 10.0))
    with pytest.raises(JointlabError, match="samples"):
        osc.band_rms(np.zeros(3), DT, (1.0, 10.0))
    with pytest.raises(JointlabError, match="non-finite"):
        osc.band_rms(np.full(100, np.nan), DT, (1.0, 10.0))


# -- the two-link counterexample ---------------------------------------------------------------
#: a planar (horizontal) two-link arm, straight, the medium actuator on both joints. Found on
#: the corrected limb physics (the current loop at its 500 Hz at any sub-step, the sub-step
#: rule's 15 sub-steps for this arm): j2 carries the elbow's PI itself, j1 0.35 of it (0.97 of
#: the gain that brings j1 alone to |z| = 0.999 at 16 x the rule's sub-steps)
TWO_LINK = {"l1_m": 0.2, "m1_kg": 1.2, "l2_m": 0.35, "m2_kg": 0.5}
SCALES = (0.35, 1.0)
Q0 = np.array([0.0, 0.0])


def _rule_n_sub(desc) -> int:
    """The limb plant's own sub-step rule for the chain (each case below, welded or not, is
    integrated at this step and at 4 x and 16 x it)."""
    return LimbPlant(desc, (MEDIUM, MEDIUM)).n_sub


def test_each_joint_alone_is_stable_and_the_chain_is_not():
    desc = osc.two_link(**TWO_LINK)
    loops = tuple(_pi(s) for s in SCALES)
    n0 = _rule_n_sub(desc)
    chains, alones = [], []
    for n in (n0, 4 * n0):
        alone = osc.joint_poles(desc, (MEDIUM, MEDIUM), loops, Q0, n_sub=n)
        chain = osc.chain_poles(desc, (MEDIUM, MEDIUM), loops, Q0, n_sub=n)
        for p in alone:
            assert p.stable and p.osc_abs < 0.9995
        assert chain.osc_abs > 1.005 and not chain.stable
        # the loops' band (each joint alone: 75 Hz and 135 Hz)
        assert 30.0 < chain.osc_hz < 100.0
        chains.append(chain.osc_abs)
        alones.append(max(p.osc_abs for p in alone))
        # the velocity term does not damp this mode
        assert osc.chain_poles(desc, (MEDIUM, MEDIUM), loops, Q0, 3.0, n_sub=n).osc_abs \
            > chain.osc_abs
    # converged: the verdict is the same at the rule's step and 4 x finer (above); the
    # rule's step under-reads the chain's growth (first order in h) by less than half the
    # pole's distance to 1, and 16 x finer moves it by less than a tenth of that
    fine = osc.chain_poles(desc, (MEDIUM, MEDIUM), loops, Q0, n_sub=16 * n0).osc_abs
    assert abs(chains[0] - chains[1]) < 0.5 * (chains[0] - 1.0)
    assert abs(chains[1] - fine) < 0.1 * (chains[1] - 1.0)
    fine_alone = osc.joint_poles(desc, (MEDIUM, MEDIUM), loops, Q0, n_sub=16 * n0)
    assert all(p.stable and p.osc_abs < 0.9995 for p in fine_alone)
    # each joint alone converges at first order too (each 4 x finer step moves it ~4 x less)
    assert abs(max(p.osc_abs for p in fine_alone) - alones[1]) < 0.35 * abs(alones[1] - alones[0])
    # what a joint sees lies between 1 / (M^-1)_ii and M_ii: the argument that a chain
    # cannot oscillate looks at the rigid links only; the neighbour's motor behind its gear
    # spring is the frequency-dependent load that makes the difference
    plant = LimbPlant(desc, (MEDIUM, MEDIUM))
    M = plant._mass_matrix_at_zero(plant.model)
    assert abs(M[0, 1]) > 0.3 * math.sqrt(M[0, 0] * M[1, 1])


def test_each_joint_alone_is_integrated_at_the_chains_step_by_default():
    """A welded joint's own sub-step rule takes fewer (j1 alone: 4, the chain 15), and the
    delayed loop's poles converge at first order: joint_poles uses the chain's step."""
    desc = osc.two_link(**TWO_LINK)
    loops = tuple(_pi(s) for s in SCALES)
    n0 = _rule_n_sub(desc)
    assert LimbPlant(lock_joints(desc, {"j2": 0.0}), (MEDIUM,)).n_sub < n0
    default = osc.joint_poles(desc, (MEDIUM, MEDIUM), loops, Q0)
    at_rule = osc.joint_poles(desc, (MEDIUM, MEDIUM), loops, Q0, n_sub=n0)
    assert default == at_rule
    own = osc.chain_poles(lock_joints(desc, {"j2": 0.0}), (MEDIUM,), loops[:1], Q0[:1])
    assert own.osc_abs < default[0].osc_abs - 1e-3  # the coarser step over-damps it


def test_the_counterexample_grows_in_simulation_and_the_locked_joint_does_not():
    from jointlab.limbs.loop import JointReferences, joint_array, simulate_limb
    from jointlab.signals import StartState
    from jointlab.trajectories import TorqueProfile

    desc = osc.two_link(**TWO_LINK)
    acts = osc.quiet((MEDIUM, MEDIUM))  # no sensor noise, no Coulomb terms
    n0 = _rule_n_sub(desc)

    def run(d, a, loops, q0):
        from jointlab.experiments.limbs_arm import damping_stack
        from jointlab.limbs import control as lc

        plant = LimbPlant(d, a, n_sub=n0)  # the chain's rule, welded or not
        ctrl = damping_stack(d, a, 1.0, 0.0, "designed")
        ctrl = lc.LimbController(tuple(replace(c, loop=lp) for c, lp in
                                       zip(ctrl.joints, loops, strict=True)), ctrl.terms)
        pulse = TorqueProfile((0.0, 0.05, 0.06), (0.0, 0.5, 0.0))
        lg = simulate_limb(plant, ctrl, JointReferences(tuple(pulse for _ in a)), 1.2,
                           x0=StartState(q0, np.zeros_like(q0), None), seed=0)
        e = joint_array(lg, d.joint_names, "tau_nm") - joint_array(lg, d.joint_names,
                                                                 "tau_des_nm")
        t = lg["t"]
        return [osc.band_rms(x[(t >= 0.2) & (t < 0.5)], DT, (20.0, 200.0)) for x in e], \
            [osc.band_rms(x[t >= 0.9], DT, (20.0, 200.0)) for x in e]

    loops = tuple(_pi(s) for s in SCALES)
    early, late = run(desc, acts, loops, Q0)
    assert max(late) > 3.0 * max(early)  # the chain's mode grows
    welded = lock_joints(desc, {"j2": 0.0})
    early1, late1 = run(welded, acts[:1], loops[:1], Q0[:1])
    assert late1[0] < early1[0]  # joint 1 alone rings down


# -- a compliant mounting ----------------------------------------------------------------------
def test_mounting_is_a_passive_spring_damper_with_the_stated_damping_ratio():
    desc = osc.two_link(**TWO_LINK)
    mount = osc.Mount(2000.0, 0.5, 0.02, (0.0, 0.0, 1.0), "test")
    md = osc.mounted(desc, mount, Q0)
    assert md.joint_names == desc.joint_names and md.springs == (("mount", 2000.0),)
    m = compile_mujoco(md)
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "mount")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    dof = m.jnt_dofadr[j]
    assert m.jnt_stiffness[j] == 2000.0
    assert m.dof_damping[dof] == pytest.approx(2 * 0.02 * math.sqrt(2000.0 * M[dof, dof]))
    # the mounting's axis is j1's (both vertical through the base): the arm's inertia
    # about it adds to the mounting's own 0.5 kg m^2
    j1 = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "j1")]
    assert M[dof, dof] == pytest.approx(0.5 + M[j1, j1], rel=1e-9)
    # the plant drives the arm's joints and leaves the mounting passive; the rigid model
    # is required for the controller in the linear model
    plant = LimbPlant(md, (MEDIUM, MEDIUM))
    assert plant.n == 2 and plant.model.nv == 3
    with pytest.raises(JointlabError, match="model_description"):
        osc.closed_loop_matrix(md, (MEDIUM, MEDIUM), tuple(_pi(s) for s in SCALES), Q0)
    with pytest.raises(JointlabError, match="mount_stiffness"):
        osc.Mount(0.0, 0.5, 0.02)


def test_the_experiment_sees_the_counterexample_oscillate_and_k_d_not_damp_it():
    """arm-active-damping on the two-link counterexample (tests/data: its gains in the map,
    no sensor noise, no Coulomb terms, a rigid base): the band metric finds the chain's mode
    growing where each joint alone rings down, and the velocity term makes it worse."""
    from pathlib import Path

    from jointlab.experiments import run_experiment

    data = Path(__file__).parent / "data"
    res = run_experiment("arm-active-damping", {
        "robot": str(data / "chain_oscillation.urdf"),
        "actuators": str(data / "chain_oscillation_actuators.json"),
        "mount_stiffness_nm_per_rad": 0.0, "start_rad": "0,0", "duration_s": 0.9,
        "linear": 0, "sensing": "ideal"}, plots=False)  # the counterexample's delay-free loops
    m = res.metrics
    assert m["chain_to_locked_oscillation_ratio"] > 3.0
    assert m["oscillation_reduction_ratio"] < 1.0


def test_a_band_upside_down_is_one_line_error(capsys):
    from jointlab.cli import main

    assert main(["run", "arm-active-damping", "--set", "band_lo_hz=50", "--set",
                 "band_hi_hz=10"]) == 2
    err = capsys.readouterr().err
    assert "band_lo_hz=50" in err and "Traceback" not in err
