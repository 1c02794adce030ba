"""Benchmark: the compiled loop of the physical hydraulic joint (``jointlab.fast.physical``)
side by side with the Python ``simulate`` on the same loop, in one run. Prints one JSON object.

The loop is bench/bench_physical.py's: the hyd-step stack (K_pos 4500, K_vel 250,
closed-loop gravity compensation, K_od 1700, K_torque 90) on ``hydraulic-physical`` with its
default (realistic) sensors, 0.1 rad steps every second, ``--seconds`` simulated seconds.
Both paths run it in alternating rounds (best of ``--rounds``; load from other processes
falls on both alike); the compiled Log is checked bit for bit against ``simulate``'s.
Figures: wall seconds and x real time of each, their ratio, and the compiled loop's CPU
time (x real time per core, steadier than the wall time on a shared machine). Then
``run_batch`` of ``--variants`` hyd-step variants (two threads) and, with ``--tune``, the
README's ``jointlab tune hyd-step --set plant=hydraulic-physical`` spec, timed whole
(a fresh process: imports, numba cache loads, the search, the Monte Carlo check): its wall
time, its CPU time (user + system, all threads) and their ratio (the cores it kept busy:
on a shared machine the CPU time is the steadier figure, and CPU / 2 the wall time two free
cores would need at best). The load average before and after is part of the output.

    python bench/bench_physical_fast.py [--seconds S] [--rounds R] [--variants N] [--tune]

Targets (issue 26): >= 100x real time per core; the tune <= 60 s on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

from jointlab.experiments import build_cases
from jointlab.experiments.hydraulic_common import build_plant, controller
from jointlab.fast import physical as fp
from jointlab.fast import prepare
from jointlab.signals import StartState
from jointlab.simulate import simulate
from jointlab.trajectories import Steps

TUNE = ["tune", "hyd-step", "--set", "plant=hydraulic-physical", "--spec", "t90_s<=0.08",
        "--spec", "overshoot<=0.02", "--spec", "stiffness_nm_per_rad>=3000", "--perturb",
        "mass_scale=0.1"]


def _loop(seconds: float):
    p = build_cases("hyd-step", {"plant": "hydraulic-physical"}).params
    n = max(1, int(round(seconds)))
    ref = Steps(tuple(float(k) for k in range(n)), tuple(0.5 + 0.1 * (k % 2) for k in range(n)))
    return lambda: (build_plant(p), controller(p, position=True), ref, float(seconds),
                    None, StartState(0.5, 0.0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds a run")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (best of)")
    ap.add_argument("--variants", type=int, default=64, help="hyd-step variants in run_batch")
    ap.add_argument("--tune", action="store_true", help="also time the README's tune")
    args = ap.parse_args()
    out: dict = {"load_before": os.getloadavg(), "simulated_s": args.seconds}
    mk = _loop(args.seconds)
    t0 = time.perf_counter()
    ref_log = simulate(*mk())
    py_wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    (fast_log,) = fp.run_jobs([prepare(*mk())])  # compiles, or loads numba's cache
    out["first_compiled_call_s"] = time.perf_counter() - t0
    out["bit_identical"] = bool(ref_log.names == fast_log.names and all(
        np.array_equal(ref_log[k], fast_log[k]) for k in ref_log.names))
    kern_wall = kern_cpu = whole = 1e9
    for _ in range(args.rounds):
        t0 = time.perf_counter()
        simulate(*mk())
        py_wall = min(py_wall, time.perf_counter() - t0)
        t0 = time.perf_counter()
        job = prepare(*mk())
        t1, c1 = time.perf_counter(), time.process_time()
        fp.run_jobs([job])
        kern_wall = min(kern_wall, time.perf_counter() - t1)
        kern_cpu = min(kern_cpu, time.process_time() - c1)
        whole = min(whole, time.perf_counter() - t0)
    s = args.seconds
    out.update({
        "python_simulate_wall_s": py_wall, "python_simulate_x_real_time": s / py_wall,
        "compiled_kernel_wall_s": kern_wall, "compiled_x_real_time": s / kern_wall,
        "compiled_x_real_time_per_core_cpu": s / kern_cpu,
        "compiled_whole_call_wall_s": whole, "compiled_whole_x_real_time": s / whole,
        "compiled_over_python": py_wall / kern_wall,
        "compiled_whole_over_python": py_wall / whole,
        "us_per_period_compiled": kern_wall / (s * 1e3) * 1e6,
    })
    from jointlab.batch import run_batch
    from jointlab.design import margins

    rng = np.random.default_rng(0)
    variants = [{"plant": "hydraulic-physical", "k_pos": float(rng.uniform(3000, 12000)),
                 "k_vel": float(rng.uniform(150, 400))} for _ in range(args.variants)]
    with margins.disabled():
        run_batch("hyd-step", variants[:2])
        t0 = time.perf_counter()
        df = run_batch("hyd-step", variants)
        bw = time.perf_counter() - t0
    out.update({"batch_variants": args.variants, "batch_wall_s": bw,
                "batch_all_compiled": bool(df["fast"].all()),
                "batch_simulated_s_per_wall_s": args.variants * 2.4 / bw})
    if args.tune:
        import resource

        la = os.getloadavg()
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "jointlab.cli", *TUNE, "--json"],
                           capture_output=True, text=True)
        out["tune_wall_s"] = time.perf_counter() - t0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        out["tune_cpu_s"] = cpu
        out["tune_cores_used"] = cpu / out["tune_wall_s"]
        out["tune_load_before_after"] = [la, os.getloadavg()]
        try:
            doc = json.loads(r.stdout)
        except ValueError:
            out["tune_error"] = r.stderr[-300:]
        else:
            out["tune_in_process_wall_s"] = doc["wall_s"]
            out["tune_evaluations"] = doc["evaluations"]
            out["tune_gains"] = doc["values"]
    out["load_after"] = os.getloadavg()
    out["targets"] = {"x_real_time_per_core": 100.0, "tune_s_on_2_cores": 60.0}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
