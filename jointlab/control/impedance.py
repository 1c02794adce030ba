"""Position/velocity control with feed-forward torque (paper 000 Fig. 16)."""

from __future__ import annotations

from dataclasses import dataclass

from jointlab.control import laws
from jointlab.control.base import TorqueGains
from jointlab.errors import check_range
from jointlab.signals import JointState, Reference

#: allowed k_pos [N m/rad] and k_vel [N m s/rad] (the block and the --set keys)
K_POS_RANGE = (0.0, 1e6)
K_VEL_RANGE = (0.0, 1e5)


@dataclass(frozen=True)
class PositionVelocity:
    """tau = k_pos (theta_ref - theta) + k_vel (theta_dot_ref - theta_dot) + tau_ff.

    k_pos [N m/rad], k_vel [N m s/rad]; ref.tau_ff is the feed-forward torque [N m].
    """

    k_pos: float
    k_vel: float

    def __post_init__(self) -> None:
        check_range("k_pos", self.k_pos, *K_POS_RANGE)
        check_range("k_vel", self.k_vel, *K_VEL_RANGE)

    def torque(self, meas: JointState, ref: Reference) -> float:
        return laws.position_velocity(self.k_pos, self.k_vel, ref.theta, meas.theta,
                                      ref.theta_dot, meas.theta_dot, ref.tau_ff)

    def linearize(self, theta_op: float) -> TorqueGains:
        """d tau/d[theta, theta_dot, tau] = (-k_pos, -k_vel, 0); a position loop if a gain > 0."""
        return TorqueGains(-self.k_pos, -self.k_vel, 0.0, self.k_pos > 0 or self.k_vel > 0)
