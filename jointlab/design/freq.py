"""Margins of a discrete SISO loop from its frequency response, robust to the last bit.

The loop L(e^{j w dt}) (negative feedback: the closed loop is 1 / (1 + L)) is given as a
function of the angular frequency w [rad/s]; it is evaluated on a dense logarithmic grid
from ``F_MIN_HZ`` to the Nyquist frequency (included); every crossing the grid brackets is
located between its grid points (linear in log w) and the response evaluated there. Where
``jointlab.design.margins`` takes the crossings as roots of polynomials (exact, but a loop whose
pole and zero at z = 1 cancel to the last bit, e.g. a free link's angle, turns its DC phase
crossing on or off with that bit), the grid starts above DC: what happens below ``F_MIN_HZ``
is left out, and every number is a continuous function of the loop where its crossing
exists.

* gain margin [dB]: the smallest |20 log10 |L|| over the phase crossings (Im L = 0, Re L <
  0; the Nyquist frequency counted): how far the loop gain may move, up or down, before the
  closed loop touches -1 (a crossing with |L| > 1 is a conditionally stable loop's lower
  limit); inf where L never crosses the negative real axis.
* phase margin [deg]: the smallest angle between L and -1 over the gain crossovers (|L| =
  1; at a crossover |1 + L| = 2 sin(PM / 2)), and the crossover frequency [Hz] it belongs
  to; inf where |L| never crosses 1.
* delay margin [s]: the smallest lag_i / w_i over the crossovers, lag_i = (180 + arg L_i)
  mod 360 deg the clockwise rotation an extra delay must add to put the crossover on -1;
  inf without a crossover.
* the closed loop's stability is the caller's (from its poles: a margin of the Nyquist curve
  means nothing without it); where it is unstable, gain and phase margins are reported
  negated (their magnitude: the distance to -1) and the delay margin is 0.
* modulus margin [-]: min |1 + L| over the grid (the distance of the Nyquist curve from -1;
  1 / the sensitivity peak), with ``sensitivity_peaks``' |S| and |T| peaks and the delay
  small-gain index max |T| 2 |sin(w tau / 2)|, all maxima over the grid of continuous
  functions (what a design can use as smooth constraints).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: lowest grid frequency [Hz] and the grid's size (points per decade ~ N_GRID / 4.7 for a
#: 1 kHz loop)
F_MIN_HZ = 0.01
N_GRID = 800

Response = Callable[[np.ndarray], np.ndarray]


def grid(dt: float, n: int = N_GRID, f_min_hz: float = F_MIN_HZ) -> np.ndarray:
    """The angular frequencies [rad/s]: log-spaced from f_min_hz to the Nyquist frequency
    pi / dt (the last point exactly)."""
    w = np.geomspace(2.0 * math.pi * f_min_hz, math.pi / dt, n)
    w[-1] = math.pi / dt
    return w


@dataclass(frozen=True)
class Margins:
    """Margins of one loop (SI units in the names; see the module docstring)."""

    gain_margin_db: float
    phase_margin_deg: float
    crossover_hz: float
    delay_margin_s: float
    modulus_margin: float

    def as_dict(self, prefix: str) -> dict[str, float]:
        """The margins under ``prefix`` (e.g. 'torque_loop'), delay in ms (its key says so)."""
        dm = self.delay_margin_s
        return {f"{prefix}_gain_margin_db": self.gain_margin_db,
                f"{prefix}_phase_margin_deg": self.phase_margin_deg,
                f"{prefix}_crossover_hz": self.crossover_hz,
                f"{prefix}_delay_margin_ms": dm * 1e3 if math.isfinite(dm) else dm,
                f"{prefix}_modulus_margin": self.modulus_margin}


def _cross(fa: float, fb: float, a: float, b: float) -> float:
    """Where f crosses 0 between the grid points a < b [rad/s] (f(a) = fa, f(b) = fb of
    opposite signs): linear in log w (a continuous function of fa, fb)."""
    t = fa / (fa - fb) if fa != fb else 0.5
    return float(math.exp(math.log(a) + t * (math.log(b) - math.log(a))))


def margins(resp: Response, dt: float, w: np.ndarray | None = None,
            L: np.ndarray | None = None, stable: bool = True) -> Margins:
    """The margins of the loop whose response is ``resp(w)`` (w [rad/s], an array) for a
    period dt [s]; ``w``, ``L``: a grid and the response on it, if already computed.
    ``stable``: whether the closed loop is stable (from its poles, the caller's); if not,
    the gain and phase margins are the distances to -1 negated and the delay margin is 0."""
    w = grid(dt) if w is None else w
    L = resp(w) if L is None else L

    def at(x: float) -> complex:
        return complex(resp(np.array([x]))[0])

    # gain crossovers: log|L| changes sign; the lag to -1 (clockwise, what an extra delay
    # adds), modulo 360 deg
    lg = np.log(np.abs(L))
    pm, wc, dm = math.inf, math.nan, math.inf
    for i in np.nonzero(np.sign(lg[:-1]) != np.sign(lg[1:]))[0]:
        x = _cross(lg[i], lg[i + 1], w[i], w[i + 1])
        v = at(x)
        lag = (math.degrees(math.atan2(v.imag, v.real)) + 180.0) % 360.0
        p = min(lag, 360.0 - lag)  # the angle between L and -1, either way
        if p < pm:
            pm, wc = p, x
        dm = min(dm, math.radians(lag) / x)
    # phase crossings: Im L changes sign where Re L < 0; the Nyquist point is real
    gm = math.inf
    im = L.imag
    for i in np.nonzero(np.sign(im[:-1]) != np.sign(im[1:]))[0]:
        x = _cross(im[i], im[i + 1], w[i], w[i + 1])
        v = at(x)
        if v.real < 0.0:
            gm = min(gm, abs(20.0 * math.log10(abs(v))))
    end = at(float(w[-1]))
    if end.real < 0.0 and abs(w[-1] - math.pi / dt) < 1e-9 * w[-1]:
        gm = min(gm, abs(20.0 * math.log10(abs(end.real))))
    mm = float(np.min(np.abs(1.0 + L)))
    if not stable:
        gm, pm, dm = -gm, -pm, 0.0
    return Margins(float(gm), float(pm), float(wc / (2 * math.pi)), float(dm), mm)


def sensitivity_peaks(L: np.ndarray, w: np.ndarray, tau_s: float) -> tuple[float, float, float]:
    """(max |S|, max |T|, max |T| 2 |sin(w tau / 2)|) over the grid w [rad/s] of the
    response L; tau_s [s]: the extra delay of the small-gain index (< 1: the closed loop
    stays stable for every extra delay up to tau_s, given it is stable without)."""
    d = 1.0 + L
    S = 1.0 / np.abs(d)
    T = np.abs(L) * S
    ph = np.minimum(w * tau_s, math.pi)
    return float(S.max()), float(T.max()), float(np.max(T * 2.0 * np.sin(0.5 * ph)))


__all__ = ["F_MIN_HZ", "Margins", "N_GRID", "grid", "margins", "sensitivity_peaks"]
