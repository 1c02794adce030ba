"""The hydraulic torque servo (paper 000 Fig. 2) and its valve feed-forward (Fig. 10)."""

from __future__ import annotations

from dataclasses import dataclass, field

from jointlab.control import laws
from jointlab.control.base import FeedForwardTorque, TorqueGains, TorqueLaw
from jointlab.errors import check_range
from jointlab.signals import Command, JointState, Reference


@dataclass(frozen=True)
class OilDampingFF:
    """Actuator-dynamics compensation V_FF = k_od theta_dot [valve units per rad/s]."""

    k_od: float

    def __post_init__(self) -> None:
        check_range("k_od", self.k_od, 0.0, 1e6)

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
        check_range("k_torque", self.k_torque, 0.0, 1e5)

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
                          self.torque.linearize(theta_op))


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
