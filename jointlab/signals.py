"""Small frozen records passed between plants, controllers and the loop.

All fields are SI: angles in rad, velocities in rad/s, accelerations in rad/s^2,
torques in N m. Fields may be floats or numpy arrays with a leading batch axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeAlias

if TYPE_CHECKING:  # for annotations only: importing this module does not import numpy
    import numpy as np

    #: a field's value: a float, or an array with a leading batch axis (e.g. a trajectory
    #: sampled at a time array)
    Value: TypeAlias = float | np.ndarray


@dataclass(frozen=True, slots=True)
class JointState:
    """Measured joint state.

    theta: joint angle [rad]; theta_dot: joint velocity [rad/s];
    tau: measured joint (actuator) torque [N m].
    """

    theta: float
    theta_dot: float
    tau: float


@dataclass(frozen=True, slots=True)
class StartState:
    """The true state a run starts from: theta [rad], theta_dot [rad/s] and the actuator
    torque tau [N m], where tau None means the torque that holds the limb at theta."""

    theta: float = 0.0
    theta_dot: float = 0.0
    tau: float | None = None


#: what a run's ``x0`` may be: a full joint state or a start state (tau None: holding)
Start: TypeAlias = "JointState | StartState"


@dataclass(frozen=True, slots=True)
class Reference:
    """Set point for one control period.

    theta [rad], theta_dot [rad/s], theta_ddot [rad/s^2], tau_ff feed-forward torque [N m].
    """

    theta: Value = 0.0
    theta_dot: Value = 0.0
    theta_ddot: Value = 0.0
    tau_ff: Value = 0.0


@dataclass(frozen=True, slots=True)
class Command:
    """Controller output for one period.

    u: actuator command in the plant's command units (hydraulic: valve command in
    controller units; electric: motor current set point [A]);
    tau_des: the torque the controller asked of its torque loop [N m] (for logs).
    """

    u: float
    tau_des: float = 0.0
