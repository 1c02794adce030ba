"""Compiled closed loops (numba) that give the same logs as ``jointlab.simulate``.

``simulate_fast`` is a drop-in for ``simulate`` on the loops it supports (the paper's
hydraulic plants with the hydraulic stack: ``jointlab.fast.hydraulic``; the physical
hydraulic joint under the same stack: ``jointlab.fast.physical``; the ARMAR-6 elbow
with TBVC: ``jointlab.fast.electric``; a limb of electric joints under TBVC or LLTC with chain
gravity, or of hydraulic joints under the paper's torque servo with K_od and the chain
terms: ``jointlab.fast.limb_loop``) and raises ``Unsupported`` otherwise; ``prepare`` +
``run_jobs`` run many loops in parallel.
"""

from __future__ import annotations

import sys
from typing import Any

from jointlab.fast import hydraulic
from jointlab.fast.hydraulic import Job
from jointlab.fast.jobs import Unsupported
from jointlab.simulate import Diverged


def _electric():
    try:
        from jointlab.fast import electric
    except ModuleNotFoundError as e:  # the electric plant or the TBVC laws are not there
        raise Unsupported(f"electric fast path unavailable ({e})") from None
    return electric


def _physical():
    from jointlab.fast import physical

    return physical


def prepare(plant, controller, reference, duration, disturbance=None, x0=None,
            control_period=None, seed=None, meta=None):
    """One loop as arrays (see ``simulate``'s arguments); raises Unsupported for loops the
    compiled paths do not know, JointlabError for bad input."""
    args = (plant, controller, reference, duration, disturbance, x0, control_period, seed, meta)
    if plant.family == "limb":
        from jointlab.fast import limb_loop

        return limb_loop.prepare(*args)
    if plant.family == "electric":
        return _electric().prepare(*args)
    if plant.name == "hydraulic-physical":
        return _physical().prepare(*args)
    return hydraulic.prepare(*args)


def run_jobs(jobs: list) -> list:
    """Run prepared jobs (any mix of families); a Log each, or the Diverged ``simulate``
    would raise."""
    # a limb job exists only once prepare imported limb_loop: no import (its numba cache
    # check) for the single-joint batches
    ll: Any = sys.modules.get("jointlab.fast.limb_loop")
    limb_job = () if ll is None else ll.LimbJob
    ph: Any = sys.modules.get("jointlab.fast.physical")  # (likewise)
    phys_job = () if ph is None else ph.PhysicalJob
    out: list = [None] * len(jobs)
    hyd = [i for i, j in enumerate(jobs) if isinstance(j, Job)]
    limb = [i for i, j in enumerate(jobs) if isinstance(j, limb_job)]
    phys = [i for i, j in enumerate(jobs) if isinstance(j, phys_job)]
    ele = [i for i, j in enumerate(jobs) if not isinstance(j, (Job, limb_job, phys_job))]
    for idx, runner in ((hyd, hydraulic.run_jobs), (ele, lambda js: _electric().run_jobs(js)),
                        (limb, lambda js: ll.run_jobs(js)), (phys, lambda js: ph.run_jobs(js))):
        if idx:
            for i, r in zip(idx, runner([jobs[i] for i in idx]), strict=True):
                out[i] = r
    return out


def simulate_fast(plant, controller, reference, duration, disturbance=None, x0=None,
                  control_period=None, seed=None, meta=None):
    """``jointlab.simulate.simulate`` on a compiled loop: same arguments, same Log, same
    ``Diverged``; raises Unsupported for loops it does not know."""
    (res,) = run_jobs([prepare(plant, controller, reference, duration, disturbance, x0,
                               control_period, seed, meta)])
    if isinstance(res, Diverged):
        raise res
    return res


__all__ = ["Job", "Unsupported", "prepare", "run_jobs", "simulate_fast"]
