"""Per-joint LLTC gains of the shipped arm (jointlab.design.lltc) and the actuator map's
``lltc`` key."""

from __future__ import annotations

import math

import pytest

from jointlab.design.lltc import (
    DM_MIN_PERIODS,
    GM_MIN_DB,
    PM_MIN_DEG,
    elbow_scaled,
    inertia_range,
    loop_design_margins,
    worst_margins,
)
from jointlab.errors import JointlabError
from jointlab.limbs.actuators import ElectricActuator, actuator_map
from jointlab.limbs.control import electric_loop
from jointlab.limbs.robots import load_robot

GAINS = {"kp_a_per_nm": 0.5, "ki_a_per_nms": 10.0, "kdt_as_per_nm": 1e-3}


@pytest.fixture(scope="module")
def arm():
    robot = load_robot("armar6-arm")
    return robot, inertia_range(robot.description.text)


def test_every_arm_joint_meets_the_margins_with_its_record_gains(arm):
    robot, ranges = arm
    for name, a, rng in zip(robot.joints, robot.actuators, ranges, strict=True):
        assert isinstance(a, ElectricActuator) and a.lltc is not None, name
        lp = electric_loop(a, a.params.dt)
        assert (lp.kp, lp.ki, lp.kdt) == a.lltc
        d = loop_design_margins(a.params, rng, lp)  # friction removed, the delay in
        assert d.gm_db >= GM_MIN_DB and d.pm_deg >= PM_MIN_DEG, (name, d)
        assert d.dm_s >= DM_MIN_PERIODS * a.params.dt, (name, d)
        src = robot.record.actuators[name].lltc_source  # type: ignore[union-attr]
        assert src.startswith("designed by jointlab.design.lltc")
        assert f"{rng[0]:.4g} .. {rng[1]:.4g} kg m^2" in src, src


def test_the_elbow_scaled_gains_miss_the_margins(arm):
    """The design is needed: with the sensing delay the elbow's own default LLTC is unstable
    with friction removed (negative margins, docs/limbs.md), and the shoulders' scaled copies
    miss the phase margin."""
    robot, ranges = arm
    elbow = robot.joints.index("ArmL5_Elb1")
    a = robot.actuators[elbow]
    gm, pm, _ = worst_margins(a.params, ranges[elbow], elbow_scaled(a.params))  # type: ignore
    assert gm < 0.0 and pm < 0.0
    a0 = robot.actuators[0]
    assert worst_margins(a0.params, ranges[0], elbow_scaled(a0.params))[1] < PM_MIN_DEG  # type: ignore


def test_inertia_range_brackets_the_single_joint_pose(arm):
    robot, ranges = arm
    lo, hi = ranges[robot.joints.index("ArmL5_Elb1")]
    assert lo <= 0.2 + 1e-9 and hi >= 0.19  # 0.2 kg m^2 about the elbow (the single joint)
    assert all(0.0 < a <= b for a, b in ranges)


def test_lltc_in_an_actuator_map_and_its_errors():
    joints = ("j",)
    (a,) = actuator_map({"j": {"family": "electric", "lltc": {**GAINS, "source": "mine"}}},
                        joints, "map")
    assert isinstance(a, ElectricActuator) and a.lltc == (0.5, 10.0, 1e-3)
    lp = electric_loop(a, 1e-3)
    assert (lp.kp, lp.ki, lp.kdt) == (0.5, 10.0, 1e-3)
    (b,) = actuator_map({"j": {"family": "electric"}}, joints, "map")
    assert electric_loop(b, 1e-3).kp == elbow_scaled(b.params).kp  # type: ignore[union-attr]
    bad = [({"kp": 1}, "unknown lltc key 'kp'"),
           ({"kp_a_per_nm": 1.0}, "lltc needs ki_a_per_nms, kdt_as_per_nm"),
           ({**GAINS, "kp_a_per_nm": -1.0}, "kp_a_per_nm"),
           ({**GAINS, "ki_a_per_nms": float("nan")}, "finite number")]
    for raw, msg in bad:
        with pytest.raises(JointlabError, match=msg):
            actuator_map({"j": {"family": "electric", "lltc": raw}}, joints, "map")
    with pytest.raises(JointlabError, match="electric joints only"):
        actuator_map({"j": {"family": "ideal", "lltc": GAINS, "params": {
            "time_constant_s": 0.002, "torque_limit_nm": 5.0}}}, joints, "map")


def test_gear_damping_scales_with_the_gear_stiffness(arm):
    """Same gear design at every size: the loss time constant D / k is the elbow's."""
    robot, _ = arm
    tc = {a.params.gear_damping_nms_per_rad / a.params.gear_stiffness_nm_per_rad  # type: ignore
          for a in robot.actuators}
    assert max(tc) - min(tc) < 1e-12
    sizes = {a.params.gear_stiffness_nm_per_rad for a in robot.actuators}  # type: ignore
    assert len(sizes) == 3  # large, medium, small


@pytest.fixture(scope="module")
def mounted_problems():
    from jointlab.limbs import records
    return records.committed_problems()


def test_every_arm_joint_meets_the_margins_on_the_mounting_too(arm, mounted_problems):
    """The record's gains keep 6 dB / 45 deg / 2 periods on the rigid base and alone on the
    compliant mounting at its recorded conditions (the start pose with both payloads
    first); the clavicle's gains designed on the rigid base alone are unstable there: the
    mounting is a design condition, not a detail."""
    from jointlab.design import electric as te
    from jointlab.design.lltc import design, limb_problem, loop_of, meets, verify
    from jointlab.limbs import records

    robot, ranges = arm
    conds = records.committed_conditions()
    for name, a in zip(robot.joints, robot.actuators, strict=True):
        pr = mounted_problems[name]
        assert conds[name][:2] == records.start_conditions(), name
        assert len(pr.extra) == len(conds[name]), name
        assert all(A.shape == (8, 8) for A, _ in pr.extra), name
        d = verify(pr, *a.lltc)  # type: ignore[union-attr, misc]
        assert meets(d, a.params.dt), (name, d)  # type: ignore[union-attr]
    cla = robot.actuators[0]
    rigid = design(limb_problem(cla.params, ranges[0]))  # type: ignore[union-attr]
    lp = loop_of(cla.params, rigid.kp, rigid.ki, rigid.kdt)  # type: ignore[union-attr]
    A, B = mounted_problems[robot.joints[0]].extra[0]
    assert meets(rigid, cla.params.dt)  # type: ignore[union-attr]
    assert not te.stable(te.closed_loop(A, B, lp, 0.0, 1))
    assert rigid.ki > 3.0 * cla.lltc[1]  # type: ignore[union-attr, index]


def test_the_mounted_conditions_put_the_payload_where_the_inertia_range_does(arm):
    """The payload (a point mass at the last link's origin, ``urdf.add_point_mass``) gives
    MuJoCo's M the same diagonal as Pinocchio's inertia addition of ``inertia_range``, and it
    stays at the wrist when the other joints are welded (the forearm rotation's inertia does
    not change: the wrist lies on its axis)."""
    import mujoco
    import numpy as np
    import pinocchio as pin

    from jointlab.limbs import oscillation as osc
    from jointlab.limbs.chain import compile_mujoco
    from jointlab.limbs.records import ARM_START_RAD
    from jointlab.limbs.urdf import add_point_mass, lock_joints

    robot, _ = arm
    desc = robot.description
    q = np.array(ARM_START_RAD)
    heavy = add_point_mass(desc, 10.0)
    m = compile_mujoco(heavy)
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    model = pin.buildModelFromXML(desc.text)
    last = model.njoints - 1
    model.inertias[last] = model.inertias[last] + pin.Inertia(10.0, np.zeros(3), np.zeros((3, 3)))
    Mp = pin.crba(model, model.createData(), q)
    assert np.allclose(np.diag(M), np.diag(Mp), rtol=1e-6, atol=1e-6)
    # LimbPlant's own payload_kg: the same point mass, exact (the whole M, not a bound)
    from jointlab.limbs.chain import LimbPlant
    plant = LimbPlant(desc, robot.actuators, payload_kg=10.0)
    d2 = mujoco.MjData(plant.model)
    d2.qpos[:] = q
    mujoco.mj_forward(plant.model, d2)
    M2 = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(plant.model, d2, M2)
    Mp = np.triu(Mp) + np.triu(Mp, 1).T
    assert np.abs(M2 - Mp).max() < 1e-9
    i = robot.joints.index("ArmL6_Elb2")
    weld = {j: float(q[k]) for k, j in enumerate(robot.joints) if k != i}
    inertias = []
    for dsc in (desc, heavy):
        mm = compile_mujoco(osc.mounted(lock_joints(dsc, weld), osc.ARMAR6_MOUNT, q[i:i + 1]))
        dd = mujoco.MjData(mm)
        mujoco.mj_forward(mm, dd)
        MM = np.zeros((mm.nv, mm.nv))
        mujoco.mj_fullM(mm, dd, MM)
        inertias.append(MM[1, 1])
    assert inertias[1] == pytest.approx(inertias[0], rel=1e-6)
    with pytest.raises(JointlabError, match="payload_kg"):
        add_point_mass(desc, -1.0)
    twice = add_point_mass(heavy, 1.0)  # a second one gets a name of its own
    assert compile_mujoco(twice).body_mass.sum() == pytest.approx(m.body_mass.sum() + 1.0)


def test_a_design_condition_of_the_wrong_shape_is_refused(arm):
    import numpy as np

    from jointlab.design.lltc import limb_problem

    robot, ranges = arm
    p = robot.actuators[0].params  # type: ignore[union-attr]
    with pytest.raises(JointlabError, match="shapes"):
        limb_problem(p, ranges[0], ((np.eye(3), np.ones(3)),))
    with pytest.raises(JointlabError, match="not finite"):
        limb_problem(p, ranges[0], ((np.full((8, 8), np.nan), np.ones(8)),))


def test_the_mounted_arm_is_stable_alone_at_poses_the_design_never_saw(arm):
    """Each joint alone on the mounting, at random poses of another seed than the design's
    check poses, both payloads: every closed-loop pole inside |z| = 1 (the design added the
    worst of its own check poses until none was over the constraints)."""
    import numpy as np

    from jointlab.design import electric as te
    from jointlab.design.lltc import configurations, loop_of
    from jointlab.limbs import oscillation as osc
    from jointlab.limbs import records

    robot, _ = arm
    assert records.CHECK_SEED != 7
    b = osc.mount_damping(robot.description, osc.ARMAR6_MOUNT, np.array(records.ARM_START_RAD))
    for q in configurations(robot.description.text, 3, seed=7):
        for i, a in enumerate(robot.actuators):
            if i in (5, 6, 7):  # the forearm rotation and wrists hardly see the mounting
                continue
            lp = loop_of(a.params, *a.lltc)  # type: ignore[union-attr, misc]
            for m in (0.0, 10.0):
                A, B = osc.mounted_joint_matrices(robot.description, robot.actuators, i, q,
                                                  osc.ARMAR6_MOUNT, m, damping_nms_per_rad=b)
                assert te.stable(te.closed_loop(A, B, lp, 0.0, 1)), (robot.joints[i], q, m)


def test_a_point_mass_off_the_principal_axes_gives_the_exact_tensor():
    """``limbs.chain.with_point_mass`` on a body whose centre of mass is off its inertia
    axes: the new (principal moments, frame) is the parallel-axis sum, re-diagonalised."""
    import mujoco
    import numpy as np

    from jointlab.limbs.chain import with_point_mass

    q = np.array([math.cos(0.3), 0.2, -0.1, 0.3])
    q /= np.linalg.norm(q)
    c0, inertia = np.array([0.03, -0.05, 0.02]), np.array([0.01, 0.02, 0.015])
    mass, c, moments, quat = with_point_mass(2.0, c0, inertia, q, 3.0)

    def tensor(moments, quat):
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, quat)
        r = r.reshape(3, 3)
        return r @ np.diag(moments) @ r.T

    def shift(d):
        return d @ d * np.eye(3) - np.outer(d, d)

    exact = tensor(inertia, q) + 2.0 * shift(c0 - c) + 3.0 * shift(c)
    assert mass == 5.0 and np.allclose(c, c0 * 2.0 / 5.0)
    assert np.abs(tensor(moments, quat) - exact).max() < 1e-15
    assert not np.allclose(quat, q)  # the frame moved: the sum is not diagonal in the old one
