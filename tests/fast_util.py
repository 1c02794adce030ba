"""Helper for the compiled-path tests (no tests here)."""

from __future__ import annotations

import numpy as np

from jointlab import experiments
from jointlab.experiments import simulate_case
from jointlab.fast import simulate_fast


def fast_log_pairs(name: str, sets: dict, rel: float = 1e-12) -> list:
    """Each case of experiment ``name`` (with ``sets``) through ``simulate`` and through
    ``simulate_fast``: the same columns and meta, every column within ``rel`` (relative,
    floor 1; 0: bit for bit). Returns the (simulate, compiled) Log pairs."""
    pairs = []
    for a_case, b_case in zip(experiments.build_cases(name, sets).cases,
                              experiments.build_cases(name, sets).cases, strict=True):
        a = simulate_case(a_case)
        b = simulate_fast(b_case.plant, b_case.controller, b_case.reference, b_case.duration,
                          b_case.disturbance, b_case.x0, b_case.control_period, b_case.seed,
                          {"case": b_case.label})
        assert a.names == b.names and a.meta == b.meta
        for k in a.names:
            if rel == 0:
                assert np.array_equal(a[k], b[k]), (name, sets, k)
            else:
                tol = rel * max(1.0, float(np.abs(a[k]).max()))
                assert np.max(np.abs(a[k] - b[k])) <= tol, k
        pairs.append((a, b))
    return pairs


def fast_logs_equal_simulate(name: str, sets: dict) -> list:
    """The compiled Logs of ``fast_log_pairs`` (every column within 1e-12, relative)."""
    return [b for _a, b in fast_log_pairs(name, sets)]


def limb_python(case):
    """A limb case through the Python limb loop."""
    from jointlab.limbs.loop import simulate_limb

    return simulate_limb(case.plant, case.controller, case.reference, case.duration,
                         disturbance=case.disturbance, x0=case.x0, seed=case.seed,
                         control_period=case.control_period, meta={"case": case.label})


def limb_compiled(case):
    """A limb case through the compiled limb kernel (it must take it)."""
    from jointlab.fast import limb_loop as ll
    from jointlab.fast import prepare, run_jobs

    job = prepare(case.plant, case.controller, case.reference, case.duration, case.disturbance,
                  case.x0, case.control_period, case.seed, {"case": case.label})
    assert isinstance(job, ll.LimbJob)
    (res,) = run_jobs([job])
    return res
