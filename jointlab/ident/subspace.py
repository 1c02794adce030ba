"""A subspace (N4SID / PO-MOESP) fit of the joint's model with the ``nfoursid`` package: the
tool people already use, for comparison with output error (``bench/bench_ident_oe.py``).

The measured state [theta, theta_dot, tau] is the output, the valve command u [model valve
units] delayed by d samples the input; means are removed (the gravity torque and any null
bias become the affine offset). ``nfoursid`` returns (A, B, C, D) of order 3 in its own
coordinates; with C invertible, x = C z puts them in the measured state's coordinates
(A' = C A C^-1, B' = C B), and the structured parameters are read off A', B' as off any
model (``params_from_matrices``; the continuous form by the matrix logarithm). The subspace
fit imposes no structure: the entries the paper's structure fixes (A'[0, :] = [1, dt, 0],
A'[2, 0] = 0, B'[:2] = 0) come out free, and the feed-through D is fitted too; both are
reported (``unstructured``) so that the reading can be judged. No standard errors.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import logm, solve

from jointlab.errors import JointlabError
from jointlab.ident.logs import Record
from jointlab.ident.structured import (
    PARAM_NAMES,
    StructuredModel,
    delayed,
    params_from_continuous,
    params_from_matrices,
)


@dataclass(frozen=True)
class SubspaceResult:
    """An N4SID fit: the model in the measured coordinates (``model``, a StructuredModel
    with NaN standard errors), the chosen delay [samples], each candidate's cost (the
    Gaussian log-likelihood of its free-run residuals on the fitted data, as output error's
    ``delay_costs``), the entries the structure fixes but the fit left free
    (``unstructured``), the fit's wall time [s]."""

    model: StructuredModel
    delay: int
    delay_costs: dict
    unstructured: dict
    seconds: float


def _n4sid(y: np.ndarray, u: np.ndarray, order: int, block_rows: int):
    """nfoursid's PO-MOESP on (n, p) outputs y and (n,) input u, each channel scaled to unit
    standard deviation (the SVD weighs them alike); returns (A, B, C, D) in the unscaled
    units (still in nfoursid's coordinates), the means removed first (returned too)."""
    import pandas as pd
    from nfoursid.nfoursid import NFourSID  # type: ignore[import-untyped]

    ym, um = y.mean(axis=0), float(u.mean())
    sy = np.maximum(y.std(axis=0), 1e-300)
    su = max(float(u.std()), 1e-300)
    cols = [f"y{i}" for i in range(y.shape[1])]
    df = pd.DataFrame({**{c: (y[:, i] - ym[i]) / sy[i] for i, c in enumerate(cols)},
                       "u": (u - um) / su})
    n4 = NFourSID(df, output_columns=cols, input_columns=["u"], num_block_rows=block_rows)
    n4.subspace_identification()
    ss, _ = n4.system_identification(rank=order)
    a, c = np.asarray(ss.a, dtype=float), np.asarray(ss.c, dtype=float)
    # B, D (and the initial state) by linear least squares given A, C: y is linear in them
    # (the MOESP way; nfoursid's own B, D came out ~1e-9 on these logs)
    b, d = _bd(a, c, df[cols].to_numpy(), df["u"].to_numpy())
    return a, b / su, sy[:, None] * c, sy[:, None] * d / su, ym, um


def _bd(a: np.ndarray, c: np.ndarray, y: np.ndarray, u: np.ndarray):
    """B (n x 1) and D (p x 1) of x' = a x + B u, y = c x + D u from data, by least squares
    over B, D and the initial state (a, c given)."""
    from scipy import signal as sps

    n, p, m = a.shape[0], c.shape[0], y.shape[0]
    if not np.isfinite(a).all() or np.max(np.abs(np.linalg.eigvals(a))) > 1.0 + 1e-9:
        raise JointlabError("N4SID gave an unstable A (its free response diverges over the "
                            "record)")
    cols = []
    for i in range(n):  # the response to u through B = e_i
        e = np.zeros((n, 1))
        e[i, 0] = 1.0
        _, yi, _ = sps.dlsim((a, e, c, np.zeros((p, 1)), 1.0), u)
        cols.append(np.asarray(yi).reshape(m, p))
    cols += [np.outer(u, np.eye(p)[j]) for j in range(p)]  # D
    z = np.zeros((m, p, n))  # the free response c a^k x0
    ak = np.eye(n)
    for k in range(m):
        z[k] = c @ ak
        ak = a @ ak
    X = np.column_stack([q.reshape(-1) for q in cols] +
                        [z[:, :, i].reshape(-1) for i in range(n)])
    sol, *_ = np.linalg.lstsq(X, y.reshape(-1), rcond=None)
    return sol[:n].reshape(n, 1), sol[n:n + p].reshape(p, 1)


def _simulate(A, B, C, D, r: np.ndarray) -> np.ndarray:
    from scipy import signal as sps

    _, y, _ = sps.dlsim((A, B, C, D, 1.0), r)
    return np.asarray(y, dtype=float)[:, 0]


def noise_free_input(rec: Record, reference: str, orders: tuple[int, ...] = (3, 4, 5, 6),
                     block_rows: int = 30) -> np.ndarray:
    """Stage 1 of the two-stage method (Van den Hof and Schrama, 1993): the part of the
    command u that the external reference (a logged column, e.g. the injected ``u_exc``)
    explains, u_hat = G_ur r, G_ur an N4SID model from r to u (of the stable candidate
    order that fits u best). Under feedback u also carries the loop's sensor noise; u_hat
    does not, so a fit from u_hat to the outputs is an open-loop problem."""
    r = rec.extra.get(reference)
    if r is None:
        raise JointlabError(f"the two-stage N4SID needs the reference column "
                            f"{reference!r} in the log")
    r = np.asarray(r, dtype=float)
    best: tuple[float, np.ndarray] | None = None
    for order in orders:
        try:
            A, B, C, D, ym, um = _n4sid(rec.u.reshape(-1, 1), r, order, block_rows)
        except JointlabError:
            continue
        if np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
            continue
        uh = _simulate(A, B, C, D, r - um) + ym[0]
        e = float(np.mean((rec.u - uh) ** 2))
        if best is None or e < best[0]:
            best = (e, uh)
    if best is None:
        raise JointlabError(f"the two-stage N4SID's first stage: every order {list(orders)} "
                            "gave an unstable model of r -> u")
    return best[1]


def _one(rec: Record, d: int, block_rows: int, u_in: np.ndarray):
    y = np.column_stack([rec.theta, rec.theta_dot, rec.tau])
    u = delayed(u_in, d)
    a, b, C, D, ym, um = _n4sid(y, u, 3, block_rows)
    if not np.isfinite(C).all() or np.linalg.cond(C) > 1e12:
        raise JointlabError(f"N4SID with delay {d}: C is singular; the state is not the "
                            "measured one")
    A = C @ a @ np.linalg.inv(C)
    B = (C @ b).ravel()
    c = (np.eye(3) - A) @ ym - B * um  # x' - ym = A (x - ym) + B (u - um)
    return A, B, c, D.ravel()


def fit_n4sid(rec: Record, delays: tuple[int, ...] | int = (0, 1, 2, 3), form: str = "euler",
              block_rows: int = 15, reference: str | None = None) -> SubspaceResult:
    """N4SID (``nfoursid``) of order 3 for each candidate input delay [samples]; the delay
    whose free run fits the record best (log-likelihood, channels' variances estimated) is
    kept. ``form`` 'euler' reads the parameters off the one-step map as the paper does,
    'continuous' off its matrix logarithm. A uniformly sampled record only (no gaps).
    ``reference``: a logged column of the external excitation (``u_exc``); given, the fit
    is two-stage (``noise_free_input`` replaces u), else direct (PO-MOESP on u, which
    under feedback is biased: the command carries the sensor noise)."""
    if rec.steps is not None:
        raise JointlabError("the N4SID fit needs a gap-free record (a robot log with gaps "
                            "has none); use the output-error fit")
    if form not in ("euler", "continuous"):
        raise JointlabError(f"form {form!r}: allowed 'euler', 'continuous'")
    t0 = time.perf_counter()
    cands = (delays,) if isinstance(delays, int) else tuple(delays)
    theta_op = float(np.mean(rec.theta))
    y = np.column_stack([rec.theta, rec.theta_dot, rec.tau])
    u_in = rec.u if reference is None else noise_free_input(rec, reference)
    best, costs = None, {}
    for d in cands:
        try:
            A, B, c, D = _one(rec, int(d), block_rows, u_in)
        except JointlabError:
            costs[int(d)] = math.inf
            continue
        m = StructuredModel(A, B, c, rec.dt, {}, {}, theta_op, rec.valve_ratio, {},
                            form=form, delay=int(d), method="N4SID (nfoursid)")
        with np.errstate(all="ignore"):
            r = m.simulate(rec) - y
            cost = float(len(rec) * np.sum(np.log(np.mean(r ** 2, axis=0))))
        costs[int(d)] = cost if math.isfinite(cost) else math.inf
        if best is None or costs[int(d)] < costs[best[0]]:
            best = (int(d), A, B, c, D, r)
    if best is None:
        raise JointlabError(f"N4SID: every delay {list(cands)} gave an unstable A or a "
                            "singular C: the record does not give the measured state's model")
    d, A, B, c, D, r = best
    if form == "euler":
        params = params_from_matrices(A, B, rec.dt, theta_op)
    else:
        a = np.real(logm(A)) / rec.dt
        b = solve(A - np.eye(3), a @ B)  # B = a^-1 (e^{a dt} - I) b
        params = params_from_continuous(a, b, theta_op)
    stderr = {k: math.nan for k in PARAM_NAMES}
    rs = {n: float(np.std(r[:, i])) for i, n in enumerate(("theta", "theta_dot", "tau"))}
    m = StructuredModel(A, B, c, rec.dt, params, stderr, theta_op, rec.valve_ratio, rs,
                        form=form, delay=d, method="N4SID (nfoursid)")
    fixed = {"A00_minus_1": A[0, 0] - 1.0, "A01_minus_dt_s": A[0, 1] - rec.dt,
             "A02": A[0, 2], "A20": A[2, 0], "B0": B[0], "B1": B[1],
             "D_max_abs": float(np.max(np.abs(D)))}
    return SubspaceResult(replace(m), d, costs, {k: float(v) for k, v in fixed.items()},
                          time.perf_counter() - t0)


__all__ = ["SubspaceResult", "fit_n4sid", "noise_free_input"]
