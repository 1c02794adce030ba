"""The limb kernel's contacts (``jointlab.fast.limb_loop``): ``PointForce``, ``GraspingHand``
and ``PushingHand`` (``jointlab.limbs.loop``), their ``torque`` methods written over
``rbd.point_state``, and their parameters as one array (``disturbance_arrays``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from jointlab.dynamics import rbd
from jointlab.fast.electric import contact_torque
from jointlab.fast.jobs import Unsupported
from jointlab.jit.cache import njit_nonrt

#: disturbances: none, a force on a point, a grasping hand, a pushing hand
D_NONE, D_POINT, D_GRASP, D_PUSH = 0, 1, 2, 3
#: disturbance parameters (dp): the point's offset (3), then per kind
P_OFF = 0
P_F, P_TON, P_TOFF = 3, 6, 7  # PointForce: force (3) [N], on, off [s]
P_PLANE, P_NORMAL, P_REL, P_K, P_B = 3, 6, 9, 10, 11  # the hands: plane point, normal, release
P_GRIP = 12  # GraspingHand: grip arm [m] (t_on at P_TON2)
P_TON2 = 13
P_PUSH_AT, P_PUSH_S, P_SPEED = 12, 13, 14  # PushingHand
N_DP = 16
#: contact columns a period (``jointlab.limbs.loop.CONTACT_COLUMNS``: |F|, point, F, M)
N_CONTACT = 10


@numba.njit(cache=True, inline="always")
def _quat_sub(qa, qb, out):
    """mju_subQuat: the rotation vector [rad] of conj(qb) * qa (qb's frame)."""
    w = qb[0] * qa[0] + qb[1] * qa[1] + qb[2] * qa[2] + qb[3] * qa[3]
    x = qb[0] * qa[1] - qb[1] * qa[0] - qb[2] * qa[3] + qb[3] * qa[2]
    y = qb[0] * qa[2] + qb[1] * qa[3] - qb[2] * qa[0] - qb[3] * qa[1]
    z = qb[0] * qa[3] - qb[1] * qa[2] + qb[2] * qa[1] - qb[3] * qa[0]
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-15:  # mjMINVAL: MuJoCo's axis (1, 0, 0)
        ax, ay, az = 1.0, 0.0, 0.0
    else:
        ax, ay, az = x / s, y / s, z / s
    a = 2.0 * math.atan2(s, w)
    if a > math.pi:
        a -= 2.0 * math.pi
    out[0], out[1], out[2] = ax * a, ay * a, az * a


@njit_nonrt()
def disturbance(dk, dp, off, body, t, ch, w, q, qd, wk, anchor, anchor_q, te, crow):
    """One period's joint torques te [N m] of the disturbance (``LinkContact.torque``) from
    the true state (its frames in w: ``rbd.frames``); crow: |F| [N], the point [m], F [N],
    the moment about the point M [N m] (``CONTACT_COLUMNS``).
    off: the point in the body [m]; anchor (4,): GraspingHand's grasp (flag, point [m]),
    anchor_q its body's quaternion then. (No slices or allocations here: each costs the
    period ~0.1-0.4 us in numba.)"""
    n = q.shape[0]
    for i in range(n):
        te[i] = 0.0
    if dk == D_NONE:
        return
    x, v, Jp, Jr, quat, R, f, wv, phb, mom = wk
    crow[0] = 0.0
    crow[4], crow[5], crow[6] = 0.0, 0.0, 0.0
    crow[7], crow[8], crow[9] = 0.0, 0.0, 0.0
    if dk == D_GRASP:  # the hand's point alone until it holds (its plane test)
        rbd.point_position_at_frames(ch, body, off, w, x, R)
        crow[1], crow[2], crow[3] = x[0], x[1], x[2]
        if t >= dp[P_REL] or t < dp[P_TON2]:
            return
        if anchor[0] == 0.0 and ((x[0] - dp[P_PLANE]) * dp[P_NORMAL]
                                 + (x[1] - dp[P_PLANE + 1]) * dp[P_NORMAL + 1]
                                 + (x[2] - dp[P_PLANE + 2]) * dp[P_NORMAL + 2]) > 0.0:
            return
        rbd.link_quaternions(ch, q, w)
        rbd.point_at_frames(ch, qd, body, off, w, x, v, Jp, Jr, quat, R)
    else:
        rbd.point_velocity_at_frames(ch, qd, body, off, w, x, v, Jp, Jr, R)
    crow[1], crow[2], crow[3] = x[0], x[1], x[2]
    if dk == D_POINT:
        if dp[P_TON] <= t < dp[P_TOFF]:
            f0, f1, f2 = dp[P_F], dp[P_F + 1], dp[P_F + 2]
        else:
            f0, f1, f2 = 0.0, 0.0, 0.0
        crow[0] = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        crow[4], crow[5], crow[6] = f0, f1, f2
        for i in range(n):
            te[i] = Jp[0, i] * f0 + Jp[1, i] * f1 + Jp[2, i] * f2
        return
    n0, n1, n2 = dp[P_NORMAL], dp[P_NORMAL + 1], dp[P_NORMAL + 2]
    k, c = dp[P_K], dp[P_B]
    if dk == D_GRASP:  # active (tested above)
        if anchor[0] == 0.0:
            anchor[0] = 1.0
            for a in range(3):
                anchor[1 + a] = x[a]
            for a in range(4):
                anchor_q[a] = quat[a]
        for a in range(3):
            f[a] = k * (anchor[1 + a] - x[a]) - c * v[a]
            wv[a] = 0.0
            for i in range(n):
                wv[a] += Jr[a, i] * qd[i]
        _quat_sub(quat, anchor_q, phb)
        r2 = dp[P_GRIP] ** 2
        for a in range(3):
            ph = R[a, 0] * phb[0] + R[a, 1] * phb[1] + R[a, 2] * phb[2]
            mom[a] = -k * r2 * ph - c * r2 * wv[a]
        crow[0] = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        crow[4], crow[5], crow[6] = f[0], f[1], f[2]
        crow[7], crow[8], crow[9] = mom[0], mom[1], mom[2]
        for i in range(n):
            te[i] = (Jp[0, i] * f[0] + Jp[1, i] * f[1] + Jp[2, i] * f[2]) + (
                Jr[0, i] * mom[0] + Jr[1, i] * mom[1] + Jr[2, i] * mom[2])
        return
    # D_PUSH
    if t >= dp[P_REL]:
        return
    s = min(max(t - dp[P_PUSH_AT], 0.0), dp[P_PUSH_S])
    moving = 0.0 < t - dp[P_PUSH_AT] < dp[P_PUSH_S]
    sp = dp[P_SPEED]
    p0 = dp[P_PLANE] + n0 * sp * s
    p1 = dp[P_PLANE + 1] + n1 * sp * s
    p2 = dp[P_PLANE + 2] + n2 * sp * s
    pen = -((x[0] - p0) * n0 + (x[1] - p1) * n1 + (x[2] - p2) * n2)
    rate = -(v[0] * n0 + v[1] * n1 + v[2] * n2) + (sp if moving else 0.0)
    fm = contact_torque(pen, rate, k, c)
    crow[0] = fm
    crow[4], crow[5], crow[6] = fm * n0, fm * n1, fm * n2
    for i in range(n):
        te[i] = Jp[0, i] * (fm * n0) + Jp[1, i] * (fm * n1) + Jp[2, i] * (fm * n2)


def disturbance_arrays(dist, plant) -> tuple[int, np.ndarray, int]:
    """(kind, parameters dp, MuJoCo body id) of a supported contact."""
    from jointlab.limbs.loop import GraspingHand, PointForce, PushingHand

    dp = np.zeros(N_DP)
    if dist is None:
        return D_NONE, dp, 0
    kinds = {PointForce: D_POINT, GraspingHand: D_GRASP, PushingHand: D_PUSH}
    dk = kinds.get(type(dist))
    if dk is None:
        raise Unsupported(f"disturbance {type(dist).__name__}")
    dp[P_OFF:P_OFF + 3] = dist.offset
    if dk == D_POINT:
        dp[P_F:P_F + 3] = dist.force_n
        dp[P_TON], dp[P_TOFF] = dist.t_on_s, dist.t_off_s
    else:
        dp[P_PLANE:P_PLANE + 3] = dist.plane_point
        dp[P_NORMAL:P_NORMAL + 3] = dist.normal
        dp[P_REL], dp[P_K], dp[P_B] = dist.release_s, dist.stiffness_n_per_m, \
            dist.damping_ns_per_m
        if dk == D_GRASP:
            dp[P_GRIP], dp[P_TON2] = dist.grip_arm_m, dist.t_on_s
        else:
            dp[P_PUSH_AT], dp[P_PUSH_S], dp[P_SPEED] = dist.push_at_s, dist.push_s, \
                dist.speed_m_s
    return dk, dp, plant.body_id(dist.link)
