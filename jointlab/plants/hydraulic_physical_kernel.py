"""The compiled kernel of the physical hydraulic joint (plant ``hydraulic-physical``,
``jointlab.plants.hydraulic_physical``, whose docstring gives the model and the integration):
the right-hand side ``_rhs`` over the packed parameters, the RK4 sub-steps ``advance`` and
one period ``physical_step`` (numba), with their Python wrappers ``rhs`` and
``joint_torque``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from jointlab.plants import hydraulic_physical_params as hp
from jointlab.plants.hydraulic_paper import (
    HydraulicPaperParams,
)
from jointlab.plants.hydraulic_physical_params import HydraulicPhysicalParams

if TYPE_CHECKING:
    pass

N_SUB = 10
#: penetration over which the stop's damping ramps in [rad] (continuous contact force)
STOP_RAMP_RAD = 3e-4
N_STATE = 8
N_AUX = 7
STATE_NAMES = ("theta_rad", "theta_dot_rad_s", "p_a_mpa", "p_b_mpa", "spool", "spool_rate_per_s")
_PAPER = HydraulicPaperParams.from_paper()


# -- the kernel (numba) ----------------------------------------------------------------------
@njit(cache=True)
def _sqrt_lam(dp, dpl):
    """sign(dp) sqrt(|dp|), replaced by an odd cubic below dpl (C1, finite slope at 0)."""
    if dp >= dpl:
        return math.sqrt(dp)
    if dp <= -dpl:
        return -math.sqrt(-dp)
    r = dp / dpl
    return math.sqrt(dpl) * r * (1.25 - 0.25 * r * r)


@njit(cache=True)
def _beta(p, P):
    """Effective bulk modulus [Pa]: beta0 p^2/(p^2 + pc^2), softening near zero pressure."""
    pc = P[hp.K_PC]
    ph = max(p, 0.01 * pc, 1.0)
    return P[hp.K_BETA] * ph * ph / (ph * ph + pc * pc)


@njit(cache=True)
def _density_ratio(p, P):
    """rho(p) / rho(p_ref) for the bulk modulus above (exp of int dp / beta)."""
    pc, b0 = P[hp.K_PC], P[hp.K_BETA]
    floor = max(0.01 * pc, 1.0)
    ph = max(p, floor)
    pr = P[hp.K_PREF]
    g = (ph - pc * pc / ph) - (pr - pc * pc / pr)
    if p < floor:  # beta is constant below the floor
        g += (p - floor) * (floor * floor + pc * pc) / (floor * floor)
    return math.exp(g / b0)


@njit(cache=True)
def _rhs(x, i_cmd, tau_ext, P, dx, aux):
    """dx/dt for state x at valve current i_cmd [A] and external torque [N m].

    aux <- [stop torque N m, flow into a, flow into b, leakage a->b m^3/s, load-cell torque
    N m, moment arm m, cylinder force N]."""
    th, om, pa, pb, s, sd = x[0], x[1], max(x[2], 0.0), max(x[3], 0.0), x[4], x[5]
    r1, r2 = P[hp.K_R1], P[hp.K_R2]
    g = P[hp.K_GAMMA0] + th
    ln = math.sqrt(r1 * r1 + r2 * r2 - 2.0 * r1 * r2 * math.cos(g))
    arm = r1 * r2 * math.sin(g) / ln
    aa, ab = P[hp.K_AA], P[hp.K_AB]
    va = max(P[hp.K_VA0] + aa * (ln - P[hp.K_LLO]), 0.1 * P[hp.K_VA0])
    vb = max(P[hp.K_VB0] + ab * (P[hp.K_LHI] - ln), 0.1 * P[hp.K_VB0])
    tau = arm * (pa * aa - pb * ab)
    su = P[hp.K_SU]
    root = math.sqrt(s * s + su * su)
    open_p, open_m = 0.5 * (s + root), 0.5 * (root - s)
    kv, ps, pr, dpl = P[hp.K_KV], P[hp.K_PS], P[hp.K_PR], P[hp.K_DPL]
    qa = kv * (open_p * _sqrt_lam(ps - pa, dpl) - open_m * _sqrt_lam(pa - pr, dpl))
    qb = kv * (open_m * _sqrt_lam(ps - pb, dpl) - open_p * _sqrt_lam(pb - pr, dpl))
    ql = P[hp.K_CL] * (pa - pb)
    xdot = arm * om
    dx[2] = _beta(pa, P) / va * (qa - ql - aa * xdot)
    dx[3] = _beta(pb, P) / vb * (qb + ql + ab * xdot)
    ir = P[hp.K_IRATED]
    ref = min(max(i_cmd, -ir), ir) / ir
    wv = P[hp.K_WV]
    dx[4] = sd
    dx[5] = wv * wv * (ref - s) - 2.0 * P[hp.K_ZV] * wv * sd
    ts = 0.0  # stop contact; its damping ramps in over STOP_RAMP_RAD so the force is continuous
    if th < P[hp.K_STOPLO]:
        d = P[hp.K_STOPLO] - th
        ts = max(P[hp.K_KSTOP] * d - P[hp.K_CSTOP] * min(d / STOP_RAMP_RAD, 1.0) * om, 0.0)
    elif th > P[hp.K_STOPHI]:
        d = th - P[hp.K_STOPHI]
        ts = min(-P[hp.K_KSTOP] * d - P[hp.K_CSTOP] * min(d / STOP_RAMP_RAD, 1.0) * om, 0.0)
    fric = -P[hp.K_B] * om
    if P[hp.K_COULOMB] > 0.0:
        fric -= P[hp.K_COULOMB] * math.tanh(om / 0.01)
    dx[0] = om
    dx[1] = (tau - P[hp.K_MGL] * math.sin(th) + fric + tau_ext + ts) / P[hp.K_INERTIA]
    dx[6] = qa * _density_ratio(pa, P)
    dx[7] = qb * _density_ratio(pb, P)
    aux[0], aux[1], aux[2], aux[3] = ts, qa, qb, ql
    aux[4], aux[5], aux[6] = tau, arm, pa * aa - pb * ab


def advance(x, i_cmd, tau_ext, P, n_sub, h, aux, k):
    """n_sub RK4 steps of h [s] in place; aux[0] <- mean stop torque, aux[1:] <- the end
    state's flows, torque, arm and force (see _rhs). k: scratch (5, N_STATE) for the stages
    and the trial state (the caller's, so that a period allocates nothing)."""
    k1, k2, k3, k4, xt = k[0], k[1], k[2], k[3], k[4]
    stop = 0.0
    for _ in range(n_sub):
        _rhs(x, i_cmd, tau_ext, P, k1, aux)
        stop += aux[0]
        for j in range(N_STATE):
            xt[j] = x[j] + 0.5 * h * k1[j]
        _rhs(xt, i_cmd, tau_ext, P, k2, aux)
        for j in range(N_STATE):
            xt[j] = x[j] + 0.5 * h * k2[j]
        _rhs(xt, i_cmd, tau_ext, P, k3, aux)
        for j in range(N_STATE):
            xt[j] = x[j] + h * k3[j]
        _rhs(xt, i_cmd, tau_ext, P, k4, aux)
        for j in range(N_STATE):
            x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        x[2] = max(x[2], 0.0)  # absolute pressure cannot go below zero
        x[3] = max(x[3], 0.0)
    _rhs(x, i_cmd, tau_ext, P, k1, aux)
    aux[0] = stop / n_sub


def physical_step(x, u, tau_ext, P, current_per_unit, n_sub, h, aux, k):
    """One plant period: valve command u [controller units] to the valve current [A]
    (u current_per_unit [A per unit], saturated at the rated current), then ``advance``
    over n_sub RK4 steps of h [s] with tau_ext [N m]. Returns the current [A].

    Plain numba-compilable code (as ``advance``): ``HydraulicPhysical.step`` runs it
    compiled here (``_physical_step``); the compiled loops of ``jointlab.fast.physical``
    compile these same functions into theirs (not a copy)."""
    ir = P[hp.K_IRATED]
    cur = min(max(u * current_per_unit, -ir), ir)
    _advance(x, cur, tau_ext, P, n_sub, h, aux, k)
    return cur


_advance = njit(cache=True)(advance)
_physical_step = njit(cache=True)(physical_step)


def rhs(params: HydraulicPhysicalParams, x: np.ndarray, current_a: float,
        tau_ext: float = 0.0) -> np.ndarray:
    """The model's time derivative at state x (see module doc) [SI units per s]."""
    dx, aux = np.zeros(N_STATE), np.zeros(N_AUX)
    _rhs(np.asarray(x, dtype=float), float(current_a), float(tau_ext), params.packed(), dx, aux)
    return dx


def joint_torque(params: HydraulicPhysicalParams, x: np.ndarray) -> float:
    """Load-cell torque a(theta) (p_a A_a - p_b A_b) [N m] at state x."""
    pa, pb = max(float(x[2]), 0.0), max(float(x[3]), 0.0)
    return params.moment_arm_m(float(x[0])) * (pa * params.area_a_m2 - pb * params.area_b_m2)
