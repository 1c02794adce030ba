"""Speed of the Python limb loop: armar6-arm, 8 electric actuators in the loop, chain gravity
compensation in each joint's LLTC (arm-gravity-hold's stack), and where the time goes.

    python bench/bench_limb.py [seconds]

Prints the real-time factor (simulated s / wall s) and the share of the wall time of the
plant (actuator cores, MuJoCo), the controller (8 LLTC blocks, Pinocchio's g(q)) and the loop.
"""

from __future__ import annotations

import cProfile
import pstats
import re
import sys
import time

from jointlab.experiments import build_cases, simulate_case


def main(seconds: float = 2.0) -> None:
    built = build_cases("arm-gravity-hold", {"n_configs": 1, "settle_s": 0.0,
                                             "hold_s": seconds})
    case = built.cases[0]
    simulate_case(case)  # warm-up (imports, first calls)
    t0 = time.perf_counter()
    simulate_case(case)
    wall = time.perf_counter() - t0
    print(f"armar6-arm, {case.plant.n} joints, plant period {case.plant.dt * 1e3:g} ms, "
          f"{case.plant.n_sub} MuJoCo sub-steps: {seconds:g} s simulated in {wall:.2f} s "
          f"= {seconds / wall:.1f}x real time")
    prof = cProfile.Profile()
    prof.runcall(simulate_case, case)
    st = pstats.Stats(prof)
    total = sum(v[2] for v in st.stats.values())  # type: ignore[attr-defined]
    groups = {"plant step (all)": "chain.py:.*\\(step\\)",
              "  actuator cores": "electric.py:.*(actuator_substep|link_friction|sensor_update)",
              "  mj_step": "mj_step",
              "controller (all)": "limbs/control.py:.*\\(step\\)",
              "  LLTC blocks": "lltc.py:.*\\(update\\)",
              "  Pinocchio g(q)": "model.py:.*\\(gravity\\)"}
    for name, pat in groups.items():
        cum = max((v[3] for k, v in st.stats.items()  # type: ignore[attr-defined]
                   if re.search(pat, f"{k[0]}:{k[1]}({k[2]})")), default=0.0)
        print(f"{name:22s} {cum:6.2f} s cumulative ({100 * cum / max(total, 1e-9):4.0f} % of "
              f"the profiled self time total)")
    st.sort_stats("tottime").print_stats(8)


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 2.0)
