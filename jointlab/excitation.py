"""Excitation signals for identification: chirps, low-crest-factor multisine, PRBS.

Each signal is a frozen record with ``values(t) -> array`` (the raw signal, for injection into
a valve command, in whatever units ``amplitude`` has) and ``sample(t) -> Reference`` (the
signal in ``tau_ff`` [N m], for injection into a torque reference; position set point
``theta`` [rad]). The function forms ``chirp``, ``multisine`` and ``prbs`` return the raw
array for a time array t [s]. The signal is zero before ``t0`` and after ``t0 + duration``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal as sps

from jointlab.errors import JointlabError, check_range
from jointlab.signals import Reference


def _check_band(f_lo: float, f_hi: float) -> None:
    check_range("f_lo_hz", f_lo, 0.0, 1e5, lo_open=True)
    check_range("f_hi_hz", f_hi, 0.0, 1e5, lo_open=True)
    if not f_lo < f_hi:
        raise JointlabError(f"f_lo_hz={f_lo:g} must be below f_hi_hz={f_hi:g}")


def _window(t: np.ndarray, t0: float, duration: float) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(t, dtype=float) - t0
    return s, (s >= 0.0) & (s < duration)


class _Excitation:
    """Shared ``sample``: the signal as a desired torque [N m] about a held position."""

    # fields of every subclass, declared here for the shared checks
    amplitude: float
    duration: float
    theta: float = 0.0

    def _check_common(self) -> None:
        """amplitude [N m] >= 0, the band [Hz] where the signal has one, duration [s] > 0."""
        check_range("amplitude", self.amplitude, 0.0, 1e9)
        if hasattr(self, "f_lo_hz") and hasattr(self, "f_hi_hz"):
            _check_band(self.f_lo_hz, self.f_hi_hz)
        check_range("duration", self.duration, 0.0, 1e6, lo_open=True)

    def values(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def sample(self, t: np.ndarray) -> Reference:
        """Reference with the signal in tau_ff [N m] and theta held at ``theta`` [rad]."""
        t_arr = np.asarray(t, dtype=float)
        v = self.values(t_arr)
        z = np.zeros_like(v)
        if t_arr.ndim == 0:
            return Reference(self.theta, 0.0, 0.0, float(v))
        return Reference(z + self.theta, z, z, v)


@dataclass(frozen=True)
class Chirp(_Excitation):
    """Swept sine amplitude sin(phase(t)) from f_lo_hz to f_hi_hz [Hz] over duration [s];
    ``method`` 'linear' or 'log' (constant time per decade). Starts at ``t0`` [s]."""

    amplitude: float
    f_lo_hz: float
    f_hi_hz: float
    duration: float
    method: str = "log"
    t0: float = 0.0
    theta: float = 0.0

    def __post_init__(self) -> None:
        self._check_common()
        if self.method not in ("linear", "log"):
            raise JointlabError(f"chirp method={self.method!r}; allowed: linear, log")

    def values(self, t: np.ndarray) -> np.ndarray:
        s, on = _window(t, self.t0, self.duration)
        m = "linear" if self.method == "linear" else "logarithmic"
        y = sps.chirp(np.clip(s, 0.0, self.duration), self.f_lo_hz, self.duration,
                      self.f_hi_hz, method=m, phi=-90.0)  # starts at zero
        return np.where(on, self.amplitude * y, 0.0)


def schroeder_phases(n: int) -> np.ndarray:
    """Schroeder's phases phi_k = -pi k (k - 1) / n [rad] for n equal-amplitude tones,
    which keep the crest factor of their sum low (about 1.7 instead of sqrt(2 n))."""
    k = np.arange(1, n + 1)
    return -np.pi * k * (k - 1) / n


@dataclass(frozen=True)
class Multisine(_Excitation):
    """Sum of equal-amplitude sines on the harmonics of 1/period_s [Hz] inside
    [f_lo_hz, f_hi_hz], Schroeder phases, scaled so that its peak is ``amplitude``.

    ``period_s`` [s] sets the frequency resolution (a whole number of periods in the record
    makes the estimate leakage-free); ``duration`` [s] the length; log_spacing keeps
    about ``tones_per_decade`` harmonics per decade instead of all of them.
    """

    amplitude: float
    f_lo_hz: float
    f_hi_hz: float
    duration: float
    period_s: float = 10.0
    log_spacing: bool = True
    tones_per_decade: int = 40
    t0: float = 0.0
    theta: float = 0.0
    # set by __post_init__: the tones' phases [rad] and the peak of the unscaled sum
    _phases: np.ndarray = field(init=False, repr=False, compare=False)
    _peak_value: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._check_common()
        check_range("period_s", self.period_s, 0.0, 1e6, lo_open=True)
        check_range("tones_per_decade", self.tones_per_decade, 1, 1e5)
        if self.frequencies_hz().size == 0:
            raise JointlabError(f"multisine: no harmonic of 1/period_s={1 / self.period_s:g} Hz "
                                f"lies in [{self.f_lo_hz:g}, {self.f_hi_hz:g}] Hz")
        object.__setattr__(self, "_phases", self._low_crest_phases())
        object.__setattr__(self, "_peak_value", float(np.abs(self._one_period()).max()))

    def frequencies_hz(self) -> np.ndarray:
        """The tone frequencies [Hz]."""
        df = 1.0 / self.period_s
        k = np.arange(max(1, math.ceil(self.f_lo_hz / df - 1e-9)),
                      math.floor(self.f_hi_hz / df + 1e-9) + 1)
        if self.log_spacing and k.size > 1:
            n_dec = math.log10(k[-1] / k[0]) if k[-1] > k[0] else 0.0
            n = max(2, int(round(n_dec * self.tones_per_decade)) + 1)
            k = np.unique(np.round(np.geomspace(k[0], k[-1], n)).astype(int))
        return k * df

    def _harmonics(self) -> np.ndarray:
        return np.round(self.frequencies_hz() * self.period_s).astype(int)

    def _grid_size(self) -> int:
        return int(2 ** math.ceil(math.log2(16 * self._harmonics()[-1] + 16)))

    def _one_period(self, phases: np.ndarray | None = None) -> np.ndarray:
        n = self._grid_size()
        spec = np.zeros(n // 2 + 1, dtype=complex)
        spec[self._harmonics()] = np.exp(1j * (self._phases if phases is None else phases))
        return np.fft.irfft(spec, n) * n / 2

    def _low_crest_phases(self, iterations: int = 60) -> np.ndarray:
        """Schroeder phases, then clip-and-project iterations that lower the peak further
        (amplitudes stay equal; the best phases seen are kept)."""
        k = self._harmonics()
        n = self._grid_size()
        ph = schroeder_phases(k.size)
        best, best_cf = ph, np.inf
        for _ in range(iterations):
            y = self._one_period(ph)
            cf = np.abs(y).max() / np.sqrt(np.mean(y ** 2))
            if cf < best_cf:
                best, best_cf = ph, cf
            lim = 0.85 * np.abs(y).max()
            ph = np.angle(np.fft.rfft(np.clip(y, -lim, lim), n)[k])
        return best

    def _unit(self, s: np.ndarray) -> np.ndarray:
        y = np.zeros_like(s)
        for fk, pk in zip(self.frequencies_hz(), self._phases, strict=True):
            y += np.cos(2 * np.pi * fk * s + pk)
        return y

    def crest_factor(self) -> float:
        """Peak over rms of one period [-]."""
        y = self._one_period()
        return float(np.abs(y).max() / np.sqrt(np.mean(y ** 2)))

    def values(self, t: np.ndarray) -> np.ndarray:
        s, on = _window(t, self.t0, self.duration)
        y = self._unit(np.atleast_1d(s).astype(float)).reshape(np.shape(s))
        return np.where(on, self.amplitude * y / self._peak_value, 0.0)


@dataclass(frozen=True)
class PRBS(_Excitation):
    """Pseudo-random binary sequence +-amplitude from a maximum-length shift register of
    ``order`` bits, one bit every ``bit_s`` [s] (flat spectrum up to about 0.44 / bit_s Hz,
    period (2**order - 1) bit_s). Deterministic."""

    amplitude: float
    duration: float
    bit_s: float = 0.005
    order: int = 10
    t0: float = 0.0
    theta: float = 0.0

    def __post_init__(self) -> None:
        self._check_common()
        check_range("bit_s", self.bit_s, 0.0, 10.0, lo_open=True)
        check_range("order", self.order, 2, 24)

    def values(self, t: np.ndarray) -> np.ndarray:
        s, on = _window(t, self.t0, self.duration)
        seq = sps.max_len_seq(int(self.order))[0].astype(float) * 2.0 - 1.0
        idx = np.floor(np.clip(s, 0.0, None) / self.bit_s + 1e-9).astype(int) % seq.size
        return np.where(on, self.amplitude * seq[idx], 0.0)


def chirp(t: np.ndarray, amplitude: float, f_lo_hz: float, f_hi_hz: float, duration: float,
          method: str = "log") -> np.ndarray:
    """Raw chirp samples at times t [s] (see ``Chirp``)."""
    return Chirp(amplitude, f_lo_hz, f_hi_hz, duration, method).values(t)


def multisine(t: np.ndarray, amplitude: float, f_lo_hz: float, f_hi_hz: float,
              duration: float, period_s: float = 10.0) -> np.ndarray:
    """Raw Schroeder multisine samples at times t [s] (see ``Multisine``)."""
    return Multisine(amplitude, f_lo_hz, f_hi_hz, duration, period_s).values(t)


def prbs(t: np.ndarray, amplitude: float, duration: float, bit_s: float = 0.005,
         order: int = 10) -> np.ndarray:
    """Raw PRBS samples at times t [s] (see ``PRBS``)."""
    return PRBS(amplitude, duration, bit_s, order).values(t)


#: names for experiments' --set excitation=...
KINDS = ("multisine", "chirp-log", "chirp-linear", "prbs")


def make_excitation(kind: str, amplitude: float, f_lo_hz: float, f_hi_hz: float,
                    duration: float, t0: float = 0.0, theta: float = 0.0) -> _Excitation:
    """One of ``KINDS`` over the band [f_lo_hz, f_hi_hz] [Hz] (PRBS: bit = 0.44 / f_hi)."""
    if kind == "multisine":
        period = min(duration, max(1.0 / f_lo_hz, 1.0))
        return Multisine(amplitude, f_lo_hz, f_hi_hz, duration, period_s=period, t0=t0,
                         theta=theta)
    if kind in ("chirp-log", "chirp-linear"):
        return Chirp(amplitude, f_lo_hz, f_hi_hz, duration, kind.split("-")[1], t0, theta)
    if kind == "prbs":
        bit = 0.44 / f_hi_hz
        order = max(4, min(20, math.ceil(math.log2(duration / bit + 1))))
        return PRBS(amplitude, duration, bit, order, t0, theta)
    raise JointlabError(f"excitation={kind!r}; allowed: {', '.join(KINDS)}")
