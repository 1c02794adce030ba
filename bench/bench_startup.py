"""Start-up time of the command line (issue 23 item 11): ``--help``, ``list``, ``list -v`` and
the common one-line errors, each a fresh interpreter, the median wall time of ``--runs``.

    python bench/bench_startup.py [--runs 7] [--root OTHER_CHECKOUT]

``--root`` times another checkout's code the same way (e.g. the commit before, for a
before/after on the same machine at the same load); the rows alternate between the two so
that a change of load hits both alike. Each row also names the heavy libraries the command
imported (what decides the time: ``python -X importtime -m jointlab.cli list``). The target
is <= 0.5 s on a quiet 2-core machine; the machine's load average is printed with the rows,
since a busy machine stretches every row.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

COMMANDS = (["--help"], ["list"], ["list", "-v"], ["run", "hyd-stpe"],
            ["run", "hyd-step", "--set", "k_poss=1"], ["run", "hyd-step", "--set", "k_pos=abc"],
            ["serve-sim", "--plant", "nope"],
            ["sweep", "hyd-step", "--grid", "badkey=1:2:2", "--out", "unused"])

HEAVY = ("numpy", "scipy", "numba", "mujoco", "pinocchio", "control", "matplotlib", "pandas")

_PROBE = ("import sys, runpy\nsys.argv = ['jointlab', *sys.argv[1:]]\n"
          "try:\n    runpy.run_module('jointlab.cli', run_name='__main__')\n"
          "except SystemExit:\n    pass\n"
          f"print(','.join(m for m in {HEAVY!r} if m in sys.modules), file=sys.stderr)")


def _once(root: Path, argv: list[str]) -> tuple[float, str]:
    env = {**os.environ, "PYTHONPATH": str(root)}
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", _PROBE, *argv], capture_output=True, text=True,
                       env=env, cwd=root)
    dt = time.perf_counter() - t
    return dt, (p.stderr.strip().splitlines() or [""])[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--root", type=Path, default=None, help="another checkout to time too")
    args = ap.parse_args()
    roots = [("this", HERE)] + ([("other", args.root.resolve())] if args.root else [])
    print(f"load average before: {os.getloadavg()[0]:.2f} (cores: {os.cpu_count()})")
    for argv in COMMANDS:
        times: dict[str, list[float]] = {n: [] for n, _ in roots}
        heavy: dict[str, str] = {}
        for _ in range(args.runs):
            for n, r in roots:
                dt, heavy[n] = _once(r, argv)
                times[n].append(dt)
        cells = "   ".join(f"{n}: {statistics.median(times[n]):.2f} s "
                           f"[{heavy[n] or 'no heavy import'}]" for n, _ in roots)
        print(f"jointlab {' '.join(argv):36s} {cells}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
