"""The hydraulic leg: the compiled limb kernel against the Python limb loop, side by side in
one run (issue 26.2).

    python bench/bench_leg_loop.py [--repeat N] [--variants V] [--json OUT.json]
                                   [--sensing realistic|ideal]

sarcos-leg (hip and knee, the paper's hydraulic actuator each: ``free_step``'s torque state,
the P torque servo with K_od), the experiments' own cases: ``leg-quintic`` (1.8 s, the
inverse-dynamics feed-forward over the servo's DC gain, no single-joint comparison) and
``leg-stiffness`` (its two 2 s force cases). Real-time factors (simulated s / wall s, best
of N, one core: numba's threads set to 1; also per CPU second of this process) of:

* ``compiled kernel``: ``jointlab.fast.limb_loop.run_limb`` alone, the run prepared;
* ``compiled run``: ``prepare`` + the kernel + the Log, what ``run_batch`` pays a case;
* ``python loop``: ``simulate_limb`` (MuJoCo's ``mj_step``, Pinocchio's chain terms, each
  joint's servo in Python);

and the ratio compiled run / python loop; the largest gap between the two Logs (angles
[rad], and every column relative to its scale); ``run_batch`` on V leg-stiffness variants
(force 10-60 N), compiled and ``fast=False``, wall seconds. The target (issue 26): >= 200x
real time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from timing import best  # noqa: E402

CASES = (("leg-quintic", {"compare_single": False}), ("leg-stiffness", {}))


def _cases(name: str, sets: dict) -> list:
    from jointlab.experiments import build_cases

    return build_cases(name, sets).cases


def _python(case):
    from jointlab.limbs.loop import simulate_limb

    return simulate_limb(case.plant, case.controller, case.reference, case.duration,
                         disturbance=case.disturbance, x0=case.x0, seed=case.seed,
                         meta={"case": case.label})


def _prepare(case):
    from jointlab.fast import limb_loop

    return limb_loop.prepare(case.plant, case.controller, case.reference, case.duration,
                             case.disturbance, case.x0, None, case.seed, {"case": case.label})


def _compiled(case):
    from jointlab.fast import limb_loop

    return limb_loop.run_job(_prepare(case))


def _kernel(case):
    """A function running the prepared kernel once, on fresh copies of what it advances."""
    from jointlab.fast import limb_loop
    from jointlab.limbs.loop import log_block

    job = _prepare(case)
    a = list(job.args)
    hyd = a[-2]
    fresh = [i for i, x in enumerate(a) if isinstance(x, np.ndarray) and x.flags.writeable
             and x.ndim >= 1 and x.size and x.dtype == float]
    _, out, crow = log_block(case.plant.n, job.t.size)
    xdiv = np.zeros(2)

    def run():
        aa = [x.copy() if i in fresh else x for i, x in enumerate(a)]
        aa[-2] = (hyd[0], hyd[1], hyd[2], hyd[3].copy())
        return limb_loop.run_limb(*aa, out, crow, xdiv)
    return run


def _gaps(a, b) -> tuple[float, float]:
    """(largest angle gap [rad], largest gap of any column / its scale)."""
    ang, rel = 0.0, 0.0
    for c in a.columns:
        x, y = np.asarray(a[c]), np.asarray(b[c])
        ok = ~np.isnan(x)
        g = float(np.max(np.abs(x[ok] - y[ok]), initial=0.0))
        if c.endswith("_theta_rad"):
            ang = max(ang, g)
        rel = max(rel, g / max(1.0, float(np.max(np.abs(x[ok]), initial=0.0))))
    return ang, rel


def _experiment(name: str, sets: dict, repeat: int) -> dict:
    cases = _cases(name, sets)
    sim = sum(c.duration for c in cases)
    ang, rel = 0.0, 0.0
    for c in cases:  # warm-up (the compile, once per install) and the agreement
        g = _gaps(_python(c), _compiled(c))
        ang, rel = max(ang, g[0]), max(rel, g[1])
    kernels = [_kernel(c) for c in cases]
    for k in kernels:
        k()
    runs = {"compiled kernel": lambda: [k() for k in kernels],
            "compiled run": lambda: [_compiled(c) for c in cases],
            "python loop": lambda: [_python(c) for c in cases]}
    rtf = {k: sim / best(f, repeat) for k, f in runs.items()}
    # CPU time (one thread): what a core gives it, less what other processes of a busy
    # machine take
    cpu = {k: sim / best(f, repeat, clock=time.process_time) for k, f in runs.items()}
    return {"simulated_s": sim, "real_time_factor": rtf, "real_time_factor_cpu": cpu,
            "compiled_run_over_python": rtf["compiled run"] / rtf["python loop"],
            "max_angle_gap_rad": ang, "max_rel_gap": rel}


def _batch(variants: int, sensing: str) -> dict:
    from jointlab.batch import run_batch

    vs = [{"force_n": float(f), "sensing": sensing}
          for f in np.linspace(10.0, 60.0, variants)]
    out = {}
    for label, fast in (("compiled", True), ("python", False)):
        t0 = time.perf_counter()
        df = run_batch("leg-stiffness", vs, margins=False, fast=fast)
        out[label] = time.perf_counter() - t0
        assert df["fast"].all() == fast
    return {"variants": variants, "wall_s": out, "ratio": out["python"] / out["compiled"]}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--variants", type=int, default=8)
    ap.add_argument("--json", default=None)
    ap.add_argument("--sensing", default="realistic", choices=("realistic", "ideal"))
    a = ap.parse_args(argv)
    import numba

    numba.set_num_threads(1)
    res = {name: _experiment(name, {**sets, "sensing": a.sensing}, a.repeat)
           for name, sets in CASES}
    print(f"sarcos-leg, 2 hydraulic joints (sensing={a.sensing}), best of {a.repeat}, one core, "
          f"load {os.getloadavg()[0]:.1f}:")
    for name, r in res.items():
        print(f"  {name} ({r['simulated_s']:g} s simulated):")
        for k, v in r["real_time_factor"].items():
            print(f"    {k:16s} real_time_factor {v:8.1f}x (wall), "
                  f"{r['real_time_factor_cpu'][k]:8.1f}x (CPU time)")
        print(f"    compiled run / python loop {r['compiled_run_over_python']:.1f}x; largest "
              f"gap: angles {r['max_angle_gap_rad']:.1e} rad, any column "
              f"{r['max_rel_gap']:.1e} of its scale")
    b = _batch(a.variants, a.sensing)
    print(f"  run_batch leg-stiffness, {b['variants']} variants: compiled "
          f"{b['wall_s']['compiled']:.2f} s, python {b['wall_s']['python']:.2f} s "
          f"({b['ratio']:.1f}x)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"sensing": a.sensing, "experiments": res, "batch": b}, f, indent=1)


if __name__ == "__main__":
    main()
