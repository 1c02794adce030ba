"""Polynomial arithmetic of a discrete SISO loop mapped by z = (1 + s)/(1 - s), for the exact
margins of ``jointlab.design.margins``: polynomials as lists of floats (lowest power first),
their real roots in an interval, the bilinear map of a state-space loop and the modulus
margin min |1 + L| from the stationary points of |1 + L|^2 (numpy and plain floats).
"""

from __future__ import annotations

import math

import numpy as np

_EPS = np.finfo(float).eps


# -- the margins of one discrete SISO loop -------------------------------------------------
# Polynomials are lists of floats, lowest power first. With z = (1 + s)/(1 - s) (so that
# z = e^{j theta} is s = j nu, nu = tan(theta/2) in [0, inf)) the loop c (zI - A)^-1 b is
# L = (1 - s) c (sI - Ac)^-1 bt, Ac = (I + A)^-1 (A - I), bt = (I + A)^-1 b: poles near z = 1
# (slow poles of a fast-sampled joint) become poles near s = 0 with their own scale, so the
# crossing polynomials in u = nu^2 are well conditioned (in z they cluster at 1).
def pmul(a: list, b: list) -> list:
    out = [0.0] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            out[i + j] += x * y
    return out


def padd(a: list, b: list, sign: float = 1.0) -> list:
    n = max(len(a), len(b))
    a = a + [0.0] * (n - len(a))
    b = b + [0.0] * (n - len(b))
    return [x + sign * y for x, y in zip(a, b, strict=True)]


def even_odd(p: list) -> tuple[list, list]:
    """P(j nu) = E(u) + j nu O(u), u = nu^2: E, O in u (the even and odd parts at s^2 = -u)."""
    ev = [c * (-1.0) ** i for i, c in enumerate(p[0::2])]
    od = [c * (-1.0) ** i for i, c in enumerate(p[1::2])]
    return ev or [0.0], od or [0.0]


def peval(p: list, x: float) -> tuple[float, float]:
    """p(x) and p'(x) (Horner)."""
    f = df = 0.0
    for c in reversed(p):
        df = df * x + f
        f = f * x + c
    return f, df


def noise(p: list, x: float) -> float:
    """A bound on the rounding error of p(x) by Horner: 2 n eps sum |p_i| |x|^i."""
    e = 0.0
    ax = abs(x)
    for c in reversed(p):
        e = e * ax + abs(c)
    return 2.0 * len(p) * _EPS * e


def root_in(p: list, a: float, b: float, fa: float) -> float:
    """The root of p in (a, b), p(a) p(b) < 0: Newton's method kept inside the bracket,
    bisecting (geometrically across decades) where it would leave it."""
    def split(a: float, b: float) -> float:
        lo = max(a, 1e-30 * b)
        return math.sqrt(lo * b) if b > 4.0 * lo else 0.5 * (a + b)

    x = split(a, b)
    for _ in range(200):
        f, df = peval(p, x)
        if abs(f) <= noise(p, x):  # p(x) is 0 to its rounding: as close as p tells
            return x
        if (f < 0.0) == (fa < 0.0):
            a, fa = x, f
        else:
            b = x
        xn = x - f / df if df != 0.0 else math.nan
        if not (a < xn < b):
            xn = split(a, b)
        if abs(xn - x) <= 4.0 * _EPS * abs(xn) or b - a <= 4.0 * _EPS * abs(b):
            return xn
        x = xn
    return x


def quadratic_roots(p: list) -> list[float]:
    """Real roots of p0 + p1 x + p2 x^2 (p2 != 0), ascending (none for a double root)."""
    c0, c1, c2 = p
    disc = c1 * c1 - 4.0 * c2 * c0
    if disc <= 0.0:
        return []
    q = -0.5 * (c1 + math.copysign(math.sqrt(disc), c1))
    return sorted((q / c2, c0 / q)) if q != 0.0 else [0.0]


def low_degree_roots(p: list) -> list[float]:
    """The real roots u > 0 of p (lowest power first, trimmed, degree <= 2) where it changes
    sign, ascending, in closed form."""
    if len(p) < 2:
        return []
    if len(p) == 2:
        r = -p[0] / p[1]
        return [r] if 0.0 < r < math.inf else []
    return [r for r in quadratic_roots(p) if 0.0 < r < math.inf]


def real_roots(p: list) -> list[float]:
    """The real roots u > 0 of the polynomial p (lowest power first) where it changes sign
    (a tangency is no crossing), ascending. Degree <= 2 in closed form; higher: the real
    eigenvalues of the companion matrix, each polished by Newton's method inside a bracket
    where p changes sign."""
    while len(p) > 1 and p[-1] == 0.0:
        p = p[:-1]
    if len(p) < 4:
        return low_degree_roots(p)
    comp = np.diag(np.ones(len(p) - 2), -1)
    comp[0, :] = [-c / p[-1] for c in p[-2::-1]]
    out = []
    for z in np.linalg.eigvals(comp):
        x = float(z.real)
        if abs(z.imag) > 1e-6 * abs(x) or x <= 0.0:
            continue
        for w in (1e-9, 1e-6, 1e-3):  # a bracket around the eigenvalue
            a, b = x * (1 - w), x * (1 + w)
            fa, fb = peval(p, a)[0], peval(p, b)[0]
            if fa * fb < 0.0:
                out.append(root_in(p, a, b, fa))
                break
    return sorted(out)


def horner(p: list, x: complex) -> complex:
    acc = 0j
    for c in reversed(p):
        acc = acc * x + c
    return acc


def bilinear(A: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[list, list] | None:
    """(P, D): the loop c (zI - A)^-1 b as P(s) / D(s) with z = (1 + s)/(1 - s) (lowest
    power first, real); None where I + A is near singular (a pole near z = -1)."""
    n = A.shape[0]
    M1 = np.eye(n) + A
    lam = np.linalg.eigvals(A)
    if np.min(np.abs(1.0 + lam)) < 1e-6:
        return None
    F = np.linalg.solve(M1, np.column_stack((A - np.eye(n), b)))
    Ac, bt = F[:, :n], F[:, n]
    # denominator: prod (s - p_i), p_i = (lam_i - 1)/(lam_i + 1), real coefficients
    den = [1.0 + 0j]
    for lm in lam:
        den = pmul(den, [-(lm - 1.0) / (lm + 1.0), 1.0])
    D = [x.real for x in den]
    den_hi = D[::-1]  # highest power first: d_0 = 1, d_1, ..., d_n
    # numerator of c (sI - Ac)^-1 bt from the Markov parameters h_k = c Ac^k bt
    cv = np.ravel(c)
    v = bt
    h = []
    for _ in range(n):
        h.append(float(cv @ v))
        v = Ac @ v
    N = [sum(den_hi[j] * h[k - j] for j in range(k + 1)) for k in range(n)][::-1]
    return pmul([1.0, -1.0], N), D  # (1 - s) N(s), D(s)


def mag2(p: list) -> list:
    """|p(j nu)|^2 as a polynomial in u = nu^2."""
    pe, po = even_odd(p)
    return padd(pmul(pe, pe), [0.0] + pmul(po, po))


def pderiv(p: list) -> list:
    return [i * c for i, c in enumerate(p)][1:] or [0.0]


#: the frequency grid (fractions of the Nyquist frequency) that backs the modulus margin's
#: stationary points: a dip the root finder might miss is still bounded by it
MM_GRID = np.unique(np.concatenate([np.geomspace(1e-7, 1.0, 160), np.linspace(0.0, 1.0, 96)]))


def modulus(P: list, D: list) -> float:
    """min over w in [0, pi/dt] of |1 + L| = |P + D| / |D| (s = j nu, nu in [0, inf]): the
    smallest of its values at w = 0, at the Nyquist frequency, at the stationary points of
    |P + D|^2 / |D|^2 in u (real roots of Q' R - Q R') and on a fixed grid (a backstop)."""
    Q, R = mag2(padd(P, D)), mag2(D)
    crit = real_roots(padd(pmul(pderiv(Q), R), pmul(Q, pderiv(R)), -1.0))

    def f(u: float) -> float:
        r = peval(R, u)[0]
        return math.sqrt(max(peval(Q, u)[0], 0.0) / r) if r > 0.0 else math.inf

    vals = [f(0.0)] + [f(u) for u in crit]
    # the grid, and the Nyquist frequency (u -> inf: the ratio of the leading terms)
    nu = np.tan(0.5 * math.pi * MM_GRID[MM_GRID < 1.0])
    s = 1j * nu
    Pv = np.polynomial.polynomial.polyval(s, P)
    Dv = np.polynomial.polynomial.polyval(s, D)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.abs(1.0 + Pv / Dv)
    vals.append(float(np.min(g[np.isfinite(g)], initial=math.inf)))
    qn, rn = Q[-1], R[-1]
    if len(Q) == len(R) and rn != 0.0:
        vals.append(math.sqrt(max(qn, 0.0) / rn))
    elif len(Q) < len(R):
        vals.append(1.0)  # L -> 0 at the Nyquist frequency
    return float(min(vals))
