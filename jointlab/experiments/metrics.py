"""Metrics computed from logs (pure functions of arrays; SI units)."""

from __future__ import annotations

import numpy as np


def step_metrics(t: np.ndarray, theta: np.ndarray, t_step: float, theta0: float,
                 theta1: float, band: float = 0.02) -> dict[str, float]:
    """Step-response metrics of theta [rad] for a step theta0 -> theta1 at t_step [s].

    t90_s: from the step until theta first reaches 90 % of it; overshoot: fraction of the step
    beyond theta1; settling_time_s: from the step until theta stays within ``band`` of the
    step around theta1; steady_error_rad: |theta1 - mean theta over the last 10 %|.
    """
    d = theta1 - theta0
    if d == 0:
        raise ValueError("step of zero size")
    m = t >= t_step
    tt, x = t[m] - t_step, (theta[m] - theta0) / d  # normalised 0 -> 1
    reached = np.nonzero(x >= 0.9)[0]
    t90 = float(tt[reached[0]]) if reached.size else float("nan")
    overshoot = float(max(0.0, x.max() - 1.0))
    outside = np.nonzero(np.abs(x - 1.0) > band)[0]
    settle = float(tt[outside[-1] + 1]) if outside.size and outside[-1] + 1 < len(tt) else (
        0.0 if not outside.size else float("nan"))
    tail = theta[m][-max(1, len(tt) // 10):]
    return {"t90_s": t90, "overshoot": overshoot, "settling_time_s": settle,
            "steady_error_rad": float(abs(theta1 - tail.mean()))}


def time_until_below(t: np.ndarray, x: np.ndarray, threshold: float) -> float:
    """Time [s] from t[0] after which |x| stays below threshold (t span if never)."""
    above = np.nonzero(np.abs(x) >= threshold)[0]
    if not above.size:
        return 0.0
    i = above[-1]
    return float(t[i] - t[0]) if i + 1 < len(t) else float(t[-1] - t[0])


def rms(x: np.ndarray) -> float:
    """Root mean square."""
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope dy/dx."""
    A = np.column_stack([x, np.ones_like(x)])
    return float(np.linalg.lstsq(A, y, rcond=None)[0][0])


# -- metrics as a lab measures them, with their sensor floor ----------------------------------
#: the window [s] of the encoder-angle velocity (``angle_velocity``): its floor is one count
#: over it (9.6e-4 rad/s for the Sarcos joint's 2 pi / 2^16 rad count, a tenth of the
#: 0.01 rad/s of paper 000's "almost motionless")
STILLNESS_WINDOW_S = 0.1
#: the fraction of a step's log read as its rest (its tail), for the reading's jitter at
#: rest: half (a tenth of the 1 s after hyd-step's step holds too few independent samples of
#: a jitter that dwells ~0.1 s on a count)
REST_FRACTION = 0.5


def window_samples(t: np.ndarray, window_s: float) -> int:
    """Samples [-] that span ``window_s`` [s] in the uniformly sampled t [s] (at least 1);
    a ValueError if the log is shorter than the window."""
    if window_s <= 0:
        raise ValueError(f"window_s={window_s!r} must be > 0 s")
    if len(t) < 2 or t[-1] - t[0] < window_s * (1 - 1e-9):
        raise ValueError(f"the log ({t[-1] - t[0] if len(t) else 0.0:g} s) is shorter than "
                         f"the window {window_s:g} s")
    dt = float((t[-1] - t[0]) / (len(t) - 1))
    return max(1, int(round(window_s / dt)))


def angle_velocity(t: np.ndarray, theta: np.ndarray, window_s: float = STILLNESS_WINDOW_S
                   ) -> np.ndarray:
    """The velocity an encoder gives over a window: (theta(t + W) - theta(t)) / W [rad/s]
    for every sample whose t + W lies in the log (W = ``window_s`` rounded to samples).
    Quantised to q [rad], a joint at rest reads at most q / W (``angle_velocity_floor``),
    one drifting at rate r reads r within q / W."""
    k = window_samples(t, window_s)
    w = float(t[k] - t[0])
    return (theta[k:] - theta[:-k]) / w


def angle_velocity_floor(quantum_rad: float, window_s: float = STILLNESS_WINDOW_S) -> float:
    """The floor [rad/s] of ``angle_velocity``: one count q [rad] over the window W [s]."""
    return float(quantum_rad) / float(window_s)


def noise_max_floor(sigma: float, n: int) -> float:
    """The largest |x| [its unit] that n white Gaussian draws of std sigma reach, about
    sigma sqrt(2 ln 2n) (the expected maximum of n half-normal draws; n taken >= 50, so at
    least 2.8 sigma): a max of a noisy signal no larger cannot be told from the noise."""
    return float(sigma) * float(np.sqrt(2.0 * np.log(2.0 * max(int(n), 50))))


def stillness_metrics(t: np.ndarray, theta: np.ndarray, quantum_rad: float,
                      window_s: float = STILLNESS_WINDOW_S) -> dict[str, float]:
    """Stillness from the encoder angle theta [rad] over a hold (t [s]): drift_rad, the
    largest |theta - theta(0)|, and window_velocity_rad_s, the largest |angle_velocity|
    over W = ``window_s`` (the hold's span if shorter: window_s in the result); each with
    its floor (one count q [rad]; q / W [rad/s])."""
    th = np.asarray(theta, float)
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    w = min(float(window_s), span)
    if w <= 0:
        raise ValueError("a hold of one sample has no stillness to read")
    return {"drift_rad": float(np.abs(th - th[0]).max()), "drift_rad_floor": float(quantum_rad),
            "window_velocity_rad_s": float(np.abs(angle_velocity(t, th, w)).max()),
            "window_velocity_rad_s_floor": angle_velocity_floor(quantum_rad, w),
            "window_s": w}


def step_floors(t: np.ndarray, theta: np.ndarray, t_step: float, theta0: float,
                theta1: float, quantum_rad: float, settling_time_s: float = 0.0,
                noisy: bool = True) -> dict[str, float]:
    """The floors of ``step_metrics``'s overshoot [-] and steady_error_rad [rad] for an
    angle read with a count of q = ``quantum_rad`` [rad].

    overshoot_floor: what a joint resting at theta1 for the whole log after the step would
    read as overshoot, over the step: one count (the rounding of theta1 and of the peak, half
    a count each) plus the largest excursion of its jitter at rest over those n samples,
    ``noise_max_floor(std, n)`` with std the reading's standard deviation at rest about a
    straight line (the jitter that sensor noise through the loop leaves, not the creep to
    theta1): over the last ``REST_FRACTION`` of
    the log after the step, and after ``settling_time_s`` [s] from the step (its samples
    are correlated, so this is an upper estimate), counted only when the sensors are
    ``noisy`` (without noise any motion at rest is the response's own: no floor);
    steady_error_rad_floor: half a count (a still joint reads its angle rounded);
    rest_jitter_rad: that std [rad]."""
    m = t >= t_step
    x = np.asarray(theta, float)[m]
    tt = np.asarray(t, float)[m] - t_step
    rest = np.arange(len(x)) >= int(len(x) * (1.0 - REST_FRACTION))
    if np.isfinite(settling_time_s):
        rest &= tt >= settling_time_s
    if rest.sum() >= 3:  # about a straight line: a slow creep to theta1 is no jitter
        xr, tr = x[rest], tt[rest]
        jitter = float(np.std(xr - np.polyval(np.polyfit(tr - tr[0], xr, 1), tr - tr[0])))
    else:
        jitter = float("nan")
    excursion = noise_max_floor(jitter, len(x)) if noisy else 0.0
    return {"overshoot_floor": (float(quantum_rad) + excursion) / abs(theta1 - theta0),
            "steady_error_rad_floor": 0.5 * float(quantum_rad), "rest_jitter_rad": jitter}


def at_floor(value: float | None, floor: float | None) -> bool:
    """Whether a metric ``value`` lies at or below its sensor ``floor`` (same unit): the
    sensor cannot tell it from a reading of nothing (within 1e-9 of the floor: a difference of
    two counts in floating point reads a count to the last bits). False when either is
    missing or not finite."""
    if value is None or floor is None:
        return False
    v, f = float(value), float(floor)
    return bool(np.isfinite(v) and np.isfinite(f) and abs(v) <= f * (1.0 + 1e-9))
