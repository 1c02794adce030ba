"""Benchmark: wall seconds per simulated second of the physical hydraulic plant under the full
controller, beside the paper plant, in one run. Prints one JSON object.

The controller is the hyd-step stack (K_pos = 4500, K_vel = 250, closed-loop gravity
compensation, K_od = 1700 feed-forward into the K_torque = 90 servo) through
``jointlab.simulate`` at 1 kHz, on 0.1 rad steps up and down every second. Each plant runs
``--seconds`` simulated seconds (default 10), in alternating blocks (so load from other
processes falls on both alike), after one warm-up second that also compiles the numba
kernel. Target: the physical plant at least 50x faster than real time.

    python bench/bench_physical.py [--seconds S]
"""

from __future__ import annotations

import argparse
import json
import time

from jointlab.experiments import build_cases
from jointlab.experiments.hydraulic_common import build_plant, controller
from jointlab.signals import StartState
from jointlab.simulate import simulate
from jointlab.trajectories import Steps


def _params(plant: str) -> dict:
    return build_cases("hyd-step", {"plant": plant}).params


def _run(plant_name: str, seconds: float) -> float:
    p = _params(plant_name)
    n = max(1, int(round(seconds)))
    ref = Steps(tuple(float(k) for k in range(n)), tuple(0.5 + 0.1 * (k % 2) for k in range(n)))
    plant, ctl = build_plant(p), controller(p, position=True)
    t0 = time.perf_counter()
    simulate(plant, ctl, ref, float(seconds), x0=StartState(0.5, 0.0))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per plant")
    args = ap.parse_args()
    plants = ("hydraulic-physical", "hydraulic-paper")
    for name in plants:  # warm-up: numba compile or cache load, imports
        _run(name, 1.0)
    wall = dict.fromkeys(plants, 0.0)
    blocks = max(1, int(args.seconds // 2))
    per = args.seconds / blocks
    for _ in range(blocks):
        for name in plants:
            wall[name] += _run(name, per)
    out = {"simulated_s_each": args.seconds, "control_period_s": 1e-3}
    for name in plants:
        w = wall[name] / args.seconds
        key = name.replace("hydraulic-", "").replace("-", "_")
        out[f"{key}_wall_s_per_sim_s"] = w
        out[f"{key}_x_real_time"] = 1.0 / w
    out["physical_over_paper_cost"] = wall["hydraulic-physical"] / wall["hydraulic-paper"]
    out["target_x_real_time"] = 50.0
    out["physical_meets_target"] = out["physical_x_real_time"] >= 50.0
    print(json.dumps(out))


if __name__ == "__main__":
    main()
