"""The limb kernel's controller (``jointlab.fast.limb_loop``): one period of a ``LimbController``.

Three kinds, in the kernel's codes:

* ``C_TBVC``, ``C_LLTC``: the joint-array form of ``jointlab.limbs.vector`` (``tbvc_joints``,
  ``lltc_joints``, compiled), the LLTC's torque a sum of the chain gravity, ``ref.tau_ff`` and
  ``ActiveDamping``;
* ``C_SERVO``: each joint's ``HydraulicTorqueServo`` (the paper's P torque servo with up to
  two ``OilDampingFF``, K_od) on a ``TorqueSum`` of ``PositionVelocity``, ``FeedForwardTorque``
  and ``JointTerm``s of the chain terms ``ChainGravity``, ``InertiaFeedForward``,
  ``CoriolisFeedForward`` (each possibly in a ``ServoCompensated``): the single joint's laws
  (``jointlab.fast.hydraulic``'s compiled ``position_velocity``, ``torque_servo``,
  ``oil_damping_ff``) in the blocks' order, the terms from ``rbd`` on the controller's chain
  (``gravity``, ``mass_matrix``, ``bias``) where the Python loop asks Pinocchio.

``controller_arrays`` turns a supported controller into the kernel's arrays and raises
``Unsupported`` for anything else.
"""

from __future__ import annotations

import numba
import numpy as np

from jointlab.dynamics import joints as fl
from jointlab.dynamics import rbd, rbd_terms
from jointlab.fast.hydraulic import oil_damping_ff, position_velocity, torque_servo
from jointlab.fast.jobs import Unsupported

#: controller kinds, the parts of an LLTC torque sum and of a servo's torque sum (a part
#: >= T_TERM is ``JointTerm`` of chain term part - T_TERM)
C_LLTC, C_TBVC, C_SERVO = 0, 1, 2
L_GRAVITY, L_FEEDFORWARD, L_DAMPING, L_PV = 0, 1, 2, 3
T_TERM = 16
#: chain terms: g(q), M(q) q_ddot_ref, C(q, q_dot_ref) q_dot_ref
T_GRAVITY, T_INERTIA, T_CORIOLIS = 0, 1, 2
#: a servo's row of hc: K_torque [valve units/N m], K_pos [N m/rad], K_vel [N m s/rad], the
#: number of K_od feed-forwards (0-2) and their K_od [valve units/(rad/s)]
S_KT, S_KPOS, S_KVEL, S_NOD, S_OD1, S_OD2 = range(6)
N_SERVO = 6


@numba.njit(cache=True, inline="always")
def _gravity(nom, wn, same_kin, q, w, g):
    """The controller's g(q) [N m]: on the frames in w when its model has the plant's
    kinematics, else its own."""
    if same_kin:
        rbd.gravity_at_frames(nom, w, g)
    else:
        rbd.gravity(nom, q, wn, g)


@numba.njit(cache=True, inline="always")
def _model_gravity(nom, wn, same_kin, sensed, q, mq, w, g):
    """g at the angles the controller sees: the measured ones through the model's own frames
    when the sensors are on, else the true ones (the plant's frames when it may)."""
    if sensed:
        rbd.gravity(nom, mq, wn, g)
    else:
        _gravity(nom, wn, same_kin, q, w, g)


@numba.njit(cache=True, inline="always")
def _terms(nom, wn, mq, tk, tdiv, k, ref, tv, g, M, c):
    """Each chain term's value tv[t] (nt, nj) [N m] at period k, in the terms' order (their
    ``update``), on the model's frames at the measured angles mq (one ``_frames`` for all:
    ``rbd.gravity``, ``rbd_terms.mass_matrix`` and ``bias`` each take these frames, the same
    numbers):
    g(q); M(q) q_ddot_ref (each row summed left to right, as a matmul); the RNEA with
    q_dot_ref less g(q); each divided by its row of tdiv (``ServoCompensated``'s DC gains;
    1.0, an exact division, for a plain term)."""
    nj = mq.shape[0]
    if tk.shape[0] > 0:
        rbd._frames(nom, mq, wn, True, False)
    for t in range(tk.shape[0]):
        kind = tk[t]
        if kind == T_GRAVITY:
            rbd.gravity_at_frames(nom, wn, g)
            for i in range(nj):
                tv[t, i] = g[i]
        elif kind == T_INERTIA:
            rbd_terms._crba(nom, wn, M)
            for i in range(nj):
                acc = 0.0
                for j in range(nj):
                    acc += M[i, j] * ref[2, k, j]
                tv[t, i] = acc
        else:
            for j in range(nj):
                g[j] = ref[1, k, j]
            rbd_terms._rnea(nom, g, wn, c)
            rbd.gravity_at_frames(nom, wn, g)
            for i in range(nj):
                tv[t, i] = c[i] - g[i]
        for i in range(nj):
            tv[t, i] = tv[t, i] / tdiv[t, i]


@numba.njit(cache=True, inline="always")
def control(ckind, k, nom, wn, same_kin, sensed, q, w, mq, mqd, mtau, lp, cp, st, kd_lltc,
            parts, kd_law, has_grav, ref, servo, cw, u, tau_des):
    """Period k of the controller on the measurement mq, mqd, mtau (n,) [rad, rad/s, N m]:
    the commands into u and the desired torques [N m] into tau_des. lp, cp, st, kd_lltc,
    parts, kd_law, has_grav: the vector stacks' arrays (``controller_arrays``); servo: (hc
    (nj, N_SERVO), the torque sum's parts, the chain terms' kinds and divisors (nt, nj));
    cw: work arrays (g, om_ref, tau_ff, err, kd_out, term values (nt, nj), M (nj, nj), c)."""
    nj = mq.shape[0]
    g, om_ref, tau_ff, err, kd_out, tv, M, c = cw
    if ckind == C_TBVC:
        if has_grav:
            _model_gravity(nom, wn, same_kin, sensed, q, mq, w, g)
        for j in range(nj):
            om_ref[j], tau_ff[j] = ref[1, k, j], ref[3, k, j]
        fl.tbvc_joints(cp, st, g, mq, mqd, mtau, om_ref, tau_ff, u, tau_des, kd_out)
    elif ckind == C_LLTC:
        _model_gravity(nom, wn, same_kin, sensed, q, mq, w, g)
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
    else:  # C_SERVO: HydraulicTorqueServo.step of each joint
        hc, sparts, tk, tdiv = servo
        _terms(nom, wn, mq, tk, tdiv, k, ref, tv, g, M, c)
        for j in range(nj):
            acc = 0.0  # TorqueSum's start
            for p in sparts:
                if p == L_PV:
                    acc = acc + position_velocity(hc[j, S_KPOS], hc[j, S_KVEL], ref[0, k, j],
                                                  mq[j], ref[1, k, j], mqd[j], ref[3, k, j])
                elif p == L_FEEDFORWARD:
                    acc = acc + ref[3, k, j]
                else:
                    acc = acc + tv[p - T_TERM, j]
            tau_des[j] = acc
            v = torque_servo(hc[j, S_KT], acc, mtau[j])
            if hc[j, S_NOD] > 0.0:
                v = v + oil_damping_ff(hc[j, S_OD1], mqd[j])
            if hc[j, S_NOD] > 1.0:
                v = v + oil_damping_ff(hc[j, S_OD2], mqd[j])
            u[j] = v


def work(nj: int, nt: int) -> tuple:
    """``control``'s work arrays (cw) for nj joints and nt chain terms."""
    return (np.zeros(nj), np.zeros(nj), np.zeros(nj), np.empty(nj), np.zeros(nj),
            np.zeros((max(nt, 1), nj)), np.zeros((nj, nj)), np.zeros(nj))


def _gravity_term(law, terms: tuple, nj: int) -> bool:
    """Whether ``law`` (a ``vector`` gather) is element j of the one ChainGravity at joint j."""
    from jointlab.limbs.control import ChainGravity
    from jointlab.limbs.vector import _Gather

    return (type(law) is _Gather and len(terms) == 1 and law.term is terms[0]
            and type(terms[0]) is ChainGravity and np.array_equal(law.idx, np.arange(nj)))


def _no_servo(nj: int) -> tuple:
    return (np.zeros((nj, N_SERVO)), np.zeros(0, np.int64), np.zeros(0, np.int64),
            np.ones((1, nj)))


def _chain_terms(terms: tuple, nj: int) -> tuple[np.ndarray, np.ndarray, object]:
    """(kinds, divisors (nt, nj), the model's description) of the servo stacks' chain terms."""
    from jointlab.limbs.control import (
        ChainGravity,
        CoriolisFeedForward,
        InertiaFeedForward,
        ServoCompensated,
    )

    kinds = {ChainGravity: T_GRAVITY, InertiaFeedForward: T_INERTIA,
             CoriolisFeedForward: T_CORIOLIS}
    tk, tdiv, desc = [], np.ones((max(len(terms), 1), nj)), None
    for i, term in enumerate(terms):
        base = term
        if type(term) is ServoCompensated:
            base = term.term
            tdiv[i] = np.broadcast_to(np.asarray(term.dc_gain, float), (nj,))
        kind = kinds.get(type(base))
        if kind is None:
            raise Unsupported(f"chain term {type(base).__name__}")
        d = base.model.description
        if desc is not None and d.text != desc.text:
            raise Unsupported("chain terms of two models")
        desc = d
        tk.append(kind)
    return np.array(tk, np.int64), tdiv, desc


def _servos(controller, nj: int) -> tuple:
    """(C_SERVO, ..., the model's description) of a LimbController whose joints are all
    ``HydraulicTorqueServo`` stacks of one torque-sum structure (module docstring)."""
    from jointlab.control.base import FeedForwardTorque, TorqueSum
    from jointlab.control.impedance import PositionVelocity
    from jointlab.control.torque_servo import HydraulicTorqueServo, OilDampingFF
    from jointlab.limbs.terms import JointTerm

    terms = tuple(controller.terms)
    tk, tdiv, desc = _chain_terms(terms, nj)
    hc = np.zeros((nj, N_SERVO))
    codes: list[int] | None = None
    for j, c in enumerate(controller.joints):
        if type(c) is not HydraulicTorqueServo or type(c.torque) is not TorqueSum:
            raise Unsupported(f"joint stack {type(c).__name__} (not a hydraulic servo on a "
                              "torque sum)")
        mine = []
        for f in c.torque.laws:
            if type(f) is PositionVelocity and L_PV not in mine:
                mine.append(L_PV)
                hc[j, S_KPOS], hc[j, S_KVEL] = f.k_pos, f.k_vel
            elif type(f) is FeedForwardTorque:
                mine.append(L_FEEDFORWARD)
            elif type(f) is JointTerm and f.joint == j and any(f.term is x for x in terms):
                mine.append(T_TERM + next(i for i, x in enumerate(terms) if f.term is x))
            else:
                raise Unsupported(f"torque law {type(f).__name__}")
        if codes is not None and mine != codes:
            raise Unsupported("joints whose torque sums differ")
        codes = mine
        ffs = c.feedforward
        if len(ffs) > 2 or any(type(f) is not OilDampingFF for f in ffs):
            raise Unsupported("servo feed-forward blocks")
        hc[j, S_KT], hc[j, S_NOD] = c.k_torque, len(ffs)
        for i, ff in enumerate(ffs):
            hc[j, S_OD1 + i] = ff.k_od
    z1 = np.zeros(nj)
    return (C_SERVO, np.zeros((nj, 8)), np.zeros((nj, 11)), np.zeros((nj, 3)), z1,
            np.zeros(0, np.int64), z1, False, (hc, np.array(codes, np.int64), tk, tdiv), desc)


def controller_arrays(controller, nj: int) -> tuple:
    """(kind, lp, cp, st, kd_lltc, parts, kd_law, has_grav, servo, the model's description
    or None) of a supported LimbController (see the module docstring)."""
    from jointlab.limbs.control import ChainGravity, LimbController
    from jointlab.limbs.vector import (
        LLTCJoints,
        TBVCJoints,
        _Broadcast,
        _Damping,
        _FeedForward,
        _Sum,
    )

    if type(controller) is not LimbController or len(controller.joints) != nj:
        raise Unsupported(f"controller {type(controller).__name__}")
    vec, terms = controller._vec, tuple(controller.terms)
    if vec is None:
        from jointlab.control.torque_servo import HydraulicTorqueServo

        if controller.joints and all(type(c) is HydraulicTorqueServo
                                     for c in controller.joints):
            return _servos(controller, nj)
        raise Unsupported(f"controller {type(controller).__name__} (not a vectorised "
                          "LimbController)")
    if terms and not (len(terms) == 1 and type(terms[0]) is ChainGravity):
        raise Unsupported(f"chain terms {[type(x).__name__ for x in terms]}")
    desc = terms[0].model.description if terms else None  # type: ignore[attr-defined]
    z1 = np.zeros(nj)
    if type(vec) is TBVCJoints:
        if vec.law is not None and not (type(vec.law) is _Broadcast
                                        and _gravity_term(vec.law.law, terms, nj)):
            raise Unsupported("a TBVC gravity law other than the chain gravity")
        return (C_TBVC, np.zeros((nj, 8)), vec.cp.copy(), vec.st.copy(), z1,
                np.zeros(0, np.int64), z1, vec.law is not None, _no_servo(nj), desc)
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
            np.array(parts, np.int64), kd, False, _no_servo(nj), desc)
