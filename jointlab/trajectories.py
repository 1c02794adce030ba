"""Reference trajectories: pure functions of time.

Each trajectory has ``sample(t) -> Reference`` of arrays for a time array t [s]: theta [rad],
theta_dot [rad/s], theta_ddot [rad/s^2], tau_ff [N m]. Calling it on a float gives floats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from jointlab.errors import JointlabError, check_range
from jointlab.signals import Reference


def _zeros(t: np.ndarray) -> np.ndarray:
    return np.zeros_like(np.asarray(t, dtype=float))


@dataclass(frozen=True)
class Hold:
    """Constant position theta [rad] and constant desired torque tau_ff [N m]."""

    theta: float = 0.0
    tau_ff: float = 0.0

    def sample(self, t: np.ndarray) -> Reference:
        z = _zeros(t)
        return Reference(z + self.theta, z, z, z + self.tau_ff)


@dataclass(frozen=True)
class Steps:
    """Piecewise-constant position: ``values[i]`` [rad] from ``times[i]`` [s] on."""

    times: tuple[float, ...]
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.times) != len(self.values) or not self.times:
            raise JointlabError("Steps: times and values must be non-empty and equally long")
        if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise JointlabError("Steps: times must increase")

    def sample(self, t: np.ndarray) -> Reference:
        t = np.asarray(t, dtype=float)
        idx = np.searchsorted(np.asarray(self.times), t, side="right") - 1
        vals = np.asarray(self.values, dtype=float)
        theta = np.where(idx >= 0, vals[np.clip(idx, 0, None)], vals[0])
        z = _zeros(t)
        return Reference(theta, z, z, z)


def quintic_coefficients(theta0: float, theta1: float, duration: float) -> np.ndarray:
    """Coefficients c0..c5 of the fifth-order polynomial from theta0 to theta1 [rad] in
    ``duration`` [s] with zero boundary velocity and acceleration."""
    check_range("duration", duration, 0.0, 1e6, lo_open=True)
    d = theta1 - theta0
    T = duration
    return np.array([theta0, 0.0, 0.0, 10 * d / T**3, -15 * d / T**4, 6 * d / T**5])


@dataclass(frozen=True)
class Quintic:
    """Fifth-order move theta0 -> theta1 [rad] over [t0, t0 + duration] [s] (Fig. 19).

    tau_ff = inertia * theta_ddot [N m] (inertia [kg m^2]; 0 for no feed-forward).
    Before t0 it holds theta0, after the move theta1.
    """

    theta0: float
    theta1: float
    duration: float
    t0: float = 0.0
    inertia: float = 0.0

    def __post_init__(self) -> None:
        check_range("duration", self.duration, 0.0, 1e6, lo_open=True)
        check_range("inertia", self.inertia, 0.0, 1e6)

    def sample(self, t: np.ndarray) -> Reference:
        c = quintic_coefficients(self.theta0, self.theta1, self.duration)
        s = np.clip(np.asarray(t, dtype=float) - self.t0, 0.0, self.duration)
        theta = c[0] + s**3 * (c[3] + s * (c[4] + s * c[5]))
        theta_dot = s**2 * (3 * c[3] + s * (4 * c[4] + 5 * s * c[5]))
        theta_ddot = s * (6 * c[3] + s * (12 * c[4] + 20 * s * c[5]))
        return Reference(theta, theta_dot, theta_ddot, self.inertia * theta_ddot)


@dataclass(frozen=True)
class TorqueProfile:
    """Desired torque only: tau_ff(t) piecewise constant, ``values[i]`` [N m] from
    ``times[i]`` [s]; position set point ``theta`` [rad] (used by position loops only)."""

    times: tuple[float, ...]
    values: tuple[float, ...]
    theta: float = 0.0

    def sample(self, t: np.ndarray) -> Reference:
        steps = Steps(self.times, self.values).sample(t)
        z = _zeros(t)
        return Reference(z + self.theta, z, z, steps.theta)


@dataclass(frozen=True)
class VelocityPasses:
    """Constant-velocity passes theta_lo -> theta_hi -> theta_lo [rad] at each speed of
    ``speeds`` [rad/s] (for friction identification): trapezoidal velocity with acceleration
    ``accel`` [rad/s^2] at each end, ``dwell`` [s] at rest before and after each pass;
    holds theta_lo before and after. Sampled on a grid of ``dt`` [s], linear in between;
    ``duration`` [s] is the whole profile's length."""

    theta_lo: float
    theta_hi: float
    speeds: tuple[float, ...]
    accel: float
    dwell: float = 0.3
    dt: float = 1e-3
    # set by __post_init__: the profile on its grid
    _grid: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_range("accel_rad_s2", self.accel, 0.0, 1e4, lo_open=True)
        check_range("dwell", self.dwell, 0.0, 1e3)
        check_range("dt", self.dt, 1e-6, 1.0)
        if not self.theta_hi > self.theta_lo:
            raise JointlabError(f"theta_hi_rad={self.theta_hi:g} must be above theta_lo_rad="
                                f"{self.theta_lo:g}")
        if not self.speeds:
            raise JointlabError("speeds_rad_s: give at least one speed")
        span, a, dt = self.theta_hi - self.theta_lo, self.accel, self.dt
        rest = np.zeros(int(round(self.dwell / dt)))
        parts = [rest]
        for v in self.speeds:
            check_range("speeds_rad_s", v, 0.0, 100.0, lo_open=True)
            if v * v / a > span:
                raise JointlabError(f"speed {v:g} rad/s does not reach its cruise within "
                                    f"{span:g} rad at accel_rad_s2={a:g}; allowed speeds up "
                                    f"to {math.sqrt(a * span):.3g} rad/s")
            t_pass = 2 * v / a + (span - v * v / a) / v
            t = (np.arange(int(round(t_pass / dt))) + 0.5) * dt
            prof = np.minimum(np.minimum(a * t, v), a * (t_pass - t))
            prof *= span / (np.sum(prof) * dt)  # each pass covers the span exactly
            parts += [prof, rest, -prof, rest]
        vel = np.append(np.concatenate(parts), 0.0)
        theta = self.theta_lo + np.concatenate([[0.0], np.cumsum(vel[:-1]) * dt])
        acc = np.append(np.diff(vel) / dt, 0.0)
        object.__setattr__(self, "_grid", np.vstack([theta, vel, acc]))

    @property
    def duration(self) -> float:
        """Length of the profile [s]."""
        return (self._grid.shape[1] - 1) * self.dt

    def sample(self, t: np.ndarray) -> Reference:
        tt = np.asarray(t, dtype=float)
        grid_t = np.arange(self._grid.shape[1]) * self.dt
        th, om, acc = (np.interp(tt, grid_t, row) for row in self._grid)
        if tt.ndim == 0:
            return Reference(float(th), float(om), float(acc), 0.0)
        return Reference(th, om, acc, _zeros(tt))
