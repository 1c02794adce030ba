"""The paper's structured discrete model, fitted to a log (paper 000, Sec. II, Eq. 1).

With the period T fixed, x = [theta, theta_dot, tau] obeys (column form)

    theta'     = theta + T theta_dot
    theta_dot' = theta_dot + T/I (tau - k_g theta - I d1 theta_dot) + c_v
    tau'       = tau + T (-a^2 d3 theta_dot - d2 tau + a k u) + c_tau

where k_g = M g l cos(theta_op) is the linearised gravity stiffness [N m/rad] and c_v, c_tau
absorb the operating point. The two lower rows are linear in
(p1, p2, p3) = (-k_g T/I, -d1 T, T/I) and (q1, q2, q3) = (-a^2 d3 T, -d2 T, a k T), so they
are fitted by least squares with instrumental variables (the regressors ``lag`` samples
earlier), which removes the bias that white sensor noise on tau and theta gives plain least
squares (the noisy tau is both regressor and regressand). Standard errors come from the IV
covariance, mapped to the physical parameters by the delta method.

``u`` is in model valve units (see ``jointlab.ident.logs``); ``k_od_cancel`` is given in
controller units (u_model = valve_ratio u_ctrl).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy import signal as sps

from jointlab.errors import JointlabError, check_range
from jointlab.ident.logs import Record

#: the physical parameters, with units in their names
PARAM_NAMES = ("inertia_kgm2", "gravity_stiffness_nm_per_rad", "mgl_nm", "d1_per_s",
               "d2_per_s", "a2d3_nm_per_rad", "ak_nm_per_s")


def iv_lstsq(X: np.ndarray, y: np.ndarray, Z: np.ndarray | None = None,
             own: int | None = None, midpoint: bool = False
             ) -> tuple[np.ndarray, np.ndarray, float]:
    """Solve y ~ X b by least squares (Z None) or with instruments Z (same shape as X).

    Returns b, its covariance and the residual standard deviation. Columns are scaled to
    unit rms first, so ill-scaled regressors (rad next to N m) do not lose precision.

    ``own``: for a differenced equation y_t = x_{t+1} - x_t with x_t (measured with white
    noise e) in column ``own`` of X, the residual is e_{t+1} - a e_t + w_t with
    a = 1 + b[own]: strongly correlated, close to a unit root. The covariance then uses
    that structure, gamma_0 Z'Z - a sigma_e^2 (Z_1'Z_0 + Z_0'Z_1) with
    sigma_e^2 = -gamma_1 / a from the residual autocovariances, which stays positive
    definite (a plain
    sigma^2 (Z'Z)^-1 overstates the error by up to ~10x here).
    ``midpoint``: column ``own`` is (x_t + x_{t+1}) / 2 instead, so the residual is
    (1 - b/2) e_{t+1} - (1 + b/2) e_t + w_t, handled the same way.
    """
    n, k = X.shape
    if n <= k:
        raise JointlabError(f"least squares needs more than {k} samples, got {n}")
    sc = np.sqrt(np.mean(X ** 2, axis=0))
    sc[sc == 0] = 1.0
    Xs = X / sc
    Zs = Xs if Z is None else Z / sc
    M = Zs.T @ Xs
    if not np.all(np.isfinite(M)) or np.linalg.cond(M) > 1e12:
        raise JointlabError("the record does not excite the model: regressors are collinear "
                            "(add excitation, e.g. a multisine on the valve command)")
    bs = np.linalg.solve(M, Zs.T @ y)
    r = y - Xs @ bs
    sigma2 = float(r @ r) / (n - k)
    Minv = np.linalg.inv(M)
    ZZ = Zs.T @ Zs
    if own is None:
        S = sigma2 * ZZ
    else:
        b_own = bs[own] / sc[own]
        c1, c0 = (1.0 - b_own / 2, 1.0 + b_own / 2) if midpoint else (1.0, 1.0 + b_own)
        g0 = float(r @ r) / n
        g1 = float(r[1:] @ r[:-1]) / n
        cc = c1 * c0
        G = Zs[1:].T @ Zs[:-1]
        if g1 >= 0:  # positively correlated (noise of another regressor): plain lag-1 HAC
            S = (g0 * ZZ + g1 * (G + G.T)) * n / (n - k)
        else:
            s_e2 = min(-g1 / cc, g0 / (c1 * c1 + c0 * c0)) if cc > 0 else 0.0
            S = (g0 * ZZ - cc * s_e2 * (G + G.T)) * n / (n - k)
    cov_s = Minv @ S @ Minv.T
    return bs / sc, cov_s / np.outer(sc, sc), math.sqrt(sigma2)


@numba.njit(cache=True)
def _simulate(A: np.ndarray, B: np.ndarray, c: np.ndarray, x0: np.ndarray,
              u: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    n = u.size
    x = np.empty((n, 3))
    x[0] = x0
    for k in range(n - 1):
        for i in range(3):
            x[k + 1, i] = (A[i, 0] * x[k, 0] + A[i, 1] * x[k, 1] + A[i, 2] * x[k, 2]
                           + B[i] * u[k] + c[i])
    return x


def simulate_affine(A: np.ndarray, B: np.ndarray, c: np.ndarray, x0: np.ndarray,
                    u: np.ndarray) -> np.ndarray:
    """x_{k+1} = A x_k + B u_k + c from x0; returns x, shape (n, 3)."""
    return _simulate(np.ascontiguousarray(A, dtype=float), np.asarray(B, dtype=float),
                     np.asarray(c, dtype=float), np.asarray(x0, dtype=float),
                     np.ascontiguousarray(u, dtype=float))


def check_free_run(x: np.ndarray, A: np.ndarray) -> None:
    """Raise if a free-run simulation blew up (an unstable fitted model)."""
    if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > 1e12:
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        raise JointlabError(f"the fitted model diverges in free-run simulation (largest "
                            f"|eigenvalue| {rho:.6g} > 1): the record does not follow a "
                            "stable linear model; check the excitation and the columns")


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> float:
    """100 (1 - |y - y_hat| / |y - mean(y)|) [%] (2-norms; 100 is a perfect fit)."""
    den = float(np.linalg.norm(y - np.mean(y)))
    if den == 0.0:
        return float("nan")
    return 100.0 * (1.0 - float(np.linalg.norm(y - y_hat)) / den)


def lowpass(x: np.ndarray, f_hz: float, dt: float) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass at f_hz [Hz] of samples at period dt [s]."""
    fn = 0.5 / dt
    check_range("band_hz", f_hz, 0.0, fn, lo_open=True, hi_open=True)
    sos = sps.butter(4, f_hz / fn, output="sos")
    try:
        return sps.sosfiltfilt(sos, x)
    except (np.linalg.LinAlgError, ValueError) as e:  # a band too low or a record too short
        raise JointlabError(f"band_hz={f_hz:g} cannot low-pass {len(x)} samples at "
                            f"{1 / dt:g} Hz ({e})") from None


def params_from_matrices(A: np.ndarray, B: np.ndarray, dt: float,
                         theta_op: float) -> dict[str, float]:
    """The physical parameters read off a structured A (3x3) and B (3,) (B in model valve
    units), period dt [s], operating point theta_op [rad]."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).ravel()
    inertia = dt / A[1, 2]
    kg = -A[1, 0] * inertia / dt
    return {"inertia_kgm2": inertia, "gravity_stiffness_nm_per_rad": kg,
            "mgl_nm": kg / math.cos(theta_op), "d1_per_s": (1.0 - A[1, 1]) / dt,
            "d2_per_s": (1.0 - A[2, 2]) / dt, "a2d3_nm_per_rad": -A[2, 1] / dt,
            "ak_nm_per_s": B[2] / dt}


def _zoh(a: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float):
    """Zero-order-hold discretisation of x_dot = a x + b u + c."""
    from scipy.linalg import expm

    m = np.zeros((5, 5))
    m[:3, :3], m[:3, 3], m[:3, 4] = a, b, c
    e = expm(m * dt)
    return e[:3, :3], e[:3, 3], e[:3, 4]


def params_from_continuous(a: np.ndarray, b: np.ndarray, theta_op: float) -> dict[str, float]:
    """The physical parameters read off a continuous-time structured model
    (x_dot = a x + b u, b in model valve units) at theta_op [rad]."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float).ravel()
    inertia = 1.0 / a[1, 2]
    kg = -a[1, 0] * inertia
    return {"inertia_kgm2": inertia, "gravity_stiffness_nm_per_rad": kg,
            "mgl_nm": kg / math.cos(theta_op), "d1_per_s": -a[1, 1], "d2_per_s": -a[2, 2],
            "a2d3_nm_per_rad": -a[2, 1], "ak_nm_per_s": b[2]}


@dataclass(frozen=True)
class StructuredModel:
    """A fitted structured model. A (3x3), B (3,) in model valve units, offset c (3,),
    period dt [s]; params and stderr by ``PARAM_NAMES``; theta_op_rad the mean angle of the
    data [rad]; valve_ratio the model units per logged unit of u."""

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    dt: float
    params: dict
    stderr: dict
    theta_op_rad: float
    valve_ratio: float
    residual_std: dict
    form: str = "euler"
    #: covariance of the parameters, rows and columns in ``PARAM_NAMES`` order (the delta
    #: method on each row's IV covariance; the two rows are fitted apart, so parameters of
    #: different rows are taken as uncorrelated); None where not computed
    cov: np.ndarray | None = None
    #: input delay [samples]: x_{k+1} = A x_k + B u_{k-delay} + c (the log's state lags its
    #: command by it: the sensing's sample-to-controller delay, a transport delay)
    delay: int = 0
    #: how it was fitted
    method: str = "equation error (IV)"

    @property
    def k_od_cancel(self) -> float:
        """K_od that cancels the velocity term, a^2 d3 / (a k valve_ratio) [logged
        (controller) valve units per rad/s]."""
        return self.params["a2d3_nm_per_rad"] / (self.params["ak_nm_per_s"] * self.valve_ratio)

    def simulate(self, rec: Record, x0: np.ndarray | None = None) -> np.ndarray:
        """Free-run simulation driven by the record's u from x0 (default: its first
        measured state); returns (n, 3) [theta, theta_dot, tau] at the record's samples
        (across a gap the state is carried on with the held command)."""
        if x0 is None:
            x0 = np.array([rec.theta[0], rec.theta_dot[0], rec.tau[0]])
        if rec.steps is None:
            return simulate_affine(self.A, self.B, self.c, x0, delayed(rec.u, self.delay))
        u, at = rec.grid_u()
        return simulate_affine(self.A, self.B, self.c, x0, delayed(u, self.delay))[at]

    def fit_percent(self, rec: Record, band_hz: float | None = None) -> dict[str, float]:
        """Simulation-mode fit [%] of theta, theta_dot and tau on ``rec`` (held-out data),
        optionally of both signals low-passed at band_hz [Hz]."""
        x = self.simulate(rec)
        check_free_run(x, self.A)
        out = {}
        for i, n in enumerate(("theta", "theta_dot", "tau")):
            y, yh = getattr(rec, n), x[:, i]
            if band_hz is not None:
                y, yh = lowpass(y, band_hz, rec.dt), lowpass(yh, band_hz, rec.dt)
            out[n] = fit_percent(y, yh)
        return out

    def statespace(self, controller_units: bool = False):
        """python-control discrete StateSpace (outputs = theta, theta_dot, tau), input u in
        model valve units, or in controller units (B times valve_ratio); with a delay d the
        input passes d unit delays first (d more states)."""
        import control

        b = self.B * (self.valve_ratio if controller_units else 1.0)
        d = int(self.delay)
        if d == 0:
            return control.ss(self.A, b.reshape(3, 1), np.eye(3), np.zeros((3, 1)), self.dt)
        # the input delay as a chain of d held samples: z = [x, u_{k-1}, ..., u_{k-d}]
        n = 3 + d
        A = np.zeros((n, n))
        A[:3, :3] = self.A
        A[:3, n - 1] = b
        Bz = np.zeros((n, 1))
        Bz[3, 0] = 1.0
        for i in range(4, n):
            A[i, i - 1] = 1.0
        C = np.zeros((3, n))
        C[:, :3] = np.eye(3)
        return control.ss(A, Bz, C, np.zeros((3, 1)), self.dt)

    def to_json(self) -> dict:
        return {"A": self.A.tolist(), "B": self.B.tolist(), "c": self.c.tolist(),
                "dt_s": self.dt, "theta_op_rad": self.theta_op_rad,
                "valve_ratio": self.valve_ratio, "form": self.form,
                "delay_samples": self.delay, "delay_s": self.delay * self.dt,
                "method": self.method,
                "params": dict(self.params), "stderr": dict(self.stderr),
                "k_od_cancel": self.k_od_cancel, "residual_std": dict(self.residual_std)}


def delayed(u: np.ndarray, d: int) -> np.ndarray:
    """u delayed by d samples (u_{k-d}; the first d samples hold u_0)."""
    d = int(d)
    if d <= 0:
        return u
    return np.concatenate([np.full(min(d, u.size), u[0] if u.size else 0.0), u[:-d]])


def _mid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (x[1:] + x[:-1])


def fit_structured(rec: Record, lag: int = 3, use_tau_ext: bool = True,
                   form: str = "euler", delay: int = 0) -> StructuredModel:
    """Fit the paper's structured model to a record (see the module doc).

    lag: instrument delay [samples] (0 = plain least squares); use_tau_ext: add the log's
    ``tau_ext`` column [N m] (if present) to the actuator torque in the velocity equation.
    form: 'euler' reads the parameters the paper's way off a forward-Euler one-step map
    (exact for the paper's printed model); 'continuous' estimates the continuous-time
    parameters (trapezoidal states, held u) and discretises them by zero-order hold, which
    is what a continuous plant sampled at dt obeys (at 1 ms the two differ by ~T a^2 d3 / 2I
    in d1, ~0.5 1/s for the paper's joint).
    delay: input delay [samples], u_{k-delay} drives step k (transitions whose delayed
    command lies across a gap are left out).
    """
    lag = int(check_range("lag", lag, 0, 1000))
    delay = int(check_range("delay", delay, 0, 50))
    if form not in ("euler", "continuous"):
        raise JointlabError(f"form={form!r}; allowed: euler, continuous")
    tau_ext = rec.extra.get("tau_ext") if use_tau_ext else None
    if tau_ext is not None and not np.all(np.isfinite(tau_ext)):
        raise JointlabError("column 'tau_ext' has NaN/inf values")
    if tau_ext is not None and not np.any(tau_ext):
        tau_ext = None
    n = len(rec)
    if n < 50 + lag:
        raise JointlabError(f"record of {n} samples is too short for the structured fit")
    th, om, tau, u = rec.theta, rec.theta_dot, rec.tau, delayed(rec.u, delay)
    tau_in = tau if tau_ext is None else tau + tau_ext
    one = np.ones(n - 1)
    if form == "euler":
        Xv = np.column_stack([th[:-1], om[:-1], tau_in[:-1], one])
        Xt = np.column_stack([om[:-1], tau[:-1], u[:-1], one])
        lz = lag
    else:
        Xv = np.column_stack([_mid(th), _mid(om), _mid(tau_in), one])
        Xt = np.column_stack([_mid(om), _mid(tau), u[:-1], one])
        lz = lag + 1  # midpoints reach one sample ahead
    mid = form == "continuous"
    yv, yt = np.diff(om), np.diff(tau)
    # one-period transitions only (a robot log's gaps are skipped, never bridged)
    i = rec.transitions(max(lz, delay))
    zi = i - lz
    if i.size < 50:
        raise JointlabError(f"record has {i.size} gap-free transitions with their "
                            f"{lz}-sample history; the structured fit needs at least 50")
    pv, Cv, sv = iv_lstsq(Xv[i], yv[i], Xv[zi] if lz else None, own=1, midpoint=mid)
    qt, Ct, st = iv_lstsq(Xt[i], yt[i], Xt[zi] if lz else None, own=1, midpoint=mid)
    T = rec.dt
    p1, p2, p3 = pv[:3]
    q1, q2, q3 = qt[:3]
    if p3 <= 0 or q3 <= 0:
        raise JointlabError("the fit gives a non-positive inertia or valve gain: the record "
                            "does not excite the joint enough (or u has the wrong sign)")
    th_op = float(np.mean(rec.theta))
    cos_op = math.cos(th_op)
    params = {"inertia_kgm2": T / p3, "gravity_stiffness_nm_per_rad": -p1 / p3,
              "mgl_nm": -p1 / p3 / cos_op, "d1_per_s": -p2 / T, "d2_per_s": -q2 / T,
              "a2d3_nm_per_rad": -q1 / T, "ak_nm_per_s": q3 / T}
    # delta method: gradients of each parameter w.r.t. (p1, p2, p3) or (q1, q2, q3)
    gv = {"inertia_kgm2": np.array([0.0, 0.0, -T / p3 ** 2]),
          "gravity_stiffness_nm_per_rad": np.array([-1 / p3, 0.0, p1 / p3 ** 2]),
          "d1_per_s": np.array([0.0, -1 / T, 0.0])}
    gv["mgl_nm"] = gv["gravity_stiffness_nm_per_rad"] / cos_op
    gt = {"d2_per_s": np.array([0.0, -1 / T, 0.0]), "a2d3_nm_per_rad": np.array([-1 / T, 0, 0]),
          "ak_nm_per_s": np.array([0.0, 0.0, 1 / T])}
    stderr = {}
    for k, g in gv.items():
        stderr[k] = float(math.sqrt(max(g @ Cv[:3, :3] @ g, 0.0)))
    for k, g in gt.items():
        stderr[k] = float(math.sqrt(max(g @ Ct[:3, :3] @ g, 0.0)))
    G = np.zeros((len(PARAM_NAMES), 6))  # d param / d (p1, p2, p3, q1, q2, q3)
    for row, name in enumerate(PARAM_NAMES):
        if name in gv:
            G[row, :3] = gv[name]
        else:
            G[row, 3:] = gt[name]
    C = np.zeros((6, 6))
    C[:3, :3], C[3:, 3:] = Cv[:3, :3], Ct[:3, :3]
    cov = G @ C @ G.T
    A = np.array([[1.0, T, 0.0], [p1, 1.0 + p2, p3], [0.0, q1, 1.0 + q2]])
    B = np.array([0.0, 0.0, q3])
    c = np.array([0.0, pv[3], qt[3]])
    if form == "continuous":
        A, B, c = _zoh((A - np.eye(3)) / T, B / T, c / T, T)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise JointlabError("structured fit gave non-finite matrices")
    return StructuredModel(A, B, c, T, {k: float(v) for k, v in params.items()},
                           {k: stderr[k] for k in PARAM_NAMES}, th_op, rec.valve_ratio,
                           {"theta_dot_rad_s": sv, "tau_nm": st}, form, 0.5 * (cov + cov.T),
                           delay=delay,
                           method="least squares" if lag == 0 else
                           f"instrumental-variable least squares, instruments {lag} samples "
                           "back")
