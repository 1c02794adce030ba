"""Control laws as small composable blocks."""

from jointlab.control.base import Controller, FeedForwardTorque, TorqueGains, TorqueLaw, TorqueSum
from jointlab.control.gravity import GravityCompensation
from jointlab.control.impedance import PositionVelocity
from jointlab.control.lltc import LowLevelTorqueControl, PITorqueLoop
from jointlab.control.tbvc import TBVC, ActiveDamping
from jointlab.control.torque_servo import HydraulicTorqueServo, OilDampingFF, ServoGains

__all__ = ["Controller", "FeedForwardTorque", "GravityCompensation", "HydraulicTorqueServo",
           "OilDampingFF", "PositionVelocity", "TorqueLaw", "TorqueSum"]
__all__ += ["TBVC", "ActiveDamping", "LowLevelTorqueControl", "PITorqueLoop"]
__all__ += ["ServoGains", "TorqueGains"]
