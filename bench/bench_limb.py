"""Speed of the Python limb loop: armar6-arm, 8 electric actuators in the loop, chain gravity
compensation in each joint's LLTC (arm-gravity-hold's stack), and where the time goes.

    python bench/bench_limb.py [seconds] [--baseline CHECKOUT] [--repeat N]

Prints the real-time factor (simulated s / wall s, best of N runs) of this tree's loop, of
the same loop with the controller's per-joint path (``LimbController(vectorised=False)``),
and, with ``--baseline``, of another checkout's code (e.g. main's worktree) run in a
subprocess, the runs interleaved so that the machine's load hits them alike; then the share
of the wall time of the plant (actuator cores, MuJoCo), the controller (the joints' torque
loops, Pinocchio's g(q)) and the loop.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import os
import pstats
import re
import subprocess
import sys
import time


def _case(seconds: float, vectorised: bool = True):
    from jointlab.experiments import build_cases

    case = build_cases("arm-gravity-hold", {"n_configs": 1, "settle_s": 0.0,
                                            "hold_s": seconds}).cases[0]
    if not vectorised:
        ctrl = case.controller
        case = dataclasses.replace(case, controller=type(ctrl)(ctrl.joints, ctrl.terms,
                                                               vectorised=False))
    return case


def wall_s(case) -> float:
    """Wall time [s] of one run of ``case`` (after a warm-up run)."""
    from jointlab.experiments import simulate_case

    t0 = time.perf_counter()
    simulate_case(case)
    return time.perf_counter() - t0


def _baseline_rtf(checkout: str, seconds: float) -> float:
    env = {**os.environ, "PYTHONPATH": os.path.abspath(checkout)}
    out = subprocess.run([sys.executable, __file__, str(seconds), "--time-only"], env=env,
                         capture_output=True, text=True, check=True).stdout
    return float(out.split()[-1])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("seconds", nargs="?", type=float, default=2.0)
    ap.add_argument("--baseline", default=None, help="a checkout whose jointlab to time too")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--time-only", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    from jointlab.experiments import simulate_case

    case = _case(a.seconds)
    simulate_case(case)  # warm-up (imports, numba's cache, first calls)
    if a.time_only:  # the baseline's subprocess: its own best real-time factor
        print(a.seconds / min(wall_s(case) for _ in range(a.repeat)))
        return
    rows: dict[str, list[float]] = {"this tree": [], "per-joint controller": []}
    if a.baseline:
        rows["baseline"] = []
    per_joint = _case(a.seconds, vectorised=False)
    simulate_case(per_joint)
    for _ in range(a.repeat):
        rows["this tree"].append(a.seconds / wall_s(case))
        rows["per-joint controller"].append(a.seconds / wall_s(per_joint))
        if a.baseline:
            rows["baseline"].append(_baseline_rtf(a.baseline, a.seconds))
    print(f"armar6-arm, {case.plant.n} joints, plant period {case.plant.dt * 1e3:g} ms, "
          f"{case.plant.n_sub} MuJoCo sub-steps, {a.seconds:g} s simulated, best of "
          f"{a.repeat}:")
    for name, v in rows.items():
        print(f"  {name:22s} real_time_factor {max(v):6.1f}x  (runs: "
              f"{', '.join(f'{x:.1f}' for x in v)})")
    prof = cProfile.Profile()
    prof.runcall(simulate_case, case)
    st = pstats.Stats(prof)
    total = sum(v[2] for v in st.stats.values())  # type: ignore[attr-defined]
    groups = {"plant step (all)": "chain.py:.*\\(step\\)",
              "  actuator sub-steps": "dynamics/joints.py:.*(electric_substep|sensor_updates)",
              "  mj_step": "mj_step",
              "controller (all)": "limbs/control.py:.*\\(step\\)",
              "  torque loops": "(vector.py:.*\\(step\\)|lltc.py:.*\\(update\\))",
              "    compiled LLTC": "dynamics/joints.py:.*lltc_joints",
              "  Pinocchio g(q)": "model.py:.*\\(gravity\\)",
              "loop (all)": "loop.py:.*simulate_limb"}
    for name, pat in groups.items():
        cum = max((v[3] for k, v in st.stats.items()  # type: ignore[attr-defined]
                   if re.search(pat, f"{k[0]}:{k[1]}({k[2]})")), default=0.0)
        print(f"{name:22s} {cum:6.3f} s cumulative ({100 * cum / max(total, 1e-9):4.0f} % of "
              f"the profiled self time total)")
    st.sort_stats("tottime").print_stats(8)


if __name__ == "__main__":
    main()
