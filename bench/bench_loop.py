"""Benchmark: the 1 kHz loop's lateness beside a plain busy-wait loop, and the controller's
compute time per cycle. Prints one JSON object.

Both loops run on this machine in the same run, in alternating blocks of up to 5 s (so load
from other processes falls on both alike), ``--seconds`` each (default 60):

* busy-wait: absolute 1 ms deadlines, pure spin on ``time.perf_counter``, no work: the best
  timing this interpreter and machine give;
* jointlab: ``run_loop`` (sleep then short spin, safety monitor, log rows to an MCAP writer
  thread) running hyd-step's controller (P-V position loop, gravity model, torque servo, K_od)
  on the in-process hydraulic plant, holding 0.5 rad.

With ``--rt-priority N`` (and/or ``--cpu LIST``, ``--lock-memory``) a third loop joins the
blocks: the same jointlab run with its thread SCHED_FIFO at N, pinned, memory locked.

Lateness is wake-up minus deadline [s]. ``ratio`` is jointlab / busy-wait per percentile:
this VM is shared and noisy, so the ratios are the comparable numbers, not the absolutes.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from jointlab import experiments
from jointlab.cli.args import cpu_list
from jointlab.hw.driver import InProcessDriver
from jointlab.hw.loop import next_cycle, percentiles
from jointlab.hw.runner import run_case
from jointlab.trajectories import Hold


def busy_wait_block(seconds: float, period: float = 1e-3) -> tuple[np.ndarray, int, int]:
    """Lateness [s] of a pure spin loop on absolute deadlines, with the same policy as
    ``run_loop`` (a deadline already passed is skipped, not run late); overruns, skips."""
    n = int(round(seconds / period))
    late = np.full(n, np.nan)
    overruns = skipped = 0
    gc.disable()
    t0 = time.perf_counter() + period
    k = 0
    try:
        while k < n:
            deadline = t0 + k * period
            now = time.perf_counter()
            while now < deadline:
                now = time.perf_counter()
            late[k] = now - deadline
            k, over, skip = next_cycle(k, time.perf_counter(), t0, period, n)
            overruns += over
            skipped += skip
    finally:
        gc.enable()
    return late[np.isfinite(late)], overruns, skipped


def jointlab_block(seconds: float, log_dir: Path, realtime: dict | None = None):
    """One run of hyd-step's controller holding 0.5 rad on the in-process joint (realtime:
    ``LoopConfig``'s rt_priority / cpus / lock_memory)."""
    case = experiments.build_cases("hyd-step").cases[0]
    case = type(case)(**{**case.__dict__, "reference": Hold(0.5), "duration": seconds})
    res = run_case(case, InProcessDriver(case.plant), seconds,
                   mcap_path=log_dir / "bench.mcap", realtime=realtime)
    lg = res.log
    live = (lg["fresh"] == 1) & (lg["stopped"] == 0)
    return res, lg["lateness_s"], lg["compute_s"][live]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="seconds of each loop")
    ap.add_argument("--rt-priority", type=int, default=0, help="also run with SCHED_FIFO N")
    ap.add_argument("--cpu", type=cpu_list, default=(),
                    help="... pinned to these CPUs (e.g. 1 or 0,1)")
    ap.add_argument("--lock-memory", action="store_true", help="... with mlockall")
    args = ap.parse_args(argv)
    rt = {"rt_priority": args.rt_priority, "cpus": args.cpu, "lock_memory": args.lock_memory}
    with_rt = bool(args.rt_priority or args.cpu or args.lock_memory)
    if not (math.isfinite(args.seconds) and 0.1 <= args.seconds <= 3600):
        ap.error("--seconds must be in [0.1, 3600]")
    block = min(5.0, args.seconds)
    n_blocks = max(1, int(round(args.seconds / block)))
    busy, ours, comp, rt_late, rt_comp = [], [], [], [], []
    rt_over = rt_skip = rt_cycles = 0
    busy_over = busy_skip = our_over = our_skip = cycles = dropped = 0
    stops: list[str] = []
    with tempfile.TemporaryDirectory() as d:
        for _ in range(n_blocks):
            late, ov, sk = busy_wait_block(block)
            busy.append(late)
            busy_over += ov
            busy_skip += sk
            res, late, c = jointlab_block(block, Path(d))
            ours.append(late)
            comp.append(c)
            our_over += res.overruns
            our_skip += res.skipped
            cycles += res.cycles
            dropped += (res.logger or {}).get("rows_dropped", 0)
            if res.stopped:
                stops.append(res.reason)
            if with_rt:
                res, late, c = jointlab_block(block, Path(d), rt)
                rt_late.append(late)
                rt_comp.append(c)
                rt_over += res.overruns
                rt_skip += res.skipped
                rt_cycles += res.cycles
                thread = res.realtime
                if res.stopped:
                    stops.append(res.reason)
    b, o = percentiles(np.concatenate(busy)), percentiles(np.concatenate(ours))
    out = {
        "benchmark": "loop", "seconds_each": n_blocks * block, "period_s": 1e-3,
        "cpus": os.cpu_count(), "load_avg_1min": os.getloadavg()[0],
        "python": sys.version.split()[0],
        "busy_wait": {"lateness": b, "overruns": busy_over, "skipped_cycles": busy_skip},
        "jointlab": {"lateness": o, "overruns": our_over, "skipped_cycles": our_skip,
                     "cycles": cycles, "log_rows_dropped": dropped, "safety_stops": stops,
                     "compute": percentiles(np.concatenate(comp))},
        "ratio_jointlab_over_busy_wait": {k: (o[k] / b[k] if b[k] > 0 else None) for k in b},
        "skipped_fraction": {"busy_wait": busy_skip / (busy_skip + sum(map(len, busy))),
                             "jointlab": our_skip / (our_skip + cycles)},
    }
    if with_rt:
        r = percentiles(np.concatenate(rt_late))
        out["jointlab_realtime"] = {
            "thread": thread, "lateness": r, "overruns": rt_over, "skipped_cycles": rt_skip,
            "cycles": rt_cycles, "compute": percentiles(np.concatenate(rt_comp)),
            "skipped_fraction": rt_skip / (rt_skip + rt_cycles)}
        out["ratio_realtime_over_default"] = {k: (r[k] / o[k] if o[k] > 0 else None) for k in o}
        out["ratio_realtime_over_busy_wait"] = {k: (r[k] / b[k] if b[k] > 0 else None)
                                                for k in b}
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
