"""External torques on the limb [N m]: pushes, hands, contacts.

A disturbance has ``torque(t, state) -> N m`` (t [s], the plant's true JointState) and
``reset()``. They may keep state (a hand that lets go stays gone).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from jointlab.errors import check_range
from jointlab.signals import JointState


@dataclass(frozen=True)
class NoDisturbance:
    """Zero external torque."""

    def reset(self) -> None:
        """Stateless."""

    def torque(self, t: float, state: JointState) -> float:
        return 0.0


@dataclass(frozen=True)
class TorqueSteps:
    """Piecewise-constant external torque: ``values[i]`` [N m] from ``times[i]`` [s] on,
    zero before the first time (a push is two steps: on, then 0)."""

    times: tuple[float, ...]
    values: tuple[float, ...]

    def reset(self) -> None:
        """Stateless."""

    def torque(self, t: float, state: JointState) -> float:
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        return float(self.values[i]) if i >= 0 else 0.0


@dataclass(frozen=True)
class Hand:
    """A hand that holds the limb on a path theta_h(t) through a spring-damper, until
    ``release_s`` [s]: tau = k (theta_h - theta) + b (theta_dot_h - theta_dot).

    stiffness [N m/rad], damping [N m s/rad]; ``path(t) -> (theta_h, theta_dot_h)``.
    """

    path: Callable[[float], tuple[float, float]]
    stiffness: float = 3000.0
    damping: float = 150.0
    release_s: float = float("inf")

    def __post_init__(self) -> None:
        check_range("stiffness", self.stiffness, 0.0, 1e8)
        check_range("damping", self.damping, 0.0, 1e7)

    def reset(self) -> None:
        """Stateless."""

    def torque(self, t: float, state: JointState) -> float:
        if t >= self.release_s:
            return 0.0
        th, om = self.path(t)
        return spring_damper(self.stiffness, self.damping, th, om, state.theta,
                             state.theta_dot)


def spring_damper(k, b, theta_h, theta_dot_h, theta, theta_dot):
    """The hand's torque on the limb [N m]: k (theta_h - theta) + b (theta_dot_h - theta_dot),
    k [N m/rad], b [N m s/rad] (the compiled loops call this function too)."""
    return k * (theta_h - theta) + b * (theta_dot_h - theta_dot)


def hold_at(theta: float) -> Callable[[float], tuple[float, float]]:
    """A path that stays at theta [rad]."""
    return lambda t: (theta, 0.0)


def sine_path(center: float, amplitude: float, freq_hz: float,
              t_ramp: float = 0.0) -> Callable[[float], tuple[float, float]]:
    """theta_h = center + amplitude sin(2 pi f t) [rad], amplitude eased in over t_ramp [s]."""
    w = 2 * np.pi * freq_hz

    def path(t: float) -> tuple[float, float]:
        if t_ramp > 0 and t < t_ramp:
            s, ds = 0.5 - 0.5 * np.cos(np.pi * t / t_ramp), 0.5 * np.pi / t_ramp * np.sin(
                np.pi * t / t_ramp)
        else:
            s, ds = 1.0, 0.0
        return (center + amplitude * s * np.sin(w * t),
                amplitude * (s * w * np.cos(w * t) + ds * np.sin(w * t)))

    return path


@dataclass(frozen=True)
class Sum:
    """The sum of several disturbances [N m]."""

    parts: tuple

    def reset(self) -> None:
        for p in self.parts:
            p.reset()

    def torque(self, t: float, state: JointState) -> float:
        return sum(p.torque(t, state) for p in self.parts)
