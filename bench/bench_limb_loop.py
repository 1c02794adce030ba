"""The compiled limb loop against the MuJoCo routes, side by side in one run (issue 15.2).

    python bench/bench_limb_loop.py [--seconds S] [--repeat N] [--json OUT.json]
                                    [--sensing realistic|ideal]

armar6-arm, its 8 electric actuators (gear compliance sub-stepped), every joint in TBVC with
the chain gravity, the hand grasping the forearm (``arm-tbvc-contact``). Real-time factors
(simulated s / wall s, best of N, one core: numba's threads set to 1) of:

* ``compiled kernel``: ``jointlab.fast.limb_loop.run_limb`` alone (``rbd``'s chain dynamics
  in the kernel), the run prepared beforehand;
* ``compiled run``: the same with ``prepare`` (plant reset, chain arrays, noise, reference)
  and the Log: what ``jointlab sweep`` pays a case;
* ``python loop``: ``simulate_limb``, MuJoCo's ``mj_step`` + the controller in Python (its
  TBVC cores compiled, the joints in one call);
* ``python loop, per-joint controller``: the same with each joint's TBVC block stepped in
  Python (``LimbController(vectorised=False)``);
* ``mujoco.rollout (physics only)``: MuJoCo's own C loop over the same sub-steps with
  joint torques given up front (``qfrc_applied``, open loop, no actuator, no controller):
  the most the MuJoCo route could give even if the controller cost nothing;
* the chain sub-step alone: ``rbd.euler_step`` against ``mj_step`` [us].

Also the largest angle gap between the compiled and the Python loop [rad]. ``--sensing``:
the joints' sensors (the experiment's default, realistic, or ideal: the loops as they were
before the limb had sensors).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from timing import best as _best  # noqa: E402


def _case(seconds: float, vectorised: bool = True, sensing: str = "realistic"):
    from jointlab.experiments import build_cases
    from jointlab.limbs.control import LimbController

    (case,) = build_cases("arm-tbvc-contact", {"contact_s": seconds / 2,
                                               "rest_s": seconds / 2,
                                               "sensing": sensing}).cases
    if not vectorised:
        c = case.controller
        case = type(case)(**{**case.__dict__,
                             "controller": LimbController(c.joints, c.terms, vectorised=False)})
    return case


def _python(case):
    from jointlab.limbs.loop import simulate_limb

    return simulate_limb(case.plant, case.controller, case.reference, case.duration,
                         disturbance=case.disturbance, x0=case.x0, seed=case.seed,
                         meta={"case": case.label})


def _compiled(case):
    from jointlab.fast import limb_loop

    job = limb_loop.prepare(case.plant, case.controller, case.reference, case.duration,
                            case.disturbance, case.x0, None, case.seed, {"case": case.label})
    return limb_loop.run_job(job)


def _kernel(case):
    """A function running the prepared kernel once, on fresh copies of the state it
    advances."""
    from jointlab.fast import limb_loop

    job = limb_loop.prepare(case.plant, case.controller, case.reference, case.duration,
                            case.disturbance, case.x0, None, case.seed, {"case": case.label})
    a = job.args
    moving = [i for i, x in enumerate(a) if isinstance(x, np.ndarray) and x.flags.writeable
              and x.ndim >= 1 and x.size and x.dtype == float]
    n, nj = job.t.size, case.plant.n
    out, crow, xdiv = np.empty((n, 7, nj)), np.zeros((n, limb_loop.N_CONTACT)), np.zeros(2)

    def run():
        aa = [x.copy() if i in moving else x for i, x in enumerate(a)]
        return limb_loop.run_limb(*aa, out, crow, xdiv)
    return run


def _rollout_rtf(case, seconds: float, repeat: int) -> float:
    import mujoco
    from mujoco import rollout

    m = case.plant.model
    d = mujoco.MjData(m)
    nstep = int(round(seconds / case.plant.dt)) * case.plant.n_sub
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    x0 = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, case.plant.data, x0, spec)
    tau = case.plant.gravity_torque(case.plant.data.qpos.copy())
    ctrl = np.tile(tau, (1, nstep, 1))
    cspec = mujoco.mjtState.mjSTATE_QFRC_APPLIED
    rollout.rollout(m, d, x0[None], ctrl, control_spec=cspec, nstep=nstep)  # warm-up
    wall = _best(lambda: rollout.rollout(m, d, x0[None], ctrl, control_spec=cspec,
                                         nstep=nstep), repeat)
    return seconds / wall


def _steps(ch, q, qd, f, h, w, n):
    for _ in range(n):
        euler_step(ch, q, qd, f, h, w)  # noqa: F821 (bound in _substep_us)


def _substep_us(case) -> tuple[float, float]:
    import mujoco
    import numba

    from jointlab.dynamics import rbd

    p = case.plant
    ch = rbd.chain_from_mujoco(p.model)
    q, qd = p.data.qpos.copy(), p.data.qvel.copy()
    f = p.gravity_torque(q)
    w = rbd.make_work(ch)
    n = 20000
    globals()["euler_step"] = rbd.euler_step
    steps = numba.njit(_steps)
    steps(ch, q.copy(), qd.copy(), f, p.h, w, 10)
    t0 = time.perf_counter()
    steps(ch, q, qd, f, p.h, w, n)
    t_rbd = (time.perf_counter() - t0) / n
    d = mujoco.MjData(p.model)
    d.qpos[:], d.qfrc_applied[:] = p.data.qpos, f
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(p.model, d)
    return t_rbd * 1e6, (time.perf_counter() - t0) / n * 1e6


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--sensing", default="realistic", choices=("realistic", "ideal"))
    a = ap.parse_args(argv)
    import numba

    numba.set_num_threads(1)
    case = _case(a.seconds, sensing=a.sensing)
    per_joint = _case(a.seconds, vectorised=False, sensing=a.sensing)
    ref, got = _python(case), _compiled(case)  # warm-up and the agreement
    gap = max(float(np.max(np.abs(ref[c] - got[c]))) for c in ref.columns
              if c.endswith("_theta_rad"))
    _python(per_joint)
    s = a.seconds
    kern = _kernel(case)
    kern()
    rows = {"compiled kernel": s / _best(kern, a.repeat),
            "compiled run": s / _best(lambda: _compiled(case), a.repeat),
            "python loop": s / _best(lambda: _python(case), a.repeat),
            "python loop, per-joint controller": s / _best(lambda: _python(per_joint),
                                                           a.repeat),
            "mujoco.rollout (physics only)": _rollout_rtf(case, s, a.repeat)}
    us_rbd, us_mj = _substep_us(case)
    print(f"armar6-arm, arm-tbvc-contact (sensing={a.sensing}), {case.plant.n} electric joints, "
          f"{case.plant.n_sub} sub-steps of {case.plant.h * 1e6:g} us a 1 ms period, "
          f"{s:g} s simulated, best of {a.repeat}, one core:")
    for k, v in rows.items():
        print(f"  {k:36s} real_time_factor {v:8.1f}x   kernel / this "
              f"{rows['compiled kernel'] / v:5.1f}   run / this {rows['compiled run'] / v:5.1f}")
    print(f"  chain sub-step: rbd.euler_step {us_rbd:.3f} us, mj_step {us_mj:.3f} us "
          f"(x{us_mj / us_rbd:.1f})")
    print(f"  compiled vs python loop: largest angle gap {gap:.2e} rad")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"real_time_factor": rows, "substep_us": {"rbd": us_rbd, "mj_step": us_mj},
                       "max_angle_gap_rad": gap, "seconds": s, "sensing": a.sensing}, f,
                      indent=1)


if __name__ == "__main__":
    main()
