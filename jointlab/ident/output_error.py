"""Output-error fit of the paper's structured model, with the input delay (paper 000, Eq. 1).

The equation-error / IV fits of ``jointlab.ident.structured`` regress one-step differences of
noisy, quantised, delayed measurements; on the logs a robot gives (the default sensing: a
one-period sample-to-controller delay, 0.01 rad/s on the velocity, a 16-bit angle) they are
biased (d1, d2 by tens of per cent). Here the model is instead *simulated* from the logged
command and its outputs compared with all three logged states:

    x_{k+1} = A(p) x_k + B(p) u_{k-d} + c(p),   r_k = W (y_k - x_k),

p the structured parameters (the Euler one-step map's p1..p3, q1..q3, or the continuous
form's entries, zero-order held), the offsets c and the initial state x_0; d the input
delay [samples]; W the inverse of each channel's residual standard deviation (estimated in
a first pass, so the channels weigh as their noise says). ``scipy.optimize.least_squares``
minimises sum |r_k|^2 from the equation-error estimate (with the same delay) as the start.
The simulation and its exact Jacobian (the sensitivity recursion
S_{k+1} = A S_k + dA/dp x_k + dB/dp u_{k-d} + dc/dp) are compiled (numba).

With white measurement noise and a noise-free joint the residual is the measurement noise,
independent of the past commands even in closed loop, so the estimate is consistent where
the equation error is not. Standard errors: the Gauss-Newton covariance
(J^T J)^-1 J^T Omega J (J^T J)^-1 with Omega from the residuals' autocovariance over
``hac_lags`` samples (Newey-West), since the residual of a closed-loop log is not quite white.

The delay d is chosen from the data: every candidate in ``delays`` is fitted (one pass) and
the one with the smallest cost n sum_i log(mean r_i^2) kept (the Gaussian likelihood with
the channels' variances estimated; the candidates have the same number of parameters, so
this is the likelihood's choice); every candidate's cost is reported.

Beyond the paper's linear structure: the velocity row's gravity is M g l sin(theta) (the
tangent biases k_g by ~1.5 % on a stiff-servo log), and the torque row may take an angle
term a20 (a linkage's moment arm; kept where significant, ``tau_theta``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numba
import numpy as np
from scipy import optimize

from jointlab.errors import JointlabError, check_range
from jointlab.ident.logs import Record
from jointlab.ident.structured import (
    PARAM_NAMES,
    StructuredModel,
    _zoh,
    check_free_run,
    fit_structured,
    params_from_continuous,
    params_from_matrices,
)

#: delays tried by default [samples]
DEFAULT_DELAYS = (0, 1, 2, 3)
#: number of generic affine-model entries with a sensitivity: A (9), B (3), c (3), x0 (3)
N_GEN = 18
#: a20 is kept (``tau_theta='auto'``) where it is at least this many standard errors [-]
A20_KEEP_SIGMA = 3.0
#: the measured states an output-error fit compares
OUTPUTS = ("theta", "theta_dot", "tau")


@numba.njit(cache=True)
def _sim_sens(A, B, c, x0, u, e, d, want, th_op, sin_g):  # pragma: no cover - compiled
    """Simulate x_{k+1} = A x_k + B u_{k-d} + c (+ A[1, 2] e_k in the velocity row: an
    external torque) on the grid of u; with ``want`` also the sensitivities
    S[k, i, j] = dx_k[i] / dg_j, g = (A row-major, B, c, x0). ``sin_g``: the velocity row's
    angle term is gravity's sine, A[1, 0] ((sin theta - sin th_op) / cos th_op + th_op)
    (the same value and slope at th_op [rad]), instead of A[1, 0] theta."""
    n = u.size
    x = np.empty((n, 3))
    S = np.zeros((n if want else 1, 3, N_GEN))
    x[0] = x0
    if want:
        for i in range(3):
            S[0, i, 15 + i] = 1.0
    s0 = math.sin(th_op)
    c0 = math.cos(th_op)
    for k in range(n - 1):
        uk = u[k - d] if k >= d else u[0]
        th = x[k, 0]
        g = (math.sin(th) - s0) / c0 + th_op if sin_g else th
        dg = math.cos(th) / c0 if sin_g else 1.0
        for i in range(3):
            x[k + 1, i] = (A[i, 0] * x[k, 0] + A[i, 1] * x[k, 1] + A[i, 2] * x[k, 2]
                           + B[i] * uk + c[i])
        # the velocity row: A[1, 0] g(theta) in place of A[1, 0] theta (+ a constant)
        x[k + 1, 1] += A[1, 0] * (g - th) + A[1, 2] * e[k]
        if want:
            for i in range(3):
                a0 = A[i, 0] * dg if i == 1 else A[i, 0]
                for j in range(N_GEN):
                    S[k + 1, i, j] = (a0 * S[k, 0, j] + A[i, 1] * S[k, 1, j]
                                      + A[i, 2] * S[k, 2, j])
                for m in range(3):
                    S[k + 1, i, 3 * i + m] += x[k, m]
                S[k + 1, i, 9 + i] += uk
                S[k + 1, i, 12 + i] += 1.0
            S[k + 1, 1, 3] += g - th
            S[k + 1, 1, 5] += e[k]
    return x, S


#: indices of p that enter A, B (the rest: offsets and the initial state)
DYN = (0, 1, 2, 3, 4, 5, 11)


class _Euler:
    """The paper's Euler map: p = (p1, p2, p3, q1, q2, q3, c_v, c_tau, x0[3], A20), A20
    the torque row's angle term (0 in the paper's structure)."""

    n = 12

    def __init__(self, dt: float) -> None:
        self.dt = dt
        # d g / d p, constant: p1 -> A10, p2 -> A11, p3 -> A12, q1 -> A21, q2 -> A22,
        # q3 -> B2, the offsets -> c1, c2, x0 -> x0
        M = np.zeros((N_GEN, self.n))
        M[3, 0] = M[4, 1] = M[5, 2] = M[7, 3] = M[8, 4] = M[11, 5] = 1.0
        M[13, 6] = M[14, 7] = 1.0
        M[15, 8] = M[16, 9] = M[17, 10] = 1.0
        M[6, 11] = 1.0
        self.M = M

    def start(self, m: StructuredModel, x0: np.ndarray) -> np.ndarray:
        A, B, c = m.A, m.B, m.c
        return np.array([A[1, 0], A[1, 1] - 1.0, A[1, 2], A[2, 1], A[2, 2] - 1.0, B[2],
                         c[1], c[2], *x0, A[2, 0]])

    def matrices(self, p: np.ndarray):
        T = self.dt
        A = np.array([[1.0, T, 0.0], [p[0], 1.0 + p[1], p[2]], [p[11], p[3], 1.0 + p[4]]])
        return A, np.array([0.0, 0.0, p[5]]), np.array([0.0, p[6], p[7]]), p[8:11]

    def jac_map(self, p: np.ndarray) -> np.ndarray:
        return self.M

    def params(self, p: np.ndarray, theta_op: float) -> dict[str, float]:
        A, B, _, _ = self.matrices(p)
        return params_from_matrices(A, B, self.dt, theta_op)


class _Continuous:
    """Continuous-time entries, zero-order held: p = (a10, a11, a12, a21, a22, b2, c_v,
    c_tau, x0[3], a20) of x_dot = a x + b u + c with a01 = 1."""

    n = 12

    def __init__(self, dt: float) -> None:
        self.dt = dt

    def _cont(self, p: np.ndarray):
        a = np.array([[0.0, 1.0, 0.0], [p[0], p[1], p[2]], [p[11], p[3], p[4]]])
        return a, np.array([0.0, 0.0, p[5]]), np.array([0.0, p[6], p[7]])

    def start(self, m: StructuredModel, x0: np.ndarray) -> np.ndarray:
        from scipy.linalg import logm

        T = self.dt
        big = np.eye(4)
        big[:3, :3], big[:3, 3] = m.A, m.B
        L = np.real(logm(big)) / T
        a, b = L[:3, :3], L[:3, 3]
        # offsets: the continuous c that the discrete one came from (c_d = Phi c, Phi =
        # int_0^T e^(a s) ds)
        m5 = np.zeros((6, 6))
        m5[:3, :3], m5[:3, 3:] = a * T, np.eye(3) * T
        from scipy.linalg import expm

        phi = expm(m5)[:3, 3:]
        c = np.linalg.solve(phi, m.c)
        return np.array([a[1, 0], a[1, 1], a[1, 2], a[2, 1], a[2, 2], b[2], c[1], c[2],
                         *x0, a[2, 0]])

    def matrices(self, p: np.ndarray):
        a, b, c0 = self._cont(p)
        A, B, c = _zoh(a, b, c0, self.dt)
        return A, B, c, p[8:11]

    def jac_map(self, p: np.ndarray) -> np.ndarray:
        M = np.zeros((N_GEN, self.n))
        for j in (*range(8), 11):
            h = 1e-7 * max(abs(p[j]), 1.0)
            gp = np.concatenate([np.ravel(v) for v in self.matrices(_bump(p, j, h))[:3]])
            gm = np.concatenate([np.ravel(v) for v in self.matrices(_bump(p, j, -h))[:3]])
            M[:15, j] = (gp - gm) / (2 * h)
        M[15, 8] = M[16, 9] = M[17, 10] = 1.0
        return M

    def params(self, p: np.ndarray, theta_op: float) -> dict[str, float]:
        a, b, _ = self._cont(p)
        return params_from_continuous(a, b, theta_op)


def _bump(p: np.ndarray, j: int, h: float) -> np.ndarray:
    q = p.copy()
    q[j] += h
    return q


@dataclass(frozen=True)
class OEResult:
    """An output-error fit: the model (``StructuredModel`` with delay, params, stderr, cov
    from the output error), the chosen delay [samples], each candidate delay's cost
    (weighted residual sum of squares), iterations and seconds used."""

    model: StructuredModel
    delay: int
    #: each candidate delay's cost: n sum_i log(mean residual_i^2) over the three channels
    #: (the Gaussian likelihood with the channels' variances estimated; lower is better)
    costs: dict
    nfev: int
    seconds: float
    start_params: dict
    #: the torque row's angle term a20 [N m/s per rad] (d tau_dot / d theta) as fitted, its
    #: standard error, whether it was fitted and whether it was kept in the model
    tau_theta: dict


def _data(rec: Record):
    """Measured states (n, 3), the command and the external torque [N m] on the joint's
    grid (held across gaps), each sample's index on that grid."""
    y = np.column_stack([rec.theta, rec.theta_dot, rec.tau])
    e = rec.extra.get("tau_ext")
    e = np.zeros(len(rec)) if e is None else np.asarray(e, dtype=float)
    if not np.all(np.isfinite(e)):
        raise JointlabError("column 'tau_ext' has NaN/inf values")
    if rec.steps is None:
        return y, rec.u, e, np.arange(len(rec))
    u, at = rec.grid_u()
    reps = np.append(rec.steps, 1).astype(int)
    return y, u, np.repeat(e, reps), at


def _hac(G: np.ndarray, lags: int) -> np.ndarray:
    """Newey-West sum of the score rows G (n x p) over ``lags`` lags."""
    Om = G.T @ G
    for k in range(1, lags + 1):
        w = 1.0 - k / (lags + 1.0)
        C = G[k:].T @ G[:-k]
        Om += w * (C + C.T)
    return Om


def _fit_one(rec: Record, delay: int, form: str, hac_lags: int, max_nfev: int,
             use: np.ndarray, highpass_hz: float | None = None, tau_theta: bool = True,
             passes: int = 2, p_init: np.ndarray | None = None,
             sin_gravity: bool = True, lowpass_hz: float | None = None):
    start = fit_structured(rec, form=form, delay=delay)
    th_op = float(np.mean(rec.theta))
    mp = _Euler(rec.dt) if form == "euler" else _Continuous(rec.dt)
    y, u, e, at = _data(rec)
    x0 = y[0].copy()
    p0 = mp.start(start, x0) if p_init is None else p_init.copy()
    free = np.ones(mp.n, dtype=bool)
    free[11] = tau_theta
    n = y.shape[0]
    w = use / np.maximum(np.std(y, axis=0), 1e-12)

    def sim(p: np.ndarray, want: bool):
        A, B, c, xs = mp.matrices(p)
        return _sim_sens(np.ascontiguousarray(A), B, c, np.asarray(xs, float), u, e, delay,
                         want, th_op, sin_gravity)

    if highpass_hz is None and lowpass_hz is None:
        def filt(v: np.ndarray) -> np.ndarray:
            return v
    else:
        from scipy import signal as sps

        soss = []
        if highpass_hz is not None:
            soss.append(sps.butter(2, highpass_hz, "highpass", fs=1.0 / rec.dt, output="sos"))
        if lowpass_hz is not None:
            soss.append(sps.butter(4, lowpass_hz, "lowpass", fs=1.0 / rec.dt, output="sos"))
        sos = np.vstack(soss)

        def filt(v: np.ndarray) -> np.ndarray:  # causal: a noise model's whitening filter
            return sps.sosfilt(sos, v, axis=0)

    def full(q: np.ndarray) -> np.ndarray:
        p = p0.copy()
        p[free] = q
        return p

    def resid(q: np.ndarray) -> np.ndarray:
        x, _ = sim(full(q), False)
        r = filt(y - x[at]) * w
        if not np.all(np.isfinite(r)):
            return np.full(r.size, 1e6)
        return r.ravel()

    def jac(q: np.ndarray) -> np.ndarray:
        p = full(q)
        _, S = sim(p, True)
        with np.errstate(all="ignore"):
            J = -filt(S[at] @ mp.jac_map(p)[:, free]) * w[None, :, None]
        J = J.reshape(3 * n, int(free.sum()))
        return J if np.all(np.isfinite(J)) else np.zeros_like(J)

    p = p0[free]
    nfev = 0
    x_start, _ = sim(p0, False)
    check_free_run(x_start, mp.matrices(p0)[0])  # an unstable start: no output error
    if p_init is not None:  # weights from the residuals at p_init
        r0 = resid(p).reshape(n, 3) / np.where(w > 0, w, 1.0)
        w = use / np.maximum(np.std(r0, axis=0), 1e-12)
    for _ in range(passes):  # from the 2nd pass: each channel weighted by its residual std
        with np.errstate(all="ignore"):  # a trial step may blow up: resid says so (1e6)
            sol = optimize.least_squares(resid, p, jac=jac, method="lm", x_scale="jac",
                                         max_nfev=max_nfev)
        if not np.all(np.isfinite(sol.x)):
            raise JointlabError("the output-error fit did not converge (non-finite "
                                "parameters): the record does not follow the model")
        p, nfev = sol.x, nfev + sol.nfev
        r = sol.fun.reshape(n, 3) / np.where(w > 0, w, 1.0)
        w = use / np.maximum(np.std(r, axis=0), 1e-12)
    r = resid(p).reshape(n, 3)
    # the likelihood's cost with each channel's noise variance estimated: n sum log var_i
    # (the weighted sum of squares is ~3 n for every delay once the weights are re-estimated)
    ws = np.where(w > 0, w, 1.0)
    cost = float(n * np.sum(np.log(np.mean((r / ws) ** 2, axis=0)[use > 0])))
    x_end, _ = sim(full(p), False)
    check_free_run(x_end, mp.matrices(full(p))[0])
    J = jac(p)
    JtJ = J.T @ J
    try:
        H = np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        raise JointlabError("the output-error fit is singular: the record does not excite "
                            "the model") from None
    G = (J.reshape(n, 3, -1) * r[:, :, None]).sum(axis=1)  # per-sample score
    Cq = H @ _hac(G, hac_lags) @ H
    Cp = np.zeros((mp.n, mp.n))
    Cp[np.ix_(free, free)] = Cq
    return full(p), Cp, mp, r, w, cost, nfev, start


def _model(rec: Record, p, Cp, mp, r, w, delay: int, form: str) -> StructuredModel:
    th_op = float(np.mean(rec.theta))
    params = mp.params(p, th_op)
    names = list(PARAM_NAMES)
    G = np.zeros((len(names), mp.n))
    for j in DYN:
        h = 1e-6 * max(abs(p[j]), 1e-6)
        dp = mp.params(_bump(p, j, h), th_op)
        dm = mp.params(_bump(p, j, -h), th_op)
        G[:, j] = [(dp[k] - dm[k]) / (2 * h) for k in names]
    cov = G @ Cp @ G.T
    cov = 0.5 * (cov + cov.T)
    stderr = {k: float(math.sqrt(max(cov[i, i], 0.0))) for i, k in enumerate(names)}
    A, B, c, _ = mp.matrices(p)
    rs = np.std(r / np.where(w > 0, w, 1.0), axis=0)
    return StructuredModel(A, B, c, rec.dt, {k: float(v) for k, v in params.items()}, stderr,
                           th_op, rec.valve_ratio,
                           {"theta_rad": float(rs[0]), "theta_dot_rad_s": float(rs[1]),
                            "tau_nm": float(rs[2])}, form, cov, delay=delay,
                           method="output error")


def fit_output_error(rec: Record, delays: tuple[int, ...] | int = DEFAULT_DELAYS,
                     form: str = "euler", hac_lags: int = 20, max_nfev: int = 50,
                     outputs: tuple[str, ...] = OUTPUTS,
                     highpass_hz: float | None = None, tau_theta: bool | str = "auto",
                     sin_gravity: bool = True, lowpass_hz: float | None = None) -> OEResult:
    """Output-error fit of the structured model to ``rec`` (see the module doc).

    delays: the candidate input delays [samples] (one int: that delay, not estimated);
    form: 'euler' or 'continuous' (as ``fit_structured``); hac_lags: lags of the
    standard errors' residual autocovariance [samples]; max_nfev: iterations per pass;
    outputs: the measured states compared (of theta, theta_dot, tau); highpass_hz: a
    causal 2nd-order high-pass [Hz] on residuals and Jacobian (a crude noise model for
    slow disturbances; None: none); tau_theta: also fit the torque row's angle term a20
    (zero in the paper's structure; a linkage whose moment arm varies with the angle, as
    ``hydraulic-physical``'s, gives tau' a term in theta that the paper's six parameters
    otherwise absorb, e.g. +24 % in k_g; 'auto': fitted, and kept only where it is
    significant, |a20| >= ``A20_KEEP_SIGMA`` standard errors, else refitted as 0, which
    determines k_g ~6x tighter on a joint without the term); sin_gravity: the velocity
    row's gravity as M g l sin(theta) (k_g = M g l cos(theta_op) the slope at the
    record's mean angle, as the plants and a model file's plant have it) instead of the
    tangent k_g theta; lowpass_hz: a causal 4th-order Butterworth low-pass [Hz] on
    residuals and Jacobian: the fit weighs the band below it, where the structure holds
    (a plant with dynamics the structure lacks, e.g. a valve's, otherwise books their
    high-frequency mismatch into the parameters); the standard errors' lags are then at
    least 2 / (lowpass_hz dt). None: no low-pass.
    """
    if tau_theta not in (True, False, "auto"):
        raise JointlabError(f"tau_theta={tau_theta!r}; allowed: True, False, 'auto'")
    bad = [o for o in outputs if o not in OUTPUTS]
    if bad or not outputs:
        raise JointlabError(f"outputs={list(outputs)}; allowed: a non-empty subset of "
                            f"{', '.join(OUTPUTS)}")
    use = np.array([1.0 if o in outputs else 0.0 for o in OUTPUTS])
    t0 = time.perf_counter()
    if form not in ("euler", "continuous"):
        raise JointlabError(f"form={form!r}; allowed: euler, continuous")
    cands = (delays,) if isinstance(delays, int) else tuple(delays)
    if not cands:
        raise JointlabError("delays: give at least one candidate delay")
    for d in cands:
        check_range("delay", d, 0, 50)
    hac_lags = int(check_range("hac_lags", hac_lags, 0, 1000))
    if lowpass_hz is not None:  # the filtered residuals are correlated over ~1 / f_c
        check_range("lowpass_hz", lowpass_hz, 0.0, 0.5 / rec.dt, lo_open=True, hi_open=True)
        hac_lags = max(hac_lags, int(math.ceil(2.0 / (lowpass_hz * rec.dt))))
    best = None
    last: JointlabError | None = None
    costs: dict[int, float] = {}
    nfev = 0
    # each candidate one pass (channels weighted by the data's spread), the likelihood's
    # cost with the residual variances; the chosen one refined by a reweighted pass
    for d in cands:
        try:
            out = _fit_one(rec, int(d), form, hac_lags, max_nfev, use, highpass_hz,
                           bool(tau_theta), passes=1, sin_gravity=sin_gravity,
                           lowpass_hz=lowpass_hz)
        except JointlabError as e:
            costs[int(d)] = float("inf")
            last = e
            continue
        costs[int(d)] = out[5]
        nfev += out[6]
        if best is None or out[5] < best[1][5]:
            best = (int(d), out)
    if best is None:
        raise JointlabError(f"output error, every delay {list(cands)} failed: {last}")
    d, first = best
    start = first[7]
    p, Cp, mp, r, w, _, n2, _ = _fit_one(rec, d, form, hac_lags, max_nfev, use, highpass_hz,
                                         bool(tau_theta), passes=1, p_init=first[0],
                                         sin_gravity=sin_gravity, lowpass_hz=lowpass_hz)
    nfev += n2
    sc = 1.0 / rec.dt if form == "euler" else 1.0  # Euler's A20 is T a20
    a20 = {"a20_nm_per_rad_s": float(p[11] * sc),
           "a20_stderr": float(math.sqrt(max(Cp[11, 11], 0.0)) * sc),
           "fitted": bool(tau_theta), "kept": bool(tau_theta)}
    if tau_theta == "auto" and abs(p[11]) < A20_KEEP_SIGMA * math.sqrt(max(Cp[11, 11], 0.0)):
        # not significant (Wald): the paper's structure, a20 = 0, fits the rest tighter
        # (from the equation-error start: a20's fit is a poor start, k_g correlates with it)
        q = _fit_one(rec, d, form, hac_lags, max_nfev, use, highpass_hz, False, passes=1,
                     sin_gravity=sin_gravity, lowpass_hz=lowpass_hz)
        p, Cp, mp, r, w, _, n3, _ = _fit_one(rec, d, form, hac_lags, max_nfev, use,
                                             highpass_hz, False, passes=1, p_init=q[0],
                                             sin_gravity=sin_gravity, lowpass_hz=lowpass_hz)
        nfev += q[6] + n3
        a20["kept"] = False
    m = _model(rec, p, Cp, mp, r, w, d, form)
    return OEResult(m, d, costs, nfev, time.perf_counter() - t0, dict(start.params), a20)


def with_delay(m: StructuredModel, delay: int) -> StructuredModel:
    """``m`` with its input delay set to ``delay`` [samples]."""
    return replace(m, delay=int(delay))


__all__ = ["DEFAULT_DELAYS", "OEResult", "fit_output_error", "with_delay"]
