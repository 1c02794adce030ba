"""A physical model of the Sarcos hip pitch joint (paper 000): plant ``hydraulic-physical``.

Valve current -> spool (second order, rated-current saturation) -> four metering edges
(turbulent orifice Q = K_v x sqrt(dp), laminar near dp = 0, small null underlap) -> two
chambers (effective bulk modulus, volumes with dead/hose volume, cross-piston leakage,
pressures kept positive) -> cylinder force p_a A_a - p_b A_b -> two-radius linkage (stroke
L(theta), moment arm a(theta) = dL/dtheta) -> load cell (rigid, measures a F) -> limb
(inertia, gravity -M g l sin theta, viscous friction, stiff lightly damped hard stops).

State x = [theta, theta_dot, p_a, p_b, s, s_dot, v_a, v_b]: rad, rad/s, absolute Pa, spool
position as a fraction of rated opening [-] and its rate [1/s], and the oil volume delivered
into each side since reset, counted at the reference density [m^3] (for the mass checks).

Integration: classical RK4, ``N_SUB`` = 10 fixed sub-steps of 100 us in each 1 ms period
(the plant option ``substep_scale`` multiplies them: every experiment's metrics agree within
1 % at 4x, docs/convergence.md),
compiled with numba. The stiffest eigenvalues over the working envelope (valve 250 Hz:
|lambda| = 1.6e3 1/s; a chamber near return pressure with the spool wide open: up to 6e3 1/s;
the hard stop: 485 rad/s) give h |lambda| < 0.6, well inside RK4's stability region (2.78 on
the real axis, 2.83 on the imaginary), and 4th order keeps the error at ~1e-10 rad against
``solve_ivp`` (Radau, rtol 1e-10) away from contact, ~1e-6 rad through a stop impact (the
contact force is only C0 at first touch). An implicit scheme would need a Newton solve per
sub-step and pays only when h |lambda| >> 1, which the oil column here never reaches.
Why each parameter has its value: docs/hydraulic_physical.md.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from jointlab.convergence import SUBSTEP_OPTION
from jointlab.errors import JointlabError
from jointlab.plants import PlantSpec, register_plant
from jointlab.plants import hydraulic_physical_params as hp
from jointlab.plants.base import HydraulicPlant
from jointlab.plants.hydraulic_paper import (
    PAPER_THETA_OP,
    SCALE_OPTIONS,
    HydraulicPaperParams,
)
from jointlab.plants.hydraulic_physical_params import HydraulicPhysicalParams
from jointlab.sensing import SENSING_OPTION, choose
from jointlab.signals import JointState

if TYPE_CHECKING:
    import control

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


# -- the plant --------------------------------------------------------------------------------
class HydraulicPhysical(HydraulicPlant):
    """The hip joint built from physics (registry ``hydraulic-physical``).

    ``u`` is in the paper controller's valve units: the valve current is
    ``u * current_per_unit_a`` (0.918 uA per unit by default), saturating at the rated current
    (15 mA, about 16 300 units). The measured torque is the load cell's a(theta) F.
    """

    name = "hydraulic-physical"
    model_form = "continuous"
    command_name = "valve command [controller units]"

    def __init__(self, params: HydraulicPhysicalParams | None = None, n_sub: int = N_SUB) -> None:
        super().__init__()
        self.params = params if params is not None else HydraulicPhysicalParams()
        if not (isinstance(n_sub, int) and 1 <= n_sub <= 10000):
            raise JointlabError(f"n_sub={n_sub!r} must be an integer in [1, 10000]")
        self.dt = self.params.dt
        self.n_sub = n_sub
        self._packed = self.params.packed()
        self._x = steady_state(self.params, 0.0, 0.0)
        self._aux = np.zeros(N_AUX)
        self._k = np.empty((5, N_STATE))  # the RK4 stages' scratch
        self._current = 0.0

    # -- state --------------------------------------------------------------------------
    def reset(self, theta: float = 0.0, theta_dot: float = 0.0, tau: float | None = None,
              seed: int | None = None) -> JointState:
        """At theta [rad] moving at theta_dot [rad/s] with load-cell torque tau [N m]
        (None: the holding torque M g l sin theta); chamber pressures and spool are those that
        hold tau at rest (valve flow = leakage)."""
        theta, theta_dot, tau = self._initial(theta, theta_dot, tau, seed)
        p = self.params
        lo, hi = p.stop_lower_rad - p.stroke_margin_rad, p.stop_upper_rad + p.stroke_margin_rad
        if not lo < theta < hi:
            raise JointlabError(f"initial theta={theta!r} is outside the cylinder's stroke; "
                                f"allowed ({lo:g}, {hi:g}) rad")
        self._x = steady_state(p, float(theta), float(tau))
        self._x[1] = float(theta_dot)
        self._current = float(self._x[4] * p.rated_current_a)
        _rhs(self._x, self._current, 0.0, self._packed, np.zeros(N_STATE), self._aux)
        return self.measure()

    def step(self, u: float, tau_ext: float = 0.0) -> JointState:
        """One period dt with valve command u [controller units] held and tau_ext [N m]."""
        if not (math.isfinite(u) and math.isfinite(tau_ext)):
            raise JointlabError(f"valve command u={u!r} and tau_ext={tau_ext!r} must be finite")
        self._current = _physical_step(self._x, float(u), float(tau_ext), self._packed,
                                       self.params.current_per_unit_a, self.n_sub,
                                       self.dt / self.n_sub, self._aux, self._k)
        return self.measure()

    def true_state(self) -> JointState:
        x = self._x
        return JointState(float(x[0]), float(x[1]), float(self._aux[4]))

    def state_vector(self) -> np.ndarray:
        """A copy of the full state (see module doc for its entries and units)."""
        return self._x.copy()

    def gravity_torque(self, theta: float) -> float:
        """-M g l sin(theta) [N m]."""
        return -self.params.mgl_nm * math.sin(theta)

    def safe_command(self) -> float:
        """u = 0: zero current, the spool spring-centred. Only the null (underlap) leakage and
        the piston leakage flow: the trapped oil holds the limb as a stiff spring while the
        torque leaks away (about 18 1/s), so the limb then sinks slowly under its weight."""
        return 0.0

    def command_limits(self) -> tuple[float, float]:
        """The valve current saturates at the rated current: u in +-rated_current_a /
        current_per_unit_a [controller units]."""
        u = self.params.rated_current_a / self.params.current_per_unit_a
        return (-u, u)

    def signals(self) -> dict[str, float]:
        """Chamber pressures [Pa], spool opening [fraction of rated], valve current [A],
        flows into each side and the cross-piston leakage [m^3/s], cylinder force [N],
        moment arm [m], mean hard-stop torque over the last period [N m]."""
        x, (ts, qa, qb, ql, _tau, arm, force) = self._x, self._aux.tolist()
        return {"p_a_pa": max(float(x[2]), 0.0), "p_b_pa": max(float(x[3]), 0.0),
                "spool_frac": float(x[4]), "valve_current_a": self._current,
                "q_a_m3_per_s": qa, "q_b_m3_per_s": qb, "leak_m3_per_s": ql,
                "cylinder_force_n": force, "moment_arm_m": arm, "tau_stop_nm": ts}

    # -- models the controllers and experiments ask for -----------------------------------
    def paper_form(self, theta_op: float | None = None, continuous: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
        """This plant reduced to the paper's A, B (B in model valve units); see ``paper_form``."""
        th = PAPER_THETA_OP if theta_op is None else float(theta_op)
        if continuous:
            return _paper_form_cached(self.params, th)
        return paper_form(self.params, th)

    def torque_servo_dc_gain(self, k_torque: float, theta: float | None = None) -> float:
        """Steady-state tau / tau_des of the P torque servo u = k_torque (tau_des - tau) with the
        limb held still at theta (default 0.5 rad) holding its weight [-]: the valve command
        that holds tau against leakage is u_hold, so tau_des = tau + u_hold / k_torque. It
        varies with theta as the moment arm does (0.93 at 0.5 rad, 0.85 at 1.2 rad)."""
        from jointlab.errors import check_range

        k = check_range("k_torque", k_torque, 0.0, 1e5, lo_open=True)
        th = PAPER_THETA_OP if theta is None else float(theta)
        x, i_hold = operating_point(self.params, th)
        tau = joint_torque(self.params, x)
        if abs(tau) < 1e-9:
            x, i_hold = _held(self.params, th, 1.0)
            tau = 1.0
        return float(tau / (tau + i_hold / self.params.current_per_unit_a / k))

    @property
    def valve_ratio(self) -> float:
        """Model valve units per controller unit [-]: the paper's, with which this plant
        reduces itself to the paper's form (``paper_form``)."""
        return _PAPER.valve_ratio

    def stops(self) -> tuple[float, float]:
        """The hard stops [rad]."""
        return self.params.stop_lower_rad, self.params.stop_upper_rad

    @property
    def inertia_kgm2(self) -> float:
        """The limb's inertia [kg m^2] (the params')."""
        return self.params.inertia_kgm2

    def k_od_cancel(self) -> float:
        """K_od that cancels the velocity term of the torque dynamics at 0.5 rad
        [controller units per rad/s]: a^2 d3 / (a k per controller unit)."""
        a, b = self.paper_form(continuous=True)
        return float(-a[2, 1] / (b[2] * _PAPER.valve_ratio))

    def linear_matrices(self, theta_op: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of ``linearize``: the paper-form reduction at theta_op [rad] (default 0.5),
        ZOH at dt, B (3, 1) in controller valve units."""
        th = PAPER_THETA_OP if theta_op is None else float(theta_op)
        ad, bd = _linear_matrices_cached(self.params, th, math.copysign(1.0, th), self.dt)
        return ad.copy(), bd.copy()

    def linearize(self, theta_op: float | None = None, full: bool = False
                  ) -> control.StateSpace:
        """Discrete linear model at rest at theta_op [rad] (default 0.5) holding the limb's
        weight, ZOH at dt, input u [controller units], outputs [theta, theta_dot, tau].

        Default: the paper-form reduction (states = outputs, as the paper plants give, so
        code that takes C = I works). ``full=True``: all six states [theta, theta_dot,
        p_a MPa, p_b MPa, spool, spool rate], with the valve and chamber dynamics."""
        import control

        th = PAPER_THETA_OP if theta_op is None else float(theta_op)
        names = {"outputs": ["theta", "theta_dot", "tau"], "inputs": ["u"]}
        if not full:
            ad, bd = self.linear_matrices(th)
            return control.ss(ad, bd, np.eye(3), np.zeros((3, 1)), self.dt,
                              states=["theta", "theta_dot", "tau"], **names)
        a, b, c = linear_continuous(self.params, th)
        ad, bd = _zoh(a, b, self.dt)
        return control.ss(ad, bd, c, np.zeros((3, 1)), self.dt, states=list(STATE_NAMES),
                          **names)


def _factory(mass_scale: float = 1.0, leakage_scale: float = 1.0,
             valve_gain_scale: float = 1.0, sensing: str = "realistic",
             substep_scale: int = 1) -> HydraulicPhysical:
    p = HydraulicPhysicalParams().scaled(mass_scale=mass_scale, leakage_scale=leakage_scale,
                                         valve_gain_scale=valve_gain_scale)
    if sensing != "realistic":
        p = replace(p, sensing=choose(sensing, p.sensing))
    return HydraulicPhysical(p, n_sub=N_SUB * int(SUBSTEP_OPTION.parse(substep_scale)))


register_plant(PlantSpec(
    "hydraulic-physical", "hydraulic", _factory, (*SCALE_OPTIONS, SENSING_OPTION,
                                                 SUBSTEP_OPTION),
    "physical model: Moog valve, chambers, leakage, linkage a(theta), load cell, hard stop"))

__all__ = ["HydraulicPhysical", "calibrated", "linear_continuous", "paper_form", "rhs",
           "steady_state"]
