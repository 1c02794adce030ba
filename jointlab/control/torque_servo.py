"""The hydraulic torque servo (paper 000 Fig. 2) and its valve feed-forward (Fig. 10)."""

from __future__ import annotations

from dataclasses import dataclass, field

from jointlab.control import laws
from jointlab.control.base import FeedForwardTorque, TorqueGains, TorqueLaw, linearize_law
from jointlab.control.laws import gravity_support, oil_damping_ff, position_velocity, torque_servo
from jointlab.errors import check_range
from jointlab.signals import Command, JointState, Reference

#: allowed k_torque [valve units/(N m)] and k_od [valve units/(rad/s)] (blocks and --set keys)
K_TORQUE_RANGE = (0.0, 1e4)
K_OD_RANGE = (0.0, 1e5)


@dataclass(frozen=True)
class OilDampingFF:
    """Actuator-dynamics compensation V_FF = k_od theta_dot [valve units per rad/s]."""

    k_od: float

    def __post_init__(self) -> None:
        check_range("k_od", self.k_od, *K_OD_RANGE)

    def valve(self, meas: JointState, ref: Reference) -> float:
        return laws.oil_damping_ff(self.k_od, meas.theta_dot)

    def linearize(self, theta_op: float) -> tuple[float, float, float]:
        """du/d[theta, theta_dot, tau] = (0, k_od, 0) [valve units per rad, rad/s, N m]."""
        return (0.0, self.k_od, 0.0)


@dataclass(frozen=True)
class HydraulicTorqueServo:
    """u = k_torque (tau_des - tau) + sum of valve feed-forwards; tau_des from a torque law.

    k_torque in valve units per N m. With ``torque=FeedForwardTorque()`` this is Fig. 2;
    with gravity compensation Fig. 7; with ``OilDampingFF`` Fig. 10 / 13; with a
    ``PositionVelocity`` in the torque sum Fig. 16 feeding Fig. 13.
    """

    k_torque: float
    torque: TorqueLaw = field(default_factory=FeedForwardTorque)
    feedforward: tuple[OilDampingFF, ...] = ()

    def __post_init__(self) -> None:
        check_range("k_torque", self.k_torque, *K_TORQUE_RANGE)

    def initial_state(self) -> None:
        """Stateless: the state is None."""
        return None

    def update(self, state: None, meas: JointState, ref: Reference) -> tuple[None, Command]:
        """``step`` in the explicit-state form (the state stays None)."""
        return None, self.step(meas, ref)

    def reset(self) -> None:
        """Stateless: nothing to clear."""

    def step(self, meas: JointState, ref: Reference) -> Command:
        tau_des = self.torque.torque(meas, ref)
        u = laws.torque_servo(self.k_torque, tau_des, meas.tau)
        for ff in self.feedforward:
            u += ff.valve(meas, ref)
        return Command(u=float(u), tau_des=float(tau_des))

    def linearize(self, theta_op: float) -> ServoGains:
        """The servo's gains about the operating angle theta_op [rad] (``ServoGains``)."""
        ff = (0.0, 0.0, 0.0)
        for f in self.feedforward:
            g = f.linearize(theta_op)
            ff = (ff[0] + g[0], ff[1] + g[1], ff[2] + g[2])
        return ServoGains(self.k_torque, (0.0, 0.0, -self.k_torque), ff,
                          linearize_law(self.torque, theta_op))


@dataclass(frozen=True)
class ServoGains:
    """``HydraulicTorqueServo`` linearised: u = k_tau_des tau_des + (servo + feedforward) . y
    with y = [theta, theta_dot, tau] and tau_des = torque . y (+ reference terms).

    k_tau_des [valve units/N m]; servo: the P servo's own gains (0, 0, -k_torque); feedforward:
    the valve feed-forwards' (K_od on theta_dot) [valve units per rad, rad/s, N m]; torque:
    the torque law's ``TorqueGains``.
    """

    k_tau_des: float
    servo: tuple[float, float, float]
    feedforward: tuple[float, float, float]
    torque: TorqueGains

# -- the stack as one numeric core (what the compiled loops and the lanes path run) ----------
#: controller vector of a ``HydraulicTorqueServo`` stack (``jointlab.fast.hydraulic``):
#: k_torque; the weights (0, 1, ...) of the feed-forward, position/velocity and gravity laws;
#: k_pos, k_vel; gravity c_sin, c_cos, c0, c_lin; the weights of the first and second K_od
#: feed-forward and their k_od
(C_KT, C_WFF, C_WPV, C_WG, C_KPOS, C_KVEL, C_GS, C_GC, C_G0, C_GL, C_WOD1, C_WOD2, C_OD1,
 C_OD2) = range(14)
N_CTRL = 14


def servo_stack(k_torque, w_ff, w_pv, w_g, k_pos, k_vel, c_sin, c_cos, c0, c_lin, w_od1, w_od2,
                k_od1, k_od2, theta, theta_dot, tau, theta_ref, theta_dot_ref, tau_ff):
    """The hydraulic stack (Figs. 2, 7, 10, 13, 16) on scalars: tau_des = w_ff tau_ff + w_pv
    PositionVelocity + w_g GravityCompensation [N m], u = K_torque (tau_des - tau) + w_od1
    K_od1 theta_dot + w_od2 K_od2 theta_dot [valve units]. Returns (u, tau_des).

    Branch-free: with 0/1 weights it is, for finite values, exactly ``HydraulicTorqueServo``
    with those laws summed in the order feed-forward, position/velocity, gravity (0 x = 0,
    1 x = x; the sum starts at 0.0 as ``TorqueSum``'s does), and LLVM shares the gravity
    law's sin(theta) with the plant's.
    """
    tau_des = (0.0 + w_ff * tau_ff
               + w_pv * position_velocity(k_pos, k_vel, theta_ref, theta, theta_dot_ref,
                                          theta_dot, tau_ff)
               + w_g * gravity_support(c_sin, c_cos, c0, c_lin, theta))
    u = torque_servo(k_torque, tau_des, tau)
    u = u + w_od1 * oil_damping_ff(k_od1, theta_dot) + w_od2 * oil_damping_ff(k_od2, theta_dot)
    return u, tau_des


def servo_command(cp, theta, theta_dot, tau, theta_ref, theta_dot_ref, tau_ff):
    """``servo_stack`` on a controller vector ``cp`` (layout C_*): returns (u, tau_des)."""
    return servo_stack(cp[C_KT], cp[C_WFF], cp[C_WPV], cp[C_WG], cp[C_KPOS], cp[C_KVEL],
                       cp[C_GS], cp[C_GC], cp[C_G0], cp[C_GL], cp[C_WOD1], cp[C_WOD2],
                       cp[C_OD1], cp[C_OD2], theta, theta_dot, tau, theta_ref, theta_dot_ref,
                       tau_ff)
