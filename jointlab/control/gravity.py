"""Gravity compensation (paper 000 Fig. 7; paper 001 Sec. 2.1)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from jointlab.control import laws
from jointlab.control.base import TorqueGains
from jointlab.models import GravityModel
from jointlab.signals import JointState, Reference


@dataclass(frozen=True)
class GravityCompensation:
    """Torque law f(theta) [N m] from a ``GravityModel``."""

    model: GravityModel

    def torque(self, meas: JointState, ref: Reference) -> float:
        m = self.model
        return float(laws.gravity_support(m.c_sin, m.c_cos, m.c0, m.c_lin, meas.theta))

    def linearize(self, theta_op: float) -> TorqueGains:
        """d f/d theta at theta_op [rad]: f'(theta_op) [N m/rad] (feeds theta back positively)."""
        m = self.model
        return TorqueGains(float(m.c_sin * math.cos(theta_op) - m.c_cos * math.sin(theta_op)
                                 + m.c_lin))
