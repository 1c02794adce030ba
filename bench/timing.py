"""What the bench scripts share: the least time of repeated calls."""

from __future__ import annotations

import math
import time
from collections.abc import Callable


def best(fn: Callable[[], object], repeat: int,
         clock: Callable[[], float] = time.perf_counter) -> float:
    """Least time [s] of ``repeat`` calls of ``fn`` on ``clock`` (wall time by default;
    ``time.process_time``: this process's CPU time)."""
    least = math.inf
    for _ in range(repeat):
        t = clock()
        fn()
        least = min(least, clock() - t)
    return least
