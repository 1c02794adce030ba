"""Whole runs against their kernel (issue 26 item 3), side by side in one process.

    python bench/bench_whole_run.py [--repeat N] [--only PART] [--profile] [--dump FILE]
                                    [--check FILE]

(1) one 10 s hyd-step loop (the step up; default realistic sensors, and ideal ones as
``bench_speed.py`` runs it) on the paper plant:
``simulate_fast``'s whole call (prepare + kernel + Log) against the bare numba kernel
``fast.hydraulic.run_loop`` on the prepared arrays; the same for the electric elbow's first
``tbvc-torque`` case (``fast.electric.run_loop``); (2) one compiled limb run of
``arm-tbvc-contact`` (default parameters): ``simulate_fast`` against ``limb_loop.run_limb``
on the prepared arguments; (3) an ``arm-tbvc-contact`` variant (a ``mass_scale`` and a
``kd_max`` as a sweep draws them): its experiment build (``build_cases``) against its run.
Prints one JSON object (the best of 4 x --repeat calls; the limb run's kernel and whole call
alternate, --repeat each; load average before and after).
``--dump FILE`` saves every column of the three logs (npz); ``--check FILE`` compares them
with a dump of another build with ``np.array_equal`` (bit for bit) and says which differ.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import sys

import numpy as np
from timing import best  # bench/timing.py (this script's folder is on the path)


def _hyd_case(sensing: str = "realistic"):
    from jointlab import experiments

    built = experiments.build_cases("hyd-step", {"settle_s": 9.8, "sensing": sensing})
    return built.cases[0]


def _arm_case(overrides=None):
    from jointlab import experiments

    return experiments.build_cases("arm-tbvc-contact", overrides or {}).cases[0]


def _whole(case):
    from jointlab.fast import simulate_fast

    return simulate_fast(case.plant, case.controller, case.reference, case.duration,
                         case.disturbance, case.x0, case.control_period, case.seed,
                         {"case": case.label})


def _prep(case):
    from jointlab.fast import prepare

    return prepare(case.plant, case.controller, case.reference, case.duration,
                   case.disturbance, case.x0, case.control_period, case.seed, {"case": case.label})


def hyd(repeat: int, sensing: str = "realistic") -> tuple[dict, object]:
    from jointlab.fast import hydraulic as fh

    case = _hyd_case(sensing)
    log = _whole(case)
    job = _prep(case)
    n = job.t.size
    out = np.empty((7, n))
    hand = job.hand if job.hand is not None else np.zeros((0, 4))

    def kernel():
        fh.run_loop(job.kind, job.plant_vec, job.ctrl_vec, job.sense_vec, job.x0.copy(),
                    job.ref, job.n_sub, job.te, hand, job.noise, out)

    kernel()
    assert np.array_equal(out[0], log["theta"])
    tk = best(kernel, repeat * 4)
    tw = best(lambda: _whole(case), repeat * 4)
    tp = best(lambda: _prep(case), repeat * 4)
    return {"periods": n, "kernel_s": tk, "whole_call_s": tw, "prepare_s": tp,
            "kernel_over_whole": tk / tw, "outside_kernel_frac": 1 - tk / tw}, log


def tbvc(repeat: int) -> tuple[dict, object]:
    from jointlab import experiments
    from jointlab.fast import electric as fe

    case = experiments.build_cases("tbvc-torque", {}).cases[0]
    log = _whole(case)
    job = _prep(case)
    (res,) = fe.run_jobs([job])
    assert np.array_equal(res["theta"], log["theta"])
    m, steps = job.terms[0].size, job.t.size * job.n_sub  # as fe.run_jobs passes them
    tk_terms = [np.full(m, -1, np.int64), np.zeros((m, 3)), np.zeros((m, steps, 3))]
    tk_terms[0][:], tk_terms[1][:], tk_terms[2][:] = job.terms
    out = np.empty((len(fe.OUT_COLS), job.t.size))

    def kernel():
        fe.run_loop(job.plant_vec, job.ctrl_vec, job.sense_vec, job.x0.copy(), job.c0.copy(),
                    np.array(job.ref), job.n_sub, job.noise, np.array(job.sense_noise),
                    tk_terms[0], tk_terms[1], tk_terms[2], out, np.zeros(2))

    kernel()
    tk = best(kernel, repeat * 4)
    tw = best(lambda: _whole(case), repeat * 4)
    tp = best(lambda: _prep(case), repeat * 4)
    return {"case": case.label, "periods": job.t.size, "n_sub": job.n_sub, "kernel_s": tk,
            "whole_call_s": tw, "prepare_s": tp, "kernel_over_whole": tk / tw,
            "outside_kernel_frac": 1 - tk / tw}, log


def arm(repeat: int) -> tuple[dict, object]:
    from jointlab.fast import limb_loop as ll
    from jointlab.limbs.loop import log_block

    case = _arm_case()
    log = _whole(case)
    job = _prep(case)
    n = job.t.size

    # the kernel moves the state in its arguments: a fresh job (and Log rows) each call;
    # kernel and whole call alternate (a ~0.1 s call meets the other jobs' load spells)
    r = max(3, repeat)
    tk = tw = 1e9
    import time
    for _ in range(r):
        j = _prep(case)
        _, out, crow = log_block(j.plant.n, n)
        xdiv = np.zeros(2)
        t0 = time.perf_counter()
        ll.run_limb(*j.args, out, crow, xdiv)
        tk = min(tk, time.perf_counter() - t0)
        t0 = time.perf_counter()
        _whole(case)
        tw = min(tw, time.perf_counter() - t0)
    tp = best(lambda: _prep(case), r)
    return {"periods": n, "kernel_s": tk, "whole_call_s": tw, "prepare_s": tp,
            "kernel_over_whole": tk / tw, "outside_kernel_frac": 1 - tk / tw}, log


def arm_variant(repeat: int) -> tuple[dict, object]:
    rng = np.random.default_rng(0)
    ov = [{"mass_scale": float(1 + 0.2 * (2 * rng.random() - 1)),
           "kd_max": float(20 * (1 + 0.25 * (2 * rng.random() - 1))),
           "contact_s": 1.5, "rest_s": 0.5} for _ in range(20)]  # (20: --check compares the last)
    from jointlab import experiments

    experiments.build_cases("arm-tbvc-contact", ov[0])
    import time
    tb = []
    for o in ov:
        t0 = time.perf_counter()
        experiments.build_cases("arm-tbvc-contact", o)
        tb.append(time.perf_counter() - t0)
    cases = [experiments.build_cases("arm-tbvc-contact", o).cases[0] for o in ov]
    tr = []
    for c in cases:
        t0 = time.perf_counter()
        log = _whole(c)
        tr.append(time.perf_counter() - t0)
    build, run = float(np.median(tb)), float(np.median(tr))
    return {"variants": len(ov), "build_s_median": build, "run_s_median": run,
            "build_over_run": build / run}, log


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--profile", action="store_true", help="cProfile the whole calls")
    ap.add_argument("--only", help="run only the parts whose name starts so (hyd, arm)")
    ap.add_argument("--dump", help="save the logs' columns (npz)")
    ap.add_argument("--check", help="compare the logs with a dump, bit for bit")
    a = ap.parse_args()
    res: dict = {"load_before": os.getloadavg()}
    logs = {}
    for name, fn in (("hyd_step_10s", hyd),
                     ("hyd_step_10s_ideal", lambda r: hyd(r, "ideal")),
                     ("tbvc_torque", tbvc), ("arm_tbvc_contact", arm),
                     ("arm_variant", arm_variant)):
        if a.only and not name.startswith(a.only):
            continue
        res[name], logs[name] = fn(a.repeat)
    res["load_after"] = os.getloadavg()
    cols = {f"{k}/{c}": np.asarray(lg[c]) for k, lg in logs.items() for c in lg.columns}
    if a.dump:
        np.savez(a.dump, **cols)
    if a.check:
        ref = np.load(a.check)
        ran = [k for k in ref.files if k.split("/")[0] in logs]  # (the parts that ran)
        bad = [k for k in ran if k not in cols or not np.array_equal(ref[k], cols[k])]
        bad += [k for k in cols if k not in ref.files]
        res["bit_identical"] = not bad
        res["columns_compared"] = len(ran)
        res["columns_differing"] = bad
    if a.profile:
        for name, case in (("hyd", _hyd_case()), ("arm", _arm_case())):
            pr = cProfile.Profile()
            pr.enable()
            for _ in range(50 if name == "hyd" else 5):
                _whole(case)
            pr.disable()
            print(f"--- {name}", file=sys.stderr)
            pstats.Stats(pr, stream=sys.stderr).sort_stats("tottime").print_stats(25)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
