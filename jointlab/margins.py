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

The margins are computed here with numpy and plain floats (``_exact_margins``, ~0.1 ms a
loop): the loop mapped by z = (1 + s)/(1 - s) to (1 - s) c (sI - Ac)^-1 bt, gain crossovers
and phase crossings as the real roots of two polynomials in u = tan^2(w dt/2) (degree n and
n - 1), the smallest margin chosen as python-control's ``stability_margins`` chooses it
(lowest |log gain margin|, lowest |phase margin|, a phase crossing at w = 0 counted, one at the
Nyquist frequency not). python-control itself works in z, where the joint's slow poles
cluster at 1, and falls back to interpolating a spline of the frequency response for most
position loops: its numbers are ~1e-8 off (tests/test_margins_numerics.py). python-control
is still used where I + A is near singular (a pole near z = -1), and by
``loop_margins_control`` (the reference, ~25 ms).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import TYPE_CHECKING, Any

import numpy as np

from jointlab.control.base import Controller, NotLinear
from jointlab.control.torque_servo import HydraulicTorqueServo
from jointlab.plants.base import HydraulicPlant, Plant

if TYPE_CHECKING:
    from jointlab.experiments.spec import Case

_ENABLED: ContextVar[bool] = ContextVar("jointlab_margins", default=True)

#: the metric keys, in order
KEYS = ("torque_loop_gain_margin_db", "torque_loop_phase_margin_deg",
        "torque_loop_crossover_hz", "position_loop_gain_margin_db",
        "position_loop_phase_margin_deg", "position_loop_crossover_hz",
        "closed_loop_stable")
#: operating angle when a case gives none [rad] (the paper's)
DEFAULT_THETA_OP = 0.5
_EPS = np.finfo(float).eps
_EYE3 = np.eye(3)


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
# Polynomials are lists of floats, lowest power first. With z = (1 + s)/(1 - s) (so that
# z = e^{j theta} is s = j nu, nu = tan(theta/2) in [0, inf)) the loop c (zI - A)^-1 b is
# L = (1 - s) c (sI - Ac)^-1 bt, Ac = (I + A)^-1 (A - I), bt = (I + A)^-1 b: poles near z = 1
# (slow poles of a fast-sampled joint) become poles near s = 0 with their own scale, so the
# crossing polynomials in u = nu^2 are well conditioned (in z they cluster at 1).
def _pmul(a: list, b: list) -> list:
    out = [0.0] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            out[i + j] += x * y
    return out


def _padd(a: list, b: list, sign: float = 1.0) -> list:
    n = max(len(a), len(b))
    a = a + [0.0] * (n - len(a))
    b = b + [0.0] * (n - len(b))
    return [x + sign * y for x, y in zip(a, b, strict=True)]


def _even_odd(p: list) -> tuple[list, list]:
    """P(j nu) = E(u) + j nu O(u), u = nu^2: E, O in u (the even and odd parts at s^2 = -u)."""
    ev = [c * (-1.0) ** i for i, c in enumerate(p[0::2])]
    od = [c * (-1.0) ** i for i, c in enumerate(p[1::2])]
    return ev or [0.0], od or [0.0]


def _peval(p: list, x: float) -> tuple[float, float]:
    """p(x) and p'(x) (Horner)."""
    f = df = 0.0
    for c in reversed(p):
        df = df * x + f
        f = f * x + c
    return f, df


def _noise(p: list, x: float) -> float:
    """A bound on the rounding error of p(x) by Horner: 2 n eps sum |p_i| |x|^i."""
    e = 0.0
    ax = abs(x)
    for c in reversed(p):
        e = e * ax + abs(c)
    return 2.0 * len(p) * _EPS * e


def _root_in(p: list, a: float, b: float, fa: float) -> float:
    """The root of p in (a, b), p(a) p(b) < 0: Newton's method kept inside the bracket,
    bisecting (geometrically across decades) where it would leave it."""
    def split(a: float, b: float) -> float:
        lo = max(a, 1e-30 * b)
        return math.sqrt(lo * b) if b > 4.0 * lo else 0.5 * (a + b)

    x = split(a, b)
    for _ in range(200):
        f, df = _peval(p, x)
        if abs(f) <= _noise(p, x):  # p(x) is 0 to its rounding: as close as p tells
            return x
        if (f < 0.0) == (fa < 0.0):
            a, fa = x, f
        else:
            b = x
        xn = x - f / df if df != 0.0 else math.nan
        if not (a < xn < b):
            xn = split(a, b)
        if abs(xn - x) <= 4.0 * _EPS * abs(xn) or b - a <= 4.0 * _EPS * abs(b):
            return xn
        x = xn
    return x


def _quadratic_roots(p: list) -> list[float]:
    """Real roots of p0 + p1 x + p2 x^2 (p2 != 0), ascending (none for a double root)."""
    c0, c1, c2 = p
    disc = c1 * c1 - 4.0 * c2 * c0
    if disc <= 0.0:
        return []
    q = -0.5 * (c1 + math.copysign(math.sqrt(disc), c1))
    return sorted((q / c2, c0 / q)) if q != 0.0 else [0.0]


def _low_degree_roots(p: list) -> list[float]:
    """The real roots u > 0 of p (lowest power first, trimmed, degree <= 2) where it changes
    sign, ascending, in closed form."""
    if len(p) < 2:
        return []
    if len(p) == 2:
        r = -p[0] / p[1]
        return [r] if 0.0 < r < math.inf else []
    return [r for r in _quadratic_roots(p) if 0.0 < r < math.inf]


def _real_roots(p: list) -> list[float]:
    """The real roots u > 0 of the polynomial p (lowest power first) where it changes sign
    (a tangency is no crossing), ascending. Degree <= 2 in closed form; higher: the real
    eigenvalues of the companion matrix, each polished by Newton's method inside a bracket
    where p changes sign."""
    while len(p) > 1 and p[-1] == 0.0:
        p = p[:-1]
    if len(p) < 4:
        return _low_degree_roots(p)
    comp = np.diag(np.ones(len(p) - 2), -1)
    comp[0, :] = [-c / p[-1] for c in p[-2::-1]]
    out = []
    for z in np.linalg.eigvals(comp):
        x = float(z.real)
        if abs(z.imag) > 1e-6 * abs(x) or x <= 0.0:
            continue
        for w in (1e-9, 1e-6, 1e-3):  # a bracket around the eigenvalue
            a, b = x * (1 - w), x * (1 + w)
            fa, fb = _peval(p, a)[0], _peval(p, b)[0]
            if fa * fb < 0.0:
                out.append(_root_in(p, a, b, fa))
                break
    return sorted(out)


def _horner(p: list, x: complex) -> complex:
    acc = 0j
    for c in reversed(p):
        acc = acc * x + c
    return acc


def _exact_margins(A: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float
                   ) -> tuple[float, float, float] | None:
    """(gain margin [-], phase margin [deg], gain crossover [rad/s]) of the discrete loop
    c (zI - A)^-1 b, chosen as ``control.stability_margins`` chooses them (the smallest
    |log gain margin|, the smallest |phase margin|, the lowest frequency on ties; a phase
    crossing at w = 0 counts, one at the Nyquist frequency not); None where I + A is near
    singular (a pole near z = -1)."""
    n = A.shape[0]
    M1 = np.eye(n) + A
    lam = np.linalg.eigvals(A)
    if np.min(np.abs(1.0 + lam)) < 1e-6:
        return None
    F = np.linalg.solve(M1, np.column_stack((A - np.eye(n), b)))
    Ac, bt = F[:, :n], F[:, n]
    # denominator: prod (s - p_i), p_i = (lam_i - 1)/(lam_i + 1), real coefficients
    den = [1.0 + 0j]
    for lm in lam:
        den = _pmul(den, [-(lm - 1.0) / (lm + 1.0), 1.0])
    D = [x.real for x in den]
    den_hi = D[::-1]  # highest power first: d_0 = 1, d_1, ..., d_n
    # numerator of c (sI - Ac)^-1 bt from the Markov parameters h_k = c Ac^k bt
    cv = np.ravel(c)
    v = bt
    h = []
    for _ in range(n):
        h.append(float(cv @ v))
        v = Ac @ v
    N = [sum(den_hi[j] * h[k - j] for j in range(k + 1)) for k in range(n)][::-1]
    P = _pmul([1.0, -1.0], N)  # (1 - s) N(s)
    Pe, Po = _even_odd(P)
    De, Do = _even_odd(D)
    mag_P = _padd(_pmul(Pe, Pe), [0.0] + _pmul(Po, Po))   # |P(j nu)|^2 in u
    mag_D = _padd(_pmul(De, De), [0.0] + _pmul(Do, Do))
    # gain crossovers |P| = |D|; phase crossings Im(P conj D) = nu (Po De - Pe Do) = 0
    u_c = _real_roots(_padd(mag_P, mag_D, -1.0))
    u_180 = _real_roots(_padd(_pmul(Po, De), _pmul(Pe, Do), -1.0))

    def resp(u: float) -> complex:
        s = 1j * math.sqrt(u)
        return _horner(P, s) / _horner(D, s)

    gms: list[float] = []
    if D[0] != 0.0 and P[0] / D[0] < 0.0:  # the real axis at w = 0
        gms.append(abs(D[0] / P[0]))
    for u in u_180:
        L = resp(u)
        if L.real <= 0.0:
            gms.append(1.0 / abs(L) if L != 0 else math.inf)
    finite = [g for g in gms if not math.isinf(g)]
    if finite:
        lg = [abs(math.log(g)) if g > 0 else math.inf for g in gms]
        gm = gms[lg.index(min(lg))]
    else:
        gm = math.inf
    pm, wgc = math.inf, math.nan
    for u in u_c:
        L = resp(u)
        x = math.degrees(math.atan2(L.imag, L.real)) % 360.0 - 180.0
        if abs(x) < abs(pm):
            pm, wgc = x, 2.0 * math.atan(math.sqrt(u)) / dt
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
    r = _exact_margins(A, b, c, dt) if fast else None
    gm, pm, wgc = _control_margins(A, b, c, dt) if r is None else r
    gm_db = 20.0 * math.log10(gm) if (math.isfinite(gm) and gm > 0) else math.inf
    return [float(gm_db), float(pm), float(wgc) / (2 * math.pi)]


def siso_margins(A: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float
                 ) -> tuple[float, float, float]:
    """(gain margin [dB], phase margin [deg], gain crossover [Hz]) of the discrete loop
    L = c (zI - A)^-1 b (period dt [s], negative feedback); inf where it never crosses."""
    gm, pm, hz = _siso(np.asarray(A, dtype=float), np.asarray(b, dtype=float),
                       np.asarray(c, dtype=float), float(dt), True)
    return gm, pm, hz


# -- the loops of a plant and a controller --------------------------------------------------
def _loop_systems(A: np.ndarray, B: np.ndarray, C: np.ndarray, gains: Any) -> dict:
    """The loops of plant x' = A x + B u, y = C x = [theta, theta_dot, tau] under the servo
    linearisation ``gains`` (``HydraulicTorqueServo.linearize``): {"torque": (A, b, c),
    "position": (A, b, c) or None, "closed": the whole loop's state matrix}, each SISO loop
    L = c (zI - A)^-1 b with negative feedback."""
    servo = np.array([gains.servo])          # du/dy of the P servo [valve units per y]
    ff = np.array([gains.feedforward])       # du/dy of the valve feed-forwards (K_od)
    law = gains.torque                       # d tau_des/dy (TorqueGains)
    k = float(gains.k_tau_des)               # du/d tau_des [valve units/N m]
    c_t = 0.0 - servo                        # torque loop: u = -c_t y, K_od left out
    K_in = 0.0 - (servo + ff)                # servo and K_od closed: u = k tau_des - K_in y
    Kp = 0.0 - np.array([[law.theta, law.theta_dot, law.tau]])  # tau_des = -Kp y (+ ref)
    out: dict = {"torque": (A, B, c_t @ C), "position": None}
    if law.position_loop:
        A_T = A + (-B) @ K_in @ C            # the torque-servoed joint from tau_des
        out["position"] = (A_T, B * k, Kp @ C)
    out["closed"] = A - B @ ((K_in + k * Kp) @ C)
    return out


def _loops(A: np.ndarray, B: np.ndarray, C: np.ndarray, dt: float, gains: Any, fast: bool
           ) -> dict[str, float]:
    """The margins (``KEYS``) of the plant (A, B, C, dt) under the servo ``gains``."""
    loops: dict[str, Any] = _loop_systems(A, B, C, gains)
    a, b, c = loops["torque"]
    out = _siso(a, b, c, dt, fast)
    pos = loops["position"]
    out += [math.nan, math.nan, math.nan] if pos is None else _siso(pos[0], pos[1], pos[2], dt,
                                                                     fast)
    poles = np.linalg.eigvals(loops["closed"])
    out.append(1.0 if np.all(np.abs(poles) < 1.0) else 0.0)
    return dict(zip(KEYS, out, strict=True))


def loop_margins(plant: Plant, controller: Controller, theta_op: float = DEFAULT_THETA_OP,
                 *, fast: bool = True) -> dict[str, float]:
    """Margins of the torque and position loops of ``plant`` under ``controller`` at the
    operating angle ``theta_op`` [rad].

    A ``HydraulicPlant``'s ``linear_matrices(theta_op)`` give the linear model (input u,
    states = outputs [theta, theta_dot, tau]); a ``HydraulicTorqueServo``'s
    ``linearize(theta_op)`` its gains. Keys: torque_loop_gain_margin_db,
    torque_loop_phase_margin_deg, torque_loop_crossover_hz, position_loop_* (the same; NaN
    without a position loop) and closed_loop_stable (1 or 0). Empty inside ``disabled()``,
    for other plants or controllers, or when a torque law has no linearisation.
    ``fast=False``: python-control's ``stability_margins`` (the reference).
    """
    if not _ENABLED.get():
        return {}
    if not (isinstance(plant, HydraulicPlant) and isinstance(controller, HydraulicTorqueServo)):
        return {}
    theta_op = float(theta_op)
    try:
        gains = controller.linearize(theta_op)
    except NotLinear:
        return {}
    A, B = plant.linear_matrices(theta_op)
    return _loops(np.asarray(A, dtype=float), np.asarray(B, dtype=float), _EYE3, float(plant.dt),
                  gains, fast)


def loop_margins_control(plant: Plant, controller: Controller,
                         theta_op: float = DEFAULT_THETA_OP) -> dict[str, float]:
    """``loop_margins`` computed by python-control's ``stability_margins`` (~25 ms)."""
    return loop_margins(plant, controller, theta_op, fast=False)


def case_margins(case: Case) -> dict[str, float]:
    """``loop_margins`` of a ``Case``: its plant and controller at its initial angle
    (``case.x0.theta`` [rad], else ``DEFAULT_THETA_OP``)."""
    x0 = case.x0
    theta_op = DEFAULT_THETA_OP if x0 is None else float(x0.theta)
    return loop_margins(case.plant, case.controller, theta_op)


__all__ = ["DEFAULT_THETA_OP", "KEYS", "case_margins", "disabled", "enabled", "loop_margins",
           "loop_margins_control", "siso_margins"]
