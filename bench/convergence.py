"""The convergence table: each experiment's metrics at the default integration step and at
``substep_scale=4`` (docs/convergence.md; the rule: ``jointlab.convergence``).

    python bench/convergence.py                 # every case of CASES, a markdown table
    python bench/convergence.py arm-tbvc-contact hyd-step:plant=hydraulic-physical
    python bench/convergence.py --json OUT.json # the numbers too

A case is ``EXPERIMENT[:KEY=VALUE,...]``. Each line of the table: the metrics that break
the rule (|coarse - fine| > max(1 % |fine|, floor)), or the largest relative move of the
metrics above their floors. Exit code 1 when a case breaks the rule.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

#: every experiment on the plant whose integration it checks: the hydraulic ones on the
#: physical plant (the paper plants are the identified discrete map, exact at their period),
#: the electric ones on the elbow, the limb ones on both shipped robots
CASES = (
    "hyd-backdrive-slow:plant=hydraulic-physical",
    "hyd-backdrive-fast:plant=hydraulic-physical",
    "hyd-gravity-hold:plant=hydraulic-physical",
    "hyd-drop:plant=hydraulic-physical",
    "hyd-drop-ff:plant=hydraulic-physical",
    "hyd-push:plant=hydraulic-physical",
    "hyd-hard-stop:plant=hydraulic-physical",
    "hyd-stiffness:plant=hydraulic-physical",
    "hyd-step:plant=hydraulic-physical",
    "hyd-quintic:plant=hydraulic-physical",
    "ident-valve:plant=hydraulic-physical",
    "ident-torque:plant=hydraulic-physical",
    "ident-holds:plant=hydraulic-physical",
    "ident-drop:plant=hydraulic-physical",
    "hyd-bode",
    "tbvc-velocity",
    "tbvc-torque",
    "tbvc-session",
    "tbvc-naive-vs-proposed",
    "ident-elec-sweep",
    "ident-elec-multisine",
    "ident-elec",
    "arm-gravity-hold",
    "arm-gravity-hold:robot=sarcos-leg",
    "arm-tbvc-contact",
    "arm-backdrive",
    "arm-active-damping",
    "leg-stiffness",
    "leg-quintic",
)


def parse_case(case: str) -> tuple[str, dict[str, str]]:
    """``EXPERIMENT[:KEY=VALUE,...]`` -> (name, sets)."""
    name, _, rest = case.partition(":")
    sets = dict(kv.split("=", 1) for kv in rest.split(",") if kv)
    return name, sets


def run_pair(name: str, sets: dict, finer: int) -> tuple[dict, dict, float]:
    """The numeric metrics at the default step and at substep_scale=finer, and the wall
    time [s] of both runs."""
    from jointlab.experiments import run_experiment

    t0 = time.perf_counter()
    out = []
    for scale in (1, finer):
        res = run_experiment(name, {**sets, "substep_scale": str(scale)}, plots=False)
        out.append({k: float(v) for k, v in res.metrics.items()
                    if isinstance(v, int | float) and not isinstance(v, bool)})
    return out[0], out[1], time.perf_counter() - t0


def worst(coarse: dict, fine: dict) -> tuple[str, float]:
    """The metric above its floor with the largest relative move, and that move [-]
    (wall-clock metrics left out, as ``compare`` leaves them)."""
    from jointlab.convergence import WALL_CLOCK, metric_floor

    best, rel = "", 0.0
    for k, b in fine.items():
        a = coarse.get(k, math.nan)
        if k in WALL_CLOCK:
            continue
        if not (math.isfinite(a) and math.isfinite(b)):
            continue
        d = abs(a - b)
        if d <= metric_floor(k):
            continue
        r = d / max(abs(b), 1e-300)
        if r > rel:
            best, rel = k, r
    return best, rel


def main(argv: list[str] | None = None) -> int:
    from jointlab.convergence import FINER, compare

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", help="EXPERIMENT[:KEY=VALUE,...] (default: CASES)")
    ap.add_argument("--json", help="write every case's metrics here")
    ap.add_argument("--finer", type=int, default=FINER)
    a = ap.parse_args(argv)
    rows, data, bad = [], {}, 0
    print("| case | metrics | break the rule | largest move above the floor | wall [s] |")
    print("|---|---|---|---|---|")
    for case in a.cases or CASES:
        name, sets = parse_case(case)
        coarse, fine, wall = run_pair(name, sets, a.finer)
        broken = compare(coarse, fine)
        bad += bool(broken)
        k, rel = worst(coarse, fine)
        br = "; ".join(f"{m}: {c:.6g} vs {f:.6g}" for m, (c, f) in broken.items()) or "none"
        mv = f"{k}: {coarse[k]:.6g} vs {fine[k]:.6g} ({100 * rel:.2f} %)" if k else "-"
        line = f"| {case} | {len(fine)} | {br} | {mv} | {wall:.1f} |"
        print(line, flush=True)
        rows.append(line)
        data[case] = {"default": coarse, f"x{a.finer}": fine}
    if a.json:
        with open(a.json, "w") as f:
            json.dump(data, f, indent=1)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
