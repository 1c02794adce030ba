"""The compiled loop of the physical hydraulic joint (``jointlab.fast.physical``): the Log of
``simulate`` bit for bit, the batch and lanes paths on it."""

import numpy as np
import pytest
from fast_util import fast_log_pairs

from jointlab import experiments
from jointlab.batch import run_batch, run_one_by_one
from jointlab.design import margins
from jointlab.experiments import simulate_case
from jointlab.fast import Unsupported, prepare, simulate_fast
from jointlab.fast import physical as fp
from jointlab.plants import hydraulic_physical_kernel as hpp
from jointlab.plants import hydraulic_physical_linear as hpl
from jointlab.plants import make_plant
from jointlab.signals import StartState
from jointlab.simulate import simulate
from jointlab.trajectories import Hold, Steps

PHYS = {"plant": "hydraulic-physical"}


def _same_logs(name: str, sets: dict) -> list:
    """Each case of ``name`` through ``simulate`` and ``simulate_fast``: the same columns,
    meta and every value bit for bit. Returns the pairs of Logs."""
    return fast_log_pairs(name, sets, rel=0.0)


def test_plant_period_is_compiled_from_the_plant_source_not_copied():
    assert fp.physical_step.py_func.__code__ is hpp.physical_step.__code__
    assert fp.advance.py_func.__code__ is hpp.advance.__code__
    assert fp._rhs.py_func.__code__ is hpp._rhs.py_func.__code__
    assert hpp._physical_step.py_func is hpp.physical_step  # what HydraulicPhysical.step runs
    rhs_globals = fp._rhs.py_func.__globals__
    for f in ("_sqrt_lam", "_beta"):
        assert rhs_globals[f].py_func.__code__ is getattr(hpp, f).py_func.__code__
    assert fp.SIGNAL_COLS == tuple(make_plant("hydraulic-physical").signals())


@pytest.mark.parametrize("name,sets", [
    ("hyd-step", PHYS),  # realistic sensors (the default)
    ("hyd-step", {**PHYS, "sensing": "ideal"}),
    ("hyd-step", {**PHYS, "k_pos": 9000.0, "k_vel": 320.0, "k_torque": 105.0, "k_od": 52.0,
                  "mass_scale": 1.15, "leakage_scale": 0.6}),
    ("hyd-hard-stop", PHYS),  # pushed into the stop
    ("hyd-drop", {**PHYS, "duration_s": 4.0, "release_rad": 1.5}),  # a free swing, no K_od
    ("hyd-push", {**PHYS, "start_rad": 0.9, "sensing": "ideal"}),
    ("hyd-backdrive-fast", PHYS),  # a hand that moves the limb
    ("hyd-quintic", {**PHYS, "substep_scale": 2, "valve_gain_scale": 1.3}),
])
def test_fast_log_equals_simulate_bit_for_bit(name, sets):
    pairs = _same_logs(name, sets)
    b = pairs[-1][1]
    if name == "hyd-hard-stop":
        assert b["tau_stop_nm"].max() > 0 and b["theta"].min() < -0.464  # the stop was hit
    if name == "hyd-drop":
        assert np.ptp(b["theta"]) > 1.0  # it swung down from 1.5 rad
    if name == "hyd-backdrive-fast":
        assert np.abs(b["tau_ext"]).max() > 1.0  # the hand pushed


def test_control_period_multiple_of_plant_period_and_start_state():
    from jointlab.experiments.hydraulic_common import build_plant, controller

    p = experiments.build_cases("hyd-step", PHYS).params
    ref = Steps((0.0, 0.1), (0.2, 0.35))
    kw = dict(duration=0.6, x0=StartState(0.2, 0.3, 40.0), control_period=0.003, seed=7)
    a = simulate(build_plant(p), controller(p, position=True), ref, **kw)
    b = simulate_fast(build_plant(p), controller(p, position=True), ref, **kw)
    assert len(b) == 200 and a.names == b.names
    for k in a.names:
        assert np.array_equal(a[k], b[k]), k


def test_saturated_valve_equals_simulate():
    # a servo gain 40x the paper's: the valve current sits at its rated limit (the plant
    # saturates it; its stops and pressures bound the state, so it does not diverge)
    a, b = _same_logs("hyd-step", {**PHYS, "k_torque": 4000.0})[0]
    ir = make_plant("hydraulic-physical").params.rated_current_a
    assert np.abs(b["valve_current_a"]).max() == ir


def test_noisy_plant_is_unsupported():
    from jointlab.control import HydraulicTorqueServo
    from jointlab.control.base import FeedForwardTorque

    plant = make_plant("hydraulic-physical")
    plant.set_sensor_noise(tau_std=0.5)
    with pytest.raises(Unsupported, match="noise"):
        prepare(plant, HydraulicTorqueServo(90.0, FeedForwardTorque()), Hold(), 1.0)


def test_batch_runs_compiled_and_equals_one_by_one(caplog):
    import logging

    from pandas.testing import assert_frame_equal

    variants = [{**PHYS, "k_pos": 3000.0}, {**PHYS, "k_pos": 9000.0, "mass_scale": 1.2},
                {**PHYS, "k_torque": 4000.0, "sensing": "ideal"}]
    with caplog.at_level(logging.WARNING, logger="jointlab.batch"):
        fast = run_batch("hyd-step", variants, margins=False)
    assert not [r for r in caplog.records if r.name == "jointlab.batch"]  # no fallback said
    with margins.disabled():
        slow = run_one_by_one("hyd-step", variants)
    assert fast["fast"].all() and not slow["fast"].any()
    assert not fast["diverged"].any()
    cols = [c for c in fast.columns if c != "fast"]
    assert_frame_equal(fast[cols], slow[cols], check_exact=True)


def test_lanes_give_the_exact_theta():
    from jointlab.fast import lanes

    jobs, logs = [], []
    for kp in (3000.0, 4500.0, 9000.0):
        c = experiments.build_cases("hyd-step", {**PHYS, "k_pos": kp}).cases[0]
        jobs.append(prepare(c.plant, c.controller, c.reference, c.duration, c.disturbance,
                            c.x0, c.control_period, c.seed))
        c = experiments.build_cases("hyd-step", {**PHYS, "k_pos": kp}).cases[0]
        logs.append(simulate_case(c))
    theta, status = lanes.simulate_lanes(jobs)
    assert (status == -1).all()
    for v, lg in enumerate(logs):
        assert np.array_equal(theta[:, v], lg["theta"])


def test_cached_steady_state_is_a_fresh_array_each_call():
    p = make_plant("hydraulic-physical").params
    x = hpl.steady_state(p, 0.5, 120.0)
    x[0] = 9.0  # (reset writes theta_dot into its copy)
    y = hpl.steady_state(p, 0.5, 120.0)
    assert y[0] == 0.5 and y.flags.writeable
    assert np.array_equal(y, hpl._solve_steady_state(p, 0.5, 120.0))
    assert np.signbit(hpl.steady_state(p, -0.0, 0.0)[0])  # -0.0 is not served 0.0's state


def test_pool_of_threads_gives_each_loop_as_run_alone():
    """``run_jobs`` runs a batch's loops on a pool of threads (``run_loop`` without the
    GIL): every Log is the one the loop gives alone, on one thread or two."""
    import numba

    def jobs():
        out = []
        for sets in ({}, {"k_pos": 9000.0, "mass_scale": 1.2}, {"k_torque": 4000.0}):
            built = experiments.build_cases("hyd-step", {**PHYS, **sets})
            out += [prepare(c.plant, c.controller, c.reference, c.duration, c.disturbance,
                            c.x0, c.control_period, c.seed) for c in built.cases]
        return out

    alone = [fp.run_jobs([j])[0] for j in jobs()]
    was = numba.get_num_threads()
    try:
        for n in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
            numba.set_num_threads(n)
            together = fp.run_jobs(jobs())
            for a, b in zip(alone, together, strict=True):
                assert a.names == b.names
                assert all(np.array_equal(a[k], b[k]) for k in a.names)
    finally:
        numba.set_num_threads(was)
