"""Non-parametric frequency response from a record: H1 from Welch spectra, with coherence.

Open loop (or an input free of the output's noise): H1 = S_uy / S_uu, coherence
|S_uy|^2 / (S_uu S_yy). Under feedback the input u carries the loop's noise and H1 is biased;
with the injected excitation r logged (the closed-loop, or indirect, form)
G = S_ry / S_ru, and the coherence reported is the smaller of r->u's and r->y's.

The result plots itself in python-control's manner (``dB``, ``Hz``, ``deg`` switches;
magnitude and phase over a log frequency axis) and marks low-coherence frequencies.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import signal as sps

from jointlab.errors import JointlabError, check_range
from jointlab.ident.logs import Record, finite_column


@dataclass(frozen=True)
class FrequencyResponse:
    """An estimated response y/u at frequencies [Hz]: complex ``response`` (y units per u
    unit), ``coherence`` in [0, 1], ``threshold`` below which an estimate is unreliable."""

    frequency_hz: np.ndarray
    response: np.ndarray
    coherence: np.ndarray
    input_name: str = "u"
    output_name: str = "y"
    method: str = "H1"
    threshold: float = 0.9

    @property
    def omega(self) -> np.ndarray:
        """Frequencies [rad/s] (python-control's axis)."""
        return 2 * np.pi * self.frequency_hz

    @property
    def magnitude(self) -> np.ndarray:
        """|response| [output units per input unit]."""
        return np.abs(self.response)

    @property
    def magnitude_db(self) -> np.ndarray:
        """20 log10 |response| [dB]."""
        return 20 * np.log10(np.maximum(self.magnitude, 1e-300))

    @property
    def phase(self) -> np.ndarray:
        """Unwrapped phase [rad]."""
        return np.unwrap(np.angle(self.response))

    @property
    def reliable(self) -> np.ndarray:
        """Mask of frequencies whose coherence is at least ``threshold``."""
        return self.coherence >= self.threshold

    def to_frd(self):
        """As a python-control FrequencyResponseData (omega in rad/s)."""
        import control

        return control.frd(self.response, self.omega)

    def plot(self, axes=None, dB: bool = True, Hz: bool = True, deg: bool = True,
             label: str | None = None, **kw):
        """Magnitude (top) and phase (bottom) over log frequency; low-coherence points as
        grey crosses. Returns the two axes (pass them back to overlay)."""
        import matplotlib.pyplot as plt

        if axes is None:
            _, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
        ax_m, ax_p = axes
        x = self.frequency_hz if Hz else self.omega
        mag = self.magnitude_db if dB else self.magnitude
        ph = np.degrees(self.phase) if deg else self.phase
        ok = self.reliable
        lab = label or f"data ({self.method})"
        ax_m.plot(x[ok], mag[ok], ".", ms=3, label=lab, **kw)
        ax_p.plot(x[ok], ph[ok], ".", ms=3, **kw)
        if np.any(~ok):
            ax_m.plot(x[~ok], mag[~ok], "x", color="0.6", ms=3,
                      label=f"coherence < {self.threshold:g}")
            ax_p.plot(x[~ok], ph[~ok], "x", color="0.6", ms=3)
        _style(ax_m, ax_p, dB, Hz, deg)
        return axes

    def save_plot(self, path: str | Path, title: str = "", models: dict | None = None,
                  output: int = 0, marks=None) -> Path:
        """Write the plot (PNG and SVG, ``figures.save_figure``), overlaying ``models``
        ({label: python-control system}) evaluated at these frequencies for output index
        ``output``; ``marks(axes)`` adds more (a claim's band); returns the PNG's path."""
        from jointlab.figures import save_figure

        axes = self.plot()
        f = self.frequency_hz
        grid = np.geomspace(f.min(), f.max(), 400) if f.size > 1 else f
        for lab, sys in (models or {}).items():
            plot_model(sys, grid, axes, lab, output=output)
        if marks is not None:
            marks(axes)
        axes[0].set_title(title, fontsize=9)
        axes[0].legend(fontsize=7)
        return save_figure(axes[0].figure, path)


def _style(ax_m, ax_p, dB: bool, Hz: bool, deg: bool) -> None:
    ax_m.set_xscale("log")
    if not dB:
        ax_m.set_yscale("log")
    ax_m.set_ylabel("magnitude [dB]" if dB else "magnitude [output per input unit]")
    ax_p.set_ylabel("phase [deg]" if deg else "phase [rad]")
    ax_p.set_xlabel("frequency [Hz]" if Hz else "frequency [rad/s]")
    for a in (ax_m, ax_p):
        a.grid(True, which="both", alpha=0.3)


def model_response(sys, frequency_hz: np.ndarray, output: int = 0,
                   input: int = 0) -> np.ndarray:
    """Complex response of a python-control system (continuous or discrete) from ``input``
    to ``output`` at frequencies [Hz]."""
    f = np.asarray(frequency_hz, dtype=float)
    dt = sys.dt if sys.dt not in (None, 0, True) else 0
    s = np.exp(2j * np.pi * f * dt) if dt else 2j * np.pi * f
    h = np.array([np.atleast_2d(sys(z)) for z in s])
    return h[:, output, input]


def plot_model(sys, frequency_hz: np.ndarray, axes, label: str, output: int = 0,
               dB: bool = True, deg: bool = True, **kw):
    """Overlay a model's response on axes from ``FrequencyResponse.plot`` (Hz axis)."""
    h = model_response(sys, frequency_hz, output)
    mag = 20 * np.log10(np.abs(h)) if dB else np.abs(h)
    ph = np.unwrap(np.angle(h))
    axes[0].plot(frequency_hz, mag, "-", label=label, **kw)
    axes[1].plot(frequency_hz, np.degrees(ph) if deg else ph, "-", **kw)
    return axes


def _spectra(x: np.ndarray, y: np.ndarray, fs: float, nperseg: int, window: str,
             noverlap: int):
    kw = dict(fs=fs, nperseg=nperseg, window=window, noverlap=noverlap, detrend="constant")
    f, sxy = sps.csd(x, y, **kw)
    _, sxx = sps.welch(x, **kw)
    _, syy = sps.welch(y, **kw)
    return f, sxx, sxy, syy


def estimate_response(u: np.ndarray, y: np.ndarray, dt: float,
                      reference: np.ndarray | None = None, segment_s: float = 5.0,
                      window: str = "hann", overlap: float = 0.5,
                      f_min_hz: float = 0.0, f_max_hz: float | None = None,
                      threshold: float = 0.9, input_name: str = "u",
                      output_name: str = "y") -> FrequencyResponse:
    """Frequency response y/u from samples at period dt [s] (see the module doc).

    segment_s: Welch segment [s] (resolution 1/segment_s Hz; a multisine's period with
    window 'boxcar' and overlap 0 is leakage-free); frequencies outside
    [f_min_hz, f_max_hz] and bins without input power are dropped.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    check_range("dt", dt, 0.0, 10.0, lo_open=True)
    check_range("overlap", overlap, 0.0, 1.0, hi_open=True)
    check_range("threshold", threshold, 0.0, 1.0)
    check_range("segment_s", segment_s, 0.0, 1e6, lo_open=True)
    n = u.size
    nper = int(round(segment_s / dt))
    if nper < 16:
        raise JointlabError(f"segment_s={segment_s:g} s is under 16 samples")
    if n < nper:
        raise JointlabError(f"record of {n * dt:g} s is shorter than one Welch segment "
                            f"(segment_s={segment_s:g} s)")
    if y.shape != u.shape or (reference is not None and np.shape(reference) != u.shape):
        raise JointlabError("frequency response: signals differ in length")
    fs = 1.0 / dt
    nov = int(overlap * nper)
    if reference is None:
        f, suu, suy, syy = _spectra(u, y, fs, nper, window, nov)
        h = suy / np.where(suu > 0, suu, np.inf)
        coh = np.abs(suy) ** 2 / np.maximum(suu * syy, 1e-300)
        power = suu
        method = "H1"
    else:
        r = np.asarray(reference, dtype=float)
        f, srr, sru, suu = _spectra(r, u, fs, nper, window, nov)
        _, _, sry, syy = _spectra(r, y, fs, nper, window, nov)
        h = sry / np.where(np.abs(sru) > 0, sru, np.inf)
        coh = np.minimum(np.abs(sru) ** 2 / np.maximum(srr * suu, 1e-300),
                         np.abs(sry) ** 2 / np.maximum(srr * syy, 1e-300))
        power = srr
        method = "closed-loop"
    f_hi = 0.5 * fs if f_max_hz is None else f_max_hz
    keep = (f > max(f_min_hz, 0.0)) & (f <= f_hi) & (power > 1e-8 * np.max(power))
    if not np.any(keep):
        raise JointlabError("frequency response: the input has no power in the band")
    return FrequencyResponse(f[keep], h[keep], np.clip(coh[keep], 0.0, 1.0), input_name,
                             output_name, method, threshold)


def frequency_response(rec: Record, output: str = "tau", reference: str | None = None,
                       **kw) -> FrequencyResponse:
    """Response from the record's u (model valve units) to ``output`` (a column: tau
    [N m], theta_dot [rad/s], theta [rad]); ``reference`` names the column holding the
    injected excitation for the closed-loop form. Other keywords: ``estimate_response``."""
    rec.require_uniform("a frequency response")
    y = rec.column(output)
    r = finite_column(rec, reference) if reference is not None else None
    return estimate_response(rec.u, y, rec.dt, r, input_name="u", output_name=output, **kw)


@dataclass(frozen=True)
class FrequencyFit:
    """The paper's structure fitted to measured responses u -> tau and u -> theta_dot, with a
    delay: ``params`` / ``stderr`` by ``jointlab.ident.structured.PARAM_NAMES`` (and
    ``a20_nm_per_rad_s``, the torque row's angle term, where fitted), ``delay_s`` and its
    standard error [s], the rms of the complex log-ratio residual [-] and the bins used."""

    params: dict
    stderr: dict
    delay_s: float
    delay_stderr_s: float
    rms_log_residual: float
    bins: int
    theta_op_rad: float

    def to_json(self) -> dict:
        return {"params": dict(self.params), "stderr": dict(self.stderr),
                "delay_s": self.delay_s, "delay_stderr_s": self.delay_stderr_s,
                "rms_log_residual": self.rms_log_residual, "bins": self.bins}


def structured_response(x: np.ndarray, f_hz: np.ndarray, dt: float,
                        tau_theta: bool = True) -> np.ndarray:
    """Responses (2, nf) u -> tau and u -> theta_dot of the continuous structured model
    x = (k_g/I, d1, 1/I, a^2 d3, d2, a k, T_d[, a20]) sampled with zero-order hold at dt [s]
    (exactly: the discrete transfer function at e^(j w dt)) and delayed by T_d [s]."""
    from scipy.linalg import expm

    a = np.array([[0.0, 1.0, 0.0], [-x[0], -x[1], x[2]],
                  [x[7] if tau_theta else 0.0, -x[3], -x[4]]])
    m = np.zeros((4, 4))
    m[:3, :3], m[:3, 3] = a * dt, np.array([0.0, 0.0, x[5]]) * dt
    e = expm(m)
    A, B = e[:3, :3], e[:3, 3]
    z = np.exp(2j * np.pi * f_hz * dt)
    M = z[:, None, None] * np.eye(3)[None] - A[None]
    xr = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (z.size, 3))[..., None])[..., 0]
    return np.stack([xr[:, 2], xr[:, 1]]) * np.exp(-2j * np.pi * f_hz * x[6])


def fit_structured_response(fr_tau: FrequencyResponse, fr_theta_dot: FrequencyResponse,
                            start: dict, dt: float, theta_op_rad: float,
                            f_max_hz: float = 20.0, delay_s: float = 0.0,
                            tau_theta: bool = True) -> FrequencyFit:
    """Fit the continuous structured model and an input delay to measured responses
    u -> tau and u -> theta_dot (``frequency_response``; u in model valve units) on their
    coherent bins up to f_max_hz [Hz], by ``scipy.optimize.least_squares`` on the complex
    log-ratio log(H_model / H_data) (real: dB-like, imaginary: phase) from ``start`` (a
    parameter dict as ``StructuredModel.params``; a time-domain fit) and ``delay_s``.
    Standard errors: the Gauss-Newton covariance scaled by the residual variance.
    """
    import math

    from scipy import optimize

    from jointlab.ident.structured import PARAM_NAMES

    check_range("f_max_hz", f_max_hz, 0.0, 0.5 / dt, lo_open=True)
    data = []
    for fr in (fr_tau, fr_theta_dot):
        ok = fr.reliable & (fr.frequency_hz <= f_max_hz)
        data.append((fr.frequency_hz[ok], fr.response[ok]))
    n_bins = sum(f.size for f, _ in data)
    if min(f.size for f, _ in data) < 5:
        raise JointlabError(f"frequency fit: fewer than 5 coherent bins below {f_max_hz:g} Hz "
                            "in a response (more excitation, or a longer record)")
    inertia = start["inertia_kgm2"]
    x0 = np.array([start["gravity_stiffness_nm_per_rad"] / inertia, start["d1_per_s"],
                   1.0 / inertia, start["a2d3_nm_per_rad"], start["d2_per_s"],
                   start["ak_nm_per_s"], delay_s, 0.0])
    free = np.ones(8, dtype=bool)
    free[7] = tau_theta

    def full(q: np.ndarray) -> np.ndarray:
        x = x0.copy()
        x[free] = q
        return x

    def resid(q: np.ndarray) -> np.ndarray:
        x = full(q)
        out = []
        for k, (f, h) in enumerate(data):
            hm = structured_response(x, f, dt, tau_theta)[k]
            r = np.log(hm / h)
            out += [r.real, r.imag]
        return np.concatenate(out)

    scale = np.maximum(np.abs(x0), 1e-3)
    scale[6] = 1e-3  # delay [s]
    scale[7] = 100.0  # a20 [N m/s per rad]
    sol = optimize.least_squares(resid, x0[free], x_scale=scale[free], method="lm")
    x = full(sol.x)
    r = sol.fun
    dof = max(r.size - int(free.sum()), 1)
    s2 = float(r @ r) / dof
    J = sol.jac
    try:
        cq = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        raise JointlabError("frequency fit: singular (the responses do not determine the "
                            "model)") from None
    cx = np.zeros((8, 8))
    cx[np.ix_(free, free)] = cq

    def physical(x: np.ndarray) -> dict[str, float]:
        inertia = 1.0 / x[2]
        kg = x[0] * inertia
        return {"inertia_kgm2": inertia, "gravity_stiffness_nm_per_rad": kg,
                "mgl_nm": kg / math.cos(theta_op_rad), "d1_per_s": x[1], "d2_per_s": x[4],
                "a2d3_nm_per_rad": x[3], "ak_nm_per_s": x[5]}

    params = physical(x)
    G = np.zeros((len(PARAM_NAMES), 8))
    for j in range(6):
        h = 1e-7 * max(abs(x[j]), 1e-9)
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        pp, pm = physical(xp), physical(xm)
        G[:, j] = [(pp[k] - pm[k]) / (2 * h) for k in PARAM_NAMES]
    cov = G @ cx @ G.T
    stderr = {k: float(math.sqrt(max(cov[i, i], 0.0))) for i, k in enumerate(PARAM_NAMES)}
    params = {k: float(v) for k, v in params.items()}
    if tau_theta:
        params["a20_nm_per_rad_s"] = float(x[7])
        stderr["a20_nm_per_rad_s"] = float(math.sqrt(max(cx[7, 7], 0.0)))
    return FrequencyFit(params, stderr, float(x[6]), float(math.sqrt(max(cx[6, 6], 0.0))),
                        float(math.sqrt(np.mean(r ** 2))), n_bins, float(theta_op_rad))
