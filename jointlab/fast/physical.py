"""Compiled closed loop of the physical hydraulic joint (``hydraulic-physical``).

A loop driver only: the plant's period is
``jointlab.plants.hydraulic_physical_kernel.physical_step``
(valve current, then ``advance``: the classical RK4 over ``_rhs``, the valve, the chambers,
the linkage, the load cell and the hard stops), the very functions ``HydraulicPhysical.step``
runs, compiled here from their one source with ``numba.njit``; the controller is the
hydraulic stack's ``servo_command`` and the hand ``spring_damper`` (``jointlab.fast.hydraulic``
compiles both), the sensors ``jointlab.sensing.sample``. The loop keeps ``simulate``'s order
of events and logs the plant's ``signals()`` (pressures, spool, current, flows, force, arm,
stop torque) as ``simulate`` does, so a compiled run gives the Log of
``jointlab.simulate.simulate`` bit for bit (tests).

One thing is left out: the two delivered-volume states v_a, v_b (x[6], x[7], the oil
delivered into each side counted at the reference density, for the plant's mass-balance
checks) feed nothing back and no Log column reads them, and their density ratio (two
``exp`` per right-hand side, 82 a period) was ~45 % of the loop's time. ``_rhs`` is
compiled here with ``_density_ratio`` bound to 0, so they stay at their reset values; every
other state and every logged number is the plant's own, bit for bit.

Supported: ``HydraulicPhysical`` without ``set_sensor_noise`` (its ``sensing`` record, ideal
or realistic, is compiled); the controllers and disturbances of ``jointlab.fast.hydraulic``.
Otherwise ``prepare`` raises ``Unsupported``.

Units: rad, rad/s, N m, s, Pa, m^3/s, A; valve commands in controller valve units.
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Final

import numba
import numpy as np

from jointlab import sensing as sensing_mod
from jointlab.fast import hydraulic as fh
from jointlab.fast.jobs import (
    Unsupported,
    group_jobs,
    job_log,
    job_meta,
    sensing_arrays,
    shared_rows,
    stacked_hands,
    start_job,
)
from jointlab.jit.cache import rebind
from jointlab.log import Log
from jointlab.plants import hydraulic_physical_kernel as hpp
from jointlab.plants import hydraulic_physical_params as hpar
from jointlab.plants.hydraulic_physical import HydraulicPhysical
from jointlab.plants.hydraulic_physical_kernel import N_STATE
from jointlab.signals import Start
from jointlab.simulate import TAU_LIMIT, THETA_LIMIT, Diverged

#: numba's numpy error model for the plant's functions here: a float division by zero
#: gives inf / nan instead of raising ZeroDivisionError, so the loop carries no test and
#: branch per division (27 % of its time). No divisor of the plant can be zero with
#: parameters its record accepts (linkage length, chamber volumes floored at 10 % of the
#: dead volume, pressures floored at 1 Pa, rated current, inertia, RK4 steps are all > 0), so
#: the numbers are those of the plant's own compile; a bad vector would give inf, which the
#: loop reports as Diverged.
_EM: Final = "numpy"


@numba.njit(inline="always", error_model=_EM)
def _volumes_not_integrated(p, P):
    """Stands in for ``_density_ratio`` here: 0, so the delivered-volume states v_a, v_b
    (x[6], x[7]) stay at their reset values (see the module doc)."""
    return 0.0


# the plant's period, compiled from its one source (``physical_step`` -> ``advance`` ->
# ``_rhs`` -> ``_sqrt_lam``, ``_beta``)
_rhs = numba.njit(inline="always", error_model=_EM)(rebind(hpp._rhs.py_func, {
    "_density_ratio": _volumes_not_integrated,
    "_sqrt_lam": numba.njit(inline="always", error_model=_EM)(hpp._sqrt_lam.py_func),
    "_beta": numba.njit(inline="always", error_model=_EM)(hpp._beta.py_func)}, "_rhs_fast"))
advance = numba.njit(error_model=_EM)(rebind(hpp.advance, {"_rhs": _rhs}, "advance_fast"))
physical_step = numba.njit(inline="always", error_model=_EM)(
    rebind(hpp.physical_step, {"_advance": advance}, "physical_step_fast"))
servo_command = fh.servo_command
spring_damper = fh.spring_damper
sample = fh.sample
sense = fh.sense

#: output columns per control period: ``simulate``'s six, then the plant's ``signals()``
HEAD_COLS = ("theta", "theta_dot", "tau", "tau_des", "u", "tau_ext")
SIGNAL_COLS = ("p_a_pa", "p_b_pa", "spool_frac", "valve_current_a", "q_a_m3_per_s",
               "q_b_m3_per_s", "leak_m3_per_s", "cylinder_force_n", "moment_arm_m",
               "tau_stop_nm")
N_OUT = len(HEAD_COLS) + len(SIGNAL_COLS)
#: plant scalars (``run_loop``'s ps): current per controller unit [A], RK4 steps a period,
#: the RK4 step [s]
S_CPU, S_NRK, S_H = range(3)


@numba.njit(cache=True, nogil=True, error_model=_EM)
def run_loop(pp, ps, cp, sv, x0, aux0, cur0, ref, n_sub, te, hand, noise, out, xdiv):
    """One closed loop of the physical plant in ``simulate``'s order of events; fills ``out``
    (N_OUT, n) (``HEAD_COLS`` + ``SIGNAL_COLS``) and returns the control period at which it
    diverged (theta [rad], tau [N m] in xdiv) or -1.

    pp: the plant's packed parameters (``HydraulicPhysicalParams.packed``); ps: S_*; x0 (8,)
    the plant's state after reset, aux0 (7,) its aux (``_rhs``), cur0 its valve current [A];
    the rest as ``jointlab.fast.hydraulic.run_loop``: cp the stack's vector, sv the sensing
    vector and noise (n, 3) its draws, ref (4, n), te (n * n_sub) [N m], hand
    (n * n_sub, 4) or (0, 4).
    """
    x = x0.copy()
    aux = aux0.copy()
    k = np.empty((5, N_STATE))
    cur = cur0
    cpu = ps[S_CPU]
    n_rk = int(ps[S_NRK])
    h = ps[S_H]
    n = ref.shape[1]
    has_hand = hand.shape[0] > 0
    h_th, h_om, h_tau = sense(sv, x[0], x[1], aux[4], noise[0, 0], noise[0, 1], noise[0, 2])
    for kk in range(n):
        m_th, m_om, m_tau, h_th, h_om, h_tau = sample(sv, h_th, h_om, h_tau, x[0], x[1],
                                                      aux[4], noise[kk, 0], noise[kk, 1],
                                                      noise[kk, 2])
        u, tau_des = servo_command(cp, m_th, m_om, m_tau, ref[0, kk], ref[1, kk], ref[3, kk])
        out[0, kk] = m_th
        out[1, kk] = m_om
        out[2, kk] = m_tau
        out[3, kk] = tau_des
        out[4, kk] = u
        # the plant's signals() before the period, as simulate logs them
        out[6, kk] = max(x[2], 0.0)
        out[7, kk] = max(x[3], 0.0)
        out[8, kk] = x[4]
        out[9, kk] = cur
        out[10, kk] = aux[1]
        out[11, kk] = aux[2]
        out[12, kk] = aux[3]
        out[13, kk] = aux[6]
        out[14, kk] = aux[5]
        out[15, kk] = aux[0]
        if not math.isfinite(u):  # (simulate: the plant's step refuses it, see _result)
            xdiv[0] = x[0]
            xdiv[1] = aux[4]
            return kk
        te_sum = 0.0
        for j in range(n_sub):
            i = kk * n_sub + j
            e = te[i]
            if has_hand and (hand[i, fh.H_K] != 0.0 or hand[i, fh.H_D] != 0.0):
                e = e + spring_damper(hand[i, fh.H_K], hand[i, fh.H_D], hand[i, fh.H_TH],
                                      hand[i, fh.H_OM], x[0], x[1])
            te_sum += e
            cur = physical_step(x, u, e, pp, cpu, n_rk, h, aux, k)
        out[5, kk] = te_sum / n_sub
        if not (abs(x[0]) < THETA_LIMIT and abs(aux[4]) < TAU_LIMIT):
            xdiv[0] = x[0]
            xdiv[1] = aux[4]
            return kk
    return -1


@numba.njit(cache=True, parallel=True, error_model=_EM)
def run_lanes(pps, pss, cps, sv, x0s, aux0s, cur0s, ref, n_sub, te, noise, out, status):
    """V lanes of the physical plant under the stack, one reference, disturbance and sensor
    noise for all: out (n, V) the measured theta [rad], status (V,) the first diverged
    period or -1. Each lane is ``run_loop`` (prange over lanes)."""
    n = ref.shape[1]
    empty = np.zeros((0, 4))
    for v in numba.prange(pps.shape[0]):
        buf = np.empty((N_OUT, n))
        xd = np.zeros(2)
        status[v] = run_loop(pps[v], pss[v], cps[v], sv, x0s[v], aux0s[v], cur0s[v], ref,
                             n_sub, te, empty, noise, buf, xd)
        for kk in range(n):
            out[kk, v] = buf[0, kk]


def _guard_cache() -> None:
    import jointlab.simulate as sim_mod
    from jointlab import disturbances as dist_mod
    from jointlab.control import laws
    from jointlab.control import torque_servo as ts_mod
    from jointlab.fast import jobs as jobs_mod
    from jointlab.jit.cache import guard

    guard("physical", [run_loop, run_lanes], [hpp, hpar, laws, ts_mod, dist_mod, sim_mod,
                                              sensing_mod, fh, jobs_mod])


_guard_cache()


# -- Python side ------------------------------------------------------------------------------
@dataclass
class PhysicalJob:
    """One physical-plant case turned into arrays, ready for ``run_loop``."""

    plant_vec: np.ndarray  # packed parameters (``HydraulicPhysicalParams.packed``)
    plant_scalars: np.ndarray  # S_*: current per unit [A], RK4 steps, RK4 step [s]
    ctrl_vec: np.ndarray
    sense_vec: np.ndarray
    noise: np.ndarray  # (n, 3) the sensors' standard normal draws
    x0: np.ndarray  # (8,) the plant's state after reset
    aux0: np.ndarray  # (7,) its aux
    cur0: float  # its valve current [A]
    t: np.ndarray
    ref: np.ndarray
    n_sub: int
    te: np.ndarray
    hand: np.ndarray | None
    meta: dict


def prepare(plant, controller, reference, duration: float, disturbance=None,
            x0: Start | None = None, control_period: float | None = None,
            seed: int | None = None, meta: dict | None = None) -> PhysicalJob:
    """Check and convert one physical-plant loop as ``simulate`` would run it; raises
    Unsupported or JointlabError (bad input, as ``simulate`` does)."""
    if type(plant) is not HydraulicPhysical:
        raise Unsupported(f"plant {getattr(plant, 'name', plant)!r}")
    if plant._theta_noise or plant._theta_dot_noise or plant._tau_noise:
        raise Unsupported("sensor noise")
    cv = fh.controller_vector(controller)
    period, n_sub, t, ref = start_job(plant, reference, duration, control_period, x0, seed)
    if tuple(plant.signals()) != SIGNAL_COLS:
        raise Unsupported("physical plant signals")
    te, hand = fh.job_disturbance(disturbance, t, n_sub, plant.dt, period)
    sv, noise = sensing_arrays(plant, t.size, seed)
    ps = np.array([plant.params.current_per_unit_a, float(plant.n_sub),
                   plant.dt / plant.n_sub])
    return PhysicalJob(plant._packed, ps, cv, sv, noise, plant._x.copy(), plant._aux.copy(),
                       float(plant._current), t, ref, n_sub, te, hand,
                       job_meta(plant, period, meta))


def _log(job: PhysicalJob, out: np.ndarray) -> Log:
    return job_log(job.t, job.ref, dict(zip(HEAD_COLS, out[:6], strict=True)),
                   dict(zip(SIGNAL_COLS, out[6:], strict=True)), job.meta)


def _result(job: PhysicalJob, k: int, out: np.ndarray, xd: np.ndarray) -> Log | Diverged:
    """The Log of a finished job, or its Diverged. (A command that is not finite, which
    finite measurements and gains cannot give, is a Diverged here as on the paper plants;
    ``simulate`` gets the plant's JointlabError refusing it.)"""
    if k < 0:
        return _log(job, out)
    return Diverged.at(job.t[k], xd[0], xd[1])


def _workers() -> int:
    """Threads that run a batch's loops: numba's thread count (1 in a sweep's workers, which
    set it so), read in the calling thread."""
    return max(1, int(numba.get_num_threads()))


_POOL: list = []  # [ThreadPoolExecutor, its size], made on first use
_POOL_LOCK = threading.Lock()


def _pool(n: int) -> ThreadPoolExecutor:
    """The process's pool of ``n`` threads for ``run_loop`` (which runs without the GIL)."""
    with _POOL_LOCK:
        if not _POOL or _POOL[1] != n:
            if _POOL:
                _POOL[0].shutdown(wait=False)
            _POOL[:] = [ThreadPoolExecutor(n, thread_name_prefix="jointlab-physical"), n]
        return _POOL[0]


def _run_call(args: tuple) -> int:
    """``run_loop(*args)`` (in a pool thread; the loop runs without the GIL)."""
    return run_loop(*args)


def run_jobs(jobs: list[PhysicalJob]) -> list[Log | Diverged]:
    """Run prepared physical jobs (grouped by length); a Log each, or the Diverged
    ``simulate`` would raise.

    Each loop is one call of ``run_loop`` (compiled ``nogil``) on a pool of ``_workers()``
    threads that take the loops one at a time, so a core that another process slows takes
    fewer of them (a ``prange`` splits them in equal halves and waits for the slower), and
    the caller's other Python threads (``tune``'s margins) run meanwhile. Every loop is the
    same function on the same arrays as one alone: the same numbers."""
    results: list[Log | Diverged | None] = [None] * len(jobs)
    n_workers = _workers()
    for (n, n_sub), idx in group_jobs(jobs).items():
        sel = [jobs[i] for i in idx]
        refs, ref_idx = shared_rows([j.ref for j in sel])
        tes, te_idx = shared_rows([j.te for j in sel])
        hands, hand_idx = stacked_hands(sel, n * n_sub)
        noises, noise_idx = shared_rows([j.noise for j in sel])
        out = np.empty((len(sel), N_OUT, n))
        status = np.empty(len(sel), dtype=np.int64)
        xdiv = np.zeros((len(sel), 2))
        # (every array fresh and writeable, so that run_loop has one signature here and in
        # run_lanes: one compile of the RK4 loop, not two)
        pps, pss = np.stack([j.plant_vec for j in sel]), np.stack([j.plant_scalars for j in sel])
        cps, svs = np.stack([j.ctrl_vec for j in sel]), np.stack([j.sense_vec for j in sel])
        x0s, aux0s = np.stack([j.x0 for j in sel]), np.stack([j.aux0 for j in sel])
        no_hand = np.zeros((0, 4))
        calls = [(pps[q], pss[q], cps[q], svs[q], x0s[q], aux0s[q], j.cur0, refs[ref_idx[q]],
                  n_sub, tes[te_idx[q]], hands[hand_idx[q]] if hand_idx[q] >= 0 else no_hand,
                  noises[noise_idx[q]], out[q], xdiv[q]) for q, j in enumerate(sel)]
        if len(sel) == 1 or n_workers == 1:  # no thread pool
            status[:] = [run_loop(*a) for a in calls]
        else:
            status[:] = list(_pool(n_workers).map(_run_call, calls))
        for q, i in enumerate(idx):
            results[i] = _result(sel[q], int(status[q]), out[q], xdiv[q])
    return results  # type: ignore[return-value]


def simulate_lanes(jobs: list[PhysicalJob]) -> tuple[np.ndarray, np.ndarray]:
    """theta [rad] (n, V) of each prepared physical job and each lane's first diverged
    control period (-1: none): the lanes path (``jointlab.fast.lanes.simulate_lanes``) on
    this plant. The jobs must share reference, time-only disturbance, control period and
    sensors (the plant's and the controller's parameters are each lane's own). Each lane
    runs the exact loop (no SIMD over lanes: the plant's RK4 calls libm's exp, sqrt, sin,
    cos, whose vector forms would not give its bits), so theta is that of ``simulate``."""
    j0 = jobs[0]
    for j in jobs:
        if type(j) is not PhysicalJob or j.hand is not None:
            raise Unsupported("lanes: physical plant jobs with a time-only disturbance")
        if not (np.array_equal(j.sense_vec, j0.sense_vec) and np.array_equal(j.noise, j0.noise)
                and np.array_equal(j.ref, j0.ref) and np.array_equal(j.te, j0.te)
                and j.n_sub == j0.n_sub):
            raise Unsupported("lanes: every lane needs the same reference, disturbance, "
                              "control period, sensors and sensor noise")
    n, V = j0.ref.shape[1], len(jobs)
    out = np.empty((n, V))
    status = np.empty(V, dtype=np.int64)
    run_lanes(np.stack([j.plant_vec for j in jobs]), np.stack([j.plant_scalars for j in jobs]),
              np.stack([j.ctrl_vec for j in jobs]), np.array(j0.sense_vec, dtype=float),
              np.stack([j.x0 for j in jobs]), np.stack([j.aux0 for j in jobs]),
              np.array([j.cur0 for j in jobs]), np.array(j0.ref, dtype=float), j0.n_sub,
              np.array(j0.te, dtype=float), np.array(j0.noise, dtype=float), out, status)
    return out, status


__all__ = ["simulate_lanes", "HEAD_COLS", "SIGNAL_COLS", "PhysicalJob", "prepare", "run_jobs"]
