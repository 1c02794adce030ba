"""Cost of the loop margins: python-control vs jointlab's own numerics, and a Monte Carlo
with and without them. Prints JSON.

    python bench/bench_margins.py [--variants 200] [--samples 2000] [--repeats 3]

1. per variant: ``loop_margins_control`` (python-control's ``stability_margins``, how the
   margins were computed before) and ``loop_margins`` (ours) on the same hyd-step variants
   of the README's Monte Carlo (plant, controller and linear model included), side by side;
   the largest difference of each margin between them;
2. the README's Monte Carlo (``--perturb mass_scale=0.2 --perturb leakage_scale=0.5
   --perturb valve_gain_scale=0.3 --seed 1``), ``--samples`` variants, through ``run_batch``
   in this process (one core) and through ``run_sweep`` (local backend, 2 workers), with and
   without margins: best of ``--repeats``, and the ratio.
"""

from __future__ import annotations

import argparse
import json
import math
import os

from timing import best  # bench/timing.py (this script's folder is on the path)

MC = ["mass_scale=0.2", "leakage_scale=0.5", "valve_gain_scale=0.3"]



def per_variant(n: int, repeats: int) -> dict:
    import jointlab.experiments.hydraulic  # noqa: F401
    from jointlab import experiments
    from jointlab.design import margins
    from jointlab.experiments.hydraulic_common import build_plant, controller
    from jointlab.sweep import build_variants

    exp = experiments.get("hyd-step")
    variants, _ = build_variants("hyd-step", perturb=MC, samples=n, seed=1)
    params = [exp.resolve(v) for v in variants]

    def run(fn):
        return [fn(build_plant(p), controller(p, position=True), p["start_rad"])
                for p in params]

    t_ctl = best(lambda: run(margins.loop_margins_control), 1)
    t_new = best(lambda: run(margins.loop_margins), repeats)
    ref, ours = run(margins.loop_margins_control), run(margins.loop_margins)
    dev: dict[str, dict] = {}
    for k in margins.KEYS:
        da = dr = 0.0
        same_kind = True
        for a, b in zip(ours, ref, strict=True):
            x, y = a[k], b[k]
            if math.isfinite(x) and math.isfinite(y):
                da = max(da, abs(x - y))
                dr = max(dr, abs(x - y) / max(abs(y), 1e-300))
            elif not (x == y or (math.isnan(x) and math.isnan(y))):
                same_kind = False
        dev[k] = {"max_abs": da, "max_rel": dr, "same_inf_nan": same_kind}
    return {"variants": n, "python_control_ms": 1e3 * t_ctl / n,
            "jointlab_ms": 1e3 * t_new / n, "speedup": t_ctl / t_new,
            "deviation_vs_python_control": dev}


def sweep(samples: int, repeats: int) -> dict:
    from jointlab.batch import run_batch
    from jointlab.sweep import build_variants, run_sweep

    variants, keys = build_variants("hyd-step", perturb=MC, samples=samples, seed=1)
    run_batch("hyd-step", variants[:64], keys=keys)  # compile / warm up
    out: dict = {"samples": samples}
    for label, fn in (("run_batch", lambda m: run_batch("hyd-step", variants, margins=m,
                                                        keys=keys)),
                      ("run_sweep_local", lambda m: run_sweep("hyd-step", variants,
                                                              margins=m, keys=keys))):
        t_off = best(lambda fn=fn: fn(False), repeats)
        t_on = best(lambda fn=fn: fn(True), repeats)
        out[label] = {"without_margins_s": t_off, "with_margins_s": t_on,
                      "ratio": t_on / t_off}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", type=int, default=200)
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    load0 = os.getloadavg()[0]
    res = {"per_variant": per_variant(a.variants, a.repeats),
           "monte_carlo": sweep(a.samples, a.repeats),
           "load_average": [load0, os.getloadavg()[0]]}
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
