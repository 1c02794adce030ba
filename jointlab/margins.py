"""Gain and phase margins of the hydraulic joint's linear loops.

The loops are those of the linear model at the operating angle (``plant.linearize``, the
true plant with its perturbations) under a hydraulic torque-servo controller, both taken from
the case itself (``loop_margins(plant, controller, theta_op)``, ``case_margins(case)``). The
controller's gains come from its blocks' linearisations (``HydraulicTorqueServo.linearize``:
the P servo, its valve feed-forwards and the torque law's ``TorqueGains``):

* torque loop: the P torque servo u = K_torque (tau_des - tau), broken at the valve command,
  with the position loop open and K_od left out (the paper treats V_FF = K_od theta_dot as a
  feed-forward, Fig. 10): L_t = K_torque G_tau,u.
* position loop: broken at tau_des with the torque servo and K_od closed:
  L_p = (K_pos - g') T_theta + K_vel T_theta_dot, T the torque-servoed joint from tau_des and
  g' [N m/rad] the slope of the gravity compensation at the operating angle (it feeds theta
  back positively).

A margin is ``inf`` when its loop never crosses (gain 1 or -180 degrees). Margins below 0 dB
or 0 degrees mean that loop is unstable when closed. ``closed_loop_stable`` is 1.0 when every
pole of the whole linear loop lies inside the unit circle.

The margins are python-control's ``stability_margins`` (its polynomial method for
discrete-time SISO loops: gain crossovers where |N(z)|^2 = |D(z)|^2, phase crossovers where
L(z) = L(1/z), roots on the unit circle, the smallest margin when there are several) written
here with numpy on the loops' polynomials, without python-control's objects: the same
operations in the same order, so the same numbers, ~0.2 ms a variant instead of ~25 ms.
Where python-control would fall back to its frequency-response method (a loop gain below
1e-4 of the denominator's, ``_likely_numerical_inaccuracy``) python-control itself is called.
``loop_margins_control`` is the python-control path, kept for tests and the benchmark.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

import numpy as np

_ENABLED: ContextVar[bool] = ContextVar("jointlab_margins", default=True)

#: the metric keys, in order
KEYS = ("torque_loop_gain_margin_db", "torque_loop_phase_margin_deg",
        "torque_loop_crossover_hz", "position_loop_gain_margin_db",
        "position_loop_phase_margin_deg", "position_loop_crossover_hz",
        "closed_loop_stable")
#: operating angle when a case gives none [rad] (the paper's)
DEFAULT_THETA_OP = 0.5
_EPS = np.finfo(float).eps


@contextmanager
def disabled() -> Iterator[None]:
    """Within this block ``loop_margins`` returns {} (fast sweeps that skip the margins)."""
    tok = _ENABLED.set(False)
    try:
        yield
    finally:
        _ENABLED.reset(tok)


def enabled() -> bool:
    """False inside ``disabled()``: callers can skip building what the margins need."""
    return _ENABLED.get()


# -- the margins of one discrete SISO loop -------------------------------------------------
def _tf(A: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """num, den of c (zI - A)^-1 b as python-control gets them (scipy ``ss2tf`` with D = 0,
    then ``TransferFunction``'s dropping of leading zeros)."""
    den = np.poly(A)
    num = np.poly(A - np.dot(b, c)) + np.array([-1.0]) * den
    nz = np.flatnonzero(num)
    if nz.size == 0:
        return np.zeros(1), np.ones(1)
    return num[nz[0]:], den


def _on_circle(z: np.ndarray, dt: float, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Roots z on the unit circle (to eps) with angle in [0, pi), and their w [rad/s]."""
    z = z[np.abs(np.abs(z) - 1.) < eps]
    zarg = np.angle(z)
    zidx = (0 <= zarg) * (zarg < np.pi)
    return z[zidx], zarg[zidx] / dt


def _eval(num: np.ndarray, den: np.ndarray, z: np.ndarray) -> np.ndarray:
    x = np.atleast_1d(z).astype(complex, copy=False)
    with np.errstate(all="ignore"):
        return np.polyval(num, x) / np.polyval(den, x)


def _tf_margins(num: np.ndarray, den: np.ndarray, dt: float
                ) -> tuple[float, float, float] | None:
    """(gain margin [-], phase margin [deg], gain crossover [rad/s]) of the discrete loop
    num(z)/den(z), as ``control.stability_margins``; None where it would use 'frd'."""
    p_q = len(num) - len(den)
    num_inv, den_inv = num[::-1], den[::-1]
    x = [1] + [0] * (-p_q)
    # |L| = 1: num(z) num(1/z) = den(z) den(1/z); also python-control's accuracy test
    p1 = np.polymul(num, num_inv)
    p2 = np.polymul(den, den_inv)
    if p_q < 0:
        p1 = np.polymul(p1, x)
    if np.linalg.norm(p1) < 1e-4 * np.linalg.norm(p2):
        return None
    z, wc = _on_circle(np.roots(np.polysub(p1, p2)), dt, _EPS ** (1 / len(p2)))
    keep = wc > 0.0
    z, wc = z[keep], wc[keep]
    wc_resp = _eval(num, den, z)
    # phase crossing: L(z) = L(1/z), num(z) den(1/z) = num(1/z) den(z)
    q1 = np.polymul(num, den_inv)
    q2 = np.polymul(num_inv, den)
    if p_q < 0:
        q2 = np.polymul(q2, x)
    z, w_180 = _on_circle(np.roots(np.polysub(q1, q2)), dt, _EPS ** (1 / len(q2)))
    keep = w_180 >= 0.0
    z, w_180 = z[keep], w_180[keep]
    w180_resp = _eval(num, den, z)
    # the negative real axis only, sorted by frequency
    neg = w180_resp <= 0.
    w_180, w180_resp = w_180[neg], w180_resp[neg]
    idx = np.argsort(w_180)
    w_180, w180_resp = w_180[idx], w180_resp[idx]
    idx = np.argsort(wc)
    wc, wc_resp = wc[idx], wc_resp[idx]
    with np.errstate(all="ignore"):
        GM = 1. / np.abs(w180_resp)
    PM = np.remainder(np.angle(wc_resp, deg=True), 360.) - 180.
    if GM.shape[0] and not np.isinf(GM).all():
        with np.errstate(all="ignore"):
            lg = np.abs(np.log(GM))
        gm = GM[np.where(lg == np.min(lg))][0]
    else:
        gm = math.inf
    if PM.shape[0]:
        pmidx = np.where(np.abs(PM) == np.amin(np.abs(PM)))[0]
        pm, wgc = PM[pmidx][0], wc[pmidx][0]
    else:
        pm, wgc = math.inf, math.nan
    return gm, pm, wgc


def _control_margins(A: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float
                     ) -> tuple[float, float, float]:
    """python-control's (gain margin [-], phase margin [deg], gain crossover [rad/s])."""
    import warnings

    import control

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, _sm, _wpc, wgc, _wms = control.stability_margins(
            control.ss(A, b, c, 0.0, dt))
    return gm, pm, wgc


def _siso(A: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float, fast: bool
          ) -> list[float]:
    """[gain margin dB, phase margin deg, gain crossover Hz] of the loop c (zI - A)^-1 b."""
    r = _tf_margins(*_tf(A, b, c), dt) if fast else None
    gm, pm, wgc = _control_margins(A, b, c, dt) if r is None else r
    gm_db = 20.0 * math.log10(gm) if (math.isfinite(gm) and gm > 0) else math.inf
    return [float(gm_db), float(pm), float(wgc) / (2 * math.pi)]


# -- the loops of a plant and a controller --------------------------------------------------
def _loops(A: np.ndarray, B: np.ndarray, C: np.ndarray, dt: float, gains: Any, fast: bool
           ) -> dict[str, float]:
    """The margins (``KEYS``) of plant x' = A x + B u, y = C x = [theta, theta_dot, tau]
    under the servo linearisation ``gains`` (``HydraulicTorqueServo.linearize``)."""
    servo = np.array([gains.servo])          # du/dy of the P servo [valve units per y]
    ff = np.array([gains.feedforward])       # du/dy of the valve feed-forwards (K_od)
    law = gains.torque                       # d tau_des/dy (TorqueGains)
    k = float(gains.k_tau_des)               # du/d tau_des [valve units/N m]
    c_t = 0.0 - servo                        # torque loop: u = -c_t y, K_od left out
    K_in = 0.0 - (servo + ff)                # servo and K_od closed: u = k tau_des - K_in y
    Kp = 0.0 - np.array([[law.theta, law.theta_dot, law.tau]])  # tau_des = -Kp y (+ ref)
    out = _siso(A, B, c_t @ C, dt, fast)
    if law.position_loop:
        A_T = A + (-B) @ K_in @ C            # the torque-servoed joint from tau_des
        out += _siso(A_T, B * k, Kp @ C, dt, fast)
    else:
        out += [math.nan, math.nan, math.nan]
    K_all = K_in + k * Kp
    poles = np.linalg.eigvals(A - B @ (K_all @ C))
    out.append(1.0 if np.all(np.abs(poles) < 1.0) else 0.0)
    return dict(zip(KEYS, out, strict=True))


def loop_margins(plant: Any, controller: Any, theta_op: float = DEFAULT_THETA_OP, *,
                 fast: bool = True) -> dict[str, float]:
    """Margins of the torque and position loops of ``plant`` under ``controller`` at the
    operating angle ``theta_op`` [rad].

    ``plant.linearize(theta_op)`` gives the linear model (input u, outputs [theta,
    theta_dot, tau]); ``controller.linearize(theta_op)`` its gains (a
    ``HydraulicTorqueServo``). Keys: torque_loop_gain_margin_db, torque_loop_phase_margin_deg,
    torque_loop_crossover_hz, position_loop_* (the same; NaN without a position loop) and
    closed_loop_stable (1 or 0). Empty inside ``disabled()`` or when the plant or the
    controller cannot be linearised. ``fast=False``: python-control's ``stability_margins``
    (the reference).
    """
    if not _ENABLED.get():
        return {}
    if not (hasattr(plant, "linearize") and hasattr(controller, "linearize")):
        return {}
    theta_op = float(theta_op)
    gains = controller.linearize(theta_op)
    sys = plant.linearize(theta_op)
    A = np.asarray(sys.A, dtype=float)
    B = np.asarray(sys.B, dtype=float)
    C = np.asarray(sys.C, dtype=float)
    return _loops(A, B, C, float(sys.dt), gains, fast)


def loop_margins_control(plant: Any, controller: Any, theta_op: float = DEFAULT_THETA_OP
                         ) -> dict[str, float]:
    """``loop_margins`` computed by python-control's ``stability_margins`` (~25 ms)."""
    return loop_margins(plant, controller, theta_op, fast=False)


def case_margins(case: Any) -> dict[str, float]:
    """``loop_margins`` of a ``Case``: its plant and controller at its initial angle
    (``case.x0.theta`` [rad], else ``DEFAULT_THETA_OP``)."""
    x0 = getattr(case, "x0", None)
    theta_op = DEFAULT_THETA_OP if x0 is None else float(x0.theta)
    return loop_margins(case.plant, case.controller, theta_op)


__all__ = ["DEFAULT_THETA_OP", "KEYS", "case_margins", "disabled", "enabled", "loop_margins",
           "loop_margins_control"]
