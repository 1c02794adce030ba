"""Margins of the hydraulic joint's linear loops, as the loop runs (with the sensing delay).

The loops are those of the linear model at the operating angle (``plant.linearize``, the
true plant with its perturbations) under a hydraulic torque-servo controller, both taken from
the case itself (``loop_margins(plant, controller, theta_op)``, ``case_margins(case)``). The
controller's gains come from its blocks' linearisations (``HydraulicTorqueServo.linearize``:
the P servo, its valve feed-forwards and the torque law's ``TorqueGains``).

**The delay.** With realistic sensing (``jointlab.sensing``) the controller acts on the
sample of the previous period: u_k = f(y_(k-1)). The plant record's ``delay_periods`` (0
with ideal sensing; ``delay_of``) is in every loop below: the stateless controller commutes
with the delay, so the plant's input is delayed by N periods (``with_delay``: N shift
states, a pole at z = 0 each). The paper's discrete model already holds the zero-order hold
of the valve command; the Sarcos load cell has no filter in the model.

* torque loop, at the torque sensor: the P torque servo u = K_torque (tau_des - tau) with
  the position loop open and K_od left out (the paper treats V_FF = K_od theta_dot as a
  feed-forward, Fig. 10): L_t = z^-N K_torque G_tau,u.
* position loop, at tau_des with the torque servo and K_od closed (their delay inside):
  L_p = (K_pos - g') T_theta + K_vel T_theta_dot, T the torque-servoed joint from tau_des and
  g' [N m/rad] the slope of the gravity compensation at the operating angle (it feeds theta
  back positively).
* input loop, at the plant input (the valve command) with every path closed: L_u = z^-N K G,
  K every gain from [theta, theta_dot, tau] to u. Its delay margin is the whole stack's: the
  delay beyond N after which the joint is unstable. NaN on a torque stack (no position
  loop), where the limb floats.

Per loop (``PER_LOOP``): gain margin [dB], phase margin [deg], gain crossover [Hz], delay
margin [s] (the smallest (PM_i mod 360 deg) / w_i over every gain crossover w_i: the added
delay that first puts a closed-loop pole on the unit circle; 0 if the loop is unstable when
closed, inf if |L| never crosses 1) and modulus margin min |1 + L| over [0, pi/dt] [-] (the
distance to -1; a gain margin of at least 1/(1 - MM) and a phase margin of at least
2 asin(MM/2) follow from it). A margin is ``inf`` when its loop never crosses (gain 1 or
-180 degrees). Margins below 0 dB or 0 degrees mean that loop is unstable when closed (for
an open loop that is itself stable). ``closed_loop_stable`` is 1.0 when no pole of the whole
linear loop with the delay lies outside the unit circle by more than ``NEUTRAL_TOL`` (a
mode on it to rounding is neutral, so the flag does not hang on the last bit).

The margins are computed here with numpy and plain floats (``_exact_all``, ~0.1-0.5 ms a
loop): the loop mapped by z = (1 + s)/(1 - s) to (1 - s) c (sI - Ac)^-1 bt, gain crossovers
and phase crossings as the real roots of two polynomials in u = tan^2(w dt/2) (degree n and
n - 1), the smallest margin chosen as python-control's ``stability_margins`` chooses it
(lowest |log gain margin|, lowest |phase margin|, a phase crossing at w = 0 counted, one at the
Nyquist frequency not); the modulus margin from the stationary points of |1 + L|^2 in u,
backed by a fixed frequency grid. python-control itself works in z, where the joint's slow
poles cluster at 1, and falls back to interpolating a spline of the frequency response for
most position loops: its numbers are ~1e-8 off (tests/test_margins_numerics.py), and on the
delayed loops it misses crossings near the Nyquist frequency and reports stability margins
that are not |1 + L| at its own frequency (tests/test_margins_delay.py). python-control is
still used where I + A is near singular (a pole near z = -1), and by ``loop_margins_control``
(the reference, ~25 ms).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any, Protocol

import numpy as np

from jointlab.control.base import Controller, NotLinear
from jointlab.control.torque_servo import HydraulicTorqueServo
from jointlab.design.polyloop import (
    bilinear,
    even_odd,
    horner,
    mag2,
    modulus,
    padd,
    pmul,
    real_roots,
)
from jointlab.plants.base import HydraulicPlant, Plant
from jointlab.signals import Start


class CaseLike(Protocol):
    """What ``case_margins`` reads of a case (``jointlab.experiments.spec.Case`` has it;
    margins sits below experiments, so it names the fields, not the class)."""

    @property
    def plant(self) -> Any: ...
    @property
    def controller(self) -> Any: ...
    @property
    def x0(self) -> Start | None: ...

_ENABLED: ContextVar[bool] = ContextVar("jointlab_margins", default=True)

#: the loops, in order: the torque loop at the torque sensor, the position loop at tau_des,
#: every path at the plant input (the valve command)
LOOPS = ("torque_loop", "position_loop", "input_loop")
#: the margins of each loop: gain [dB], phase [deg], gain crossover [Hz], delay margin [s]
#: (the delay beyond the one the loop runs with that reaches instability), modulus margin
#: min |1 + L| [-]
PER_LOOP = ("gain_margin_db", "phase_margin_deg", "crossover_hz", "delay_margin_s",
            "modulus_margin")
#: the predicted torque noise at rest: std of the measured torque [N m] that the sensors'
#: noise gives through the linear loop with the delay (``rest_torque_noise``)
NOISE_KEY = "rest_torque_noise_nm"
#: the metric keys, in order
KEYS = (*(f"{loop}_{m}" for loop in LOOPS for m in PER_LOOP), "closed_loop_stable", NOISE_KEY)
#: how far outside the unit circle [-] a closed-loop pole may lie and still count as neutral
#: (a mode that grows by a factor e only after 10^9 periods, 11 days at 1 kHz): rounding
#: puts an exact z = 1 on either side by ~1e-15
NEUTRAL_TOL = 1e-9
#: the most periods of delay a loop model takes (``delay_periods``) [-]
MAX_DELAY_PERIODS = 64
#: operating angle when a case gives none [rad] (the paper's)
DEFAULT_THETA_OP = 0.5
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


def _exact_all(A: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float
               ) -> tuple[float, float, float, float, float] | None:
    """(gain margin [-], phase margin [deg], gain crossover [rad/s], delay margin [s], modulus
    margin [-]) of the discrete loop c (zI - A)^-1 b. Gain and phase margins are chosen as
    ``control.stability_margins`` chooses them (the smallest |log gain margin|, the smallest
    |phase margin|, the lowest frequency on ties; a phase crossing at w = 0 counts, one at
    the Nyquist frequency not). The delay margin is the smallest over every gain crossover
    w_i of (PM_i mod 360 deg) / w_i, the first added delay that puts a closed-loop pole on
    the unit circle (inf: no crossover; the caller sets 0 for a loop unstable when closed).
    None where I + A is near singular (a pole near z = -1)."""
    pd = bilinear(A, b, c)
    if pd is None:
        return None
    P, D = pd
    Pe, Po = even_odd(P)
    De, Do = even_odd(D)
    # gain crossovers |P| = |D|; phase crossings Im(P conj D) = nu (Po De - Pe Do) = 0
    u_c = real_roots(padd(mag2(P), mag2(D), -1.0))
    u_180 = real_roots(padd(pmul(Po, De), pmul(Pe, Do), -1.0))

    def resp(u: float) -> complex:
        s = 1j * math.sqrt(u)
        return horner(P, s) / horner(D, s)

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
    pm, wgc, dm = math.inf, math.nan, math.inf
    for u in u_c:
        L = resp(u)
        x = math.degrees(math.atan2(L.imag, L.real)) % 360.0 - 180.0
        w = 2.0 * math.atan(math.sqrt(u)) / dt
        if abs(x) < abs(pm):
            pm, wgc = x, w
        dm = min(dm, math.radians(x % 360.0) / w)
    return gm, pm, wgc, dm, modulus(P, D)


def _exact_margins(A: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float
                   ) -> tuple[float, float, float] | None:
    """(gain margin [-], phase margin [deg], gain crossover [rad/s]) of ``_exact_all``; None
    where I + A is near singular."""
    r = _exact_all(A, b, c, dt)
    return None if r is None else r[:3]


def _control_margins(A: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float
                     ) -> tuple[float, float, float, float, float]:
    """python-control's (gain margin [-], phase margin [deg], gain crossover [rad/s], delay
    margin [s] from every crossover it finds, stability margin min |1 + L| [-])."""
    import warnings

    import control

    sys = control.ss(A, b, c, 0.0, dt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, sm, _wpc, wgc, _wms = control.stability_margins(sys)
        _g, pms, _s, _wp, wgcs, _w = control.stability_margins(sys, returnall=True)
    dms = [math.radians(float(p) % 360.0) / float(w) for p, w in
           zip(np.atleast_1d(pms), np.atleast_1d(wgcs), strict=True) if float(w) > 0.0]
    return gm, pm, wgc, min(dms, default=math.inf), float(sm)


def _stable(A: np.ndarray) -> bool:
    """Whether no eigenvalue of A lies outside the unit circle by more than ``NEUTRAL_TOL``:
    a mode on the circle to rounding (the floating limb of a torque stack whose gravity
    compensation cancels the model's gravity spring exactly: z = 1 +- 1e-15) is neutral,
    not unstable, so the flag does not depend on the last bit of the eigenvalues."""
    return bool(np.all(np.abs(np.linalg.eigvals(A)) < 1.0 + NEUTRAL_TOL))


def _siso(A: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float, fast: bool
          ) -> list[float]:
    """[gain margin dB, phase margin deg, gain crossover Hz, delay margin s, modulus margin]
    of the loop c (zI - A)^-1 b (``PER_LOOP``); the delay margin is 0 where the loop is
    unstable when closed (no added delay is tolerated: it fails already)."""
    r = _exact_all(A, b, c, dt) if fast else None
    gm, pm, wgc, dm, mm = _control_margins(A, b, c, dt) if r is None else r
    gm_db = 20.0 * math.log10(gm) if (math.isfinite(gm) and gm > 0) else math.inf
    if not _stable(A - np.outer(np.ravel(b), np.ravel(c))):
        dm = 0.0
    return [float(gm_db), float(pm), float(wgc) / (2 * math.pi), float(dm), float(mm)]


def siso_margins(A: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float
                 ) -> tuple[float, float, float]:
    """(gain margin [dB], phase margin [deg], gain crossover [Hz]) of the discrete loop
    L = c (zI - A)^-1 b (period dt [s], negative feedback); inf where it never crosses."""
    gm, pm, hz, _dm, _mm = siso_robustness(A, b, c, dt)
    return gm, pm, hz


def siso_robustness(A: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float,
                    delay_periods: int = 0) -> tuple[float, float, float, float, float]:
    """(gain margin [dB], phase margin [deg], gain crossover [Hz], delay margin [s], modulus
    margin min |1 + L| [-]) of the discrete loop L = z^-delay_periods c (zI - A)^-1 b (period
    dt [s], negative feedback). The delay margin is the delay beyond ``delay_periods`` that
    the closed loop takes before a pole reaches the unit circle (0 if it is unstable
    already, inf if |L| never crosses 1)."""
    A, b, c = (np.asarray(x, dtype=float) for x in (A, b, c))
    b = b.reshape(-1, 1)
    c = c.reshape(1, -1)
    A, b, c = with_delay(A, b, c, delay_periods)
    gm, pm, hz, dm, mm = _siso(A, b, c, float(dt), True)
    return gm, pm, hz, dm, mm


def with_delay(A: np.ndarray, B: np.ndarray, C: np.ndarray, delay_periods: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plant x' = A x + B u, y = C x with its input ``delay_periods`` periods late:
    (A_d, B_d, C_d) with the delayed inputs as extra states (a shift register; 0: the plant
    itself). A static controller that acts on measurements N periods old is the same loop
    as one acting now on a plant whose input is N periods late (the delay commutes with a
    static gain), so every loop broken anywhere in it sees the same z^-N."""
    N = _check_delay(delay_periods)
    if N == 0:
        return A, B, C
    n, m = A.shape[0], B.shape[1]
    Ad = np.zeros((n + N * m, n + N * m))
    Ad[:n, :n] = A
    Ad[:n, n:n + m] = B                          # x' = A x + B w_1
    for i in range(N - 1):                       # w_i' = w_(i+1)
        Ad[n + i * m:n + (i + 1) * m, n + (i + 1) * m:n + (i + 2) * m] = np.eye(m)
    Bd = np.zeros((n + N * m, m))
    Bd[n + (N - 1) * m:, :] = np.eye(m)          # w_N' = u
    Cd = np.hstack([C, np.zeros((C.shape[0], N * m))])
    return Ad, Bd, Cd


def _check_delay(delay_periods: Any) -> int:
    ok = isinstance(delay_periods, (int, np.integer)) and not isinstance(delay_periods, bool)
    if not ok or not 0 <= int(delay_periods) <= MAX_DELAY_PERIODS:
        from jointlab.errors import JointlabError

        raise JointlabError(f"delay_periods={delay_periods!r} is not valid; expected an "
                            f"integer in [0, {MAX_DELAY_PERIODS}] (control periods)")
    return int(delay_periods)


# -- the loops of a plant and a controller --------------------------------------------------
def _loop_systems(A: np.ndarray, B: np.ndarray, C: np.ndarray, gains: Any) -> dict:
    """The loops of plant x' = A x + B u, y = C x = [theta, theta_dot, tau] under the servo
    linearisation ``gains`` (``HydraulicTorqueServo.linearize``): {"torque": (A, b, c),
    "position": (A, b, c) or None, "input": (A, b, c), "closed": the whole loop's state
    matrix}, each SISO loop L = c (zI - A)^-1 b with negative feedback. A delay in the
    loop is in (A, B, C) already (``with_delay``)."""
    servo = np.array([gains.servo])          # du/dy of the P servo [valve units per y]
    ff = np.array([gains.feedforward])       # du/dy of the valve feed-forwards (K_od)
    law = gains.torque                       # d tau_des/dy (TorqueGains)
    k = float(gains.k_tau_des)               # du/d tau_des [valve units/N m]
    c_t = 0.0 - servo                        # torque loop: u = -c_t y, K_od left out
    K_in = 0.0 - (servo + ff)                # servo and K_od closed: u = k tau_des - K_in y
    Kp = 0.0 - np.array([[law.theta, law.theta_dot, law.tau]])  # tau_des = -Kp y (+ ref)
    K = K_in + k * Kp                        # every path: u = -K y (+ ref)
    out: dict = {"torque": (A, B, c_t @ C), "position": None, "input": (A, B, K @ C)}
    if law.position_loop:
        A_T = A + (-B) @ K_in @ C            # the torque-servoed joint from tau_des
        out["position"] = (A_T, B * k, Kp @ C)
    out["closed"] = A - B @ (K @ C)
    return out


def _noise_std(closed: np.ndarray, Bd: np.ndarray, K: np.ndarray, sensing: Any) -> float:
    """The stationary std [N m] of the measured torque y_tau + n_tau of the loop X' = closed X
    - Bd K n (K: the gains on the 3 measured outputs [theta, theta_dot, tau]) driven by the
    sensors' white noise n: the angle's and torque's counts as uniform noise (var q^2/12)
    plus their noise, the velocity noise. Discrete Lyapunov equation on balanced states;
    0 with ideal sensing, NaN where the loop has no stationary rest (a pole on or outside
    the unit circle: a torque stack's floating limb)."""
    from scipy.linalg import solve_discrete_lyapunov

    var = np.array([sensing.theta_quantum_rad ** 2 / 12.0 + sensing.theta_noise_rad ** 2,
                    sensing.theta_dot_noise_rad_s ** 2,
                    sensing.tau_quantum_nm ** 2 / 12.0 + sensing.tau_noise_nm ** 2])
    if not var.any():
        return 0.0
    if np.max(np.abs(np.linalg.eigvals(closed))) >= 1.0 - NEUTRAL_TOL:
        return math.nan
    from scipy.linalg import matrix_balance

    G = Bd @ K * np.sqrt(var)[None, :]
    # balanced states X = T Z (T diagonal, powers of 2: exact), where the joint's rad, rad/s
    # and N m and the valve's units would leave the Kronecker system ill-conditioned
    Az, T = matrix_balance(closed, permute=False)
    t = np.diag(T)
    Gz = G / t[:, None]
    P = solve_discrete_lyapunov(Az, Gz @ Gz.T)
    return float(math.sqrt(max(P[2, 2] * t[2] ** 2, 0.0) + var[2]))


def _loops(A: np.ndarray, B: np.ndarray, C: np.ndarray, dt: float, gains: Any, fast: bool,
           delay_periods: int = 0, sensing: Any = None) -> dict[str, float]:
    """The margins (``KEYS``) of the plant (A, B, C, dt) under the servo ``gains`` with the
    measurements ``delay_periods`` periods late; the rest noise from ``sensing`` (a
    ``SensingParams``; None: NaN)."""
    A, B, C = with_delay(A, B, C, delay_periods)
    loops: dict[str, Any] = _loop_systems(A, B, C, gains)
    out: list[float] = []
    if loops["position"] is None:  # a torque stack: the limb floats, see loop_margins
        loops["input"] = None
    for name in ("torque", "position", "input"):
        sys = loops[name]
        out += [math.nan] * len(PER_LOOP) if sys is None else _siso(sys[0], sys[1], sys[2],
                                                                     dt, fast)
    out.append(1.0 if _stable(loops["closed"]) else 0.0)
    K = loops["input"][2][:, :3] if loops["input"] is not None else None
    out.append(math.nan if (sensing is None or K is None) else
               _noise_std(loops["closed"], B, K, sensing))
    return dict(zip(KEYS, out, strict=True))


def delay_of(plant: Plant) -> int:
    """The periods [-] between a sample and the controller acting on it in ``plant``'s loop:
    its sensing record's ``delay_periods`` (0 with ideal sensing)."""
    return int(plant.sensing.delay_periods)


def loop_margins(plant: Plant, controller: Controller, theta_op: float = DEFAULT_THETA_OP,
                 *, fast: bool = True, delay_periods: int | None = None) -> dict[str, float]:
    """Margins of the loops of ``plant`` under ``controller`` at the operating angle
    ``theta_op`` [rad], as the loop runs: with the measurements ``delay_periods`` control
    periods late (default: the plant's sensing delay, ``delay_of``; 0 when ideal).

    A ``HydraulicPlant``'s ``linear_matrices(theta_op)`` give the linear model (input u,
    states = outputs [theta, theta_dot, tau]); a ``HydraulicTorqueServo``'s
    ``linearize(theta_op)`` its gains. Keys (``KEYS``): for the torque loop (at the torque
    sensor: the P servo alone, position loop open, K_od left out), the position loop (at
    tau_des, the torque servo and K_od closed) and the input loop (at the valve command,
    every path closed; like the position loop's, NaN on a torque stack without a position
    loop, where nothing holds the limb's angle: with gravity compensation its loop touches
    -1 at w = 0 whatever the gains) each ``*_gain_margin_db``,
    ``*_phase_margin_deg``, ``*_crossover_hz``, ``*_delay_margin_s`` (the delay [s] beyond
    ``delay_periods`` that loop takes; the input loop's is the whole stack's) and
    ``*_modulus_margin`` (min |1 + L| [-]); ``closed_loop_stable`` (1 or 0, the whole loop
    with the delay) and ``rest_torque_noise_nm`` (the std of the measured torque at rest
    [N m] that the plant's sensors' noise gives through the loop; NaN on a torque stack).
    Empty inside ``disabled()``, for other plants or controllers, or when a torque law has
    no linearisation. ``fast=False``: python-control's
    ``stability_margins`` (the reference).
    """
    if not _ENABLED.get():
        return {}
    if not (isinstance(plant, HydraulicPlant) and isinstance(controller, HydraulicTorqueServo)):
        return {}
    theta_op = float(theta_op)
    n_delay = delay_of(plant) if delay_periods is None else _check_delay(delay_periods)
    try:
        gains = controller.linearize(theta_op)
    except NotLinear:
        return {}
    A, B = plant.linear_matrices(theta_op)
    return _loops(np.asarray(A, dtype=float), np.asarray(B, dtype=float), _EYE3, float(plant.dt),
                  gains, fast, n_delay, plant.sensing)


def loop_margins_control(plant: Plant, controller: Controller,
                         theta_op: float = DEFAULT_THETA_OP, *,
                         delay_periods: int | None = None) -> dict[str, float]:
    """``loop_margins`` computed by python-control's ``stability_margins`` (~25 ms)."""
    return loop_margins(plant, controller, theta_op, fast=False, delay_periods=delay_periods)


def case_margins(case: CaseLike, *, delay_periods: int | None = None) -> dict[str, float]:
    """``loop_margins`` of a ``Case``: its plant and controller at its initial angle
    (``case.x0.theta`` [rad], else ``DEFAULT_THETA_OP``), with its plant's sensing delay
    unless ``delay_periods`` is given."""
    x0 = case.x0
    theta_op = DEFAULT_THETA_OP if x0 is None else float(x0.theta)
    return loop_margins(case.plant, case.controller, theta_op, delay_periods=delay_periods)


__all__ = ["DEFAULT_THETA_OP", "KEYS", "LOOPS", "MAX_DELAY_PERIODS", "NEUTRAL_TOL", "NOISE_KEY",
           "PER_LOOP",
           "case_margins",
           "delay_of", "disabled", "enabled", "loop_margins", "loop_margins_control",
           "siso_margins", "siso_robustness", "with_delay"]
