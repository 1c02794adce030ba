"""Compiled rigid-body dynamics of a tree of hinge joints that reproduce MuJoCo's Euler step.

``chain_from_mujoco(m)`` (``jointlab.dynamics.rbd_chain``) reads a compiled ``mujoco.MjModel``
into a ``Chain`` (a NamedTuple of arrays, which numba reads as a tuple); the ``@njit``
functions below compute, in MuJoCo's conventions and units (rad, rad/s, m, kg, N m, s):

* ``frames``: the link frames, axes and spatial inertias the others read;
* ``gravity`` (O(n): Pinocchio's ``computeGeneralizedGravity``); ``mass_matrix`` (CRBA,
  ``mj_fullM``), ``bias`` (RNEA, ``qfrc_bias``) and ``kinematics`` (each MuJoCo body's
  ``data.xpos``, ``xmat``, ``xquat``, ``xipos``) are in ``jointlab.dynamics.rbd_terms``;
* ``euler_step``: one ``mj_step`` of the Euler integrator, implicit in ``dof_damping``
  (eulerdamp) for a constraint-free model; it returns True when a limited joint starts the
  step outside its range (MuJoCo's limit constraint would act; it is not modelled here);
* ``point_state``: a body point's world position, velocity, ``mj_jac`` Jacobians and the
  body's ``xquat`` / ``xmat``.

Formulation: world-frame spatial algebra about the world origin. Spatial velocities of
bodies add along the tree without transforms, composite inertias add as 10 numbers, and each
entry of M is one 6-vector dot product (CRBA, for ``mass_matrix``). The Euler step solves
(M + h diag(damping)) qdd = tau - d qd - c by the articulated-body algorithm instead, with
armature + h * damping in each joint's D (exactly that system in exact arithmetic, O(n), no M
and no factorisation): at n = 8 it ran 5-9 % faster in the limb kernel than CRBA + RNEA +
L D L^T (the backward pass's chain of divisions is its critical path).

Compilation: the public functions allocate nothing and are compiled without numba's runtime
(``_nonrt``; with it, each array read from the Chain / Work tuples was reference-counted by
a locked atomic, ~0.2-0.5 us a sub-step). No fastmath: fused multiply-adds (contract) gave
~10 %, but which products LLVM fuses follows the code around them, so the limb kernel's last
bits then depended on what numba had compiled or cached before. Instead, the articulated
inertias (``_sym6`` and the rank-1 update on ABA's critical path) use explicit fused
multiply-adds (``jit.hints.fma``, ``llvm.fma.f64``: one rounding, written where it is, so
the same bits in every build), ~10 % of the limb kernel's period. The joints' sin / cos are
taken in their own loop ahead of the chain's, where they vectorise.

Assumptions (checked by ``chain_from_mujoco``): every joint is a hinge, so nq == nv and dof
i is joint i (MuJoCo numbers joints body by body in tree order, the joints of one body in
file order); the Euler integrator; nothing else acts: no contacts, equality constraints,
tendons, actuators, joint stiffness, friction loss, gravity compensation or fluid forces.
Joint limits are only flagged. ``mj_checkPos`` / ``mj_checkVel`` (reset on a huge or NaN
state) are not reproduced.
"""

from __future__ import annotations

import math

import numba

from jointlab.dynamics.rbd_chain import (  # noqa: F401 (rbd's interface)
    KINEMATIC_FIELDS,
    Chain,
    Work,
    chain_from_mujoco,
    make_work,
    same_kinematics,
)
from jointlab.jit.cache import njit_nonrt
from jointlab.jit.hints import fma
from jointlab.jit.vmath import vsincos

#: the compiled public functions: they allocate nothing, so they are compiled without
#: numba's runtime (NRT), whose reference counting of each array read from the Chain and
#: Work tuples (~30-110 locked atomics a call) cost a sub-step ~0.15-0.5 us
_nonrt = njit_nonrt()


@numba.njit(cache=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@numba.njit(cache=True, inline="always")
def _qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    """The quaternion product a b (w, x, y, z), normalised (as MuJoCo keeps xquat)."""
    c0 = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
    c1 = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
    c2 = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
    c3 = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
    s = 1.0 / math.sqrt(c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3)
    return c0 * s, c1 * s, c2 * s, c3 * s


@numba.njit(cache=True, inline="always")
def _link_quat(ch, w, i, th):
    """Link i's world quaternion w.q4[i] (its parent's done) at its angle th - qpos0 [rad]."""
    sh, ch_ = vsincos(0.5 * th)
    axis, qrot, k = ch.axis, ch.qrot, ch.parent[i]
    t0, t1, t2, t3 = _qmul(qrot[i, 0], qrot[i, 1], qrot[i, 2], qrot[i, 3], ch_,
                           sh * axis[i, 0], sh * axis[i, 1], sh * axis[i, 2])
    if k >= 0:
        t0, t1, t2, t3 = _qmul(w.q4[k, 0], w.q4[k, 1], w.q4[k, 2], w.q4[k, 3], t0, t1, t2, t3)
    w.q4[i, 0], w.q4[i, 1], w.q4[i, 2], w.q4[i, 3] = t0, t1, t2, t3


@_nonrt
def link_quaternions(ch, q, w):
    """The links' world quaternions w.q4 at q [rad] (``frames(..., False)`` leaves them)."""
    for i in range(ch.parent.shape[0]):
        _link_quat(ch, w, i, q[i] - ch.qpos0[i])


@numba.njit(cache=True, inline="always")
def _frames(ch, q, w, inertia, quat):
    """Link frames (w.R, w.p), joint axes w.z; with ``inertia`` each body's spatial
    inertia about the world origin (w.bI); with ``quat`` the link quaternions (w.q4).
    (Each link's rotation in scalars, not written to w and read back.)"""
    R, p, z, bI = w.R, w.p, w.z, w.bI
    # the arrays as locals: bound once, not per access inside the loops
    anchor, axp, com, inert = ch.anchor, ch.axp, ch.com, ch.inertia
    k0, k1, k2, mass, pa, parent, qpos0 = (ch.k0, ch.k1, ch.k2, ch.mass, ch.pa, ch.parent,
                                           ch.qpos0)
    sc = w.sc
    n = parent.shape[0]
    for i in range(n):  # apart from the chain's loop: vectorised (8 at once ~0.01 us)
        s, c = vsincos(q[i] - qpos0[i])
        sc[0, i], sc[1, i] = s, c
    for i in range(n):
        s, c = sc[0, i], sc[1, i]
        k = parent[i]
        # B: the joint's rotation to the parent frame; R_i = R_k B
        b00 = c * k0[i, 0, 0] + s * k1[i, 0, 0] + k2[i, 0, 0]
        b01 = c * k0[i, 0, 1] + s * k1[i, 0, 1] + k2[i, 0, 1]
        b02 = c * k0[i, 0, 2] + s * k1[i, 0, 2] + k2[i, 0, 2]
        b10 = c * k0[i, 1, 0] + s * k1[i, 1, 0] + k2[i, 1, 0]
        b11 = c * k0[i, 1, 1] + s * k1[i, 1, 1] + k2[i, 1, 1]
        b12 = c * k0[i, 1, 2] + s * k1[i, 1, 2] + k2[i, 1, 2]
        b20 = c * k0[i, 2, 0] + s * k1[i, 2, 0] + k2[i, 2, 0]
        b21 = c * k0[i, 2, 1] + s * k1[i, 2, 1] + k2[i, 2, 1]
        b22 = c * k0[i, 2, 2] + s * k1[i, 2, 2] + k2[i, 2, 2]
        a0, a1, a2 = axp[i, 0], axp[i, 1], axp[i, 2]
        e0, e1, e2 = pa[i, 0], pa[i, 1], pa[i, 2]
        if k >= 0:
            p00, p01, p02 = R[k, 0, 0], R[k, 0, 1], R[k, 0, 2]
            p10, p11, p12 = R[k, 1, 0], R[k, 1, 1], R[k, 1, 2]
            p20, p21, p22 = R[k, 2, 0], R[k, 2, 1], R[k, 2, 2]
            o0 = p[k, 0] + p00 * e0 + p01 * e1 + p02 * e2
            o1 = p[k, 1] + p10 * e0 + p11 * e1 + p12 * e2
            o2 = p[k, 2] + p20 * e0 + p21 * e1 + p22 * e2
            x0 = p00 * a0 + p01 * a1 + p02 * a2
            x1 = p10 * a0 + p11 * a1 + p12 * a2
            x2 = p20 * a0 + p21 * a1 + p22 * a2
            r00 = p00 * b00 + p01 * b10 + p02 * b20
            r01 = p00 * b01 + p01 * b11 + p02 * b21
            r02 = p00 * b02 + p01 * b12 + p02 * b22
            r10 = p10 * b00 + p11 * b10 + p12 * b20
            r11 = p10 * b01 + p11 * b11 + p12 * b21
            r12 = p10 * b02 + p11 * b12 + p12 * b22
            r20 = p20 * b00 + p21 * b10 + p22 * b20
            r21 = p20 * b01 + p21 * b11 + p22 * b21
            r22 = p20 * b02 + p21 * b12 + p22 * b22
        else:
            o0, o1, o2, x0, x1, x2 = e0, e1, e2, a0, a1, a2
            r00, r01, r02, r10, r11, r12 = b00, b01, b02, b10, b11, b12
            r20, r21, r22 = b20, b21, b22
        R[i, 0, 0], R[i, 0, 1], R[i, 0, 2] = r00, r01, r02
        R[i, 1, 0], R[i, 1, 1], R[i, 1, 2] = r10, r11, r12
        R[i, 2, 0], R[i, 2, 1], R[i, 2, 2] = r20, r21, r22
        n0, n1, n2 = anchor[i, 0], anchor[i, 1], anchor[i, 2]
        p0 = o0 - (r00 * n0 + r01 * n1 + r02 * n2)
        p1 = o1 - (r10 * n0 + r11 * n1 + r12 * n2)
        p2 = o2 - (r20 * n0 + r21 * n1 + r22 * n2)
        p[i, 0], p[i, 1], p[i, 2] = p0, p1, p2
        z[i, 0], z[i, 1], z[i, 2] = x0, x1, x2
        z[i, 3], z[i, 4], z[i, 5] = _cross(o0, o1, o2, x0, x1, x2)  # anchor x axis
        if quat:
            _link_quat(ch, w, i, q[i] - qpos0[i])
        if inertia:
            m = mass[i]
            d0, d1, d2 = com[i, 0], com[i, 1], com[i, 2]
            c0 = p0 + r00 * d0 + r01 * d1 + r02 * d2
            c1 = p1 + r10 * d0 + r11 * d1 + r12 * d2
            c2 = p2 + r20 * d0 + r21 * d1 + r22 * d2
            j00, j11, j22 = inert[i, 0, 0], inert[i, 1, 1], inert[i, 2, 2]
            j01, j02, j12 = inert[i, 0, 1], inert[i, 0, 2], inert[i, 1, 2]
            # T = R I_c, then R I_c R^T (symmetric)
            t00 = r00 * j00 + r01 * j01 + r02 * j02
            t01 = r00 * j01 + r01 * j11 + r02 * j12
            t02 = r00 * j02 + r01 * j12 + r02 * j22
            t10 = r10 * j00 + r11 * j01 + r12 * j02
            t11 = r10 * j01 + r11 * j11 + r12 * j12
            t12 = r10 * j02 + r11 * j12 + r12 * j22
            t20 = r20 * j00 + r21 * j01 + r22 * j02
            t21 = r20 * j01 + r21 * j11 + r22 * j12
            t22 = r20 * j02 + r21 * j12 + r22 * j22
            cc = c0 * c0 + c1 * c1 + c2 * c2
            bI[i, 0], bI[i, 1], bI[i, 2], bI[i, 3] = m, m * c0, m * c1, m * c2
            bI[i, 4] = t00 * r00 + t01 * r01 + t02 * r02 + m * (cc - c0 * c0)
            bI[i, 5] = t10 * r10 + t11 * r11 + t12 * r12 + m * (cc - c1 * c1)
            bI[i, 6] = t20 * r20 + t21 * r21 + t22 * r22 + m * (cc - c2 * c2)
            bI[i, 7] = t00 * r10 + t01 * r11 + t02 * r12 - m * c0 * c1
            bI[i, 8] = t00 * r20 + t01 * r21 + t02 * r22 - m * c0 * c2
            bI[i, 9] = t10 * r20 + t11 * r21 + t12 * r22 - m * c1 * c2


@numba.njit(cache=True, inline="always")
def _point(R, p, i, x0, x1, x2):
    """World position of the point x (frame i's coordinates) of frame (R[i], p[i])."""
    return (p[i, 0] + R[i, 0, 0] * x0 + R[i, 0, 1] * x1 + R[i, 0, 2] * x2,
            p[i, 1] + R[i, 1, 0] * x0 + R[i, 1, 1] * x1 + R[i, 1, 2] * x2,
            p[i, 2] + R[i, 2, 0] * x0 + R[i, 2, 1] * x1 + R[i, 2, 2] * x2)


@numba.njit(cache=True, inline="always")
def _apply(sI, i, w0, w1, w2, u0, u1, u2):
    """Spatial inertia row sI[i] times the motion (w, u): (I_O w + h x u, m u - h x w)."""
    m, h0, h1, h2 = sI[i, 0], sI[i, 1], sI[i, 2], sI[i, 3]
    x0, x1, x2 = _cross(h0, h1, h2, u0, u1, u2)
    y0, y1, y2 = _cross(h0, h1, h2, w0, w1, w2)
    return (sI[i, 4] * w0 + sI[i, 7] * w1 + sI[i, 8] * w2 + x0,
            sI[i, 7] * w0 + sI[i, 5] * w1 + sI[i, 9] * w2 + x1,
            sI[i, 8] * w0 + sI[i, 9] * w1 + sI[i, 6] * w2 + x2,
            m * u0 - y0, m * u1 - y1, m * u2 - y2)


@numba.njit(cache=True, inline="always")
def _body_frame(ch, w, b, x, rot):
    """World origin x [m] and rotation of MuJoCo body b from the link frames in w; returns
    its link (-1: welded to the world). (Scalar reads and one exit: slice copies or views
    here cost ~0.2-0.4 us a call.)"""
    k = ch.body_link[b]
    if k >= 0:
        R, p = w.R, w.p
        b0, b1, b2 = ch.body_pos[b, 0], ch.body_pos[b, 1], ch.body_pos[b, 2]
        for r in range(3):
            x[r] = p[k, r] + R[k, r, 0] * b0 + R[k, r, 1] * b1 + R[k, r, 2] * b2
            for col in range(3):
                rot[r, col] = (R[k, r, 0] * ch.body_rot[b, 0, col] + R[k, r, 1]
                               * ch.body_rot[b, 1, col] + R[k, r, 2] * ch.body_rot[b, 2, col])
    else:
        for r in range(3):
            x[r] = ch.body_pos[b, r]
            for col in range(3):
                rot[r, col] = ch.body_rot[b, r, col]
    return k


@numba.njit(cache=True, inline="always")
def _body(ch, w, b, x, rot, quat):
    """``_body_frame`` and the body's quaternion (from the link quaternions in w)."""
    k = _body_frame(ch, w, b, x, rot)
    if k >= 0:
        quat[0], quat[1], quat[2], quat[3] = _qmul(
            w.q4[k, 0], w.q4[k, 1], w.q4[k, 2], w.q4[k, 3], ch.body_quat[b, 0],
            ch.body_quat[b, 1], ch.body_quat[b, 2], ch.body_quat[b, 3])
    else:
        for r in range(4):
            quat[r] = ch.body_quat[b, r]
    return k


@_nonrt
def gravity(ch, q, w, g):
    """g(q) [N m]: the joint torques that hold the chain still at q [rad] (O(n))."""
    _frames(ch, q, w, False, False)
    gravity_at_frames(ch, w, g)


@_nonrt
def frames(ch, q, w, quat):
    """What the ``*_at_frames`` functions read, at q [rad]: the link frames and axes, the
    bodies' spatial inertias and, with ``quat``, the link quaternions (else
    ``link_quaternions`` adds them when a body's quaternion is wanted), into w."""
    _frames(ch, q, w, True, quat)


@_nonrt
def gravity_at_frames(ch, w, g):
    """g(q) [N m] from the frames in w (``frames`` at q), the masses of ch: ch may be
    another chain of the same kinematics (the controller's model of the robot whose frames
    w holds; w.cI is overwritten)."""
    cI, z, n, com = w.cI, w.z, ch.parent.shape[0], ch.com
    for i in range(n):  # mass and first moment (world) of each link
        cI[i, 0] = ch.mass[i]
        c0, c1, c2 = _point(w.R, w.p, i, com[i, 0], com[i, 1], com[i, 2])
        cI[i, 1], cI[i, 2], cI[i, 3] = ch.mass[i] * c0, ch.mass[i] * c1, ch.mass[i] * c2
    for i in range(n - 1, -1, -1):
        k = ch.parent[i]
        if k >= 0:
            for r in range(4):
                cI[k, r] += cI[i, r]
        gx, gy, gz = ch.gravity[0], ch.gravity[1], ch.gravity[2]
        t0, t1, t2 = _cross(cI[i, 1], cI[i, 2], cI[i, 3], gx, gy, gz)
        m = cI[i, 0]
        g[i] = -(z[i, 0] * t0 + z[i, 1] * t1 + z[i, 2] * t2) \
            - m * (z[i, 3] * gx + z[i, 4] * gy + z[i, 5] * gz)


@_nonrt
def euler_step(ch, q, qd, qfrc_applied, h, w):
    """One MuJoCo Euler sub-step h [s] in place on q [rad], qd [rad/s] under the joint
    torques qfrc_applied [N m]: qdd = (M + h diag(d))^-1 (tau - d qd - c) with d the dof
    damping (implicit with eulerdamp; explicit, d = 0 in M, without), qd += h qdd,
    q += h qd. Returns True when a limited joint starts outside its range (MuJoCo's limit
    constraint then acts, which this step does not model). (The limb kernel inlines
    ``_frames`` and ``_step`` themselves: without numba's runtime ~8 % faster than calls.)"""
    _frames(ch, q, w, True, False)
    return _step(ch, q, qd, qfrc_applied, h, w)


@numba.njit(cache=True, inline="always")
def _sym6(a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5, b6, b7, b8, c0, c1, c2, c3, c4, c5,
          x0, x1, x2, x3, x4, x5):
    """[[A, B], [B^T, C]] x (A, C symmetric: xx yy zz xy xz yz; B row-major) for the
    motion x (``_step``'s articulated inertias)."""
    return (fma(a0, x0, fma(a3, x1, a4 * x2)) + fma(b0, x3, fma(b1, x4, b2 * x5)),
            fma(a3, x0, fma(a1, x1, a5 * x2)) + fma(b3, x3, fma(b4, x4, b5 * x5)),
            fma(a4, x0, fma(a5, x1, a2 * x2)) + fma(b6, x3, fma(b7, x4, b8 * x5)),
            fma(b0, x0, fma(b3, x1, b6 * x2)) + fma(c0, x3, fma(c3, x4, c4 * x5)),
            fma(b1, x0, fma(b4, x1, b7 * x2)) + fma(c3, x3, fma(c1, x4, c5 * x5)),
            fma(b2, x0, fma(b5, x1, b8 * x2)) + fma(c4, x3, fma(c5, x4, c2 * x5)))


@numba.njit(cache=True, inline="always")
def _step(ch, q, qd, qfrc_applied, h, w):
    """The Euler sub-step by the articulated-body algorithm (world frame, about the
    origin): each joint's inertia armature + h implicit damping in its D, which solves
    (M + h diag(implicit)) qdd = tau - d qd - c exactly in exact arithmetic, O(n)."""
    n = ch.parent.shape[0]
    out = False
    for i in range(n):
        if ch.limited[i] and (q[i] < ch.lo[i] or q[i] > ch.hi[i]):
            out = True
    z, v, c, pA, IA, U, bI = w.z, w.v, w.a, w.f, w.IA, w.U, w.bI
    du = w.f1
    parent, gvec = ch.parent, ch.gravity
    for i in range(n):  # velocities, velocity-product accelerations c, bias forces pA
        k = parent[i]
        s = qd[i]
        s0, s1, s2, s3, s4, s5 = (z[i, 0] * s, z[i, 1] * s, z[i, 2] * s, z[i, 3] * s,
                                  z[i, 4] * s, z[i, 5] * s)
        if k >= 0:
            w0, w1, w2 = v[k, 0] + s0, v[k, 1] + s1, v[k, 2] + s2
            u0, u1, u2 = v[k, 3] + s3, v[k, 4] + s4, v[k, 5] + s5
        else:
            w0, w1, w2, u0, u1, u2 = s0, s1, s2, s3, s4, s5
        v[i, 0], v[i, 1], v[i, 2], v[i, 3], v[i, 4], v[i, 5] = w0, w1, w2, u0, u1, u2
        x0, x1, x2 = _cross(w0, w1, w2, s0, s1, s2)
        y0, y1, y2 = _cross(w0, w1, w2, s3, s4, s5)
        e0, e1, e2 = _cross(u0, u1, u2, s0, s1, s2)
        c[i, 0], c[i, 1], c[i, 2] = x0, x1, x2
        c[i, 3], c[i, 4], c[i, 5] = y0 + e0, y1 + e1, y2 + e2
        h0, h1, h2, h3, h4, h5 = _apply(bI, i, w0, w1, w2, u0, u1, u2)
        n0, n1, n2 = _cross(w0, w1, w2, h0, h1, h2)
        m0, m1, m2 = _cross(u0, u1, u2, h3, h4, h5)
        l0, l1, l2 = _cross(w0, w1, w2, h3, h4, h5)
        pA[i, 0], pA[i, 1], pA[i, 2] = n0 + m0, n1 + m1, n2 + m2
        pA[i, 3], pA[i, 4], pA[i, 5] = l0, l1, l2
        m, hx, hy, hz = bI[i, 0], bI[i, 1], bI[i, 2], bI[i, 3]
        # IA_i = [[I_O, [h]x], [[h]x^T, m 1]]: 6 + 9 + 6 numbers
        IA[i, 0], IA[i, 1], IA[i, 2] = bI[i, 4], bI[i, 5], bI[i, 6]
        IA[i, 3], IA[i, 4], IA[i, 5] = bI[i, 7], bI[i, 8], bI[i, 9]
        IA[i, 6], IA[i, 7], IA[i, 8] = 0.0, -hz, hy
        IA[i, 9], IA[i, 10], IA[i, 11] = hz, 0.0, -hx
        IA[i, 12], IA[i, 13], IA[i, 14] = -hy, hx, 0.0
        IA[i, 15], IA[i, 16], IA[i, 17], IA[i, 18], IA[i, 19], IA[i, 20] = m, m, m, 0.0, 0.0, 0.0
    for i in range(n - 1, -1, -1):  # articulated inertias and bias forces, tip to root
        # IA_i in registers (scalars: views or repeated array reads cost here)
        A0, A1, A2, A3, A4, A5 = IA[i, 0], IA[i, 1], IA[i, 2], IA[i, 3], IA[i, 4], IA[i, 5]
        B0, B1, B2, B3, B4 = IA[i, 6], IA[i, 7], IA[i, 8], IA[i, 9], IA[i, 10]
        B5, B6, B7, B8 = IA[i, 11], IA[i, 12], IA[i, 13], IA[i, 14]
        C0, C1, C2, C3, C4, C5 = (IA[i, 15], IA[i, 16], IA[i, 17], IA[i, 18], IA[i, 19],
                                  IA[i, 20])
        z0, z1, z2, z3, z4, z5 = z[i, 0], z[i, 1], z[i, 2], z[i, 3], z[i, 4], z[i, 5]
        g0, g1, g2, g3, g4, g5 = _sym6(A0, A1, A2, A3, A4, A5, B0, B1, B2, B3, B4, B5, B6,
                                       B7, B8, C0, C1, C2, C3, C4, C5,
                                       z0, z1, z2, z3, z4, z5)
        d = ((z0 * g0 + z1 * g1 + z2 * g2) + (z3 * g3 + z4 * g4 + z5 * g5)
             + (ch.armature[i] + h * ch.implicit[i]))
        dinv = 1.0 / d
        ui = (qfrc_applied[i] - ch.damping[i] * qd[i]
              - (z0 * pA[i, 0] + z1 * pA[i, 1] + z2 * pA[i, 2] + z3 * pA[i, 3]
                 + z4 * pA[i, 4] + z5 * pA[i, 5]))
        U[i, 0], U[i, 1], U[i, 2], U[i, 3], U[i, 4], U[i, 5] = g0, g1, g2, g3, g4, g5
        U[i, 6], du[i] = dinv, ui
        k = parent[i]
        if k < 0:
            continue
        e0, e1, e2, e3, e4, e5 = g0 * dinv, g1 * dinv, g2 * dinv, g3 * dinv, g4 * dinv, \
            g5 * dinv
        # I^a = IA - U U^T / D, added to the parent's
        A0, A1, A2 = fma(-e0, g0, A0), fma(-e1, g1, A1), fma(-e2, g2, A2)
        A3, A4, A5 = fma(-e0, g1, A3), fma(-e0, g2, A4), fma(-e1, g2, A5)
        B0, B1, B2 = fma(-e0, g3, B0), fma(-e0, g4, B1), fma(-e0, g5, B2)
        B3, B4, B5 = fma(-e1, g3, B3), fma(-e1, g4, B4), fma(-e1, g5, B5)
        B6, B7, B8 = fma(-e2, g3, B6), fma(-e2, g4, B7), fma(-e2, g5, B8)
        C0, C1, C2 = fma(-e3, g3, C0), fma(-e4, g4, C1), fma(-e5, g5, C2)
        C3, C4, C5 = fma(-e3, g4, C3), fma(-e3, g5, C4), fma(-e4, g5, C5)
        IA[k, 0] += A0
        IA[k, 1] += A1
        IA[k, 2] += A2
        IA[k, 3] += A3
        IA[k, 4] += A4
        IA[k, 5] += A5
        IA[k, 6] += B0
        IA[k, 7] += B1
        IA[k, 8] += B2
        IA[k, 9] += B3
        IA[k, 10] += B4
        IA[k, 11] += B5
        IA[k, 12] += B6
        IA[k, 13] += B7
        IA[k, 14] += B8
        IA[k, 15] += C0
        IA[k, 16] += C1
        IA[k, 17] += C2
        IA[k, 18] += C3
        IA[k, 19] += C4
        IA[k, 20] += C5
        p0, p1, p2, p3, p4, p5 = _sym6(A0, A1, A2, A3, A4, A5, B0, B1, B2, B3, B4, B5, B6,
                                       B7, B8, C0, C1, C2, C3, C4, C5, c[i, 0], c[i, 1],
                                       c[i, 2], c[i, 3], c[i, 4], c[i, 5])
        pA[k, 0] += pA[i, 0] + p0 + e0 * ui
        pA[k, 1] += pA[i, 1] + p1 + e1 * ui
        pA[k, 2] += pA[i, 2] + p2 + e2 * ui
        pA[k, 3] += pA[i, 3] + p3 + e3 * ui
        pA[k, 4] += pA[i, 4] + p4 + e4 * ui
        pA[k, 5] += pA[i, 5] + p5 + e5 * ui
    a = w.a  # accelerations, root to tip (c is overwritten by a: a_i = a_k + c_i + S qdd)
    for i in range(n):
        k = parent[i]
        if k >= 0:
            b0, b1, b2 = a[k, 0] + c[i, 0], a[k, 1] + c[i, 1], a[k, 2] + c[i, 2]
            b3, b4, b5 = a[k, 3] + c[i, 3], a[k, 4] + c[i, 4], a[k, 5] + c[i, 5]
        else:
            b0, b1, b2 = c[i, 0], c[i, 1], c[i, 2]
            b3, b4, b5 = c[i, 3] - gvec[0], c[i, 4] - gvec[1], c[i, 5] - gvec[2]
        qdd = (du[i] - (U[i, 0] * b0 + U[i, 1] * b1 + U[i, 2] * b2)
               - (U[i, 3] * b3 + U[i, 4] * b4 + U[i, 5] * b5)) * U[i, 6]
        a[i, 0], a[i, 1], a[i, 2] = b0 + z[i, 0] * qdd, b1 + z[i, 1] * qdd, b2 + z[i, 2] * qdd
        a[i, 3], a[i, 4], a[i, 5] = b3 + z[i, 3] * qdd, b4 + z[i, 4] * qdd, b5 + z[i, 5] * qdd
        du[i] = qdd
    for i in range(n):
        qd[i] += h * du[i]
        q[i] += h * qd[i]
    return out


@_nonrt
def point_state(ch, q, qd, body, offset, w, x, v, jacp, jacr, quat, rot):
    """Fill x, v: the world position [m] and velocity [m/s] of the point ``offset`` [m]
    (body frame) of MuJoCo body ``body``, its 3 x n translational [m/rad] and rotational
    [1] Jacobians (world axes, ``mj_jac``), the body's quaternion (w, x, y, z) and rotation
    matrix (``data.xquat``, ``xmat``) at q [rad], qd [rad/s]."""
    _frames(ch, q, w, False, True)
    point_at_frames(ch, qd, body, offset, w, x, v, jacp, jacr, quat, rot)


@_nonrt
def point_position_at_frames(ch, body, offset, w, x, rot):
    """The world position x [m] of the point ``offset`` [m] of MuJoCo body ``body`` and the
    body's rotation, from the link frames in w (no quaternions, velocity or Jacobians)."""
    _body_frame(ch, w, body, x, rot)
    for r in range(3):
        x[r] += rot[r, 0] * offset[0] + rot[r, 1] * offset[1] + rot[r, 2] * offset[2]


@_nonrt
def point_at_frames(ch, qd, body, offset, w, x, v, jacp, jacr, quat, rot):
    """``point_state`` from the frames and quaternions in w (``frames``)."""
    k = _body(ch, w, body, x, rot, quat)
    for r in range(3):
        x[r] += rot[r, 0] * offset[0] + rot[r, 1] * offset[1] + rot[r, 2] * offset[2]
    _point_jacobian(ch, qd, k, w, x, v, jacp, jacr)


@_nonrt
def point_velocity_at_frames(ch, qd, body, offset, w, x, v, jacp, jacr, rot):
    """``point_at_frames`` without the body's quaternion (which needs ``link_quaternions``):
    x [m], v [m/s], the Jacobians and the body's rotation."""
    point_position_at_frames(ch, body, offset, w, x, rot)
    _point_jacobian(ch, qd, ch.body_link[body], w, x, v, jacp, jacr)


@numba.njit(cache=True, inline="always")
def _point_jacobian(ch, qd, k, w, x, v, jacp, jacr):
    """The ``mj_jac`` Jacobians of the world point x [m] of link k's subtree, and its
    velocity v [m/s] at qd [rad/s]."""
    for r in range(3):
        v[r] = 0.0
    for r in range(3):
        for j in range(jacp.shape[1]):
            jacp[r, j] = 0.0
            jacr[r, j] = 0.0
    j = k
    while j >= 0:  # the joints on the body's path to the world
        z = w.z
        # z[j, 3:] = anchor x axis, so axis x (x - anchor) = axis x x + z[j, 3:]
        c0, c1, c2 = _cross(z[j, 0], z[j, 1], z[j, 2], x[0], x[1], x[2])
        jacp[0, j], jacp[1, j], jacp[2, j] = c0 + z[j, 3], c1 + z[j, 4], c2 + z[j, 5]
        jacr[0, j], jacr[1, j], jacr[2, j] = z[j, 0], z[j, 1], z[j, 2]
        for r in range(3):
            v[r] += jacp[r, j] * qd[j]
        j = ch.parent[j]
