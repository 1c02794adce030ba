"""All joints of a ``LimbController`` in one call: the per-joint blocks over the joint axis.

``vector_stack(controllers)`` gives, when every joint runs the same torque loop, an object
whose ``step(meas, ref)`` is the per-joint loop's ``step`` for all joints at once, with the
same numbers:

* the torque laws (``TorqueSum`` of ``JointTerm``, ``FeedForwardTorque``, ``ActiveDamping``,
  ``PositionVelocity``, the same law type at each joint) evaluated on (n,) arrays through
  the laws' own cores (``jointlab.control.laws``, written for floats or arrays) with the
  per-joint parameters as arrays; any other law is evaluated joint by joint, as before;
* the torque loops (``LowLevelTorqueControl``: ``lltc.lltc_update``; ``TBVC``:
  ``tbvc.tbvc_update``) compiled once and run over the joints in one call
  (``jointlab.dynamics.joints``).

Parameters are read once, at construction (the blocks are frozen or not changed while a run
goes); the state is preallocated and advanced in place.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from jointlab.control import laws
from jointlab.control.base import FeedForwardTorque, TorqueSum
from jointlab.control.impedance import PositionVelocity
from jointlab.control.lltc import LowLevelTorqueControl
from jointlab.control.tbvc import TBVC, ActiveDamping
from jointlab.dynamics import joints as fl
from jointlab.limbs.terms import JointTerm, joint_references
from jointlab.signals import Command, JointState, Reference

VectorLaw = Callable[[JointState, Reference], Any]


class _Gather:
    """Elements ``idx`` of a chain term's value [N m] (``JointTerm`` at every joint)."""

    def __init__(self, term: Any, idx: np.ndarray) -> None:
        self.term, self.idx = term, idx

    def __call__(self, m: JointState, r: Reference) -> Any:
        return self.term.value[self.idx]


class _FeedForward:
    """``FeedForwardTorque`` at every joint: ref.tau_ff [N m]."""

    def __call__(self, m: JointState, r: Reference) -> Any:
        return r.tau_ff


class _Damping:
    """``ActiveDamping`` at every joint: ``laws.active_damping`` with (n,) k_d."""

    def __init__(self, kd: np.ndarray) -> None:
        self.kd = kd

    def __call__(self, m: JointState, r: Reference) -> Any:
        return laws.active_damping(0.0, self.kd, m.theta_dot)


class _PositionVelocity:
    """``PositionVelocity`` at every joint: ``laws.position_velocity`` with (n,) gains."""

    def __init__(self, kp: np.ndarray, kv: np.ndarray) -> None:
        self.kp, self.kv = kp, kv

    def __call__(self, m: JointState, r: Reference) -> Any:
        return laws.position_velocity(self.kp, self.kv, r.theta, m.theta, r.theta_dot,
                                      m.theta_dot, r.tau_ff)


class _Sum:
    """``TorqueSum`` at every joint, in its order: 0.0 + law 1 + law 2 ..."""

    def __init__(self, parts: list) -> None:
        self.parts = parts

    def __call__(self, m: JointState, r: Reference) -> Any:
        acc: Any = 0.0
        for f in self.parts:
            acc = acc + f(m, r)
        return acc


def _stacked(ls: Sequence[Any]) -> VectorLaw | None:
    """The laws ``ls`` (one per joint, all of one type) as one law over (n,) arrays, or None
    where the type has no array form here. (Objects, not closures: a deep copy of the
    controller copies the terms they read.)"""
    t = type(ls[0])
    if any(type(x) is not t for x in ls):
        return None
    if t is JointTerm and all(x.term is ls[0].term for x in ls):
        return _Gather(ls[0].term, np.array([x.joint for x in ls]))
    if t is FeedForwardTorque:
        return _FeedForward()
    if t is ActiveDamping:
        return _Damping(np.array([x.k_d for x in ls], float))
    if t is PositionVelocity:
        return _PositionVelocity(np.array([x.k_pos for x in ls], float),
                                 np.array([x.k_vel for x in ls], float))
    if t is TorqueSum and len({len(x.laws) for x in ls}) == 1:
        parts = [_stacked([x.laws[k] for x in ls]) for k in range(len(ls[0].laws))]
        return None if any(f is None for f in parts) else _Sum(parts)
    return None


class _Broadcast:
    """An array-form law's result as a fresh (n,) array [N m]."""

    def __init__(self, law: VectorLaw, n: int) -> None:
        self.law, self.n = law, n

    def __call__(self, m: JointState, r: Reference) -> np.ndarray:
        out = self.law(m, r)
        if type(out) is np.ndarray and out.shape == (self.n,):
            return out.copy()  # never a view of the reference or of a term
        return np.array(np.broadcast_to(out, (self.n,)), float)


class _PerJoint:
    """Each joint's law on its own scalars, as the per-joint path evaluates it [N m]."""

    def __init__(self, ls: Sequence[Any]) -> None:
        self.laws = list(ls)

    def __call__(self, m: JointState, r: Reference) -> np.ndarray:
        n = len(self.laws)
        th, om, tq = (np.asarray(x, float).tolist() for x in (m.theta, m.theta_dot, m.tau))
        rr = joint_references(r, n)
        return np.array([float(law.torque(JointState(th[j], om[j], tq[j]),
                                          Reference(rr[0][j], rr[1][j], rr[2][j], rr[3][j])))
                         for j, law in enumerate(self.laws)])


def vector_law(ls: Sequence[Any]) -> Callable[[JointState, Reference], np.ndarray]:
    """The torque laws ``ls`` of the n joints as one function of (n,) measurements and
    references giving the (n,) torques [N m]: array form where ``_stacked`` has one, else each
    joint's law on its own scalars."""
    f = _stacked(ls)
    return _PerJoint(ls) if f is None else _Broadcast(f, len(ls))


def _vec(x: Any, n: int) -> np.ndarray:
    """x as a contiguous (n,) float array (itself when it is one already)."""
    if type(x) is np.ndarray and x.shape == (n,) and x.dtype == np.float64 \
            and x.flags.c_contiguous:
        return x
    return np.ascontiguousarray(np.broadcast_to(np.asarray(x, float), (n,)))


def _arrays(meas: JointState, ref: Reference, n: int) -> tuple[JointState, Reference]:
    """The measurement and the reference as (n,) float arrays (scalars broadcast)."""
    m = JointState(_vec(meas.theta, n), _vec(meas.theta_dot, n),  # type: ignore[arg-type]
                   _vec(meas.tau, n))  # type: ignore[arg-type]
    r = Reference(_vec(ref.theta, n), _vec(ref.theta_dot, n), _vec(ref.theta_ddot, n),
                  _vec(ref.tau_ff, n))
    return m, r


class LLTCJoints:
    """n ``LowLevelTorqueControl`` blocks as one (see the module docstring)."""

    def __init__(self, ctrls: Sequence[LowLevelTorqueControl]) -> None:
        self.n = len(ctrls)
        self.lp = np.array([[c.loop.kp, c.loop.ki, c.loop.i_max, c.loop.dt, c.loop.kd_ref,
                             c.loop.k_ff, c.loop.kdt, c.loop.rate_alpha] for c in ctrls])
        self.k_d = np.array([c.k_d for c in ctrls], float)
        self.law = vector_law([c.torque for c in ctrls])
        self.st = np.empty((self.n, 3))
        self.reset()

    def reset(self) -> None:
        """No integral, no torque seen yet (``LLTCState()``), at every joint."""
        self.st[:] = (0.0, math.nan, 0.0)

    def step(self, meas: JointState, ref: Reference) -> Command:
        m, r = _arrays(meas, ref, self.n)
        tau_des = self.law(m, r)
        u = np.empty(self.n)
        fl.lltc_joints(self.lp, self.st, tau_des - m.tau, self.k_d, tau_des, m.tau, u)
        if not fl.all_finite(m.theta, m.theta_dot, m.tau):
            # as the block: zero current and the reset state at that joint
            bad = ~(np.isfinite(m.theta) & np.isfinite(m.theta_dot) & np.isfinite(m.tau))
            u[bad], tau_des[bad] = 0.0, 0.0
            self.st[bad] = (0.0, math.nan, 0.0)
        return Command(u=u, tau_des=tau_des)  # type: ignore[arg-type]


class TBVCJoints:
    """n ``TBVC`` blocks as one (see the module docstring); ``k_d`` [N m s/rad] holds each
    joint's k_d of the last step."""

    def __init__(self, ctrls: Sequence[TBVC]) -> None:
        self.n = len(ctrls)
        self.cp = np.array([c.vector() for c in ctrls])
        grav = [c.gravity for c in ctrls]
        self.law = None if grav[0] is None else vector_law(grav)
        self.st = np.empty((self.n, 3))
        self.k_d = np.zeros(self.n)
        self.reset()

    def reset(self) -> None:
        """``TBVCState()`` at every joint."""
        self.st[:] = (0.0, math.nan, 0.0)
        self.k_d[:] = 0.0

    def step(self, meas: JointState, ref: Reference) -> Command:
        m, r = _arrays(meas, ref, self.n)
        if self.law is None:
            tau_gm = np.zeros(self.n)
        else:
            tau_gm = np.where(np.isfinite(m.theta), self.law(m, r), 0.0)
        u, tau_ref = np.empty(self.n), np.empty(self.n)
        fl.tbvc_joints(self.cp, self.st, tau_gm, m.theta, m.theta_dot, m.tau,
                       r.theta_dot, r.tau_ff, u, tau_ref, self.k_d)
        return Command(u=u, tau_des=tau_ref)  # type: ignore[arg-type]


def vector_stack(ctrls: Sequence[Any]) -> LLTCJoints | TBVCJoints | None:
    """All joints as one block if they run the same torque loop, else None (the per-joint
    path)."""
    if ctrls and all(type(c) is LowLevelTorqueControl for c in ctrls):
        return LLTCJoints(ctrls)
    if ctrls and all(type(c) is TBVC for c in ctrls) and (
            all(c.gravity is None for c in ctrls) or all(c.gravity is not None for c in ctrls)):
        return TBVCJoints(ctrls)
    return None
