"""The hydraulic torque servo (paper 000 Fig. 2) and its valve feed-forward (Fig. 10)."""

from __future__ import annotations

from dataclasses import dataclass, field

from jointlab.control import laws
from jointlab.control.base import FeedForwardTorque, TorqueLaw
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

    def reset(self) -> None:
        """Stateless: nothing to clear."""

    def step(self, meas: JointState, ref: Reference) -> Command:
        tau_des = self.torque.torque(meas, ref)
        u = laws.torque_servo(self.k_torque, tau_des, meas.tau)
        for ff in self.feedforward:
            u += ff.valve(meas, ref)
        return Command(u=float(u), tau_des=float(tau_des))
