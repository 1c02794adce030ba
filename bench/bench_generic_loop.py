"""Issue 24 item 7, a prototype: the loop order written once for the compiled drivers, the
plant's period, the controller, the sensors, the disturbance and the log as first-class
functions, against today's hand-written driver ``jointlab.fast.hydraulic.run_loop``.

    python bench/bench_generic_loop.py [--repeats 15] [--inner 20] [--name hyd-step]
                                       [--set KEY=VALUE ...]

The loop (``simulate``'s order of events: sample the sensors, step the controller, log, then
per plant period the disturbance torque and the plant's period, the divergence rule) is
written once, over a state tuple, and compiled two ways (beside ``copy``, ``run_loop``'s own
code compiled once more, the control of the measurement, and ``scalar``, ``run_loop`` with
a small change of shape, no plant-kind branch and the hand check in the sub-step):

* ``generic``: ``generic_loop`` takes the blocks as arguments (numba dispatchers: numba
  compiles one specialisation per set of blocks, their types being the arguments' types,
  but does not inline a block that comes in as an argument);
* ``bound``: ``loop_order``'s blocks are globals, bound per set of blocks by
  ``jit.cache.rebind`` (as the drivers bind the laws today) and compiled: numba resolves
  each block at compile time and inlines it (``inline="always"``).

The blocks are adapters over the same compiled cores ``run_loop`` calls (``paper_step`` /
``linear_step``, ``servo_command``, ``sample``, ``spring_damper``). Every case of the
experiment runs through each kernel, the rounds alternating the order (a change of the
machine's load hits all alike): the median wall time of a round called from Python (as
``run_jobs`` calls ``run_loop``), then of one case's kernel alone, ``--inner`` runs a round
inside compiled code (no call overhead; wall time and the thread's CPU time, which a busy
machine's other processes disturb less), and the ratios to the hand-written driver; the
outputs are compared bit for bit. The production drivers are not changed by this file.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numba
import numpy as np

from jointlab import experiments
from jointlab.cli.args import parse_sets
from jointlab.fast import hydraulic as fh
from jointlab.fast.jobs import kernel_input
from jointlab.jit.cache import rebind
from jointlab.simulate import TAU_LIMIT, THETA_LIMIT


# -- the blocks, as the generic loop takes them (adapters over the compiled cores) ----------
@numba.njit(inline="always")
def paper_plant(pp, s, u, e):
    """One plant period of the full paper plant on the state tuple (theta, theta_dot, tau,
    tau_stop)."""
    return fh.paper_step(pp, s[0], s[1], s[2], u, e)


@numba.njit(inline="always")
def linear_plant(pp, s, u, e):
    """One plant period of the linear paper plant on the state tuple."""
    return fh.linear_step(pp, s[0], s[1], s[2], u, e)


@numba.njit(inline="always")
def servo_control(cp, m, ref, k):
    """The hydraulic stack on the measurement m and the reference of period k: (u,
    tau_des)."""
    return fh.servo_command(cp, m[0], m[1], m[2], ref[0, k], ref[1, k], ref[3, k])


@numba.njit(inline="always")
def joint_sensors(sv, held, s, z0, z1, z2):
    """The sensors' sample: (measured theta, theta_dot, tau), the new held values."""
    m0, m1, m2, h0, h1, h2 = fh.sample(sv, held[0], held[1], held[2], s[0], s[1], s[2], z0, z1,
                                       z2)
    return (m0, m1, m2), (h0, h1, h2)


@numba.njit(inline="always")
def hand_torque(te, hand, i, s):
    """The disturbance torque of plant period i [N m]: open loop plus the hand (if held)."""
    e = te[i]
    if hand.shape[0] > 0 and (hand[i, fh.H_K] != 0.0 or hand[i, fh.H_D] != 0.0):
        e = e + fh.spring_damper(hand[i, fh.H_K], hand[i, fh.H_D], hand[i, fh.H_TH],
                                 hand[i, fh.H_OM], s[0], s[1])
    return e


@numba.njit(inline="always")
def joint_record(out, k, m, u, c, s):
    """Log period k: the measurement, tau_des, u, the stop torque (``OUT_COLS``)."""
    out[0, k] = m[0]
    out[1, k] = m[1]
    out[2, k] = m[2]
    out[3, k] = c
    out[4, k] = u
    out[6, k] = s[3]


@numba.njit(inline="always")
def joint_diverged(s, u, x0):
    """``simulate``'s divergence rule; on divergence the state goes to x0 (for the message)."""
    if abs(s[0]) < THETA_LIMIT and abs(s[2]) < TAU_LIMIT and math.isfinite(u):
        return False
    x0[0] = s[0]
    x0[1] = s[1]
    x0[2] = s[2]
    return True


# -- the loop order, once -------------------------------------------------------------------
@numba.njit
def generic_loop(plant, control, sensors, disturbance, record, diverged, s, held, pp, cp, sv,
                 x0, ref, n_sub, te, hand, noise, out):
    """``simulate``'s order of events over any blocks (first-class functions) from the state
    tuple s and the sensors' held values; fills out (7, n) as ``fast.hydraulic.run_loop``
    does and returns the diverged period or -1."""
    n = ref.shape[1]
    for k in range(n):
        m, held = sensors(sv, held, s, noise[k, 0], noise[k, 1], noise[k, 2])
        u, c = control(cp, m, ref, k)
        record(out, k, m, u, c, s)
        te_sum = 0.0
        for j in range(n_sub):
            i = k * n_sub + j
            e = disturbance(te, hand, i, s)
            te_sum += e
            s = plant(pp, s, u, e)
        out[5, k] = te_sum / n_sub
        if diverged(s, u, x0):
            return k
    return -1


def loop_order(s, held, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out):
    """``generic_loop`` with its blocks as globals (``PLANT``, ``CONTROL``, ...), bound by
    ``bound_loop``: numba then resolves each block at compile time and inlines it."""
    n = ref.shape[1]
    for k in range(n):
        m, held = SENSORS(sv, held, s, noise[k, 0], noise[k, 1], noise[k, 2])  # noqa: F821
        u, c = CONTROL(cp, m, ref, k)  # noqa: F821
        RECORD(out, k, m, u, c, s)  # noqa: F821
        te_sum = 0.0
        for j in range(n_sub):
            i = k * n_sub + j
            e = DISTURBANCE(te, hand, i, s)  # noqa: F821
            te_sum += e
            s = PLANT(pp, s, u, e)  # noqa: F821
        out[5, k] = te_sum / n_sub
        if DIVERGED(s, u, x0):  # noqa: F821
            return k
    return -1


def bound_loop(plant, control, sensors, disturbance, record, diverged):
    """``loop_order`` compiled with these blocks (``jit.cache.rebind``: the same code, its
    globals the blocks), one compiled loop per set of blocks."""
    return numba.njit(rebind(loop_order, {"PLANT": plant, "CONTROL": control,
                                          "SENSORS": sensors, "DISTURBANCE": disturbance,
                                          "RECORD": record, "DIVERGED": diverged}))


BOUND = {fh.FULL: bound_loop(paper_plant, servo_control, joint_sensors, hand_torque,
                             joint_record, joint_diverged),
         fh.LINEAR: bound_loop(linear_plant, servo_control, joint_sensors, hand_torque,
                               joint_record, joint_diverged)}


#: the hand-written driver's own code compiled once more here: the measurement's control (the
#: same code, compiled in this process, must time as the installed one)
copy_loop = numba.njit(rebind(fh.run_loop.py_func, {}, name="copy_loop"))


@numba.njit
def scalar_loop(pp, cp, sv, x0, ref, n_sub, te, hand, noise, out):
    """``run_loop`` for the full paper plant as written there (scalar state), but without
    the plant-kind branch and with the hand check in the sub-step (``hand_torque``): what a
    small change of the loop's shape costs by itself."""
    th, om, tau, ts = x0[0], x0[1], x0[2], x0[3]
    n = ref.shape[1]
    h_th, h_om, h_tau = fh.sense(sv, th, om, tau, noise[0, 0], noise[0, 1], noise[0, 2])
    for k in range(n):
        m_th, m_om, m_tau, h_th, h_om, h_tau = fh.sample(sv, h_th, h_om, h_tau, th, om, tau,
                                                         noise[k, 0], noise[k, 1],
                                                         noise[k, 2])
        u, tau_des = fh.servo_command(cp, m_th, m_om, m_tau, ref[0, k], ref[1, k], ref[3, k])
        out[0, k] = m_th
        out[1, k] = m_om
        out[2, k] = m_tau
        out[3, k] = tau_des
        out[4, k] = u
        out[6, k] = ts
        te_sum = 0.0
        for j in range(n_sub):
            i = k * n_sub + j
            e = hand_torque(te, hand, i, (th, om))
            te_sum += e
            th, om, tau, ts = fh.paper_step(pp, th, om, tau, u, e)
        out[5, k] = te_sum / n_sub
        if not (abs(th) < THETA_LIMIT and abs(tau) < TAU_LIMIT and math.isfinite(u)):
            x0[0] = th
            x0[1] = om
            x0[2] = tau
            return k
    return -1


@numba.njit
def repeat_scalar(reps, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out):
    """``scalar_loop`` reps times inside compiled code."""
    k = 0
    for _ in range(reps):
        k = scalar_loop(pp, cp, sv, x0, ref, n_sub, te, hand, noise, out)
    return k


@numba.njit
def repeat_copy(reps, kind, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out):
    """``copy_loop`` reps times inside compiled code."""
    k = 0
    for _ in range(reps):
        k = copy_loop(kind, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out)
    return k


@numba.njit
def repeat_hand(reps, kind, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out):
    """The hand-written driver reps times inside compiled code (no call overhead)."""
    k = 0
    for _ in range(reps):
        k = fh.run_loop(kind, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out)
    return k


@numba.njit
def repeat_generic(reps, plant, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out):
    """The generic loop reps times inside compiled code (its blocks bound once)."""
    k = 0
    for _ in range(reps):
        s = (x0[0], x0[1], x0[2], x0[3])
        held = fh.sense(sv, s[0], s[1], s[2], noise[0, 0], noise[0, 1], noise[0, 2])
        k = generic_loop(plant, servo_control, joint_sensors, hand_torque, joint_record,
                         joint_diverged, s, held, pp, cp, sv, x0, ref, n_sub, te, hand, noise,
                         out)
    return k


def repeat_bound(loop):
    """``loop`` (a ``bound_loop``) reps times inside compiled code."""
    @numba.njit
    def rep(reps, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out):
        k = 0
        for _ in range(reps):
            s = (x0[0], x0[1], x0[2], x0[3])
            held = fh.sense(sv, s[0], s[1], s[2], noise[0, 0], noise[0, 1], noise[0, 2])
            k = loop(s, held, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out)
        return k
    return rep


def _args(job):
    hand = kernel_input(job.hand) if job.hand is not None else np.zeros((0, 4))
    return (job.plant_vec, job.ctrl_vec, job.sense_vec, job.x0.copy(), kernel_input(job.ref),
            job.n_sub, kernel_input(job.te), hand, kernel_input(job.noise))


def run_hand(job, out):
    pp, cp, sv, x0, ref, n_sub, te, hand, noise = _args(job)
    return fh.run_loop(job.kind, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out)


def run_generic(job, out):
    pp, cp, sv, x0, ref, n_sub, te, hand, noise = _args(job)
    plant = paper_plant if job.kind == fh.FULL else linear_plant
    s = (x0[0], x0[1], x0[2], x0[3])
    held = fh.sense(sv, s[0], s[1], s[2], noise[0, 0], noise[0, 1], noise[0, 2])
    return generic_loop(plant, servo_control, joint_sensors, hand_torque, joint_record,
                        joint_diverged, s, held, pp, cp, sv, x0, ref, n_sub, te, hand, noise,
                        out)


def run_copy(job, out):
    pp, cp, sv, x0, ref, n_sub, te, hand, noise = _args(job)
    return copy_loop(job.kind, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out)


def run_scalar(job, out):
    if job.kind != fh.FULL:
        return run_hand(job, out)  # (scalar_loop is the full plant's only)
    pp, cp, sv, x0, ref, n_sub, te, hand, noise = _args(job)
    return scalar_loop(pp, cp, sv, x0, ref, n_sub, te, hand, noise, out)


def run_bound(job, out):
    pp, cp, sv, x0, ref, n_sub, te, hand, noise = _args(job)
    s = (x0[0], x0[1], x0[2], x0[3])
    held = fh.sense(sv, s[0], s[1], s[2], noise[0, 0], noise[0, 1], noise[0, 2])
    return BOUND[job.kind](s, held, pp, cp, sv, x0, ref, n_sub, te, hand, noise, out)


KINDS = ("hand", "copy", "scalar", "generic", "bound")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--name", default="hyd-step")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--inner", type=int, default=20, help="kernel runs a round (kernel alone)")
    args = ap.parse_args()
    cases = experiments.build_cases(args.name, parse_sets(args.set)).cases
    jobs = [fh.prepare(c.plant, c.controller, c.reference, c.duration, c.disturbance, c.x0,
                       c.control_period, c.seed, {"case": c.label}) for c in cases]
    outs = {k: [np.empty((len(fh.OUT_COLS), j.ref.shape[1])) for j in jobs]
            for k in KINDS}
    runs = {"hand": run_hand, "copy": run_copy, "scalar": run_scalar, "generic": run_generic,
            "bound": run_bound}
    same = {k: True for k in KINDS[1:]}
    for q, j in enumerate(jobs):  # compile, and the outputs compared bit for bit
        a = runs["hand"](j, outs["hand"][q])
        for k in KINDS[1:]:
            b = runs[k](j, outs[k][q])
            same[k] &= a == b and np.array_equal(outs["hand"][q], outs[k][q], equal_nan=True)
    times: dict[str, list[float]] = {k: [] for k in KINDS}
    for r in range(args.repeats):
        for k in (KINDS if r % 2 == 0 else KINDS[::-1]):
            t0 = time.perf_counter()
            for q, j in enumerate(jobs):
                runs[k](j, outs[k][q])
            times[k].append(time.perf_counter() - t0)
    steps = sum(j.ref.shape[1] * j.n_sub for j in jobs)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"{args.name}: {len(jobs)} case(s), {steps} plant periods a round, "
          f"{args.repeats} rounds (alternating)")
    for k in KINDS:
        print(f"  {k:8s} median {1e3 * med[k]:8.3f} ms  (min {1e3 * min(times[k]):.3f}, "
              f"max {1e3 * max(times[k]):.3f})")
    for k in KINDS[1:]:
        print(f"  ratio {k} / hand-written: {med[k] / med['hand']:.4f}  (each called from "
              f"Python once a case, as run_jobs calls run_loop); outputs bit for bit the "
              f"same: {same[k]}")
    j = jobs[0]  # the kernels alone: repeated inside compiled code, no call overhead
    pp, cp, sv, x0, ref, n_sub, te, hand, noise = _args(j)
    plant = paper_plant if j.kind == fh.FULL else linear_plant
    out = np.empty((len(fh.OUT_COLS), ref.shape[1]))
    rb = repeat_bound(BOUND[j.kind])
    kern = {"hand": lambda r: repeat_hand(r, j.kind, pp, cp, sv, x0.copy(), ref, n_sub, te,
                                          hand, noise, out),
            "copy": lambda r: repeat_copy(r, j.kind, pp, cp, sv, x0.copy(), ref, n_sub, te,
                                          hand, noise, out),
            "scalar": lambda r: repeat_scalar(r, pp, cp, sv, x0.copy(), ref, n_sub, te, hand,
                                              noise, out),
            "generic": lambda r: repeat_generic(r, plant, pp, cp, sv, x0.copy(), ref, n_sub,
                                                te, hand, noise, out),
            "bound": lambda r: rb(r, pp, cp, sv, x0.copy(), ref, n_sub, te, hand, noise, out)}
    for f in kern.values():
        f(1)
    reps = args.inner
    kt: dict[str, list[float]] = {k: [] for k in KINDS}
    kc: dict[str, list[float]] = {k: [] for k in KINDS}  # the thread's CPU time
    for r in range(args.repeats):
        for k in (KINDS if r % 2 == 0 else KINDS[::-1]):
            t0, c0 = time.perf_counter(), time.thread_time()
            kern[k](reps)
            kc[k].append((time.thread_time() - c0) / reps)
            kt[k].append((time.perf_counter() - t0) / reps)
    per = ref.shape[1] * n_sub
    print(f"kernel alone (case {cases[0].label!r}, {per} plant periods, {reps} runs a "
          "round inside compiled code):")
    for what, d in (("wall", kt), ("CPU", kc)):
        med = {k: statistics.median(v) for k, v in d.items()}
        for k in KINDS:
            print(f"  {what:4s} {k:8s} median {1e3 * med[k]:8.3f} ms a run, "
                  f"{1e9 * med[k] / per:.2f} ns a plant period (min {1e3 * min(d[k]):.3f}, "
                  f"max {1e3 * max(d[k]):.3f})")
        for k in KINDS[1:]:
            print(f"  {what:4s} ratio {k} / hand-written: median {med[k] / med['hand']:.4f}, "
                  f"min {min(d[k]) / min(d['hand']):.4f}")


if __name__ == "__main__":
    main()
