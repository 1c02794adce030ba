"""jointlab.dynamics.rbd (and rbd_terms) against MuJoCo (the plant's model) and Pinocchio (the
controller's)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from jointlab.dynamics import rbd, rbd_terms
from jointlab.errors import JointlabError
from jointlab.limbs.chain import compile_mujoco
from jointlab.limbs.model import ChainModel
from jointlab.limbs.models import MODELS
from jointlab.limbs.robots import load_robot
from jointlab.limbs.urdf import lock_joints

TOL = 1e-9  # relative to the quantity's scale (max |MuJoCo's value|)

#: a tree MuJoCo's URDF import never makes: two hinges in one body (with anchors off the
#: body origin), a branch, a welded massive body, a rotated inertia, armature and damping
TREE = """<mujoco><option gravity="0.3 -1 -9.81"/>
<worldbody><body name="base" pos="0.1 0 0.5" quat="0.9 0.1 0.3 0.2">
  <inertial pos="0.02 0.01 -0.1" mass="2" diaginertia="0.03 0.02 0.01"
            quat="0.8 0.2 0.1 0.5"/>
  <joint name="a" type="hinge" axis="0 1 0.3" pos="0 0 0.05" range="-2 2"
         armature="0.01"/>
  <joint name="b" type="hinge" axis="1 0 0" pos="0.03 -0.02 0" damping="3"/>
  <body name="left" pos="0 0.1 -0.3" quat="0.7 0 0.7 0">
    <inertial pos="0 0 -0.1" mass="1" diaginertia="0.01 0.012 0.002"/>
    <joint name="c" type="hinge" axis="0 0 1" range="-1 1.5" ref="0.2"/>
    <body name="tool" pos="0.05 0 -0.2" quat="0.9 0.3 0 0.1">
      <inertial pos="0.01 0 0.02" mass="0.4" diaginertia="0.001 0.002 0.003"/>
    </body>
  </body>
  <body name="right" pos="0 -0.1 -0.3">
    <inertial pos="0.05 0 -0.1" mass="0.7" diaginertia="0.004 0.005 0.006"/>
    <joint name="d" type="hinge" axis="0.2 1 0" damping="0.5" armature="0.002"/>
  </body>
</body></worldbody></mujoco>"""


def _models():
    """(label, MjModel, description or None) of every shipped model: nominal, the plant
    with mass_scale and payload (its dof damping set), a locked joint, armature and
    damping on every dof; and the MJCF tree."""
    out = []
    for name in MODELS:
        robot = load_robot(name)
        desc = robot.description
        out.append((f"{name}-nominal", compile_mujoco(desc), desc))
        out.append((f"{name}-plant", robot.plant(mass_scale=1.7, payload_kg=2.0).model, None))
        # a joint mid-chain welded: its child's mass merges into the moving link above
        locked = lock_joints(desc, {desc.joint_names[len(desc.joints) // 2]: 0.3})
        out.append((f"{name}-locked", compile_mujoco(locked), locked))
        m = compile_mujoco(desc)
        m.dof_armature[:] = np.linspace(0.01, 0.2, m.nv)
        m.dof_damping[:] = np.linspace(0.5, 5.0, m.nv)
        out.append((f"{name}-armature-damping", m, None))
    out.append(("mjcf-tree", mujoco.MjModel.from_xml_string(TREE), None))
    for flags in ('eulerdamp="disable"', 'gravity="disable" damper="disable"'):
        xml = TREE.replace('<option gravity="0.3 -1 -9.81"/>',
                           f'<option gravity="0.3 -1 -9.81"><flag {flags}/></option>')
        out.append((f"mjcf-tree-{flags.split('=')[0]}", mujoco.MjModel.from_xml_string(xml),
                    None))
    return out


MODELS_ALL = _models()
IDS = [lab for lab, _, _ in MODELS_ALL]


def _close(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    scale = float(np.abs(b).max()) if b.size else 0.0
    err = float(np.abs(a - b).max()) if b.size else 0.0
    assert err <= TOL * scale, f"{what}: max error {err:.3g}, scale {scale:.3g}"


def _state(m, rng):
    lo = np.where(m.jnt_limited, m.jnt_range[:, 0], -np.pi)
    hi = np.where(m.jnt_limited, m.jnt_range[:, 1], np.pi)
    lo, hi = np.maximum(lo, -3.0), np.minimum(hi, 3.0)
    return (rng.uniform(lo, hi), rng.uniform(-3.0, 3.0, m.nv), rng.uniform(-20.0, 20.0, m.nv))


@pytest.mark.parametrize("label,m,desc", MODELS_ALL, ids=IDS)
def test_dynamics_and_points_equal_mujoco(label, m, desc):
    ch, w = rbd.chain_from_mujoco(m), None
    w = rbd.make_work(ch)
    rng = np.random.default_rng(abs(hash(label)) % 2**32)
    n, d = m.nv, mujoco.MjData(m)
    for _ in range(5):
        q, qd, tau = _state(m, rng)
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q, qd, tau
        mujoco.mj_forward(m, d)
        M0, M = np.zeros((n, n)), np.zeros((n, n))
        mujoco.mj_fullM(m, d, M0)
        rbd_terms.mass_matrix(ch, q, w, M)
        _close(M, M0, f"{label} M")
        c = np.zeros(n)
        rbd_terms.bias(ch, q, qd, w, c)
        _close(c, d.qfrc_bias, f"{label} bias")
        d0 = mujoco.MjData(m)
        d0.qpos[:] = q
        mujoco.mj_forward(m, d0)
        g = np.zeros(n)
        rbd.gravity(ch, q, w, g)
        _close(g, d0.qfrc_bias, f"{label} gravity")
        xpos, xmat = np.zeros((m.nbody, 3)), np.zeros((m.nbody, 3, 3))
        xquat, xipos = np.zeros((m.nbody, 4)), np.zeros((n, 3))
        rbd_terms.kinematics(ch, q, w, xpos, xmat, xquat, xipos)
        _close(xpos, d.xpos, f"{label} xpos")
        _close(xmat.reshape(-1, 9), d.xmat, f"{label} xmat")
        _close(xquat, d.xquat, f"{label} xquat")
        jp, jr, quat, rot = np.zeros((3, n)), np.zeros((3, n)), np.zeros(4), np.zeros((3, 3))
        for b in range(m.nbody):
            off = rng.normal(0.0, 0.1, 3)
            x, v = np.zeros(3), np.zeros(3)
            rbd.point_state(ch, q, qd, b, off, w, x, v, jp, jr, quat, rot)
            x0 = d.xpos[b] + d.xmat[b].reshape(3, 3) @ off
            jp0, jr0 = np.zeros((3, n)), np.zeros((3, n))
            mujoco.mj_jac(m, d, jp0, jr0, x0, b)
            for got, ref, what in ((x, x0, "point"), (v, jp0 @ qd, "velocity"),
                                   (jp, jp0, "jacp"), (jr, jr0, "jacr"),
                                   (quat, d.xquat[b], "xquat"), (rot.ravel(), d.xmat[b], "xmat")):
                _close(got, ref, f"{label} body {b} {what}")
        # one Euler sub-step: the increments of q and qd
        q1, qd1 = q.copy(), qd.copy()
        assert not rbd.euler_step(ch, q1, qd1, tau, m.opt.timestep, w)
        mujoco.mj_step(m, d)
        assert d.nefc == 0  # nothing MuJoCo adds that the step lacks
        _close(q1 - q, d.qpos - q, f"{label} step q")
        _close(qd1 - qd, d.qvel - qd, f"{label} step qd")


@pytest.mark.parametrize("label,m,desc", MODELS_ALL, ids=IDS)
def test_the_at_frames_functions_equal_mujoco(label, m, desc):
    """``frames`` once, then g(q), the point, its velocity and Jacobians read from it (what
    the limb kernel does a period) equal MuJoCo's, with and without quaternions in frames."""
    ch = rbd.chain_from_mujoco(m)
    w = rbd.make_work(ch)
    rng = np.random.default_rng(11)
    n = m.nv
    for quat_in_frames in (False, True):
        q, qd, _ = _state(m, rng)
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = q, qd
        mujoco.mj_forward(m, d)
        d0 = mujoco.MjData(m)
        d0.qpos[:] = q
        mujoco.mj_forward(m, d0)
        rbd.frames(ch, q, w, quat_in_frames)
        g = np.zeros(n)
        rbd.gravity_at_frames(ch, w, g)
        _close(g, d0.qfrc_bias, f"{label} gravity at frames")
        if not quat_in_frames:
            rbd.link_quaternions(ch, q, w)
        jp, jr, quat, rot = np.zeros((3, n)), np.zeros((3, n)), np.zeros(4), np.zeros((3, 3))
        for b in range(m.nbody):
            off = rng.normal(0.0, 0.1, 3)
            x0 = d.xpos[b] + d.xmat[b].reshape(3, 3) @ off
            jp0, jr0 = np.zeros((3, n)), np.zeros((3, n))
            mujoco.mj_jac(m, d, jp0, jr0, x0, b)
            x, v = np.zeros(3), np.zeros(3)
            rbd.point_position_at_frames(ch, b, off, w, x, rot)
            _close(x, x0, f"{label} body {b} position at frames")
            _close(rot.ravel(), d.xmat[b], f"{label} body {b} xmat at frames")
            x, v = np.zeros(3), np.zeros(3)
            rbd.point_velocity_at_frames(ch, qd, b, off, w, x, v, jp, jr, rot)
            for got, ref, what in ((x, x0, "point"), (v, jp0 @ qd, "velocity"),
                                   (jp, jp0, "jacp"), (jr, jr0, "jacr")):
                _close(got, ref, f"{label} body {b} {what} (velocity at frames)")
            x, v = np.zeros(3), np.zeros(3)
            rbd.point_at_frames(ch, qd, b, off, w, x, v, jp, jr, quat, rot)
            for got, ref, what in ((x, x0, "point"), (v, jp0 @ qd, "velocity"),
                                   (jp, jp0, "jacp"), (jr, jr0, "jacr"),
                                   (quat, d.xquat[b], "xquat")):
                _close(got, ref, f"{label} body {b} {what} (at frames)")


@pytest.mark.parametrize("label,m,desc", [x for x in MODELS_ALL if x[2] is not None],
                         ids=[x[0] for x in MODELS_ALL if x[2] is not None])
def test_nominal_equals_pinocchio(label, m, desc):
    ch = rbd.chain_from_mujoco(m)
    w = rbd.make_work(ch)
    pin = ChainModel(desc)
    jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in desc.joint_names]
    assert jid == list(range(m.nv))  # the description's joint order is MuJoCo's dof order
    rng = np.random.default_rng(7)
    n = m.nv
    for _ in range(5):
        q, qd, _ = _state(m, rng)
        M, c, g = np.zeros((n, n)), np.zeros(n), np.zeros(n)
        rbd_terms.mass_matrix(ch, q, w, M)
        rbd_terms.bias(ch, q, qd, w, c)
        rbd.gravity(ch, q, w, g)
        _close(M, pin.mass_matrix(q), f"{label} M")
        _close(c, pin.inverse_dynamics(q, qd, np.zeros(n)), f"{label} bias")
        _close(g, pin.gravity(q), f"{label} gravity")
        jp, jr, quat, rot = np.zeros((3, n)), np.zeros((3, n)), np.zeros(4), np.zeros((3, 3))
        for b in range(1, m.nbody):
            link, off = m.body(b).name, rng.normal(0.0, 0.1, 3)
            x, v = np.zeros(3), np.zeros(3)
            rbd.point_state(ch, q, qd, b, off, w, x, v, jp, jr, quat, rot)
            _close(x, pin.point(link, off, q), f"{label} {link} point")
            _close(jp, pin.jacobian(link, off, q), f"{label} {link} jacobian")


def _hold_run(m, steps, seed=3):
    """rbd and mj_step side by side from mid-range at rest under constant torques (the
    gravity torques there plus up to +-0.5 N m); the largest |q| difference [rad]."""
    ch = rbd.chain_from_mujoco(m)
    w = rbd.make_work(ch)
    rng = np.random.default_rng(seed)
    d = mujoco.MjData(m)
    q = np.where(m.jnt_limited, m.jnt_range.mean(axis=1), 0.0)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    tau = d.qfrc_bias.copy() + rng.uniform(-0.5, 0.5, m.nv)
    d.qfrc_applied[:] = tau
    q, qd, worst = q.copy(), np.zeros(m.nv), 0.0
    for _ in range(steps):
        assert not rbd.euler_step(ch, q, qd, tau, m.opt.timestep, w)
        mujoco.mj_step(m, d)
        assert d.nefc == 0
        worst = max(worst, float(np.abs(q - d.qpos).max()))
    return worst


@pytest.mark.parametrize("name", list(MODELS))
def test_many_steps_stay_with_mujoco(name):
    m = load_robot(name).plant(mass_scale=1.7, payload_kg=2.0).model
    drift = _hold_run(m, 1000)
    print(f"{name}: 1000 sub-steps, max |q_rbd - q_mujoco| = {drift:.3g} rad")
    assert drift < 1e-9


@pytest.mark.parametrize("name", list(MODELS))
def test_limit_flag_is_mujocos_limit_constraint(name):
    m = load_robot(name).plant().model
    ch = rbd.chain_from_mujoco(m)
    w = rbd.make_work(ch)
    d = mujoco.MjData(m)
    base = np.where(m.jnt_limited, m.jnt_range.mean(axis=1), 0.0)
    for j in range(m.nv):
        for k, delta in ((0, -1e-9), (0, 0.0), (1, 0.0), (1, 1e-9), (0, 0.05)):
            q = base.copy()
            q[j] = m.jnt_range[j, k] + delta
            d.qpos[:], d.qvel[:] = q, 0.0
            mujoco.mj_forward(m, d)
            flag = rbd.euler_step(ch, q.copy(), np.zeros(m.nv), np.zeros(m.nv), 1e-4, w)
            assert flag == (d.nefc > 0), (name, j, k, delta)
    assert m.jnt_limited.all()


@pytest.mark.parametrize("kind,attr", [("ball", ""), ("slide", 'axis="1 0 0"'),
                                       ("free", "")])
def test_non_hinge_joint_is_refused_by_name(kind, attr):
    xml = (f'<mujoco><worldbody><body><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>'
           f'<joint name="j_{kind}" type="{kind}" {attr}/></body></worldbody></mujoco>')
    with pytest.raises(JointlabError, match=f"j_{kind}.*hinge"):
        rbd.chain_from_mujoco(mujoco.MjModel.from_xml_string(xml))


@pytest.mark.parametrize("edit,what", [
    ('<option integrator="RK4"/>', "integrator"),
    ('<default><joint frictionloss="0.1"/></default>', "friction loss"),
    ('<default><joint stiffness="2"/></default>', "joint stiffness")])
def test_unmodelled_features_are_refused(edit, what):
    with pytest.raises(JointlabError, match=what):
        rbd.chain_from_mujoco(mujoco.MjModel.from_xml_string(
            TREE.replace("<mujoco>", "<mujoco>" + edit)))


def test_collision_geoms_are_refused():
    xml = TREE.replace('<joint name="d"', '<geom size="0.05"/><joint name="d"')
    with pytest.raises(JointlabError, match="contacts"):
        rbd.chain_from_mujoco(mujoco.MjModel.from_xml_string(xml))


def test_same_kinematics_is_mass_blind():
    """A robot and its model with other masses share frames (the compiled limb loop then
    computes them once a period); a locked joint changes them."""
    from jointlab.limbs.urdf import lock_joints

    r = load_robot("armar6-arm")
    a = rbd.chain_from_mujoco(r.plant().model)
    b = rbd.chain_from_mujoco(r.plant(mass_scale=1.7, payload_kg=2.0).model)
    assert rbd.same_kinematics(a, b)
    assert not np.array_equal(a.mass, b.mass)
    locked = lock_joints(r.description, {r.joints[2]: 0.3})
    c = rbd.chain_from_mujoco(compile_mujoco(locked))
    assert not rbd.same_kinematics(a, c)


def test_fma_rounds_once():
    """``jit.hints.fma`` is a fused multiply-add (one rounding), not a product then a sum:
    (1 + 2^-30)(1 - 2^-30) - 1 = -2^-60 exactly, which a rounded product loses."""
    import numba

    from jointlab.jit.hints import fma

    f = numba.njit(lambda a, b, c: fma(a, b, c))
    a, b = 1.0 + 2.0 ** -30, 1.0 - 2.0 ** -30
    assert a * b - 1.0 == 0.0  # the unfused answer
    assert f(a, b, -1.0) == -(2.0 ** -60)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3, 200))
    got = np.array([f(*col) for col in x.T])
    assert np.allclose(got, x[0] * x[1] + x[2], rtol=1e-15, atol=1e-15)
