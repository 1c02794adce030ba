"""Per-joint stacks of the project's blocks, with the chain terms summed in as blocks.

A ``LimbController`` holds one controller per joint (``LowLevelTorqueControl``, ``TBVC``,
``HydraulicTorqueServo``, ``DirectTorque``: the blocks of ``jointlab.control``) and the chain
terms: vector torque laws over the whole limb computed from the controller's own model
(``ChainModel``: Pinocchio on the nominal description), once per period:

* ``ChainGravity``: g(q) [N m], the chain form of the single joint's gravity block;
* ``InertiaFeedForward``: M(q) q_ddot_ref [N m], the chain form of the paper's I * acc;
* ``CoriolisFeedForward``: C(q, q_dot_ref) q_dot_ref [N m], what a single joint does not have;
* ``CartesianForce``: J(q)^T F for a force F [N] at a point of a link.

Each joint's torque law sums ``JointTerm(term, j)`` (element j of a term) with its own laws
(``TorqueSum``), so a chain term is one more block in the sum, not a flag. Measurements and
references carry a leading joint axis; each joint's block sees its own scalars.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from jointlab.control.base import Controller, TorqueLaw
from jointlab.control.lltc import (
    DEFAULT_KDT_AS_PER_NM,
    DEFAULT_KFF_A_PER_NM,
    DEFAULT_KI_A_PER_NMS,
    DEFAULT_KP_A_PER_NM,
    LowLevelTorqueControl,
    PITorqueLoop,
)
from jointlab.control.torque_servo import HydraulicTorqueServo, OilDampingFF
from jointlab.limbs.actuators import Actuator, ElectricActuator, HydraulicActuator
from jointlab.limbs.model import ChainModel
from jointlab.limbs.terms import ChainTerm, joint_references
from jointlab.signals import Command, JointState, Reference

#: the paper's torque servo gain [valve units/N m] (paper 000, Sec. III)
HYDRAULIC_K_TORQUE = 90.0


@dataclass
class ChainGravity(ChainTerm):
    """g(theta) of the controller's model at the measured angles [N m]."""

    model: ChainModel
    value: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def update(self, meas: JointState, ref: Reference) -> None:
        self.value = self.model.gravity(np.asarray(meas.theta))


@dataclass
class InertiaFeedForward(ChainTerm):
    """M(theta) theta_ddot_ref of the controller's model [N m] (measured angles, reference
    accelerations [rad/s^2])."""

    model: ChainModel
    value: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def update(self, meas: JointState, ref: Reference) -> None:
        M = self.model.mass_matrix(np.asarray(meas.theta))
        self.value = M @ np.asarray(ref.theta_ddot, float)


@dataclass
class CoriolisFeedForward(ChainTerm):
    """C(theta, theta_dot_ref) theta_dot_ref of the controller's model [N m]: the centrifugal
    and Coriolis torques of the reference velocities [rad/s] (RNEA less gravity)."""

    model: ChainModel
    value: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def update(self, meas: JointState, ref: Reference) -> None:
        qd = np.asarray(ref.theta_dot, float)
        self.value = (self.model.inverse_dynamics(np.asarray(meas.theta), qd, np.zeros_like(qd))
                      - self.model.gravity(np.asarray(meas.theta)))


@dataclass
class CartesianForce(ChainTerm):
    """J(theta)^T F [N m]: the joint torques that push with force ``force_n`` [N] (world
    axes) at ``offset`` [m] in ``link``'s frame, from the controller's model."""

    model: ChainModel
    link: str
    offset: tuple[float, float, float]
    force_n: tuple[float, float, float]
    value: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def update(self, meas: JointState, ref: Reference) -> None:
        J = self.model.jacobian(self.link, np.asarray(self.offset),
                                   np.asarray(meas.theta))
        self.value = J.T @ np.asarray(self.force_n, float)


@dataclass
class ServoCompensated(ChainTerm):
    """A chain term divided by each joint's torque-servo DC gain (``servo_dc_gain``: the
    controller's model of its own servo, e.g. the paper's P servo against leakage, 0.92), so
    that the joint delivers the term's torque in steady state [N m]."""

    term: ChainTerm
    dc_gain: np.ndarray
    value: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def update(self, meas, ref) -> None:
        self.term.update(meas, ref)
        self.value = self.term.value / self.dc_gain


@dataclass(frozen=True)
class DirectTorque:
    """The controller of an ideal torque source: u = tau_des = the torque law [N m]."""

    torque: TorqueLaw

    def reset(self) -> None:
        """Stateless."""

    def step(self, meas: JointState, ref: Reference) -> Command:
        tau = float(self.torque.torque(meas, ref))
        return Command(u=tau, tau_des=tau)


@dataclass
class LimbController:
    """One controller per joint plus the chain terms their torque laws read.

    ``step(meas, ref)`` with (n,) fields: the terms are updated from the whole limb, then each
    joint's controller steps on its own scalars; returns a ``Command`` of (n,) arrays. When
    every joint runs the same torque loop (all ``LowLevelTorqueControl`` or all ``TBVC``),
    one call steps all joints (``jointlab.limbs.vector``: the blocks' own cores over the
    joint axis, the same numbers); the loops' state then lives here, not in ``joints``.
    """

    joints: tuple[Controller, ...]
    terms: tuple[ChainTerm, ...] = ()
    vectorised: bool = True
    _vec: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.vectorised:
            from jointlab.limbs.vector import vector_stack

            self._vec = vector_stack(self.joints)

    def reset(self) -> None:
        """Every joint's controller reset."""
        for c in self.joints:
            c.reset()
        if self._vec is not None:
            self._vec.reset()

    def step(self, meas: JointState, ref: Reference) -> Command:
        for t in self.terms:
            t.update(meas, ref)
        if self._vec is not None:
            return self._vec.step(meas, ref)
        n = len(self.joints)
        u, tau_des = np.empty(n), np.empty(n)
        th, om, tq = (np.asarray(x, float).tolist() for x in (meas.theta, meas.theta_dot,
                                                               meas.tau))
        r = joint_references(ref, n)
        for j, c in enumerate(self.joints):
            cmd = c.step(JointState(th[j], om[j], tq[j]),
                         Reference(r[0][j], r[1][j], r[2][j], r[3][j]))
            u[j], tau_des[j] = cmd.u, cmd.tau_des
        return Command(u=u, tau_des=tau_des)  # type: ignore[arg-type]


def joint_stack(actuator: Actuator, torque: TorqueLaw, dt: float, k_d: float = 0.0
                ) -> Controller:
    """The torque loop of one joint's family around the torque law ``torque`` [N m]:

    electric: ``LowLevelTorqueControl`` (PI + feed-forward 1 / (N k_t), the elbow's tuned
    gains scaled by the joint's N k_t so the loop gain in torque units is the elbow's);
    hydraulic: the paper's P torque servo (K_torque 90) with the K_od feed-forward that
    cancels the joint's velocity term; ideal: the torque itself. ``k_d`` [N m s/rad]: the
    active damping inside ``torque``, for the LLTC's k_d-adaptive gains.
    """
    if isinstance(actuator, ElectricActuator):
        return LowLevelTorqueControl(loop=electric_loop(actuator, dt), torque=torque, k_d=k_d)
    if isinstance(actuator, HydraulicActuator):
        hp = actuator.params
        return HydraulicTorqueServo(HYDRAULIC_K_TORQUE, torque,
                                    (OilDampingFF(hp.a2d3_nm_per_rad / hp.ak_ctrl_nm_per_s),))
    return DirectTorque(torque)


def electric_loop(actuator: ElectricActuator, dt: float) -> PITorqueLoop:
    """The LLTC of an electric joint: its own gains (the actuator map's ``lltc``), else the
    tuned elbow gains times (N k_t)_elbow / (N k_t)."""
    p = actuator.params
    if actuator.lltc is not None:
        kp, ki, kdt = actuator.lltc
        return PITorqueLoop(kp=kp, ki=ki, i_max=p.current_max_a, dt=dt,
                            k_ff=1.0 / p.torque_per_amp_nm_per_a, kdt=kdt)
    s = DEFAULT_KFF_A_PER_NM * p.torque_per_amp_nm_per_a  # 1 for the elbow's actuator
    return PITorqueLoop(kp=DEFAULT_KP_A_PER_NM / s, ki=DEFAULT_KI_A_PER_NMS / s,
                        i_max=p.current_max_a, dt=dt, k_ff=1.0 / p.torque_per_amp_nm_per_a,
                        kdt=DEFAULT_KDT_AS_PER_NM / s)


def servo_dc_gain(actuator: Actuator) -> float:
    """Steady-state tau / tau_des of the joint's torque loop [-] (hydraulic: the P servo
    against leakage; electric and ideal: 1, an integral or no loop)."""
    if isinstance(actuator, HydraulicActuator):
        return actuator.params.servo_dc_gain(HYDRAULIC_K_TORQUE)
    return 1.0
