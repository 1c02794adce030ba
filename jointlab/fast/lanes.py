"""Throughput path: many variants of one hydraulic loop stepped in lock-step, SIMD over lanes.

``simulate_lanes`` runs V variants (each its own plant parameters and gains) of one
paper-plant loop with one reference and one time-only disturbance, and returns theta [rad]
of every lane at every control period. The inner loop runs over lanes, so LLVM vectorises
it; numba has no vector math library here (no SVML), so ``sin`` / ``cos`` inside it are
``jointlab.jit.vmath``'s, branch-free: range reduction by pi/2 in three parts and fdlibm's
polynomials (by Estrin's scheme), within 1 ulp of libm's to |x| = 100 rad (tested), 2 ulp
to 1e5 rad. The control laws are ``jointlab.control.laws`` compiled with these as their
``np.sin`` / ``np.cos``. A block of lanes that all sit at |theta| < SMALL_X (just under
pi/4, where the reduction is the identity) takes, that period, the same loop compiled
without the reduction: the same bits, ~1.4x faster. Lanes in hard-stop contact are redone,
that period, with the exact ``paper_step`` (libm, sub-stepped). Trajectories agree with
``jointlab.simulate`` to ~1e-15 rad (not bit for bit: the last bit of sin may differ), and
to ~1e-10 rad where a limb chatters on a stop.

Use it for throughput (gain maps, Monte Carlo of a trajectory); ``jointlab.fast.run_jobs``
gives full, bit-identical logs. The sensors (``jointlab.sensing.sample``, one sensing
vector and one noise sequence for all lanes) sit between each lane's state and its stack as
in the exact loop; theta out is what the sensors measured, as in the logs. With sensors that
are not ideal every block runs the general kernel (a measured angle may stray past SMALL_X).
"""

from __future__ import annotations

import math
import types

import numba
import numpy as np

from jointlab import sensing as sensing_mod
from jointlab.control import laws
from jointlab.control import torque_servo as ts_mod
from jointlab.control.torque_servo import (
    C_G0,
    C_GC,
    C_GL,
    C_GS,
    C_KPOS,
    C_KT,
    C_KVEL,
    C_OD1,
    C_OD2,
    C_WFF,
    C_WG,
    C_WOD1,
    C_WOD2,
    C_WPV,
)
from jointlab.fast import hydraulic as fh
from jointlab.fast.jobs import Unsupported
from jointlab.jit import vmath
from jointlab.jit.cache import rebind
from jointlab.jit.hints import prefetch_write
from jointlab.jit.vmath import (  # noqa: F401 (vsincos: lanes' interface as before)
    SMALL_X,
    _poly,
    _reduce,
    scos,
    smallmath,
    ssin,
    vcos,
    vecmath,
    vsin,
    vsincos,
)
from jointlab.plants import hydraulic_paper as hp
from jointlab.plants.hydraulic_paper import P_A2D3, P_AK, P_B, P_D2, P_HI, P_INV_I, P_LO, P_MGL, P_T
from jointlab.sensing import N_SENSE
from jointlab.simulate import TAU_LIMIT, THETA_LIMIT

_LANE_LAWS = {n: numba.njit(inline="always")(getattr(laws, n))
              for n in ("torque_servo", "oil_damping_ff", "position_velocity")}


def _cores(math_ns: types.ModuleType, tag: str) -> tuple:
    """The stack and the free-motion plant period (``servo_stack``, ``free_step``) compiled
    to inline into the lane loop, with ``math_ns``'s sin / cos for the laws' and the plant's."""
    g = numba.njit(inline="always")(rebind(laws.gravity_support, {"np": math_ns},
                                           f"gravity_support_{tag}"))
    stack = numba.njit(inline="always")(rebind(
        ts_mod.servo_stack, {**_LANE_LAWS, "gravity_support": g}, f"servo_stack_{tag}"))
    free = numba.njit(inline="always")(rebind(hp.free_step, {"math": math_ns},
                                              f"free_step_{tag}"))
    return stack, free


#: the sensors, compiled from their one source to inline into the lane loop
_quantise = numba.njit(inline="always")(sensing_mod.quantise)
sense = numba.njit(inline="always")(rebind(sensing_mod.sense, {"quantise": _quantise},
                                           "sense_lanes"))
sample = numba.njit(inline="always")(rebind(sensing_mod.sample, {"sense": sense},
                                            "sample_lanes"))

#: the cores with any angle, and with |angle| < SMALL_X
servo_stack, free_step = _cores(vecmath, "v")
servo_stack_small, free_step_small = _cores(smallmath, "s")


#: the stack's weights in the controller vector (``run_lanes``' w)
_WEIGHTS = [C_WFF, C_WPV, C_WG, C_WOD1, C_WOD2]
#: lanes per block, a compile-time constant so that LLVM sees the rows of a block's flat
#: arrays as disjoint and vectorises without run-time alias checks
B = 128
#: periods ahead that a block's output row is prefetched for writing (theta goes out each
#: period to a row V lanes wide: a new cache line per 8 lanes, ~20 % of the time unhinted)
_AHEAD = 4
#: blocks a thread takes at a time
_CHUNK = 4
#: rows of a block's state: theta, theta_dot, tau now; the same before the step; u; hit;
#: the sensors' held sample (theta, theta_dot, tau) and the measured theta of the period
_TH, _OM, _TAU, _TH0, _OM0, _TAU0, _U, _HIT, _HTH, _HOM, _HTAU, _MTH = range(12)
_ROWS = 12


@numba.njit(cache=True)
def _lanes_step(S, Pb, Cb, r_th, r_om, r_ff, e, w, small_x, sv, n0, n1, n2):
    """One control period of a block of B lanes (the vectorised loop); S, Pb, Cb flat
    (rows of B); returns the numbers of lanes that left the free range (hard-stop contact),
    of lanes whose state or command is out of bounds (maybe diverged) and of lanes that end
    at |theta| >= small_x [rad]. w = the stack's weights (feed-forward, position/velocity,
    gravity, K_od 1, K_od 2), the same for every lane; sv the sensing vector and n0..n2 this
    period's noise draws, the same for every lane. The period is the sensors, the stack and
    the plant's free-motion step (``sample``, ``servo_stack``, ``free_step``: their one
    source, inlined)."""
    n_hit = 0
    n_bad = 0
    n_big = 0
    for v in range(B):
        x, om, q = S[_TH * B + v], S[_OM * B + v], S[_TAU * B + v]
        mx, mom, mq, hx, hom, hq = sample(sv, S[_HTH * B + v], S[_HOM * B + v],
                                          S[_HTAU * B + v], x, om, q, n0, n1, n2)
        S[_HTH * B + v] = hx
        S[_HOM * B + v] = hom
        S[_HTAU * B + v] = hq
        S[_MTH * B + v] = mx
        u, _td = servo_stack(Cb[C_KT * B + v], w[0], w[1], w[2], Cb[C_KPOS * B + v],
                             Cb[C_KVEL * B + v], Cb[C_GS * B + v], Cb[C_GC * B + v],
                             Cb[C_G0 * B + v], Cb[C_GL * B + v], w[3], w[4], Cb[C_OD1 * B + v],
                             Cb[C_OD2 * B + v], mx, mom, mq, r_th, r_om, r_ff)
        xp, wn, tn = free_step(Pb[P_T * B + v], Pb[P_INV_I * B + v], Pb[P_B * B + v],
                               Pb[P_A2D3 * B + v], Pb[P_D2 * B + v], Pb[P_AK * B + v],
                               Pb[P_MGL * B + v], x, om, q, u, e)
        lo_s, hi_s = Pb[P_LO * B + v], Pb[P_HI * B + v]
        out_of = (x < lo_s) | (x > hi_s) | (xp < lo_s) | (xp > hi_s)
        n_hit += out_of
        S[_HIT * B + v] = out_of
        S[_TH0 * B + v] = x
        S[_OM0 * B + v] = om
        S[_TAU0 * B + v] = q
        S[_U * B + v] = u
        S[_TH * B + v] = xp
        S[_OM * B + v] = wn
        S[_TAU * B + v] = tn
        # (a command that is not finite makes tn so: T > 0; the full test runs on any count)
        n_bad += 1 - ((abs(xp) < THETA_LIMIT) & (abs(tn) < TAU_LIMIT))
        n_big += abs(xp) >= small_x
    return n_hit, n_bad, n_big


#: the same period for a block whose lanes all start at |theta| < SMALL_X: sin / cos without
#: range reduction, bit for bit the results of ``_lanes_step`` there, ~1.4x faster
_lanes_step_small = numba.njit(cache=True)(rebind(
    _lanes_step.py_func, {"servo_stack": servo_stack_small, "free_step": free_step_small},
    "_lanes_step_small"))


@numba.njit(cache=True)
def _block(A, lo, m):
    """Rows of A's columns lo..lo+m, flat with B lanes a row (missing lanes copy the last)."""
    R = A.shape[0]
    out = np.empty(R * B)
    for r in range(R):
        for v in range(B):
            out[r * B + v] = A[r, lo + min(v, m - 1)]
    return out


@numba.njit(cache=True, parallel=True)
def run_lanes(P, C, X0, ref, te, w, sv, noise, out, status):
    """V lanes of the full paper plant under the hydraulic stack.

    P (N_PLANT, V) and C (N_CTRL, V): per-lane vectors, one row a parameter (layouts of
    ``jointlab.fast.hydraulic``); X0 (3, V); ref (4, n); te (n,) [N m]; w (5,): weights of
    the laws (feed-forward, position/velocity, gravity, K_od 1, K_od 2), the same for every
    lane; sv (N_SENSE,) and noise (n, 3): the sensors, the same for every lane; out (n, V):
    measured theta; status (V,): first diverged period or -1.
    """
    V = P.shape[1]
    n = ref.shape[1]
    ideal = True
    for i in range(sv.shape[0]):
        ideal = ideal & (sv[i] == 0.0)
    for b in numba.prange((V + B - 1) // B):
        lo = b * B
        m = min(V, lo + B) - lo
        Pb = _block(P, lo, m)
        Cb = _block(C, lo, m)
        S = np.zeros(_ROWS * B)
        S[:3 * B] = _block(X0, lo, m)
        for v in range(B):
            S[_HTH * B + v], S[_HOM * B + v], S[_HTAU * B + v] = sense(
                sv, S[_TH * B + v], S[_OM * B + v], S[_TAU * B + v], noise[0, 0], noise[0, 1],
                noise[0, 2])
        st = np.full(m, -1)
        pcol = np.empty(P.shape[0])
        n_big = 0 if ideal else B  # sensors that are not ideal: the general kernel always
        for v in range(B):
            n_big += abs(S[v]) >= SMALL_X
        flat = out.reshape(-1)
        for k in range(n):
            if k + _AHEAD < n:  # the output row a few periods on: it is written then
                for j in range(lo, lo + m, 8):
                    prefetch_write(flat, (k + _AHEAD) * V + j)
            e = te[k]
            if n_big == 0:
                n_hit, n_bad, n_big = _lanes_step_small(S, Pb, Cb, ref[0, k], ref[1, k],
                                                        ref[3, k], e, w, SMALL_X, sv,
                                                        noise[k, 0], noise[k, 1], noise[k, 2])
            else:
                n_hit, n_bad, n_big = _lanes_step(S, Pb, Cb, ref[0, k], ref[1, k], ref[3, k],
                                                  e, w, SMALL_X, sv, noise[k, 0], noise[k, 1],
                                                  noise[k, 2])
                n_big += B * (1 - ideal)
            out[k, lo:lo + m] = S[_MTH * B:_MTH * B + m]
            if n_hit > 0:
                for v in range(m):  # hard-stop contact: the exact, sub-stepped map
                    if S[_HIT * B + v] != 0.0:
                        pcol[:] = P[:, lo + v]
                        a, bb, c3, _ = fh.paper_step(pcol, S[_TH0 * B + v], S[_OM0 * B + v],
                                                    S[_TAU0 * B + v], S[_U * B + v], e)
                        S[_TH * B + v], S[_OM * B + v], S[_TAU * B + v] = a, bb, c3
                        n_big += abs(a) >= SMALL_X
            if n_hit == 0 and n_bad == 0:
                continue
            for v in range(m):
                ok = (abs(S[_TH * B + v]) < THETA_LIMIT) & (abs(S[_TAU * B + v]) < TAU_LIMIT) \
                    & (abs(S[_U * B + v]) < math.inf)
                st[v] = st[v] if (st[v] >= 0) | ok else k
        status[lo:lo + m] = st


#: the same loop with multiply-adds fused (``fastmath={"contract"}``): one rounding per
#: a * b + c instead of two, so ~17 % faster with AVX2 FMA units. The results are no longer
#: those of the exact loop to the last bit; a limb chattering on a hard stop (chaotic)
#: amplifies that to ~1e-8 rad, free motion stays ~1e-15 rad (tests).
_lanes_step_fma = numba.njit(cache=True, fastmath={"contract"})(
    rebind(_lanes_step.py_func, {}, "_lanes_step_fma"))
_lanes_step_small_fma = numba.njit(cache=True, fastmath={"contract"})(
    rebind(_lanes_step_small.py_func, {}, "_lanes_step_small_fma"))
run_lanes_fma = numba.njit(cache=True, parallel=True)(
    rebind(run_lanes.py_func, {"_lanes_step": _lanes_step_fma,
                               "_lanes_step_small": _lanes_step_small_fma}, "run_lanes_fma"))


def pack(jobs: list) -> tuple:
    """Stack prepared ``Job``s of the full plant that share reference, disturbance and law
    structure into the arrays of ``run_lanes``."""
    j0 = jobs[0]
    for j in jobs:
        if j.kind != fh.FULL or j.n_sub != 1 or j.hand is not None:
            raise Unsupported("lanes: full paper plant, control period = plant period, "
                              "time-only disturbance")
        if not (np.array_equal(j.sense_vec, j0.sense_vec)
                and np.array_equal(j.noise, j0.noise)):
            raise Unsupported("lanes: every lane needs the same sensors and sensor noise")
        if not (np.array_equal(j.ref, j0.ref) and np.array_equal(j.te, j0.te)
                and np.array_equal(j.ctrl_vec[_WEIGHTS], j0.ctrl_vec[_WEIGHTS])):
            raise Unsupported("lanes: every lane needs the same reference, disturbance and "
                              "law structure")
    P = np.ascontiguousarray(np.stack([j.plant_vec for j in jobs]).T)
    C = np.ascontiguousarray(np.stack([j.ctrl_vec for j in jobs]).T)
    X0 = np.ascontiguousarray(np.stack([j.x0[:3] for j in jobs]).T)
    w = np.ascontiguousarray(j0.ctrl_vec[_WEIGHTS])
    return (P, C, X0, np.ascontiguousarray(j0.ref), np.ascontiguousarray(j0.te), w,
            np.ascontiguousarray(j0.sense_vec, dtype=float), np.ascontiguousarray(j0.noise))


def simulate_lanes(jobs: list, contract: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """theta [rad] (n, V) of each prepared job (``jointlab.fast.prepare``), and each lane's
    first diverged control period (-1: none). contract: fuse multiply-adds (faster, not the
    exact loop's rounding; see ``run_lanes_fma``). Jobs of the physical plant
    (``hydraulic-physical``) run ``jointlab.fast.physical.simulate_lanes``: the exact loop
    per lane, theta bit for bit that of ``simulate`` (``contract`` does not apply)."""
    if jobs and type(jobs[0]).__name__ == "PhysicalJob":
        from jointlab.fast import physical

        return physical.simulate_lanes(jobs)
    P, C, X0, ref, te, w, sv, noise = pack(jobs)
    out = np.empty((ref.shape[1], P.shape[1]))
    status = np.empty(P.shape[1], dtype=np.int64)
    run(P, C, X0, ref, te, w, sv, noise, out, status, contract)
    return out, status


def run(P: np.ndarray, C: np.ndarray, X0: np.ndarray, ref: np.ndarray, te: np.ndarray,
        w: np.ndarray, sv: np.ndarray, noise: np.ndarray, out: np.ndarray, status: np.ndarray,
        contract: bool = False) -> None:
    """``run_lanes`` (or ``run_lanes_fma``) on ``pack``'s arrays, into out (n, V) [rad] and
    status (V,), with blocks handed to the threads _CHUNK at a time: blocks in the general
    kernel or in stop contact cost more, and numba's even split then waits for the slower
    half (~7 % here)."""
    n, V = ref.shape[1], P.shape[1]
    if out.shape != (n, V) or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError(f"out: a C-contiguous float64 array of shape {(n, V)} (periods, "
                         f"lanes) is needed, got {out.dtype} {out.shape}")
    if sv.shape != (N_SENSE,) or noise.shape != (n, 3):
        raise ValueError(f"sv: shape {(N_SENSE,)}, noise: shape {(n, 3)} are needed, got "
                         f"{sv.shape}, {noise.shape}")
    if status.shape != (V,) or status.dtype != np.int64:
        raise ValueError(f"status: an int64 array of shape {(V,)} is needed, got "
                         f"{status.dtype} {status.shape}")
    with numba.parallel_chunksize(_CHUNK):
        (run_lanes_fma if contract else run_lanes)(P, C, X0, ref, te, w, sv, noise, out,
                                                   status)


def _guard_cache() -> None:
    from jointlab import simulate as sim_mod
    from jointlab.jit.cache import guard

    guard("lanes", [run_lanes, run_lanes_fma, _lanes_step, _lanes_step_fma, _lanes_step_small,
                    _lanes_step_small_fma, _block, _poly, _reduce, ssin, scos,
                    vsin, vcos], [laws, ts_mod, hp, fh, sim_mod, sensing_mod, vmath])


_guard_cache()

__all__ = ["simulate_lanes", "vcos", "vsin"]
