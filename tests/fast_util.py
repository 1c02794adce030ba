"""Helper for the compiled-path tests (no tests here)."""

from __future__ import annotations

import numpy as np

from jointlab import experiments
from jointlab.experiments import simulate_case
from jointlab.fast import simulate_fast


def fast_logs_equal_simulate(name: str, sets: dict) -> list:
    """Each case of experiment ``name`` (with ``sets``) through ``simulate`` and through
    ``simulate_fast``: the same columns and meta, every column within 1e-12 (relative, floor
    1). Returns the compiled Logs."""
    logs = []
    for a_case, b_case in zip(experiments.build_cases(name, sets).cases,
                              experiments.build_cases(name, sets).cases, strict=True):
        a = simulate_case(a_case)
        b = simulate_fast(b_case.plant, b_case.controller, b_case.reference, b_case.duration,
                          b_case.disturbance, b_case.x0, b_case.control_period, b_case.seed,
                          {"case": b_case.label})
        assert a.names == b.names and a.meta == b.meta
        for k in a.names:
            tol = 1e-12 * max(1.0, float(np.abs(a[k]).max()))
            assert np.max(np.abs(a[k] - b[k])) <= tol, k
        logs.append(b)
    return logs
