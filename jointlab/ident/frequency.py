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
