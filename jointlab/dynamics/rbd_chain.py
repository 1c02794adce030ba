"""The chain of ``jointlab.dynamics.rbd``: a compiled MjModel read into arrays.

``chain_from_mujoco(m)`` gives the ``Chain`` (a NamedTuple of arrays, which numba reads as a
tuple) that rbd's compiled functions take, and ``make_work`` their work arrays (``Work``);
``same_kinematics`` says whether two chains share their frames. Units: m, kg, kg m^2, rad,
N m s/rad, m/s^2.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from jointlab.errors import JointlabError


class Chain(NamedTuple):
    """A tree of n hinge links (MuJoCo's joint order; a parent precedes its children) and
    the frame table of MuJoCo's bodies. Link frames are MuJoCo's body frames (for a body
    with several joints: one link per joint, the earlier ones massless)."""

    parent: np.ndarray    # (n,) parent link, -1: the world
    pa: np.ndarray        # (n, 3) joint anchor in the parent link frame [m]
    axp: np.ndarray       # (n, 3) joint axis in the parent link frame (unit)
    k0: np.ndarray        # (n, 3, 3) rotation to the parent frame = c k0 + s k1 + k2 ...
    k1: np.ndarray        # ... at the angle q - qpos0 [rad] (Rodrigues, pre-multiplied)
    k2: np.ndarray
    qrot: np.ndarray      # (n, 4) fixed rotation to the parent link before the joint
    axis: np.ndarray      # (n, 3) joint axis in the link frame (unit)
    anchor: np.ndarray    # (n, 3) joint anchor in the link frame [m] (jnt_pos)
    qpos0: np.ndarray     # (n,) joint reference [rad]
    mass: np.ndarray      # (n,) link mass with its welded bodies [kg]
    com: np.ndarray       # (n, 3) its centre of mass in the link frame [m]
    inertia: np.ndarray   # (n, 3, 3) its inertia about the com, link axes [kg m^2]
    armature: np.ndarray  # (n,) [kg m^2]
    damping: np.ndarray   # (n,) dof damping [N m s/rad]
    implicit: np.ndarray  # (n,) the damping Euler integrates implicitly (eulerdamp) [N m s/rad]
    limited: np.ndarray   # (n,) 1 where MuJoCo's limit constraint acts
    lo: np.ndarray        # (n,) joint range [rad]
    hi: np.ndarray
    gravity: np.ndarray   # (3,) [m/s^2]
    body_link: np.ndarray  # (nbody,) the link each MuJoCo body is welded to, -1: the world
    body_pos: np.ndarray   # (nbody, 3) its origin in that link's frame (world frame if -1) [m]
    body_rot: np.ndarray   # (nbody, 3, 3) its rotation relative to that frame
    body_quat: np.ndarray  # (nbody, 4) the same as a quaternion (w, x, y, z)


class Work(NamedTuple):
    """Work arrays of one chain (``make_work``): link frames, spatial quantities, M."""

    R: np.ndarray    # (n, 3, 3) link rotations (world)
    p: np.ndarray    # (n, 3) link origins [m]
    q4: np.ndarray   # (n, 4) link quaternions
    z: np.ndarray    # (n, 6) joint motion axes about the world origin (axis, anchor x axis)
    bI: np.ndarray   # (n, 10) body inertia about the origin: m, m c (3), I_O (xx yy zz xy xz yz)
    cI: np.ndarray   # (n, 10) composite inertia, same layout
    v: np.ndarray    # (n, 6) spatial velocities
    a: np.ndarray    # (n, 6) spatial accelerations (gravity as the base's)
    f: np.ndarray    # (n, 6) spatial forces (moment about the origin, force)
    M: np.ndarray    # (n, n)
    f1: np.ndarray   # (n,) right-hand side, then qdd
    IA: np.ndarray   # (n, 21) articulated inertias (``_step``: [[A, B], [B^T, C]], A and C
    #                  as xx yy zz xy xz yz, B row-major)
    U: np.ndarray    # (n, 7) IA S of each joint, then 1 / D
    sc: np.ndarray   # (2, n) sin, cos of each joint's angle q - qpos0


def _quat_mat(q: np.ndarray) -> np.ndarray:
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, np.asarray(q, float))
    return r.reshape(3, 3)


def chain_from_mujoco(m: mujoco.MjModel) -> Chain:
    """The ``Chain`` of a compiled MjModel (its current masses, options and damping); a
    JointlabError names what the compiled dynamics do not model."""
    bad = [m.joint(j).name or f"#{j}" for j in range(m.njnt)
           if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE]
    if bad:
        raise JointlabError(f"joint {bad[0]!r} is not a hinge; the compiled rigid-body "
                            "dynamics (jointlab.dynamics.rbd) take hinge joints only")
    n = m.njnt
    if m.nq != n or m.nv != n or any(m.jnt_dofadr[j] != j or m.jnt_qposadr[j] != j
                                     for j in range(n)):
        raise JointlabError(f"nq={m.nq}, nv={m.nv} for {n} hinge joints: expected dof i = "
                            "joint i")
    if m.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
        raise JointlabError(f"integrator={m.opt.integrator}: the compiled step reproduces "
                            "MuJoCo's Euler integrator only")
    off = [name for name, v in (
        ("joint stiffness", np.any(m.jnt_stiffness)), ("friction loss", np.any(
            m.dof_frictionloss)), ("equality constraints", m.neq), ("tendons", m.ntendon),
        ("actuators", m.nu), ("gravity compensation", np.any(m.body_gravcomp)),
        ("fluid forces", m.opt.density or m.opt.viscosity or np.any(m.opt.wind)),
        ("contacts", not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT and
         np.any(m.geom_contype | m.geom_conaffinity))) if v]
    if off:
        raise JointlabError(f"the model has {', '.join(off)}; the compiled rigid-body "
                            "dynamics model none")
    dis = int(m.opt.disableflags)
    link = np.full(m.nbody, -1, np.int64)
    bpos, brot = np.zeros((m.nbody, 3)), np.tile(np.eye(3), (m.nbody, 1, 1))
    bquat = np.tile([1.0, 0, 0, 0], (m.nbody, 1))
    parent: list = []
    pos: list = []
    rot: list = []
    quat: list = []
    for b in range(1, m.nbody):
        pb = m.body_parentid[b]  # the body's pose in its parent's link frame
        q_rel = np.zeros(4)
        mujoco.mju_mulQuat(q_rel, bquat[pb], m.body_quat[b])
        p_rel, r_rel, lk = bpos[pb] + brot[pb] @ m.body_pos[b], _quat_mat(q_rel), link[pb]
        for k in range(m.body_jntnum[b]):
            j = m.body_jntadr[b] + k
            for lst, val in ((parent, lk), (pos, p_rel), (rot, r_rel), (quat, q_rel)):
                lst.append(val)
            p_rel, r_rel, q_rel, lk = np.zeros(3), np.eye(3), np.array([1.0, 0, 0, 0]), j
        link[b], bpos[b], brot[b], bquat[b] = lk, p_rel, r_rel, q_rel
    mass, com, inertia = link_masses(m, link, bpos, brot)
    axis, anchor = m.jnt_axis / np.linalg.norm(m.jnt_axis, axis=1)[:, None], m.jnt_pos.copy()
    rot_a = np.array(rot).reshape(n, 3, 3)
    k0, k1, k2 = np.zeros((n, 3, 3)), np.zeros((n, 3, 3)), np.zeros((n, 3, 3))
    for i in range(n):
        a = axis[i]
        ax = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        k0[i], k1[i], k2[i] = rot_a[i] @ (np.eye(3) - np.outer(a, a)), rot_a[i] @ ax, \
            rot_a[i] @ np.outer(a, a)
    damping = np.zeros(n) if dis & mujoco.mjtDisableBit.mjDSBL_DAMPER else m.dof_damping.copy()
    limited = (m.jnt_limited.astype(np.int64) if not dis & mujoco.mjtDisableBit.mjDSBL_LIMIT
               else np.zeros(n, np.int64))
    grav = np.zeros(3) if dis & mujoco.mjtDisableBit.mjDSBL_GRAVITY else m.opt.gravity.copy()
    c = np.ascontiguousarray
    return Chain(c(parent, np.int64).reshape(n), c(np.array(pos).reshape(n, 3) + np.einsum(
        "nij,nj->ni", rot_a, anchor)), c(np.einsum("nij,nj->ni", rot_a, axis)), k0, k1, k2,
        c(np.array(quat).reshape(n, 4)), c(axis), c(anchor), m.qpos0.copy(), mass, com,
        inertia, m.dof_armature.copy(), damping,
        np.zeros(n) if dis & mujoco.mjtDisableBit.mjDSBL_EULERDAMP else damping.copy(),
        limited, m.jnt_range[:, 0].copy(), m.jnt_range[:, 1].copy(), grav, link, bpos,
        c(brot), c(bquat))


def link_masses(m: mujoco.MjModel, link: np.ndarray, bpos: np.ndarray, brot: np.ndarray,
                rb: list | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each link's mass [kg], centre of mass [m] and inertia about it [kg m^2] (link axes)
    with the bodies welded to it (parallel axes), from m's current masses; link, bpos, brot:
    the chain's frame table (``Chain.body_link``, ``body_pos``, ``body_rot``); rb: each
    body's inertia axes in its link (``inertia_axes``), if already at hand."""
    n = m.njnt
    rb = inertia_axes(m, brot) if rb is None else rb
    mass, com, inertia = np.zeros(n), np.zeros((n, 3)), np.zeros((n, 3, 3))
    for i in range(n):
        bodies = [b for b in range(1, m.nbody) if link[b] == i and m.body_mass[b] > 0.0]
        mb = m.body_mass[bodies]
        cb = np.array([bpos[b] + brot[b] @ m.body_ipos[b] for b in bodies]).reshape(-1, 3)
        mass[i] = mb.sum()
        com[i] = mb @ cb / mass[i] if bodies else 0.0
        for b, mk, ck in zip(bodies, mb, cb, strict=True):
            d = ck - com[i]
            inertia[i] += rb[b] @ np.diag(m.body_inertia[b]) @ rb[b].T + mk * (
                d @ d * np.eye(3) - np.outer(d, d))
    return mass, com, inertia


def inertia_axes(m: mujoco.MjModel, brot: np.ndarray) -> list:
    """Each MuJoCo body's principal inertia axes in its link's frame (rotation matrices)."""
    return [brot[b] @ _quat_mat(m.body_iquat[b]) for b in range(m.nbody)]


#: the fields of a Chain that fix its frames (kinematics), not its masses or damping
KINEMATIC_FIELDS = ("parent", "pa", "axp", "k0", "k1", "k2", "qrot", "axis", "anchor", "qpos0",
                    "body_link", "body_pos", "body_rot", "body_quat")


def same_kinematics(a: Chain, b: Chain) -> bool:
    """Whether two chains have the same frames at every q (a robot and its model with other
    masses): then one ``frames`` serves both."""
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in KINEMATIC_FIELDS)


def make_work(ch: Chain) -> Work:
    """Work arrays for the functions below (allocate once per chain)."""
    n = ch.parent.shape[0]
    return Work(np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 6)),
                np.zeros((n, 10)), np.zeros((n, 10)), np.zeros((n, 6)), np.zeros((n, 6)),
                np.zeros((n, 6)), np.zeros((n, n)), np.zeros(n), np.zeros((n, 21)),
                np.zeros((n, 7)), np.zeros((2, n)))
