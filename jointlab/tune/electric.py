"""Loop margins of the electric joint under TBVC and its k_d-adaptive LLTC.

``margins.py`` covers the hydraulic loops; this is the electric joint's counterpart, used by
``jointlab tune`` (no experiment's metrics change). The plant is linearised by central
differences of its own one-period core (``plants.electric.electric_step``, noise 0, no
external torque) about the free forearm moving at ``omega_op`` [rad/s] at ``theta_op`` [rad]
(moving: the Coulomb terms' tanh is flat there, as in the free motion TBVC tunes for; at rest
the smoothed Coulomb slope of 400 N m s/rad would hide the gear mode). The controller is
TBVC's period with k_d frozen (``laws.tbvc_step`` without saturation): the PI on
e = tau_set - k_d omega - tau, the adaptive scale g = 1 / (1 + k_d / kd_ref), the rate damping
through its filter, the feed-forward k_ff tau_set and the gravity model's slope in tau_set.

The loop is broken at the current set point (the plant's input), so it holds the torque
loop, the gear mode and the velocity path k_d omega together: one SISO loop whose gain and
phase margins (``margins.siso_margins``) are worst-cased over k_d on ``KD_POINTS`` values
from kd_lo to the cap kd_max: the range TBVC's k_d moves in while the forearm moves (the
caller gives kd_lo; ``jointlab tune`` takes half the smallest |tau_des| / |omega_des| of the
experiment's cases, the k_d of Eqs. 2-3 in steady free motion, less the friction it meets).
k_d near 0 happens at rest against the hand, where the motor sits in static friction and no
linear model holds; there the default LLTC's loop, linearised in motion, has ~1 dB of gain
margin (kp x 1.1 rings in simulation), docs/tuning.md. The gravity compensation is left
out of the margins' loop, as ``margins.py`` leaves K_od out of the hydraulic torque loop:
it cancels the plant's gravity spring, so with it the loop touches -1 at DC (the forearm's
neutral angle) and every margin would read ~0 whatever the gains. ``closed_loop_stable``
is taken on the same loop: with the compensation in, a gravity-model error of a few per cent
gives a real pole at ~1 + dk dt / k_d (the arm drifts at 0.07 1/s), which a velocity
controller with no angle reference does not hold against, not a loop instability.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from jointlab.control.lltc import PITorqueLoop
from jointlab.control.tbvc import TBVC
from jointlab.margins import siso_margins
from jointlab.plants.electric import (
    X_OM,
    X_TAUF,
    X_TH,
    ElectricArmar6,
    electric_step,
    initial_state,
)

#: k_d values at which the loop is checked, geometrically from kd_lo to kd_max [-]
KD_POINTS = 5
#: operating point of the linearisation: angle [rad] and velocity [rad/s]
THETA_OP_RAD = 0.6
OMEGA_OP_RAD_S = 0.3
#: a closed-loop pole within this of |z| = 1 counts as neutral, not as unstable [-]
MARGINAL = 1e-9
#: margin keys (the same names as the hydraulic torque loop's)
KEYS = ("torque_loop_gain_margin_db", "torque_loop_phase_margin_deg",
        "torque_loop_crossover_hz", "closed_loop_stable")


def plant_matrices(plant: ElectricArmar6, theta_op: float = THETA_OP_RAD,
                   omega_op: float = OMEGA_OP_RAD_S) -> tuple[np.ndarray, np.ndarray]:
    """(A (6, 6), B (6,)) of one period of the plant about the moving operating point:
    x_next - x_op' = A (x - x_op) + B (i - i_op), x laid out as ``plants.electric.X_*``."""
    return array_matrices(plant._p, theta_op, omega_op)


def array_matrices(p: np.ndarray, theta_op: float = THETA_OP_RAD,
                   omega_op: float = OMEGA_OP_RAD_S) -> tuple[np.ndarray, np.ndarray]:
    """``plant_matrices`` of the parameter array ``p`` (``ElectricJointParams.to_array``
    layout; a limb joint sets its own link inertia and M g l in it)."""
    key = (tuple(np.asarray(p, float).tolist()), float(theta_op), float(omega_op))
    A, B = _matrices(key)
    return A.copy(), B.copy()


@lru_cache(maxsize=256)
def _matrices(key: tuple) -> tuple[np.ndarray, np.ndarray]:
    p = np.array(key[0])
    theta, omega = key[1], key[2]
    tau_hold = p[11] * math.sin(theta)  # P_MGL: the torque that holds the forearm
    x0 = initial_state(p, theta, omega, tau_hold)
    i0 = float(x0[4])  # X_I

    def f(x: np.ndarray, u: float) -> np.ndarray:
        return electric_step(p, x, u, 0.0, 0.0)

    n = x0.size
    A = np.empty((n, n))
    scale = np.array([1e-6, 1e-5, 1e-6, 1e-5, 1e-4, 1e-4])
    for j in range(n):
        d = np.zeros(n)
        d[j] = scale[j]
        A[:, j] = (f(x0 + d, i0) - f(x0 - d, i0)) / (2 * scale[j])
    h = 1e-4
    B = (f(x0, i0 + h) - f(x0, i0 - h)) / (2 * h)
    return A, B


def loop_at(A: np.ndarray, B: np.ndarray, ctrl: TBVC, k_d: float, gm_slope: float, dt: float
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The loop broken at the current set point, as (A_L, b_L, c_L) with L = c_L (zI -
    A_L)^-1 b_L and negative feedback: the plant followed by TBVC's period at ``k_d``
    [N m s/rad] (gm_slope [N m/rad]: the gravity model's slope at the operating angle)."""
    return lltc_loop_at(A, B, ctrl.loop, k_d, gm_slope, dt)


def lltc_loop_at(A: np.ndarray, B: np.ndarray, lp: PITorqueLoop, k_d: float, gm_slope: float,
                 dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``loop_at`` for the torque loop ``lp`` itself (an LLTC whose torque law holds
    -k_d theta_dot, k_d [N m s/rad]; gm_slope [N m/rad])."""
    g = 1.0 / (1.0 + k_d / lp.kd_ref)
    a = lp.rate_alpha
    n = A.shape[0]
    C = np.zeros((3, n))  # y = [theta, omega, tau_measured]
    C[0, X_TH], C[1, X_OM], C[2, X_TAUF] = 1.0, 1.0, 1.0
    ke = np.array([gm_slope, -k_d, -1.0])     # e = tau_set - k_d omega - tau
    kff = np.array([lp.k_ff * gm_slope, 0.0, 0.0])
    # controller state z = [integral, tau_prev, rate] after the period
    Az = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -a / dt, 1.0 - a]])
    Bz = np.vstack([g * lp.ki * dt * ke, [0.0, 0.0, 1.0], [0.0, 0.0, a / dt]])
    # u = integral_new + g kp e + k_ff tau_set - kdt g rate_new
    Cz = Az[0] - lp.kdt * g * Az[2]
    Dz = Bz[0] + g * lp.kp * ke + kff - lp.kdt * g * Bz[2]
    AL = np.block([[A, np.zeros((n, 3))], [Bz @ C, Az]])
    bL = np.concatenate([B, np.zeros(3)])
    cL = -np.concatenate([Dz @ C, Cz])  # u = -L: the negative-feedback convention
    return AL, bL, cL


def tbvc_margins(plant: ElectricArmar6, ctrl: TBVC, kd_lo: float,
                 theta_op: float = THETA_OP_RAD, omega_op: float = OMEGA_OP_RAD_S
                 ) -> dict[str, float]:
    """Worst margins over k_d in [kd_lo, kd_max] [N m s/rad] (``KD_POINTS`` values):
    torque_loop_gain_margin_db,
    torque_loop_phase_margin_deg, the crossover [Hz] of the worst phase margin, and
    closed_loop_stable (1 when no k_d gives a closed-loop pole beyond 1 + ``MARGINAL``)."""
    A, B = plant_matrices(plant, theta_op, omega_op)
    worst_gm, worst_pm, hz, stable = math.inf, math.inf, math.nan, 1.0
    lo = min(max(kd_lo, 1e-6), ctrl.kd_max)
    for k_d in np.geomspace(lo, ctrl.kd_max, KD_POINTS):
        AL, bL, cL = loop_at(A, B, ctrl, k_d, 0.0, plant.dt)
        gm, pm, f = siso_margins(AL, bL, cL, plant.dt)
        worst_gm = min(worst_gm, gm)
        if pm < worst_pm:
            worst_pm, hz = pm, f
        if not np.all(np.abs(np.linalg.eigvals(AL - np.outer(bL, cL))) < 1.0 + MARGINAL):
            stable = 0.0
    return dict(zip(KEYS, (worst_gm, worst_pm, hz, stable), strict=True))


__all__ = ["KD_POINTS", "KEYS", "array_matrices", "lltc_loop_at", "loop_at", "plant_matrices",
           "tbvc_margins"]
