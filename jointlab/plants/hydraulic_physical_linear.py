"""The physical hydraulic joint's steady state, linearisation and calibration
(``jointlab.plants.hydraulic_physical``): the steady state at an angle and torque, the
continuous linear model and its zero-order hold, the paper's discrete form at an operating
angle, and the parameters calibrated to the paper's identified model.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from jointlab.errors import JointlabError
from jointlab.plants.hydraulic_paper import (
    PAPER_THETA_OP,
)
from jointlab.plants.hydraulic_physical_params import HydraulicPhysicalParams

if TYPE_CHECKING:
    pass

from jointlab.plants.hydraulic_physical_kernel import (
    _PAPER,
    N_AUX,
    N_STATE,
    _rhs,
    joint_torque,
    rhs,
)


# -- steady state, linearization, calibration -----------------------------------------------
def steady_state(params: HydraulicPhysicalParams, theta: float, tau: float) -> np.ndarray:
    """State at rest at theta [rad] with load-cell torque tau [N m]: the pressures and the spool
    opening that hold it against leakage (valve flows = leakage, no motion). A new array each
    call; the solve is cached per (params, theta, tau) (batches and tuning reset and fit
    their plants at the same few angles thousands of times; the solve is deterministic, so
    a cached state is the one a solve would give)."""
    th, tq = float(theta), float(tau)  # (the signs in the key too: -0.0 == 0.0)
    return _steady_state_cached(params, th, tq, math.copysign(1.0, th),
                                math.copysign(1.0, tq)).copy()


@lru_cache(maxsize=4096)
def _steady_state_cached(params: HydraulicPhysicalParams, theta: float, tau: float,
                         _s_theta: float, _s_tau: float) -> np.ndarray:
    x = _solve_steady_state(params, theta, tau)
    x.flags.writeable = False
    return x


def _solve_steady_state(params: HydraulicPhysicalParams, theta: float, tau: float
                        ) -> np.ndarray:
    from scipy.optimize import root

    p = params
    arm = p.moment_arm_m(theta)
    force = tau / arm
    mid = 0.5 * (p.supply_pressure_pa + p.return_pressure_pa)
    scale = 1e6
    packed, dx, aux = p.packed(), np.zeros(N_STATE), np.zeros(N_AUX)
    q_scale = p.rated_flow_m3_per_s * 1e-3

    def res(z):
        pa, pb, s = z[0] * scale, z[1] * scale, z[2]
        x = np.array([theta, 0.0, pa, pb, s, 0.0, 0.0, 0.0])
        _rhs(x, s * p.rated_current_a, 0.0, packed, dx, aux)
        return np.array([(pa * p.area_a_m2 - pb * p.area_b_m2 - force) / (p.area_a_m2 * scale),
                         (aux[1] - aux[3]) / q_scale, (aux[2] + aux[3]) / q_scale])

    z0 = [(mid + 0.5 * force / p.area_a_m2) / scale, (mid - 0.5 * force / p.area_b_m2) / scale,
          0.0]
    z = root(res, z0, method="hybr", options={"xtol": 1e-13}).x
    pa, pb, s = z[0] * scale, z[1] * scale, z[2]
    ok = float(np.max(np.abs(res(z)))) < 1e-6
    if not ok or not (p.return_pressure_pa < pa < p.supply_pressure_pa
                       and p.return_pressure_pa < pb < p.supply_pressure_pa and abs(s) < 1.0):
        cap = arm * (p.supply_pressure_pa - p.return_pressure_pa) * min(p.area_a_m2, p.area_b_m2)
        raise JointlabError(f"tau={tau:.4g} N m at theta={theta:.4g} rad cannot be held by the "
                            f"actuator; allowed about (-{cap:.0f}, {cap:.0f}) N m there")
    return np.array([theta, 0.0, pa, pb, s, 0.0, 0.0, 0.0])


def _jacobian(f, z0: np.ndarray, steps: np.ndarray) -> np.ndarray:
    cols = []
    for j, h in enumerate(steps):
        zp, zm = z0.copy(), z0.copy()
        zp[j] += h
        zm[j] -= h
        cols.append((f(zp) - f(zm)) / (2.0 * h))
    return np.array(cols).T


def _zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    from scipy.linalg import expm

    n, m = a.shape[0], b.shape[1]
    blk = np.zeros((n + m, n + m))
    blk[:n, :n], blk[:n, n:] = a * dt, b * dt
    e = expm(blk)
    return e[:n, :n], e[:n, n:]


def operating_point(params: HydraulicPhysicalParams, theta_op: float = PAPER_THETA_OP
                    ) -> tuple[np.ndarray, float]:
    """(state, valve current [A]) at rest at theta_op holding the limb's weight (or 80 % of
    what the actuator can hold there, where the moment arm is too short for the weight)."""
    p = params
    cap = p.moment_arm_m(theta_op) * (p.supply_pressure_pa - p.return_pressure_pa) \
        * min(p.area_a_m2, p.area_b_m2)
    hold = p.mgl_nm * math.sin(theta_op)
    x = steady_state(p, theta_op, max(-0.8 * cap, min(0.8 * cap, hold)))
    return x, float(x[4] * params.rated_current_a)


def _held(params: HydraulicPhysicalParams, theta: float, tau: float) -> tuple[np.ndarray, float]:
    x = steady_state(params, theta, tau)
    return x, float(x[4] * params.rated_current_a)


def linear_continuous(params: HydraulicPhysicalParams, theta_op: float = PAPER_THETA_OP
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous linearization (A 6x6, B 6x1 per controller unit, C 3x6) at rest at theta_op,
    state [theta, theta_dot, p_a MPa, p_b MPa, spool, spool rate], output [theta, theta_dot,
    tau]."""
    x0, i0 = operating_point(params, theta_op)
    sc = np.array([1.0, 1.0, 1e6, 1e6, 1.0, 1.0])  # pressures in MPa in the linear model

    def f(z):
        x = np.zeros(N_STATE)
        x[:6] = z[:6] * sc
        d = rhs(params, x, i0 + z[6] * params.current_per_unit_a)
        return d[:6] / sc

    z0 = np.append(x0[:6] / sc, 0.0)
    jac = _jacobian(f, z0, np.array([1e-6, 1e-5, 1e-4, 1e-4, 1e-6, 1e-3, 1e-2]))

    def tau(z):
        x = np.zeros(N_STATE)
        x[:6] = z * sc
        return np.array([joint_torque(params, x)])

    c = np.zeros((3, 6))
    c[0, 0], c[1, 1] = 1.0, 1.0
    c[2] = _jacobian(tau, z0[:6], np.array([1e-6, 1e-5, 1e-4, 1e-4, 1e-6, 1e-3]))[0]
    return jac[:, :6], jac[:, 6:], c


def paper_form(params: HydraulicPhysicalParams, theta_op: float = PAPER_THETA_OP,
               continuous: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The plant reduced to the paper's form x = [theta, theta_dot, tau]: A (3x3), B (3,) with B
    in the paper's *model* valve units (controller units x valve_ratio), discretized by ZOH at
    1 ms unless ``continuous``. The spool is taken at its static gain and the chambers'
    common pressure (p_a + p_b) at its operating value; tau is the load-cell torque."""
    p = params
    x0, i0 = operating_point(p, theta_op)
    sigma = x0[2] + x0[3]
    na, nb = p.area_a_m2, p.area_b_m2

    def f(z):
        th, om, tau, u = z
        force = tau / p.moment_arm_m(th)
        pa = (force + nb * sigma) / (na + nb)
        pb = (na * sigma - force) / (na + nb)
        i = i0 + u * p.current_per_unit_a
        x = np.array([th, om, pa, pb, i / p.rated_current_a, 0.0, 0.0, 0.0])
        d = rhs(p, x, i)
        eps = 1e-7  # d tau / dt along the motion, by a forward difference in time
        x2 = x + eps * d
        dtau = (joint_torque(p, x2) - joint_torque(p, x)) / eps
        return np.array([d[0], d[1], dtau])

    z0 = np.array([theta_op, 0.0, joint_torque(p, x0), 0.0])
    jac = _jacobian(f, z0, np.array([1e-5, 1e-4, 1e-2, 1e-1]))
    a, b = jac[:, :3], jac[:, 3:] * (1.0 / _PAPER.valve_ratio)
    if continuous:
        return a, b[:, 0]
    ad, bd = _zoh(a, b, p.dt)
    return ad, bd[:, 0]


@lru_cache(maxsize=4)
def calibrated(base: HydraulicPhysicalParams | None = None) -> HydraulicPhysicalParams:
    """``base`` (default: the documented defaults) with
    bulk modulus, piston leakage and current per controller unit solved so that the paper-form
    reduction at 0.5 rad has the paper's a^2 d3, d2 and a k (continuous), to 1e-5 (the
    finite differences are good to ~1e-6)."""
    p = base if base is not None else HydraulicPhysicalParams()
    want_a2d3, want_d2 = _PAPER.a2d3_nm_per_rad, _PAPER.d2_per_s
    want_ak = _PAPER.ak_nm_per_s  # per model unit, as paper_form reports
    for _ in range(30):
        a, b = paper_form(p, continuous=True)
        a2d3, d2, ak = -a[2, 1], -a[2, 2], b[2]
        d2_valve = -paper_form(replace(p, piston_leakage_m3_per_s_pa=0.0), continuous=True)[0][2, 2]
        if d2_valve >= want_d2:
            raise JointlabError("null_underlap: the valve's null leakage alone exceeds the "
                                "paper's leakage d2; use a smaller null_underlap")
        leak = p.piston_leakage_m3_per_s_pa * (want_d2 - d2_valve) / max(d2 - d2_valve, 1e-12)
        p = replace(p, bulk_modulus_pa=p.bulk_modulus_pa * want_a2d3 / a2d3,
                    piston_leakage_m3_per_s_pa=leak,
                    current_per_unit_a=p.current_per_unit_a * want_ak / ak)
        if max(abs(a2d3 / want_a2d3 - 1), abs(d2 / want_d2 - 1), abs(ak / want_ak - 1)) < 1e-5:
            return p
    raise JointlabError("calibration of the physical plant to the paper's A, B did not converge")


@lru_cache(maxsize=64)
def _paper_form_cached(params: HydraulicPhysicalParams, theta_op: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    return paper_form(params, theta_op, continuous=True)


@lru_cache(maxsize=256)
def _linear_matrices_cached(params: HydraulicPhysicalParams, theta_op: float, _sign: float,
                            dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``HydraulicPhysical.linear_matrices``' (A, B), cached per (params, theta_op, dt): the
    margins of a tuning run ask for the same nominal plant's at every design."""
    a, b = _paper_form_cached(params, theta_op)
    ad, bd = _zoh(a, (b * _PAPER.valve_ratio).reshape(3, 1), dt)
    ad.flags.writeable = False
    bd.flags.writeable = False
    return ad, bd
