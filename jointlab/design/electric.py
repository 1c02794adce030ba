"""Loop margins of the electric joint as it runs: LLTC (and TBVC's k_d) on the plant, the
sensors' delay, the strain-gauge filter and the hold in the loop.

The plant is linearised by central differences of its own one-period core
(``plants.electric.electric_step``, noise 0): one period with the current set point held
(the zero-order hold), the current loop, motor, gear, link and the strain gauge's first-order
filter (state ``X_TAUF``) all inside it. Its measurement y = [theta, theta_dot, tau_filtered]
reaches the controller ``delay_periods`` control periods late (the plant record's sensing,
``sensing.SensingParams``; the simulation's ``Sensors`` hand the controller the previous
period's sample). The controller is the LLTC's period (``lltc.lltc_update`` without
saturation) at a frozen k_d: the PI on e = tau_set - k_d theta_dot - tau, the adaptive scale
g = 1 / (1 + k_d / kd_ref), the torque-rate damping through its filter, the feed-forward.

Two linearisations (``Condition``):

* in motion (``coulomb=True``): the forearm moving at ``omega_op`` at ``theta_op``, where
  the Coulomb terms are constant (the motor's stick-slip term slips; the link's tanh is
  flat): the loop the simulation runs in free motion;
* friction removed (``coulomb=False``, the design check): the Coulomb terms zeroed, at rest.
  At rest the motor's stiction holds it (a stuck motor cannot ring, nor follow the loop) and
  the link's smoothed Coulomb slope (0.3 N m / 0.005 rad/s = 60 N m s/rad) damps it; the
  loop must be stable without either. The viscous terms (1 and 0.2 N m s/rad) stay.

A condition may also set the link inertia (a payload, a limb joint's M_ii) and a contact
spring and damper to ground (the blocking hand: k r^2, b r^2 [N m/rad, N m s/rad]), taken
from the state at the start of each period as the simulation's disturbance is.

The loop is broken at the plant input (the current set point: the torque loop, the gear mode
and the velocity path k_d omega in one SISO loop) and at the sensor (the seen torque, with the
angle and velocity paths closed). The margins (``design.freq``: gain, phase, delay, modulus)
come from the frequency response L(e^{j w dt}) = -K(z) P(z), P the 3 measurements' response
to the current set point (with z^-delay), K the controller's; ``closed_loop_stable`` from the
eigenvalues of the whole loop. The gravity compensation cancels the plant's gravity
spring (with the model's slope in the loop, the loop touches -1 at DC, the forearm's neutral
angle, whatever the gains; ``margins.py`` leaves K_od out of the hydraulic torque loop
alike): the default conditions leave both out, the forearm floating (``gravity=False``);
with the spring in and the compensation out, the forearm's 0.6 Hz pendulum, damped by the
viscous friction alone, would sit in the torque loop, which it does not when compensated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from jointlab.control.lltc import PITorqueLoop
from jointlab.control.tbvc import TBVC
from jointlab.design import freq
from jointlab.plants.electric import (
    P_CL,
    P_CM,
    P_JL,
    P_MGL,
    X_OM,
    X_TAUF,
    X_TH,
    ElectricArmar6,
    electric_step,
    initial_state,
)

#: k_d values at which the TBVC loop is checked, geometrically from kd_lo to kd_max [-]
KD_POINTS = 5
#: operating point of the in-motion linearisation: angle [rad] and velocity [rad/s]
THETA_OP_RAD = 0.6
OMEGA_OP_RAD_S = 0.3
#: a closed-loop pole within this of |z| = 1 counts as neutral, not as unstable [-] (a link
#: angle with no spring in the loop: a pole at z = 1 that central differences put within
#: ~1e-9 of it)
MARGINAL = 1e-6
#: the break points: the current set point (plant input) and the torque sensor
BREAKS = ("plant_input", "sensor")
#: margin keys: the worst over both break points (torque_loop_*, the names the hydraulic
#: torque loop has), then each break point's own
_M = ("gain_margin_db", "phase_margin_deg", "crossover_hz", "delay_margin_ms",
      "modulus_margin")
KEYS = tuple(f"torque_loop_{m}" for m in _M) + ("closed_loop_stable",) + tuple(
    f"{b}_loop_{m}" for b in BREAKS for m in _M)


@dataclass(frozen=True)
class Condition:
    """The plant a loop is checked on: link inertia [kg m^2] (None: the plant's own),
    whether the Coulomb terms are in (then linearised in motion, else at rest), a contact
    spring [N m/rad] and damper [N m s/rad] to ground, gravity in (False: m g l = 0)."""

    label: str = "in motion"
    inertia_kgm2: float | None = None
    coulomb: bool = True
    contact_nm_per_rad: float = 0.0
    contact_nms_per_rad: float = 0.0
    gravity: bool = True


IN_MOTION = Condition()
FRICTION_REMOVED = Condition("friction removed", coulomb=False)
#: in motion and friction removed, the forearm floating: its gravity spring left out with
#: the gravity compensation that cancels it (the default conditions of ``tbvc_margins``)
IN_MOTION_FLOATING = Condition("in motion, floating", gravity=False)
FRICTION_REMOVED_FLOATING = Condition("friction removed, floating", coulomb=False,
                                      gravity=False)


def condition_array(p: np.ndarray, cond: Condition) -> np.ndarray:
    """The parameter array of ``p`` under ``cond`` (inertia, Coulomb terms, gravity)."""
    q = np.array(p, dtype=float)
    if cond.inertia_kgm2 is not None:
        q[P_JL] = cond.inertia_kgm2
    if not cond.coulomb:
        q[P_CM] = q[P_CL] = 0.0
    if not cond.gravity:
        q[P_MGL] = 0.0
    return q


def plant_matrices(plant: ElectricArmar6, theta_op: float = THETA_OP_RAD,
                   omega_op: float = OMEGA_OP_RAD_S) -> tuple[np.ndarray, np.ndarray]:
    """(A (6, 6), B (6,)) of one period of the plant about the moving operating point:
    x_next - x_op' = A (x - x_op) + B (i - i_op), x laid out as ``plants.electric.X_*``."""
    return array_matrices(plant._p, theta_op, omega_op)


def array_matrices(p: np.ndarray, theta_op: float = THETA_OP_RAD,
                   omega_op: float = OMEGA_OP_RAD_S, contact: tuple[float, float] = (0.0, 0.0)
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``plant_matrices`` of the parameter array ``p`` (``ElectricJointParams.to_array``
    layout; a limb joint sets its own link inertia and M g l in it); ``contact``: a spring
    [N m/rad] and damper [N m s/rad] to ground acting through tau_ext."""
    key = (tuple(np.asarray(p, float).tolist()), float(theta_op), float(omega_op),
           float(contact[0]), float(contact[1]))
    A, B = _matrices(key)
    return A.copy(), B.copy()


@lru_cache(maxsize=512)
def _matrices(key: tuple) -> tuple[np.ndarray, np.ndarray]:
    p = np.array(key[0])
    theta, omega, k_c, b_c = key[1], key[2], key[3], key[4]
    tau_hold = p[P_MGL] * math.sin(theta)  # the torque that holds the forearm
    x0 = initial_state(p, theta, omega, tau_hold)
    i0 = float(x0[4])  # X_I

    def f(x: np.ndarray, u: float, te: float = 0.0) -> np.ndarray:
        return electric_step(p, x, u, te, 0.0)

    n = x0.size
    A = np.empty((n, n))
    scale = np.array([1e-6, 1e-5, 1e-6, 1e-5, 1e-4, 1e-4])
    for j in range(n):
        d = np.zeros(n)
        d[j] = scale[j]
        A[:, j] = (f(x0 + d, i0) - f(x0 - d, i0)) / (2 * scale[j])
    h = 1e-4
    B = (f(x0, i0 + h) - f(x0, i0 - h)) / (2 * h)
    if k_c or b_c:
        he = 1e-3
        Be = (f(x0, i0, he) - f(x0, i0, -he)) / (2 * he)
        A = A - np.outer(Be, k_c * np.eye(n)[X_TH] + b_c * np.eye(n)[X_OM])
    return A, B


def condition_matrices(p: np.ndarray, cond: Condition, theta_op: float = THETA_OP_RAD
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of ``p`` under ``cond``: in motion at ``OMEGA_OP_RAD_S`` with the Coulomb
    terms, at rest without them."""
    q = condition_array(p, cond)
    w = OMEGA_OP_RAD_S if cond.coulomb else 0.0
    return array_matrices(q, theta_op, w, (cond.contact_nm_per_rad, cond.contact_nms_per_rad))


# -- the controller ----------------------------------------------------------------------------
def controller_matrices(lp: PITorqueLoop, k_d: float, gm_slope: float = 0.0
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The LLTC's period at k_d [N m s/rad] as (Az, Bz, Cz, Dz): z' = Az z + Bz y,
    u = Cz z + Dz y, y = [theta, theta_dot, tau] as the controller sees them, z = [integral,
    tau_prev, rate]; gm_slope [N m/rad]: the gravity model's slope in tau_set (0: left out)."""
    g = 1.0 / (1.0 + k_d / lp.kd_ref)
    a = lp.rate_alpha
    dt = lp.dt
    ke = np.array([gm_slope, -k_d, -1.0])     # e = tau_set - k_d omega - tau
    kff = np.array([lp.k_ff * gm_slope, 0.0, 0.0])
    Az = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -a / dt, 1.0 - a]])
    Bz = np.vstack([g * lp.ki * dt * ke, [0.0, 0.0, 1.0], [0.0, 0.0, a / dt]])
    # u = integral_new + g kp e + k_ff tau_set - kdt g rate_new
    Cz = Az[0] - lp.kdt * g * Az[2]
    Dz = Bz[0] + g * lp.kp * ke + kff - lp.kdt * g * Bz[2]
    return Az, Bz, Cz, Dz


def _measurement(n: int) -> np.ndarray:
    C = np.zeros((3, n))
    C[0, X_TH], C[1, X_OM], C[2, X_TAUF] = 1.0, 1.0, 1.0
    return C


def closed_loop(A: np.ndarray, B: np.ndarray, lp: PITorqueLoop, k_d: float, delay: int,
                gm_slope: float = 0.0) -> np.ndarray:
    """The state matrix of the whole loop: plant x, the ``delay`` periods of held samples,
    the controller's z."""
    n = A.shape[0]
    C = _measurement(n)
    Az, Bz, Cz, Dz = controller_matrices(lp, k_d, gm_slope)
    nd = 3 * delay
    N = n + nd + 3
    F = np.zeros((N, N))
    F[:n, :n] = A
    # what the controller sees: S X
    S = np.zeros((3, N))
    if delay:
        S[:, n + nd - 3:n + nd] = np.eye(3)
        F[n:n + 3, :n] = C
        for k in range(1, delay):
            F[n + 3 * k:n + 3 * k + 3, n + 3 * (k - 1):n + 3 * k] = np.eye(3)
    else:
        S[:, :n] = C
    zs = slice(n + nd, N)
    F[zs, zs] = Az
    F[zs, :] += Bz @ S
    u_row = Dz @ S
    u_row[zs] += Cz
    F[:n, :] += np.outer(B, u_row)
    return F


def stable(F: np.ndarray) -> bool:
    """Every pole of the state matrix F within |z| < 1 + ``MARGINAL``."""
    return bool(np.all(np.abs(np.linalg.eigvals(F)) < 1.0 + MARGINAL))


class PlantResponse:
    """The frequency response of one linearised plant's seen measurements to the current
    set point on the grid ``freq.grid(dt)`` (and at any other frequencies): P(w) (3,)."""

    def __init__(self, A: np.ndarray, B: np.ndarray, dt: float, delay: int) -> None:
        self.A, self.B, self.dt, self.delay = A, B, float(dt), int(delay)
        self.w = freq.grid(dt)
        self.P = self.at(self.w)

    def at(self, w: np.ndarray) -> np.ndarray:
        """P at the angular frequencies w [rad/s]: shape (len(w), 3)."""
        n = self.A.shape[0]
        z = np.exp(1j * np.asarray(w, float) * self.dt)
        M = z[:, None, None] * np.eye(n) - self.A[None, :, :]
        X = np.linalg.solve(M, np.broadcast_to(self.B.astype(complex), (len(z), n))[..., None])
        Y = X[..., 0] @ _measurement(n).T
        return Y * (z ** -self.delay)[:, None]


def controller_response(lp: PITorqueLoop, k_d: float, w: np.ndarray, dt: float
                        ) -> np.ndarray:
    """K(w) (len(w), 3) of the LLTC at k_d [N m s/rad]: u = K y, in closed form
    (``controller_matrices``' transfer: the integral's z / (z - 1), the rate's backward
    difference through its first-order filter, a (z - 1) / (dt (z - 1 + a)))."""
    g = 1.0 / (1.0 + k_d / lp.kd_ref)
    a = lp.rate_alpha
    z = np.exp(1j * np.asarray(w, float) * dt)
    ke = np.array([0.0, -k_d, -1.0])
    pi = g * (lp.ki * dt * z / (z - 1.0) + lp.kp)
    K = pi[:, None] * ke[None, :]
    K[:, 2] -= g * lp.kdt * (a / dt) * (z - 1.0) / (z - 1.0 + a)
    return K


def controller_response_ss(lp: PITorqueLoop, k_d: float, w: np.ndarray, dt: float
                           ) -> np.ndarray:
    """``controller_response`` from the state-space form (``controller_matrices``)."""
    Az, Bz, Cz, Dz = controller_matrices(lp, k_d)
    z = np.exp(1j * np.asarray(w, float) * dt)
    M = z[:, None, None] * np.eye(3) - Az[None, :, :]
    X = np.linalg.solve(M, np.broadcast_to(Bz.astype(complex), (len(z), 3, 3)))
    return np.einsum("i,wij->wj", Cz, X) + Dz[None, :]


def loop_responses(P: np.ndarray, K: np.ndarray) -> dict[str, np.ndarray]:
    """L at the plant input (-K P) and at the torque sensor (-K_tau P_tau / (1 - K_o P_o),
    the angle and velocity paths closed), negative-feedback convention."""
    KP = K * P
    inner = 1.0 - KP[:, 0] - KP[:, 1]
    return {"plant_input": -KP.sum(axis=1), "sensor": -KP[:, 2] / inner}


def loop_margins(resp: PlantResponse, lp: PITorqueLoop, k_d: float = 0.0,
                 stable_loop: bool = True) -> dict[str, freq.Margins]:
    """The margins of both break points (``BREAKS``) of ``lp`` at k_d [N m s/rad];
    ``stable_loop``: whether the closed loop is stable (``stable(closed_loop(...))``)."""
    K = controller_response(lp, k_d, resp.w, resp.dt)
    Ls = loop_responses(resp.P, K)

    def fn(which: str):
        def f(w: np.ndarray) -> np.ndarray:
            return loop_responses(resp.at(w), controller_response(lp, k_d, w, resp.dt))[which]
        return f

    return {b: freq.margins(fn(b), resp.dt, resp.w, Ls[b], stable_loop) for b in BREAKS}


def _worst(ms: list[freq.Margins]) -> freq.Margins:
    pm = min(ms, key=lambda m: m.phase_margin_deg)
    return freq.Margins(min(m.gain_margin_db for m in ms), pm.phase_margin_deg,
                        pm.crossover_hz, min(m.delay_margin_s for m in ms),
                        min(m.modulus_margin for m in ms))


def margins_over(p: np.ndarray, lp: PITorqueLoop, conditions: tuple[Condition, ...],
                 k_ds: tuple[float, ...], delay: int, theta_op: float = THETA_OP_RAD
                 ) -> dict[str, float]:
    """The worst margins (``KEYS``) of ``lp`` over the plant ``conditions`` and the k_d
    values ``k_ds`` [N m s/rad], with ``delay`` periods of sensing delay."""
    per: dict[str, list[freq.Margins]] = {b: [] for b in BREAKS}
    ok = True
    for cond in conditions:
        A, B = condition_matrices(p, cond, theta_op)
        resp = plant_response(A, B, lp.dt, delay)
        for k_d in k_ds:
            st = stable(closed_loop(A, B, lp, k_d, delay))
            for b, m in loop_margins(resp, lp, k_d, st).items():
                per[b].append(m)
            ok = ok and st
    out: dict[str, float] = {}
    out.update(_worst(per["plant_input"] + per["sensor"]).as_dict("torque_loop"))
    out["closed_loop_stable"] = 1.0 if ok else 0.0
    for b in BREAKS:
        out.update(_worst(per[b]).as_dict(f"{b}_loop"))
    return {k: out[k] for k in KEYS}


def plant_response(A: np.ndarray, B: np.ndarray, dt: float, delay: int) -> PlantResponse:
    """A ``PlantResponse`` (cached on the matrices' bytes)."""
    return _response(A.tobytes(), B.tobytes(), A.shape[0], float(dt), int(delay))


@lru_cache(maxsize=256)
def _response(a: bytes, b: bytes, n: int, dt: float, delay: int) -> PlantResponse:
    A = np.frombuffer(a).reshape(n, n).copy()
    B = np.frombuffer(b).copy()
    return PlantResponse(A, B, dt, delay)


def sensing_delay(plant: ElectricArmar6) -> int:
    """The plant record's sensing delay [control periods]."""
    return int(plant.params.sensing.delay_periods)


def tbvc_margins(plant: ElectricArmar6, ctrl: TBVC, kd_lo: float,
                 theta_op: float = THETA_OP_RAD, conditions: tuple[Condition, ...] | None = None
                 ) -> dict[str, float]:
    """Worst margins (``KEYS``) of TBVC's loop over k_d in [kd_lo, kd_max] [N m s/rad]
    (``KD_POINTS`` values, geometric) with the plant's sensing delay, on the plant in motion
    and with the Coulomb terms removed, the forearm floating as under its gravity
    compensation (``conditions``: others). torque_loop_* is the worst
    of both break points; closed_loop_stable is 1 when no k_d and no condition gives a
    closed-loop pole beyond 1 + ``MARGINAL``."""
    conds = (IN_MOTION_FLOATING, FRICTION_REMOVED_FLOATING) if conditions is None \
        else conditions
    lo = min(max(kd_lo, 1e-6), ctrl.kd_max)
    k_ds = tuple(float(k) for k in np.geomspace(lo, ctrl.kd_max, KD_POINTS))
    return margins_over(plant._p, ctrl.loop, conds, k_ds, sensing_delay(plant), theta_op)


def lltc_margins(plant: ElectricArmar6, lp: PITorqueLoop,
                 conditions: tuple[Condition, ...] = (IN_MOTION_FLOATING,
                                                      FRICTION_REMOVED_FLOATING),
                 k_ds: tuple[float, ...] = (0.0,), delay: int | None = None
                 ) -> dict[str, float]:
    """The margins (``KEYS``) of the LLTC ``lp`` alone (k_d values ``k_ds``) on ``plant``
    with its sensing delay (``delay``: another number of periods)."""
    d = sensing_delay(plant) if delay is None else int(delay)
    return margins_over(plant._p, lp, conditions, k_ds, d)


__all__ = ["BREAKS", "Condition", "FRICTION_REMOVED", "FRICTION_REMOVED_FLOATING", "IN_MOTION",
           "IN_MOTION_FLOATING", "KD_POINTS", "KEYS",
           "PlantResponse", "array_matrices", "closed_loop", "condition_array",
           "condition_matrices", "controller_matrices", "controller_response",
           "controller_response_ss",
           "lltc_margins", "loop_margins", "loop_responses", "margins_over",
           "plant_matrices", "plant_response", "sensing_delay", "stable", "tbvc_margins"]
