"""Branch-free sin / cos for compiled loops (numba has no vector math library here: no SVML).

Range reduction by pi/2 in three parts and fdlibm's polynomials (by Estrin's scheme), within
1 ulp of libm's to |x| = 100 rad (tested), 2 ulp to 1e5 rad [rad in, unitless out]. ``vsin``,
``vcos`` and ``vsincos`` take any angle and vectorise in a loop over lanes (the hydraulic lane
path, ``jointlab.fast.lanes``) or over joints (the rigid-body dynamics,
``jointlab.dynamics.rbd``); ``ssin`` / ``scos`` skip the reduction for |x| < SMALL_X, with the
same bits. ``vecmath`` / ``smallmath`` are the namespaces the control laws see as ``np``
when compiled with them.
"""

from __future__ import annotations

import types

import numba
import numpy as np

# fdlibm: pi/2 in three parts, and the __kernel_sin / __kernel_cos polynomials on [-pi/4, pi/4]
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_2T = 2.02226624879595063154e-21
_INV_PIO2 = 6.36619772367581382433e-01
_ROUNDER = 6755399441055744.0  # 1.5 * 2^52: adding it rounds to an integer
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, \
    -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, \
    1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, \
    2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, \
    -1.13596475577881948265e-11


@numba.njit(cache=True, inline="always")
def _poly(r):
    """sin(r), cos(r) for |r| <= pi/4: the fdlibm kernels' polynomials, evaluated by Estrin's
    scheme (shorter dependency chains than Horner's; the same to within 1 ulp)."""
    z = r * r
    z2 = z * z
    z4 = z2 * z2
    ps = (_S1 + z * _S2) + z2 * (_S3 + z * _S4) + z4 * (_S5 + z * _S6)
    s = r + r * z * ps
    hz = 0.5 * z
    w = 1.0 - hz
    pc = (_C1 + z * _C2) + z2 * (_C3 + z * _C4) + z4 * (_C5 + z * _C6)
    c = w + (((1.0 - w) - hz) + z2 * pc)
    return s, c


@numba.njit(cache=True, inline="always")
def _reduce(x):
    """sin and cos of the reduced argument, and the quadrant 0..3 of x."""
    k = (x * _INV_PIO2 + _ROUNDER) - _ROUNDER  # round half even, |k| < 2^51
    t = x - k * _PIO2_1  # exact: _PIO2_1 has 33 bits
    w = k * _PIO2_2
    r0 = t - w
    r = r0 - (k * _PIO2_2T - ((t - r0) - w))
    s, c = _poly(r)
    return s, c, k - 4.0 * np.floor(k * 0.25)


@numba.njit(cache=True, inline="always")
def vsin(x):
    """sin(x), branch-free (vectorisable); |x| up to ~1e5 rad."""
    s, c, q = _reduce(x)
    a = c if (q == 1.0) | (q == 3.0) else s  # selects, not branches, once vectorised
    return -a if q >= 2.0 else a


@numba.njit(cache=True, inline="always")
def vcos(x):
    """cos(x), branch-free (vectorisable); |x| up to ~1e5 rad."""
    s, c, q = _reduce(x)
    a = -s if (q == 1.0) | (q == 3.0) else c
    return -a if q >= 2.0 else a


@numba.njit(cache=True, inline="always")
def vsincos(x):
    """(sin(x), cos(x)) from one range reduction, branch-free; |x| up to ~1e5 rad."""
    s, c, q = _reduce(x)
    odd = (q == 1.0) | (q == 3.0)
    a = c if odd else s
    b = -s if odd else c
    return (-a if q >= 2.0 else a), (-b if q >= 2.0 else b)


#: |x| [rad] below which sin / cos need no range reduction (just under pi/4): there the
#: reduction above is the identity (k = 0), so ``ssin`` / ``scos`` give the same bits
SMALL_X = 0.78


@numba.njit(cache=True, inline="always")
def ssin(x):
    """sin(x) for |x| < SMALL_X only (no range reduction)."""
    return _poly(x)[0]


@numba.njit(cache=True, inline="always")
def scos(x):
    """cos(x) for |x| < SMALL_X only (no range reduction)."""
    return _poly(x)[1]


def _math(name: str, sin, cos) -> types.ModuleType:
    m = types.ModuleType(name)
    m.__dict__.update(sin=sin, cos=cos)
    return m


#: the namespaces the laws see as ``np`` here: any angle, and |angle| < SMALL_X
vecmath = _math("jointlab_vecmath", vsin, vcos)
smallmath = _math("jointlab_smallmath", ssin, scos)
