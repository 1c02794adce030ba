"""Compiled limb loop: ``jointlab.limbs.loop.simulate_limb`` as one numba kernel per run.

The plant is ``LimbPlant``'s: each electric joint's actuator sub-steps
(``jointlab.dynamics.joints.electric_substep``, the single joint's cores) and, in place of MuJoCo's
``mj_step``, the serial chain's Euler step of ``jointlab.dynamics.rbd`` (checked against MuJoCo
and Pinocchio); ``sensor_updates`` once a period with the torque-sensor noise drawn
beforehand from the plant's own generator in the order the plant draws it. The controller is
``LimbController``'s joint-array form (``jointlab.limbs.vector``: ``tbvc_joints`` or
``lltc_joints``, compiled) with the chain gravity of the controller's model (``rbd.gravity``
on the nominal description, where the Python loop asks Pinocchio). With the joints' sensors
on (``LimbPlant.joint_sensing``) each period's measurement goes through
``jointlab.sensing.sample`` per joint (``dynamics.joints.sense_joints``, the draws of
``LimbSensors``) and the controller, its g(q) included, sees only that. The contacts
(``PointForce``, ``GraspingHand``, ``PushingHand``) are their ``torque`` methods written over
``rbd.point_state``. Events keep ``simulate_limb``'s order, so a run gives its Log; the
numbers differ from MuJoCo's and Pinocchio's in the last bits of each rigid-body sum
(tests: within 1e-12 rad over the run; docs/speed.md).

Supported: a ``LimbPlant`` whose joints are all electric; a vectorised ``LimbController`` of
``TBVC`` (chain gravity or none) or of ``LowLevelTorqueControl`` on a sum of the chain
gravity, ``FeedForwardTorque`` and ``ActiveDamping``, its terms the one ``ChainGravity``;
no disturbance or one of the three contacts. Anything else raises ``Unsupported`` (the
caller runs ``simulate_limb``). A run in which a joint passes a limit of its URDF (where
MuJoCo's limit constraint acts, which the kernel does not model) is rerun in Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numba
import numpy as np

from jointlab.dynamics import joints as fl
from jointlab.dynamics import rbd
from jointlab.dynamics.limb_chain import chain_of, same_kinematics
from jointlab.fast.electric import contact_torque
from jointlab.fast.jobs import Unsupported
from jointlab.jit.cache import njit_nonrt
from jointlab.log import Log
from jointlab.plants import electric as el
from jointlab.simulate import TAU_LIMIT, THETA_LIMIT, Diverged

#: controller kinds and the parts of an LLTC torque sum, in the kernel's codes
C_LLTC, C_TBVC = 0, 1
L_GRAVITY, L_FEEDFORWARD, L_DAMPING = 0, 1, 2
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
#: log rows per period (``jointlab.limbs.loop.JOINT_QUANTITIES``)
Q_TH, Q_OM, Q_TAU, Q_DES, Q_U, Q_EXT, Q_CUR = range(7)
#: the kernel's outcome: ran through, or a joint passed its limit at a period (rerun in
#: Python); a period >= 0 is where it diverged
OK, STOP_ENGAGED = -1, -2
#: the batch's fallback reason for a run that met a limit (``run_job``)
RERAN = "a joint limit of the URDF met in the run (MuJoCo's limit constraint)"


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
def _disturbance(dk, dp, off, body, t, ch, w, q, qd, wk, anchor, anchor_q, te, crow):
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


@numba.njit(cache=True, inline="always")
def _gravity(nom, wn, same_kin, q, w, g):
    """The controller's g(q) [N m]: on the frames in w when its model has the plant's
    kinematics, else its own."""
    if same_kin:
        rbd.gravity_at_frames(nom, w, g)
    else:
        rbd.gravity(nom, q, wn, g)


@numba.njit(cache=True, nogil=True)
def run_limb(ch, w, nom, wn, same_kin, pe, eidx, xe, h, n_sub, sd, noise, ckind, lp, cp, st,
             kd_lltc, parts, kd_law, has_grav, ref, nsc, dt, t, dk, dp, body, q, qd, sensed,
             sv, snoise, held, out, crow_out, xdiv):
    """One limb run in ``simulate_limb``'s order of events; returns OK, STOP_ENGAGED or the
    period at which it diverged (the joint's theta [rad], tau [N m] in xdiv).

    ch / nom: the true robot's and the controller's chains (``rbd.Chain``, their work
    arrays w / wn; same_kin: the two have the same kinematics, so the controller's g(q)
    is computed on the plant's frames of the period, ``rbd.gravity_at_frames``); pe, eidx, xe, h,
    n_sub, sd: the electric joints as ``LimbPlant`` holds them (xe advanced in place);
    noise (n * nsc, ne) [N m]; ckind C_LLTC (lp (nj, 8), kd_lltc, parts codes, kd_law) or
    C_TBVC (cp (nj, 11), has_grav), st (nj, 3) the loops' state; ref (4, n, nj); t (n,) [s];
    dk, dp, body the disturbance; q, qd (nj,) the true state; sensed: whether the joints'
    sensors are on (``jointlab.sensing.sample`` of each joint, its vector sv[j] (nj, N_SENSE)
    and draws snoise (n, nj, N_NOISE), held (nj, 3) the held samples, advanced in place:
    the controller and its g(q) see only those; else the true angles and velocities);
    out (n, 7, nj); crow_out (n, N_CONTACT) the contact columns.
    """
    nj = q.shape[0]
    ne = eidx.shape[0]
    qa = np.arange(nj)
    hidx = np.zeros(0, np.int64)
    bh = np.zeros(0)
    qfrc = np.zeros(nj)
    base = np.zeros(nj)
    te = np.zeros(nj)
    te_sum = np.zeros(nj)
    g = np.zeros(nj)
    u = np.zeros(nj)
    tau_des = np.zeros(nj)
    tau = np.empty(nj)
    err = np.empty(nj)
    kd_out = np.zeros(nj)
    crow = np.zeros(N_CONTACT)
    anchor, anchor_q = np.zeros(4), np.zeros(4)
    om_ref, tau_ff, nrow = np.zeros(nj), np.zeros(nj), np.zeros(ne)
    off = np.empty(3)
    for i in range(3):
        off[i] = dp[P_OFF + i]
    wk = (np.zeros(3), np.zeros(3), np.zeros((3, nj)), np.zeros((3, nj)), np.zeros(4),
          np.zeros((3, 3)), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    for i in range(nj):
        tau[i] = 0.0
    for e in range(ne):
        tau[eidx[e]] = xe[e, el.X_TAUF]
    sth, som, stau = np.empty(nj), np.empty(nj), np.empty(nj)
    sw = (qa, hidx, bh, qfrc, base, te, te_sum, g, u, tau_des, tau, err, kd_out, crow,
          anchor, anchor_q, om_ref, tau_ff, nrow, off, sth, som, stau)
    return _periods(ch, w, nom, wn, same_kin, pe, eidx, xe, h, n_sub, sd, noise, ckind, lp,
                    cp, st, kd_lltc, parts, kd_law, has_grav, ref, nsc, dt, t, dk, dp, body,
                    q, qd, sensed, sv, snoise, held, out, crow_out, xdiv, sw, wk)


@njit_nonrt(nogil=True)
def _periods(ch, w, nom, wn, same_kin, pe, eidx, xe, h, n_sub, sd, noise, ckind, lp, cp, st,
             kd_lltc, parts, kd_law, has_grav, ref, nsc, dt, t, dk, dp, body, q, qd, sensed,
             sv, snoise, held, out, crow_out, xdiv, sw, wk):
    """``run_limb``'s periods on its work arrays sw and wk (they allocate nothing, so
    compiled without numba's runtime: no reference counts on the arrays in the loop)."""
    (qa, hidx, bh, qfrc, base, te, te_sum, g, u, tau_des, tau, err, kd_out, crow, anchor,
     anchor_q, om_ref, tau_ff, nrow, off, sth, som, stau) = sw
    n = t.shape[0]
    nj = q.shape[0]
    ne = eidx.shape[0]
    for k in range(n):
        # the controller on the last measurement: through the sensors when on (mq, mqd,
        # mtau), else the true angles and velocities and the sensed torques
        # the frames of the state at the period's start: the contact and the first sub-step
        # read them, and the controller's g(q) without sensors
        rbd._frames(ch, q, w, True, False)
        fresh = True
        if sensed:
            fl.sense_joints(sv, held, snoise, k, q, qd, tau, sth, som, stau)
            mq, mqd, mtau = sth, som, stau
        else:
            mq, mqd, mtau = q, qd, tau
        if ckind == C_TBVC:
            if has_grav:
                if sensed:  # g at the measured angles: the model's own frames
                    rbd.gravity(nom, mq, wn, g)
                else:
                    _gravity(nom, wn, same_kin, q, w, g)
            for j in range(nj):
                om_ref[j], tau_ff[j] = ref[1, k, j], ref[3, k, j]
            fl.tbvc_joints(cp, st, g, mq, mqd, mtau, om_ref, tau_ff, u, tau_des, kd_out)
        else:
            if sensed:
                rbd.gravity(nom, mq, wn, g)
            else:
                _gravity(nom, wn, same_kin, q, w, g)
            for j in range(nj):
                acc = 0.0
                for p in parts:
                    if p == L_GRAVITY:
                        acc = acc + g[j]
                    elif p == L_FEEDFORWARD:
                        acc = acc + ref[3, k, j]
                    else:
                        acc = acc + (0.0 - kd_law[j] * mqd[j])
                tau_des[j] = acc
                err[j] = acc - mtau[j]
            fl.lltc_joints(lp, st, err, kd_lltc, tau_des, mtau, u)
        for j in range(nj):  # (no row views: each costs the period ~0.1 us)
            out[k, Q_TH, j], out[k, Q_OM, j], out[k, Q_TAU, j] = mq[j], mqd[j], mtau[j]
            out[k, Q_DES, j], out[k, Q_U, j] = tau_des[j], u[j]
            out[k, Q_CUR, j] = math.nan
        for e in range(ne):
            out[k, Q_CUR, eidx[e]] = xe[e, el.X_I]
        for j in range(nj):
            te_sum[j] = 0.0
        for s in range(nsc):
            if not fresh:
                rbd._frames(ch, q, w, True, False)
            _disturbance(dk, dp, off, body, t[k] + s * dt, ch, w, q, qd, wk, anchor, anchor_q,
                         te, crow)
            for j in range(nj):
                te_sum[j] += te[j]
                base[j] = 0.0 + te[j]
            for _ in range(n_sub):
                fl.electric_substep(u, pe, eidx, xe, h, hidx, bh, base, q, qd, qa, qa, qfrc,
                                    sd, ch.damping, ch.implicit)
                if not fresh:  # else the frames are those of q
                    rbd._frames(ch, q, w, True, False)
                fresh = False
                stop = rbd._step(ch, q, qd, qfrc, h, w)
                if stop:
                    return STOP_ENGAGED
            for e in range(ne):
                nrow[e] = noise[k * nsc + s, e]
            fl.sensor_updates(pe, eidx, xe, q, qd, qa, qa, nrow)
            for e in range(ne):
                tau[eidx[e]] = xe[e, el.X_TAUF]
        for j in range(nj):
            out[k, Q_EXT, j] = te_sum[j] / nsc
        for j in range(N_CONTACT):
            crow_out[k, j] = crow[j]
        if not (fl.all_below(q, THETA_LIMIT) and fl.all_below(tau, TAU_LIMIT)
                and fl.all_below(u, math.inf)):
            i = 0
            for j in range(nj):
                if abs(q[j]) > abs(q[i]):
                    i = j
            xdiv[0], xdiv[1] = q[i], tau[i]
            return k
    return OK


def _guard_cache() -> None:
    from jointlab import contact as contact_mod
    from jointlab import simulate as sim_mod
    from jointlab.jit.cache import guard

    guard("limb_loop", [run_limb, _periods], [el, fl, rbd, sim_mod, contact_mod])


_guard_cache()


#: where the true angles and velocities (q, qd) are in ``LimbJob.args``
A_Q, A_QD = 27, 28


@dataclass
class LimbJob:
    """One limb run turned into the kernel's arguments (``args``) and what its Log needs."""

    args: tuple
    plant: Any
    t: np.ndarray
    period: float
    ref: list[np.ndarray]  # theta, theta_dot references (nj, n)
    meta: dict | None
    python: tuple  # simulate_limb's arguments, for a run that meets a stop
    #: set by run_job when the run ran in Python after all: why (a batch row then says
    #: fast = False and the reason, ``jointlab.batch``); "" while compiled
    reran: str = ""
    #: a limb run gains nothing from running beside others (one kernel call each): a batch
    #: runs it as soon as it is prepared, and reads its metrics while its Log is in cache
    run_alone: ClassVar[bool] = True


_NOMINAL: dict[str, Any] = {}


def _nominal_chain(description) -> Any:
    """The controller's chain: ``rbd`` on MuJoCo's compile of the nominal description (the
    model the Python loop gives to Pinocchio), cached per description text."""
    from jointlab.limbs.chain import compile_mujoco

    ch = _NOMINAL.get(description.text)
    if ch is None:
        if len(_NOMINAL) > 32:
            _NOMINAL.clear()
        ch = _NOMINAL[description.text] = rbd.chain_from_mujoco(compile_mujoco(description))
    return ch


def _gravity_term(law, terms: tuple, nj: int) -> bool:
    """Whether ``law`` (a ``vector`` gather) is element j of the one ChainGravity at joint j."""
    from jointlab.limbs.control import ChainGravity
    from jointlab.limbs.vector import _Gather

    return (type(law) is _Gather and len(terms) == 1 and law.term is terms[0]
            and type(terms[0]) is ChainGravity and np.array_equal(law.idx, np.arange(nj)))


def _controller(controller, nj: int) -> tuple:
    """(kind, lp, cp, st, kd_lltc, parts, kd_law, has_grav, the model's description or
    None) of a supported LimbController (see the module docstring)."""
    from jointlab.limbs.control import ChainGravity, LimbController
    from jointlab.limbs.vector import (
        LLTCJoints,
        TBVCJoints,
        _Broadcast,
        _Damping,
        _FeedForward,
        _Sum,
    )

    if type(controller) is not LimbController or controller._vec is None:
        raise Unsupported(f"controller {type(controller).__name__} (not a vectorised "
                          "LimbController)")
    vec, terms = controller._vec, tuple(controller.terms)
    if terms and not (len(terms) == 1 and type(terms[0]) is ChainGravity):
        raise Unsupported(f"chain terms {[type(x).__name__ for x in terms]}")
    desc = terms[0].model.description if terms else None  # type: ignore[attr-defined]
    z1 = np.zeros(nj)
    if type(vec) is TBVCJoints:
        if vec.law is not None and not (type(vec.law) is _Broadcast
                                        and _gravity_term(vec.law.law, terms, nj)):
            raise Unsupported("a TBVC gravity law other than the chain gravity")
        return (C_TBVC, np.zeros((nj, 8)), vec.cp.copy(), vec.st.copy(), z1,
                np.zeros(0, np.int64), z1, vec.law is not None, desc)
    if type(vec) is not LLTCJoints or type(vec.law) is not _Broadcast:
        raise Unsupported(f"joint stack {type(vec).__name__}")
    law = vec.law.law
    pieces = law.parts if type(law) is _Sum else [law]
    parts, kd = [], z1
    for f in pieces:
        if _gravity_term(f, terms, nj):
            parts.append(L_GRAVITY)
        elif type(f) is _FeedForward:
            parts.append(L_FEEDFORWARD)
        elif type(f) is _Damping and L_DAMPING not in parts:
            parts.append(L_DAMPING)
            # a writable copy: a read-only array (broadcast_to's view) is another numba
            # type, and so another compile of the whole kernel (~1 min)
            kd = np.array(np.broadcast_to(np.asarray(f.kd, float), (nj,)))
        else:
            raise Unsupported(f"torque law {type(f).__name__}")
    return (C_LLTC, vec.lp.copy(), np.zeros((nj, 11)), vec.st.copy(), vec.k_d.copy(),
            np.array(parts, np.int64), kd, False, desc)


def _disturbance_arrays(dist, plant) -> tuple[int, np.ndarray, int]:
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


def _noise(plant, rows: int) -> np.ndarray:
    """(rows, electric joints) torque-sensor noise [N m]: the draws the plant would make, in
    its order, from a copy of its generator."""
    ne = len(plant._elec)
    if not plant._noisy:
        return np.zeros((rows, ne))
    bits = plant._rng.bit_generator  # a copy of the generator (its state; deepcopy: 3x)
    rng = np.random.Generator(type(bits)(0))
    rng.bit_generator.state = bits.state
    z = rng.standard_normal((rows, len(plant._noisy)))
    sdv = np.array([plant._noise[k] for k in plant._noisy])
    if plant._noisy == list(range(ne)):  # every joint noisy: the product is the array
        return sdv * z
    noise = np.zeros((rows, ne))
    noise[:, plant._noisy] = sdv * z
    return noise


def _sensing(plant, n: int, seed: int | None) -> tuple[bool, np.ndarray, np.ndarray,
                                                     np.ndarray]:
    """(on, vectors (nj, N_SENSE), draws (n, nj, N_NOISE), held samples (nj, 3)) of the
    plant's joint sensors for a run of n periods, as ``simulate_limb``'s ``LimbSensors``
    has them after ``start`` (the plant just reset; none: an empty draw array)."""
    from jointlab.sensing import limb_sensors_for, limb_vectors

    sensors = limb_sensors_for(plant, n, seed)
    if sensors is None:
        return False, limb_vectors(plant.joint_sensing), np.zeros((0, plant.n, 3)), \
            np.zeros((plant.n, 3))
    sensors.start(plant.measure())
    return True, limb_vectors(plant.joint_sensing), sensors._noise, sensors.held


def prepare(plant, controller, reference, duration: float, disturbance=None, x0=None,
            control_period: float | None = None, seed: int | None = None,
            meta: dict | None = None) -> LimbJob:
    """Check and convert one limb run as ``simulate_limb`` would run it (its arguments);
    raises Unsupported for what the kernel does not know (see the module docstring)."""
    from jointlab.limbs.chain import LimbPlant

    if type(plant) is not LimbPlant:
        raise Unsupported(f"plant {getattr(plant, 'name', plant)!r}")
    if plant._hyd or plant._ideal:
        raise Unsupported("hydraulic or ideal limb joints")
    if plant.description.springs:
        raise Unsupported("passive (spring) joints")
    nj = plant.n
    if not (np.array_equal(plant._qa, np.arange(nj)) and np.array_equal(plant._va,
                                                                         np.arange(nj))):
        raise Unsupported("a joint order other than MuJoCo's")
    kind, lp, cp, _, kd_lltc, parts, kd_law, has_grav, desc = _controller(controller, nj)
    dk, dp, body = _disturbance_arrays(disturbance, plant)
    from jointlab.limbs.loop import sensing_meta, start_limb

    period, nsc, t, ra, _ = start_limb(plant, controller, reference, duration, disturbance,
                                       x0, control_period, seed)
    n = t.size
    ref = np.ascontiguousarray(np.stack(ra).transpose(0, 2, 1))
    st = controller._vec.st.copy()
    # the structure cached per model structure; the masses from the plant's query model
    # (its own MjModel is not made for a compiled run)
    ch, key = chain_of(plant._query_model())
    nom = ch if desc is None else _nominal_chain(desc)
    same_kin = same_kinematics(ch, key, nom, None if desc is None else desc.text)
    noise = _noise(plant, n * nsc)
    q, qd = plant.state_vectors()
    sensed, sv, snoise, held = _sensing(plant, n, seed)
    if sensed:
        meta = {**(meta or {}), "sensing": sensing_meta(plant)}
    args = (ch, rbd.make_work(ch), nom, rbd.make_work(nom), same_kin,
            plant._pe_arr, plant._eidx,
            plant._xe.copy(), plant.h, plant.n_sub, plant._sd, noise, kind, lp, cp, st,
            kd_lltc, parts, kd_law, has_grav, ref, nsc, plant.dt, t, dk, dp, body, q, qd,
            sensed, sv, snoise, held)
    assert args[A_Q] is q and args[A_QD] is qd
    return LimbJob(args, plant, t, period, [ra[0], ra[1]], meta,
                   (plant, controller, reference, duration, disturbance, x0, control_period,
                    seed, meta))


def run_job(job: LimbJob) -> Log | Diverged:
    """One prepared limb run: its Log, or the Diverged ``simulate_limb`` raises. A run that
    meets a joint limit is run by ``simulate_limb`` (MuJoCo's limit constraint)."""
    from jointlab.limbs.loop import block_log, log_block, simulate_limb

    # the kernel writes the run into the Log's own rows (views in its layout: no copy)
    block, out, crow = log_block(job.plant.n, job.t.size)
    xdiv = np.zeros(2)
    status = run_limb(*job.args, out, crow, xdiv)  # type: ignore[call-arg]
    if status == STOP_ENGAGED:
        job.reran = RERAN
        p, c, ref, dur, dist, x0, cp, seed, meta = job.python
        try:
            return simulate_limb(p, c, ref, dur, disturbance=dist, x0=x0, control_period=cp,
                                 seed=seed, meta=meta)
        except Diverged as e:
            return e
    if status >= 0:
        return Diverged.at(float(job.t[status]), float(xdiv[0]), float(xdiv[1]))
    return block_log(job.plant, job.t, job.period, job.ref, block, job.meta)


def run_jobs(jobs: list[LimbJob]) -> list[Log | Diverged]:
    """Run prepared limb jobs (one after the other; a sweep's workers run in parallel)."""
    return [run_job(j) for j in jobs]
