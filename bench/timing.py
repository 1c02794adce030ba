"""What the bench scripts share: the least wall time of repeated calls."""

from __future__ import annotations

import math
import time
from collections.abc import Callable


def best(fn: Callable[[], object], repeat: int) -> float:
    """Least wall time [s] of ``repeat`` calls of ``fn``."""
    least = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        least = min(least, time.perf_counter() - t)
    return least
