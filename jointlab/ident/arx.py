"""Unstructured linear fits, for comparison with the paper's structured model.

- ``fit_state_space``: x' = A x + B u + c with all 9 + 3 + 3 entries free (the states
  [theta, theta_dot, tau] are measured), each row by instrumental-variable least squares.
- ``fit_arx``: a single-output ARX model
  y_t + a_1 y_{t-1} + ... + a_na y_{t-na} = b_1 u_{t-nk} + ... + b_nb u_{t-nk-nb+1} + c,
  by least squares, free-run simulated for the fit percent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal as sps

from jointlab.errors import JointlabError, check_range
from jointlab.ident.logs import Record
from jointlab.ident.structured import (
    check_free_run,
    fit_percent,
    iv_lstsq,
    lowpass,
    simulate_affine,
)

STATES = ("theta", "theta_dot", "tau")


@dataclass(frozen=True)
class StateSpaceFit:
    """Unstructured discrete model: A (3x3), B (3,) in model valve units, offset c (3,),
    period dt [s]; ``stderr_A``/``stderr_B`` the entries' standard errors."""

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    dt: float
    stderr_A: np.ndarray
    stderr_B: np.ndarray

    def simulate(self, rec: Record) -> np.ndarray:
        """Free run from the record's first state driven by its u; (n, 3)."""
        x0 = np.array([rec.theta[0], rec.theta_dot[0], rec.tau[0]])
        return simulate_affine(self.A, self.B, self.c, x0, rec.u)

    def fit_percent(self, rec: Record, band_hz: float | None = None) -> dict[str, float]:
        """Simulation-mode fit [%] per state on ``rec`` (optionally low-passed at band_hz)."""
        x = self.simulate(rec)
        check_free_run(x, self.A)
        out = {}
        for i, n in enumerate(STATES):
            y, yh = getattr(rec, n), x[:, i]
            if band_hz is not None:
                y, yh = lowpass(y, band_hz, rec.dt), lowpass(yh, band_hz, rec.dt)
            out[n] = fit_percent(y, yh)
        return out

    def statespace(self):
        """python-control discrete StateSpace, outputs = states, u in model units."""
        import control

        return control.ss(self.A, self.B.reshape(3, 1), np.eye(3), np.zeros((3, 1)), self.dt)


def fit_state_space(rec: Record, lag: int = 3) -> StateSpaceFit:
    """All entries of A, B, c free; IV with instruments ``lag`` samples back (0 = LS)."""
    lag = int(check_range("lag", lag, 0, 1000))
    X = np.column_stack([rec.theta, rec.theta_dot, rec.tau, rec.u, np.ones(len(rec))])
    n = len(rec)
    if n < 50 + lag:
        raise JointlabError(f"record of {n} samples is too short for a state-space fit")
    A = np.zeros((3, 3))
    B = np.zeros(3)
    c = np.zeros(3)
    sA = np.zeros((3, 3))
    sB = np.zeros(3)
    k = rec.transitions(lag)  # one-period transitions only (a robot log's gaps skipped)
    for i in range(3):
        x = X[:, i]
        y = x[k + 1] - x[k]
        b, C, _ = iv_lstsq(X[k], y, X[k - lag] if lag else None, own=i)
        A[i] = b[:3]
        A[i, i] += 1.0
        B[i], c[i] = b[3], b[4]
        se = np.sqrt(np.maximum(np.diag(C), 0.0))
        sA[i], sB[i] = se[:3], se[3]
    return StateSpaceFit(A, B, c, rec.dt, sA, sB)


@dataclass(frozen=True)
class ARXFit:
    """y/u ARX model on mean-removed signals: denominator a (1, a_1..a_na), numerator b
    (with nk leading zeros), period dt [s], output name."""

    a: np.ndarray
    b: np.ndarray
    dt: float
    output: str

    def fit_percent(self, rec: Record, band_hz: float | None = None) -> float:
        """Simulation-mode fit [%] of the (mean-removed) output on ``rec``, free run from
        rest driven by its mean-removed u."""
        rec.require_uniform("an ARX fit percent")
        y = rec.column(self.output)
        y = y - np.mean(y)
        yh = sps.lfilter(self.b, self.a, rec.u - np.mean(rec.u))
        if band_hz is not None:
            y, yh = lowpass(y, band_hz, rec.dt), lowpass(yh, band_hz, rec.dt)
        return fit_percent(y, yh)

    def transfer_function(self):
        """python-control discrete TransferFunction y/u (u in model valve units)."""
        import control

        return control.tf(self.b, self.a, self.dt)


def fit_arx(rec: Record, output: str = "tau", na: int = 3, nb: int = 3,
            nk: int = 1) -> ARXFit:
    """Least-squares ARX(na, nb, nk) from u to ``output`` (orders in samples)."""
    na = int(check_range("na", na, 1, 50))
    nb = int(check_range("nb", nb, 1, 50))
    nk = int(check_range("nk", nk, 0, 50))
    rec.require_uniform("an ARX fit")
    y = rec.column(output)
    y = y - np.mean(y)
    u = rec.u - np.mean(rec.u)
    m = max(na, nb + nk - 1)
    n = y.size
    if n < m + 10 * (na + nb):
        raise JointlabError(f"record of {n} samples is too short for ARX({na},{nb},{nk})")
    rows = np.arange(m, n)
    cols = [-y[rows - i] for i in range(1, na + 1)]
    cols += [u[rows - nk - j] for j in range(nb)]
    theta, _, _ = iv_lstsq(np.column_stack(cols), y[rows])
    a = np.concatenate([[1.0], theta[:na]])
    b = np.concatenate([np.zeros(nk), theta[na:na + nb]])
    return ARXFit(a, b, rec.dt, output)
