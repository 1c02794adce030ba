"""The CAN drivers' cost per cycle against their simulated devices, on the lockstep in-process
bus and on python-can's virtual bus with receive threads.

    python bench/bench_bus.py [--cycles 3000]

Each row: one driver ``read`` + ``write`` per cycle (no controller), the device answering in
the same process; the median and p99 of a cycle [us]. On the lockstep bus this is the whole
CAN stack's CPU per cycle (both sides: canopen's SDO / PDO dispatch, the PDO engine, the
plant step); with receive threads it adds the thread hand-offs.
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from jointlab import experiments
from jointlab.hw import canopen_driver, mit_can
from jointlab.hw.sim_cia402 import SimCia402Drive

_n = itertools.count()


def _cycles(drv, n: int) -> np.ndarray:
    drv.start()
    dt = np.empty(n)
    for k in range(n):
        t = time.perf_counter()
        drv.read(2e-4)
        drv.write(0.0)
        dt[k] = time.perf_counter() - t
    drv.stop()
    drv.close()
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cycles", type=int, default=3000)
    a = ap.parse_args()
    case = experiments.build_cases("hyd-step", {}).cases[0]
    rows = []

    def fresh():
        return experiments.build_cases("hyd-step", {}).cases[0]

    c = fresh()
    rows.append(("CiA 402, lockstep bus", _cycles(canopen_driver.driver_for(
        f"canopen://virtual/b{next(_n)}?node=1&sim=1", c), a.cycles)))
    c = fresh()
    rows.append(("MIT, lockstep bus", _cycles(mit_can.driver_for(
        f"mit://virtual/b{next(_n)}?node=1&sim=1", c), a.cycles)))
    import canopen

    ch = f"bench-{next(_n)}"
    dev = canopen.Network()
    dev.connect(interface="virtual", channel=ch)
    sim = SimCia402Drive(case.plant, dev, 1, x0=case.x0)
    drv = canopen_driver.driver_for(f"canopen://virtual/{ch}?node=1", case)
    rows.append(("CiA 402, python-can virtual bus, receive threads", _cycles(drv, a.cycles)))
    sim.close()
    dev.disconnect()
    print(f"{'driver':52s} {'p50 [us]':>9s} {'p99 [us]':>9s}")
    for name, dt in rows:
        print(f"{name:52s} {np.median(dt) * 1e6:9.1f} {np.percentile(dt, 99) * 1e6:9.1f}")


if __name__ == "__main__":
    main()
