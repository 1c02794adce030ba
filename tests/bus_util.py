"""Helpers of the CAN bus tests (no tests here)."""

from __future__ import annotations

from collections.abc import Callable

from jointlab import experiments
from jointlab.experiments import simulate_case


def hyd_case(i: int = 0):
    """hyd-step's case ``i`` as built by default."""
    return experiments.build_cases("hyd-step", {}).cases[i]


def through_the_bus(name: str, sets: dict | None, open_driver: Callable) -> tuple:
    """Experiment ``name`` simulated and run on the lockstep bus, each case through the
    driver ``open_driver(case)`` opens (a simulated device of its own): (the built
    experiment, the simulation's metrics, the bus run's metrics); a run the driver stops
    fails."""
    from jointlab.hw.bus_sim import run_lockstep

    built = experiments.build_cases(name, sets or {})
    sim = built.experiment.metrics(built.params,
                                   {c.label: simulate_case(c) for c in built.cases})
    logs = {}
    for c in experiments.build_cases(name, sets or {}).cases:
        log, rep = run_lockstep(c, open_driver(c))
        assert not rep["stopped"], rep["reason"]
        logs[c.label] = log
    return built, sim, built.experiment.metrics(built.params, logs)
