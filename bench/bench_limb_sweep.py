"""A Monte Carlo of arm runs through the sweep (issue 15.3): wall time and where it goes.

    python bench/bench_limb_sweep.py [--samples N] [--workers W] [--breakdown V] [--json OUT]

``jointlab sweep arm-tbvc-contact --perturb mass_scale=0.2 --perturb kd_max=0.25 --samples N
--set contact_s=1.5 --set rest_s=0.5 --set kd_max=20 --no-margins --workers W`` (2 s runs:
every claim holds at nominal with these keys, docs/speed.md; the true link masses +-20 %
and TBVC's k_d cap +-25 %), timed from the call to the
written table (``jointlab.cli.main``: the variants, the backend's processes, the table,
histograms, summary). Default N = 10,000 on 2 local workers.

Then, in this process, the per-variant breakdown over ``--breakdown`` variants (default 100)
of the same sweep: ``build_cases`` (plant, controller, hand), ``prepare`` (the kernel's
arguments, the reference sampled, the sensor noise drawn), ``kernel`` (``run_limb``,
writing into the Log's rows), ``log`` (``block_log``: the Log around them), ``metrics``
(the experiment's metrics) and ``row`` (the table row with its claims) [ms per variant];
``python``: all of it but the kernel.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

NAME = "arm-tbvc-contact"
#: 2 s runs whose claims hold at nominal (docs/speed.md, "Limb batches and sweeps")
SETS = {"contact_s": 1.5, "rest_s": 0.5, "kd_max": 20.0}
PERTURB = {"mass_scale": 0.2, "kd_max": 0.25}


def sweep_argv(samples: int, workers: int, out: Path) -> list[str]:
    """The sweep's command line (after ``jointlab``)."""
    argv = ["sweep", NAME, "--samples", str(samples), "--workers", str(workers),
            "--no-margins", "--out", str(out), "-q"]
    for k, f in PERTURB.items():
        argv += ["--perturb", f"{k}={f:g}"]
    for k, v in SETS.items():
        argv += ["--set", f"{k}={v:g}"]
    return argv


def whole(samples: int, workers: int) -> dict:
    """The sweep through the CLI: wall time [s] from the call to the written table."""
    import pandas as pd

    from jointlab.cli import main

    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "mc"
        t0 = time.perf_counter()
        rc = main(sweep_argv(samples, workers, out))
        wall = time.perf_counter() - t0
        if rc != 0:
            raise SystemExit(f"the sweep failed (exit {rc})")
        df = pd.read_parquet(out / "results.parquet")
        s = json.loads((out / "summary.json").read_text())
    return {"variants": len(df), "workers": workers, "wall_s": wall,
            "sweep_wall_s": s["wall_s"], "variants_per_s": len(df) / wall,
            "fast_fraction": float(df["fast"].mean()),
            "diverged": int(df["diverged"].sum()),
            "claims_hold_fraction": float(df["claims_hold"].mean())}


def breakdown(n: int) -> dict:
    """Per-variant time [ms] of each stage of ``run_batch``'s compiled path, one process."""
    import numba

    from jointlab import batch, experiments
    from jointlab.fast import limb_loop
    from jointlab.limbs.loop import block_log, log_block
    from jointlab.sweep import build_variants

    numba.set_num_threads(1)
    variants, keys = build_variants(NAME, perturb=[f"{k}={f:g}" for k, f in PERTURB.items()],
                                    samples=n + 2, seed=1,
                                    sets=SETS)
    stages = ("build_cases", "prepare", "kernel", "log", "metrics", "row")
    acc = dict.fromkeys(stages, 0.0)
    for i, v in enumerate(variants):
        tick = [time.perf_counter()]
        built = experiments.build_cases(NAME, v)
        tick.append(time.perf_counter())
        jobs = [limb_loop.prepare(c.plant, c.controller, c.reference, c.duration,
                                  c.disturbance, c.x0, c.control_period, c.seed,
                                  {"case": c.label}) for c in built.cases]
        tick.append(time.perf_counter())
        blocks = []
        for j in jobs:  # run_job's steps, timed apart (the kernel writes the Log's rows)
            block, out, crow = log_block(j.plant.n, j.t.size)
            if limb_loop.run_limb(*j.args, out, crow, np.zeros(2)) != limb_loop.OK:
                raise SystemExit("a breakdown variant left the kernel's path")
            blocks.append(block)
        tick.append(time.perf_counter())
        logs = {c.label: block_log(j.plant, j.t, j.period, j.ref, block, j.meta)
                for c, j, block in zip(built.cases, jobs, blocks, strict=True)}
        tick.append(time.perf_counter())
        m = built.metrics(logs)
        tick.append(time.perf_counter())
        batch._row(NAME, i, keys, built.params, m, "", False, True)
        tick.append(time.perf_counter())
        if i >= 2:  # the first two warm the caches (compiles, robot, MuJoCo model)
            for s, a, b in zip(stages, tick, tick[1:], strict=False):
                acc[s] += b - a
    per = {f"{s}_ms": 1e3 * acc[s] / n for s in stages}
    per["total_ms"] = sum(per.values())
    per["python_ms"] = per["total_ms"] - per["kernel_ms"]  # all but the kernel
    return per


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=10_000, help="Monte Carlo runs (2 s each)")
    ap.add_argument("--workers", type=int, default=2, help="local worker processes")
    ap.add_argument("--breakdown", type=int, default=100,
                    help="variants of the per-stage breakdown (0: none)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    a = ap.parse_args()
    res: dict = {}
    if a.breakdown > 0:
        res["per_variant"] = breakdown(a.breakdown)
        print("per variant, one process [ms]: " + ", ".join(
            f"{k.removesuffix('_ms')} {v:.2f}" for k, v in res["per_variant"].items()))
    if a.samples > 0:
        res["sweep"] = whole(a.samples, a.workers)
        s = res["sweep"]
        print(f"sweep: {s['variants']} arm runs of 2 s on {s['workers']} local workers: "
              f"{s['wall_s']:.1f} s from the call to the table ({s['variants_per_s']:.1f} "
              f"variants/s; the sweep itself {s['sweep_wall_s']:.1f} s); compiled "
              f"{100 * s['fast_fraction']:.1f} %, diverged {s['diverged']}, all claims hold "
              f"in {100 * s['claims_hold_fraction']:.1f} %")
    if a.json is not None:
        a.json.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
