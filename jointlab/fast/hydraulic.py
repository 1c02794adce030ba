"""Compiled closed loop of the paper's hydraulic joint under the hydraulic controller stack.

A loop driver only: the plant's period is ``jointlab.plants.hydraulic_paper.paper_step`` /
``linear_step`` (what ``HydraulicPaper.step`` / ``HydraulicPaperLinear.step`` call), the
controller is ``jointlab.control.torque_servo.servo_command`` over the stack's vector (the
laws of ``jointlab.control.laws`` summed in the stack's order), the hand is
``jointlab.disturbances.spring_damper``: each compiled with ``numba.njit`` as it is written,
not copied. The loop keeps ``simulate``'s order of events, so a compiled run gives the same
log as ``jointlab.simulate.simulate`` (tests check it bit for bit).

The sensors (``jointlab.sensing.sample``, the plant's ``sensing`` record, noise drawn
beforehand as ``simulate`` draws it) sit between the plant state and the stack, compiled too.

Supported: plants ``HydraulicPaper`` / ``HydraulicPaperLinear`` (and the plants of model
files, ``jointlab.plants.identified``: a ``HydraulicPaper``) without ``set_sensor_noise``;
the controller ``HydraulicTorqueServo`` whose torque law is ``FeedForwardTorque``,
``PositionVelocity``, ``GravityCompensation`` or a ``TorqueSum`` of them (in the order
feed-forward, position/velocity, gravity, or any two), with up to two ``OilDampingFF``;
disturbances ``NoDisturbance``, ``TorqueSteps``, ``Hand`` and a ``Sum`` of time-only parts
with at most one ``Hand`` last. ``prepare`` raises ``Unsupported`` (saying which block)
otherwise, and callers fall back to ``simulate``.

Units: rad, rad/s, N m, s; valve commands in controller valve units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from jointlab import disturbances as dist_mod
from jointlab import sensing as sensing_mod
from jointlab.control import laws
from jointlab.control import torque_servo as ts_mod
from jointlab.control.base import FeedForwardTorque, TorqueSum
from jointlab.control.gravity import GravityCompensation
from jointlab.control.impedance import PositionVelocity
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
    N_CTRL,
    HydraulicTorqueServo,
    OilDampingFF,
)
from jointlab.disturbances import Hand, NoDisturbance, Sum, TorqueSteps
from jointlab.fast.jobs import (
    Unsupported,
    cached,
    group_jobs,
    job_log,
    job_meta,
    kernel_input,
    plant_times,
    sensing_arrays,
    shared_rows,
    stacked_hands,
    start_job,
    time_only,
)
from jointlab.jit.cache import rebind
from jointlab.log import Log
from jointlab.plants import hydraulic_paper as hp
from jointlab.plants.hydraulic_paper import HydraulicPaper, HydraulicPaperLinear
from jointlab.signals import Start
from jointlab.simulate import TAU_LIMIT, THETA_LIMIT, Diverged

# the laws and cores, compiled from their one source
torque_servo = numba.njit(laws.torque_servo)
oil_damping_ff = numba.njit(laws.oil_damping_ff)
gravity_support = numba.njit(laws.gravity_support)
position_velocity = numba.njit(laws.position_velocity)
LAWS = {"torque_servo": torque_servo, "oil_damping_ff": oil_damping_ff,
        "gravity_support": gravity_support, "position_velocity": position_velocity}
servo_stack = numba.njit(rebind(ts_mod.servo_stack, LAWS))
servo_command = numba.njit(rebind(ts_mod.servo_command, {"servo_stack": servo_stack}))
free_step = numba.njit(hp.free_step)
# (the contact sub-steps inlined into paper_step: called, they keep LLVM from holding the
# free branch's state in registers, and the 10 s hyd-step loop is ~35 % slower)
stop_torque = numba.njit(inline="always")(hp.stop_torque)
contact_step = numba.njit(inline="always")(rebind(hp.contact_step, {"stop_torque": stop_torque}))
paper_step = numba.njit(rebind(hp.paper_step, {"free_step": free_step,
                                               "contact_step": contact_step}))
linear_step = numba.njit(hp.linear_step)
spring_damper = numba.njit(dist_mod.spring_damper)
quantise = numba.njit(sensing_mod.quantise)
sense = numba.njit(rebind(sensing_mod.sense, {"quantise": quantise}))
sample = numba.njit(rebind(sensing_mod.sample, {"sense": sense}))

#: plant kinds
FULL, LINEAR = 0, 1
#: columns of the hand array: stiffness [N m/rad], damping [N m s/rad], path angle [rad]
#: and velocity [rad/s] per plant period
H_K, H_D, H_TH, H_OM = range(4)
#: the start state x0: theta, theta_dot, tau, stop torque
X_TH, X_OM, X_TAU, X_TS = range(4)
#: output columns of the kernel, per control period
OUT_COLS = ("theta", "theta_dot", "tau", "tau_des", "u", "tau_ext", "tau_stop")
#: the order in which ``servo_stack`` sums the torque laws
_LAW_ORDER = {FeedForwardTorque: 0, PositionVelocity: 1, GravityCompensation: 2}
_LAW_WEIGHT = (C_WFF, C_WPV, C_WG)


# -- compiled kernels -------------------------------------------------------------------------
@numba.njit(cache=True)
def run_loop(kind, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out):
    """One closed loop, ``simulate``'s order of events; fills ``out`` (7, n) (``OUT_COLS``) and
    returns the control period at which it diverged, or -1.

    sv: the sensing vector (``jointlab.sensing.S_*``), noise (n, 3) its standard normal draws.

    ref (4, n): theta, theta_dot, theta_ddot, tau_ff per control period; te (n * n_sub): open-loop
    external torque per plant period; hand (n * n_sub, 4) or (0, 4): stiffness, damping,
    theta_h, theta_dot_h per plant period (stiffness and damping 0 once released).
    """
    th = x0[X_TH]
    om = x0[X_OM]
    tau = x0[X_TAU]
    ts = x0[X_TS]
    n = ref.shape[1]
    has_hand = hand.shape[0] > 0
    h_th, h_om, h_tau = sense(sv, th, om, tau, noise[0, 0], noise[0, 1], noise[0, 2])
    for k in range(n):
        m_th, m_om, m_tau, h_th, h_om, h_tau = sample(sv, h_th, h_om, h_tau, th, om, tau,
                                                      noise[k, 0], noise[k, 1], noise[k, 2])
        u, tau_des = servo_command(cp, m_th, m_om, m_tau, ref[0, k], ref[1, k], ref[3, k])
        out[0, k] = m_th
        out[1, k] = m_om
        out[2, k] = m_tau
        out[3, k] = tau_des
        out[4, k] = u
        out[6, k] = ts
        te_sum = 0.0
        for j in range(n_sub):
            i = k * n_sub + j
            e = te[i]
            if has_hand and (hand[i, H_K] != 0.0 or hand[i, H_D] != 0.0):
                e = e + spring_damper(hand[i, H_K], hand[i, H_D], hand[i, H_TH], hand[i, H_OM],
                                      th, om)
            te_sum += e
            if kind == FULL:
                th, om, tau, ts = paper_step(pp, th, om, tau, u, e)
            else:
                th, om, tau, ts = linear_step(pp, th, om, tau, u, e)
        out[5, k] = te_sum / n_sub
        if not (abs(th) < THETA_LIMIT and abs(tau) < TAU_LIMIT and math.isfinite(u)):
            x0[X_TH] = th
            x0[X_OM] = om
            x0[X_TAU] = tau
            return k
    return -1


@numba.njit(cache=True, parallel=True)
def run_loops(kinds, pps, cps, svs, x0s, refs, ref_idx, n_sub, tes, te_idx, hands, hand_idx,
              noises, noise_idx, out, status):
    """Many closed loops of equal length in parallel (prange over loops); rows of refs /
    tes / hands / noises are shared through the index arrays (hand_idx -1: no hand)."""
    empty = np.zeros((0, 4))
    for j in numba.prange(kinds.shape[0]):
        h = hands[hand_idx[j]] if hand_idx[j] >= 0 else empty
        status[j] = run_loop(kinds[j], pps[j], cps[j], svs[j], x0s[j], refs[ref_idx[j]], n_sub,
                             tes[te_idx[j]], h, noises[noise_idx[j]], out[j])


# -- Python side: turning blocks into vectors -----------------------------------------------
def plant_vector(plant) -> tuple[int, np.ndarray]:
    """(kind, parameter vector) of a paper plant (its own ``vector``): a ``HydraulicPaper`` or
    ``HydraulicPaperLinear`` (or a subclass, e.g. a model file's plant) whose period is the
    paper's core (``core``); raises Unsupported for others."""
    core = getattr(plant, "core", None)
    if not isinstance(plant, (HydraulicPaper, HydraulicPaperLinear)) or \
            core not in (hp.paper_step, hp.linear_step):
        raise Unsupported(f"plant {getattr(plant, 'name', plant)!r}")
    if plant._theta_noise or plant._theta_dot_noise or plant._tau_noise:
        raise Unsupported("sensor noise")
    return (FULL if core is hp.paper_step else LINEAR), np.array(plant.vector)


def controller_vector(ctrl) -> np.ndarray:
    """Vector (layout ``jointlab.control.torque_servo.C_*``) of a ``HydraulicTorqueServo``
    stack; raises Unsupported for a block or an order ``servo_stack`` does not sum as
    ``TorqueSum`` would."""
    if type(ctrl) is not HydraulicTorqueServo:
        raise Unsupported(f"controller {type(ctrl).__name__}")
    v = np.zeros(N_CTRL)
    v[C_KT] = ctrl.k_torque
    law = ctrl.torque
    parts = law.laws if type(law) is TorqueSum else (law,)
    order = []
    seen: dict[type, object] = {}
    for part in parts:
        kind = type(part)
        if kind not in _LAW_ORDER:
            raise Unsupported(f"torque law {kind.__name__}")
        if kind in seen and seen[kind] != part:
            raise Unsupported("two different laws of one kind")
        seen[kind] = part
        order.append(_LAW_ORDER[kind])
        v[_LAW_WEIGHT[_LAW_ORDER[kind]]] += 1.0
        if isinstance(part, PositionVelocity):
            v[C_KPOS], v[C_KVEL] = part.k_pos, part.k_vel
        elif isinstance(part, GravityCompensation):
            m = part.model
            v[[C_GS, C_GC, C_G0, C_GL]] = (m.c_sin, m.c_cos, m.c0, m.c_lin)
    if len(order) > 2 and order != sorted(order):  # two terms commute; three need the order
        raise Unsupported("torque laws out of the order feed-forward, position/velocity, "
                          "gravity")
    ffs = ctrl.feedforward
    if len(ffs) > 2 or any(type(f) is not OilDampingFF for f in ffs):
        raise Unsupported("feed-forward blocks")
    for i, f in enumerate(ffs):
        v[(C_WOD1, C_WOD2)[i]] = 1.0
        v[(C_OD1, C_OD2)[i]] = f.k_od
    return v


def disturbance_arrays(dist, t: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(open-loop torque per plant period [N m], hand array (len(t), 4) or None)."""
    if dist is not None:
        dist.reset()
    ol = time_only(dist, t)
    if ol is not None:
        return ol, None
    parts = dist.parts if type(dist) is Sum else (dist,)
    *rest, last = parts
    if type(last) is not Hand:
        raise Unsupported(f"disturbance {type(dist).__name__} (a Hand must come last)")
    ol = np.zeros_like(t)
    for q in rest:  # Python's sum adds the parts left to right, the hand last
        a = time_only(q, t)
        if a is None:
            raise Unsupported(f"disturbance part {type(q).__name__}")
        ol = ol + a
    path = np.array([last.path(float(x)) for x in t], dtype=float).reshape(len(t), 2)
    on = t < last.release_s
    hand = np.zeros((len(t), 4))
    hand[on, H_K] = last.stiffness
    hand[on, H_D] = last.damping
    hand[:, H_TH], hand[:, H_OM] = path[:, 0], path[:, 1]
    return ol, hand


def job_disturbance(dist, t: np.ndarray, n_sub: int, dt: float, period: float
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """``disturbance_arrays`` over the plant periods of a job with control times ``t`` [s]
    (``n_sub`` plant periods of ``dt`` [s] each); a time-only disturbance's array is cached
    (the variants of a sweep share it)."""
    tp = plant_times(t, n_sub, dt)
    if dist is None or type(dist) in (NoDisturbance, TorqueSteps):
        return cached((dist, tp.size, n_sub, period), lambda: time_only(dist, tp)), None
    return disturbance_arrays(dist, tp)


@dataclass
class Job:
    """One case turned into arrays, ready for ``run_loops``."""

    kind: int
    plant_vec: np.ndarray
    ctrl_vec: np.ndarray
    sense_vec: np.ndarray  # the sensors (``jointlab.sensing.S_*``)
    noise: np.ndarray  # (n, 3) the sensors' standard normal draws
    x0: np.ndarray  # theta, theta_dot, tau, tau_stop at the start
    t: np.ndarray  # control times [s]
    ref: np.ndarray  # (4, n): theta, theta_dot, theta_ddot, tau_ff
    n_sub: int
    te: np.ndarray
    hand: np.ndarray | None
    meta: dict


def prepare(plant, controller, reference, duration: float, disturbance=None,
            x0: Start | None = None, control_period: float | None = None,
            seed: int | None = None, meta: dict | None = None) -> Job:
    """Check and convert one loop as ``simulate`` would run it; raises Unsupported or
    JointlabError (bad input, as ``simulate`` does)."""
    kind, pv = plant_vector(plant)
    cv = controller_vector(controller)
    period, n_sub, t, ref = start_job(plant, reference, duration, control_period, x0, seed)
    s = plant.true_state()
    te, hand = job_disturbance(disturbance, t, n_sub, plant.dt, period)
    sv, noise = sensing_arrays(plant, t.size, seed)
    return Job(kind, pv, cv, sv, noise,
               np.array([s.theta, s.theta_dot, s.tau, plant.signals()["tau_stop"]]),
               t, ref, n_sub, te, hand, job_meta(plant, period, meta))


def _log(job: Job, out: np.ndarray) -> Log:
    """The Log of a finished job; its columns are views of ``out`` and of the (read-only,
    shared) time and reference arrays."""
    return job_log(job.t, job.ref, dict(zip(OUT_COLS[:6], out[:6], strict=True)),
                   {"tau_stop": out[6]}, job.meta)


def _diverged(job: Job, k: int, x: np.ndarray) -> Diverged:
    return Diverged.at(job.t[k], x[X_TH], x[X_TAU])


def run_jobs(jobs: list[Job]) -> list[Log | Diverged]:
    """Run prepared jobs (grouped by length, in parallel); a Log each, or the Diverged
    exception ``simulate`` would have raised."""
    results: list[Log | Diverged | None] = [None] * len(jobs)
    for (n, n_sub), idx in group_jobs(jobs).items():
        sel = [jobs[i] for i in idx]
        x0s = np.stack([j.x0 for j in sel])
        out = np.empty((len(sel), len(OUT_COLS), n))
        status = np.empty(len(sel), dtype=np.int64)
        if len(sel) == 1:  # one loop: no thread pool (it only costs when cores are busy)
            j = sel[0]  # and no stacking: the kernel reads ref, te, hand, noise in place
            status[0] = run_loop(j.kind, j.plant_vec, j.ctrl_vec, j.sense_vec, x0s[0],
                                 kernel_input(j.ref), n_sub, kernel_input(j.te),
                                 kernel_input(j.hand) if j.hand is not None
                                 else np.zeros((0, 4)), kernel_input(j.noise), out[0])
        else:
            refs, ref_idx = shared_rows([j.ref for j in sel])
            tes, te_idx = shared_rows([j.te for j in sel])
            hands, hand_idx = stacked_hands(sel, n * n_sub)
            noises, noise_idx = shared_rows([j.noise for j in sel])
            run_loops(np.array([j.kind for j in sel], dtype=np.int64),
                      np.stack([j.plant_vec for j in sel]), np.stack([j.ctrl_vec for j in sel]),
                      np.stack([j.sense_vec for j in sel]), x0s, refs, ref_idx, n_sub, tes,
                      te_idx, hands, hand_idx, noises, noise_idx, out, status)
        for q, i in enumerate(idx):
            k = int(status[q])
            results[i] = _log(sel[q], out[q]) if k < 0 else _diverged(sel[q], k, x0s[q])
    return results  # type: ignore[return-value]


def _guard_cache() -> None:
    import jointlab.simulate as sim_mod
    from jointlab.jit.cache import guard

    guard("hydraulic", [run_loop, run_loops], [laws, ts_mod, hp, dist_mod, sim_mod,
                                               sensing_mod])


_guard_cache()


def simulate_fast(plant, controller, reference, duration: float, disturbance=None,
                  x0: Start | None = None, control_period: float | None = None,
                  seed: int | None = None, meta: dict | None = None) -> Log:
    """``jointlab.simulate.simulate`` on the compiled loop (same arguments, same Log, same
    ``Diverged``); raises Unsupported for blocks it does not know."""
    job = prepare(plant, controller, reference, duration, disturbance, x0, control_period,
                  seed, meta)
    (res,) = run_jobs([job])
    if isinstance(res, Diverged):
        raise res
    return res
