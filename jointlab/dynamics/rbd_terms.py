"""M(q), c(q, qd) and the bodies' kinematics, each from the state alone (the rigid-body terms
that ``jointlab.dynamics.rbd``'s Euler step does not use; the tests compare them with MuJoCo).

``mass_matrix`` (CRBA, armature on the diagonal: ``mj_fullM``), ``bias`` (RNEA with qdd = 0:
``qfrc_bias``), ``kinematics`` (``data.xpos``, ``xmat``, ``xquat``, ``xipos``), in MuJoCo's
conventions and units (rad, rad/s, m, kg, N m, s), over ``rbd``'s frames. The limb kernel's
step is ``rbd``'s articulated-body algorithm; its hydraulic leg's servo takes ``_crba`` and
``_rnea`` (on the frames it computed once a period) for the M(q) q_ddot_ref and Coriolis
feed-forwards (``jointlab.fast.limb_control``).
"""

from __future__ import annotations

import numba

from jointlab.dynamics import rbd as rbd_mod
from jointlab.dynamics.rbd import _apply, _body, _cross, _frames, _point
from jointlab.jit.cache import guard, njit_nonrt

#: as ``rbd``'s: compiled without numba's runtime (they allocate nothing)
_nonrt = njit_nonrt()


@numba.njit(cache=True, inline="always")
def _crba(ch, w, M):
    """M (armature on the diagonal) from the frames and body inertias in w."""
    n = ch.parent.shape[0]
    cI, z = w.cI, w.z
    for i in range(n - 1, -1, -1):
        for r in range(10):
            cI[i, r] = w.bI[i, r]
    for i in range(n - 1, -1, -1):
        k = ch.parent[i]
        if k >= 0:
            for r in range(10):
                cI[k, r] += cI[i, r]
        for j in range(n):
            M[i, j] = 0.0
    for i in range(n):
        f0, f1, f2, f3, f4, f5 = _apply(cI, i, z[i, 0], z[i, 1], z[i, 2], z[i, 3], z[i, 4],
                                        z[i, 5])
        j = i
        while j >= 0:
            e = (z[j, 0] * f0 + z[j, 1] * f1 + z[j, 2] * f2 + z[j, 3] * f3 + z[j, 4] * f4
                 + z[j, 5] * f5)
            M[i, j] = e
            M[j, i] = e
            j = ch.parent[j]
        M[i, i] += ch.armature[i]


@numba.njit(cache=True, inline="always")
def _rnea(ch, qd, w, c):
    """c = C(q, qd) qd + g(q) (RNEA, qdd = 0) from the frames and body inertias in w."""
    n = ch.parent.shape[0]
    z, v, a, f = w.z, w.v, w.a, w.f
    for i in range(n):
        k = ch.parent[i]
        s = qd[i]
        for r in range(6):
            sv = z[i, r] * s
            v[i, r] = (v[k, r] if k >= 0 else 0.0) + sv
            a[i, r] = a[k, r] if k >= 0 else (-ch.gravity[r - 3] if r >= 3 else 0.0)
        # a_i += v_i x (S_i qd_i) (motion cross product)
        w0, w1, w2 = v[i, 0], v[i, 1], v[i, 2]
        x0, x1, x2 = _cross(w0, w1, w2, z[i, 0] * s, z[i, 1] * s, z[i, 2] * s)
        y0, y1, y2 = _cross(w0, w1, w2, z[i, 3] * s, z[i, 4] * s, z[i, 5] * s)
        u0, u1, u2 = _cross(v[i, 3], v[i, 4], v[i, 5], z[i, 0] * s, z[i, 1] * s, z[i, 2] * s)
        a[i, 0] += x0
        a[i, 1] += x1
        a[i, 2] += x2
        a[i, 3] += y0 + u0
        a[i, 4] += y1 + u1
        a[i, 5] += y2 + u2
        # f_i = I a_i + v_i x* (I v_i)
        g0, g1, g2, g3, g4, g5 = _apply(w.bI, i, a[i, 0], a[i, 1], a[i, 2], a[i, 3], a[i, 4],
                                        a[i, 5])
        h0, h1, h2, h3, h4, h5 = _apply(w.bI, i, w0, w1, w2, v[i, 3], v[i, 4], v[i, 5])
        n0, n1, n2 = _cross(w0, w1, w2, h0, h1, h2)
        m0, m1, m2 = _cross(v[i, 3], v[i, 4], v[i, 5], h3, h4, h5)
        l0, l1, l2 = _cross(w0, w1, w2, h3, h4, h5)
        f[i, 0], f[i, 1], f[i, 2] = g0 + n0 + m0, g1 + n1 + m1, g2 + n2 + m2
        f[i, 3], f[i, 4], f[i, 5] = g3 + l0, g4 + l1, g5 + l2
    for i in range(n - 1, -1, -1):
        c[i] = (z[i, 0] * f[i, 0] + z[i, 1] * f[i, 1] + z[i, 2] * f[i, 2] + z[i, 3] * f[i, 3]
                + z[i, 4] * f[i, 4] + z[i, 5] * f[i, 5])
        k = ch.parent[i]
        if k >= 0:
            for r in range(6):
                f[k, r] += f[i, r]


@_nonrt
def kinematics(ch, q, w, xpos, xmat, xquat, xipos):
    """World position [m], rotation matrix (3, 3) and quaternion (w, x, y, z) of every
    MuJoCo body (``data.xpos``, ``xmat``, ``xquat``; the world body 0 too) and each moving
    link's centre of mass [m] with its welded bodies (xipos (n, 3), link order) at q [rad]."""
    _frames(ch, q, w, False, True)
    for b in range(ch.body_link.shape[0]):
        _body(ch, w, b, xpos[b], xmat[b], xquat[b])
    for i in range(ch.parent.shape[0]):
        xipos[i, 0], xipos[i, 1], xipos[i, 2] = _point(w.R, w.p, i, ch.com[i, 0], ch.com[i, 1],
                                                       ch.com[i, 2])


@_nonrt
def mass_matrix(ch, q, w, M):
    """M(q) [kg m^2] (n, n) with the armature on its diagonal (``mj_fullM``), q [rad]."""
    _frames(ch, q, w, True, False)
    _crba(ch, w, M)


@_nonrt
def bias(ch, q, qd, w, c):
    """c = C(q, qd) qd + g(q) [N m] (MuJoCo's ``qfrc_bias``), q [rad], qd [rad/s]."""
    _frames(ch, q, w, True, False)
    _rnea(ch, qd, w, c)


# numba checks a cached function against its own file only: the frames and the inertia
# algebra these inline are rbd's, so an edit there recompiles them
guard("rbd-terms", [kinematics, mass_matrix, bias], [rbd_mod])
