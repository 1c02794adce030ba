"""The SIMD lanes path: its sin/cos, and its trajectories against the exact compiled loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

import jointlab.experiments.hydraulic  # noqa: F401
from jointlab import experiments
from jointlab.fast import Unsupported, prepare, run_jobs
from jointlab.fast.lanes import simulate_lanes
from jointlab.jit.vmath import vcos, vsin, vsincos
from jointlab.simulate import Diverged


def test_sin_cos_within_one_ulp_of_libm():
    xs = np.concatenate([np.linspace(-7.0, 7.0, 20001), [0.0, -0.0, 1e-300, math.pi / 2,
                                                         math.pi, 3 * math.pi / 4, 100.0]])
    for f, ref in ((vsin, math.sin), (vcos, math.cos)):
        err = max(abs(f(x) - ref(x)) / math.ulp(max(abs(ref(x)), 1e-300)) for x in xs)
        assert err <= 1.0, f.__name__
    # the pair from one reduction (the chain dynamics' frames): the same bits as each alone
    for x in xs[::7]:
        assert vsincos(x) == (vsin(x), vcos(x)), x


def _jobs(name: str, variants: list[dict]):
    jobs = []
    for v in variants:
        c = experiments.build_cases(name, v).cases[0]
        jobs.append(prepare(c.plant, c.controller, c.reference, c.duration, c.disturbance,
                            c.x0))
    return jobs


def test_lanes_follow_the_exact_loop_through_stop_contact_and_divergence():
    variants = [{"k_od": k, "mass_scale": m} for k in (500.0, 1000.0, 1700.0)
                for m in (0.7, 1.0, 1.4)] * 40  # several blocks
    variants.append({"k_torque": 5000.0})  # diverges
    jobs = _jobs("hyd-hard-stop", variants)
    theta, status = simulate_lanes(jobs)
    exact = run_jobs(_jobs("hyd-hard-stop", variants))
    hits = 0
    for i, r in enumerate(exact):
        if isinstance(r, Diverged):
            assert status[i] >= 0 and f"t={r_t(jobs[i], status[i]):.3f} s" in str(r)
            continue
        assert status[i] == -1
        d = np.abs(theta[:, i] - r["theta"])
        # through the first impact and bounce the 1-ulp sin differences stay ~1e-16 ...
        assert np.max(d[r["t"] < 1.5]) <= 1e-12
        # ... but a light limb that then chatters on the stiff stop (tens of contacts)
        # amplifies them, up to ~1e-10, before it settles on the stop: the 1e-9 holds
        assert np.max(d) <= 1e-9
        hits += r["theta"].min() < -0.464
    assert hits > 100  # most lanes were in hard-stop contact


def r_t(job, k: int) -> float:
    return float(job.t[k])


def test_run_checks_its_output_arrays():
    from jointlab.fast import lanes

    args = lanes.pack(_jobs("hyd-step", [{}, {"k_pos": 3000.0}]))
    n = args[3].shape[1]
    ok = np.empty(2, dtype=np.int64)
    for bad in (np.empty((n, 3)), np.empty((2, n)).T, np.empty((n, 2), dtype=np.float32)):
        with pytest.raises(ValueError, match="out: a C-contiguous float64"):
            lanes.run(*args, bad, ok)
    with pytest.raises(ValueError, match="status: an int64 array of shape"):
        lanes.run(*args, np.empty((n, 2)), np.empty(3, dtype=np.int64))


def test_lanes_need_one_reference_and_structure():
    a = _jobs("hyd-step", [{}])[0]
    b = _jobs("hyd-step", [{"step_rad": 0.2}])[0]
    with pytest.raises(Unsupported, match="same reference"):
        simulate_lanes([a, b])
    lin = _jobs("hyd-step", [{"plant": "hydraulic-paper-linear"}])
    with pytest.raises(Unsupported, match="full paper plant"):
        simulate_lanes(lin)


def test_fused_multiply_add_lanes_round_differently_but_stay_close():
    """contract=True fuses a * b + c: free motion and the first impact stay within 1e-12 rad
    of the exact loop; a limb chattering on the stop (chaotic) amplifies the rounding
    difference to ~3e-8 rad, which is why the exact rounding is the default."""
    # ideal sensors: quantised angles absorb the last-bit differences this test looks for
    variants = [{"k_od": k, "mass_scale": m, "sensing": "ideal"} for k in (500.0, 1700.0)
                for m in (0.7, 1.4)] * 40
    jobs = _jobs("hyd-hard-stop", variants)
    exact = run_jobs(_jobs("hyd-hard-stop", variants))
    theta, status = simulate_lanes(jobs, contract=True)
    plain, _ = simulate_lanes(jobs)
    assert (status == -1).all()
    early = max(float(np.abs(theta[:, i] - r["theta"])[r["t"] < 1.5].max())
                for i, r in enumerate(exact))
    late = max(float(np.abs(theta[:, i] - r["theta"]).max()) for i, r in enumerate(exact))
    assert early <= 1e-12
    assert 1e-12 < late <= 1e-7  # rounds differently (so it really fused), stays close
    assert not np.array_equal(theta, plain)
    step = _jobs("hyd-step", [{"k_pos": k, "sensing": "ideal"}
                              for k in np.linspace(1000.0, 20000.0, 130)])
    th_step, _ = simulate_lanes(step, contract=True)
    for i, r in enumerate(run_jobs(step)):
        assert np.max(np.abs(th_step[:, i] - r["theta"])) <= 1e-12


def test_small_angle_sin_cos_are_the_general_ones_bit_for_bit():
    """Below SMALL_X the range reduction is the identity, so the kernel without it (used for
    blocks whose lanes are all there) must give the very same bits, signed zero aside."""
    from jointlab.fast.lanes import SMALL_X, scos, ssin

    assert SMALL_X < math.pi / 4
    xs = np.concatenate([np.linspace(-SMALL_X, SMALL_X, 40001)[1:-1],
                         [0.0, 1e-300, 1e-8, math.nextafter(SMALL_X, 0.0)]])
    for x in np.concatenate([xs, -xs]):
        assert ssin(x) == vsin(x) and scos(x) == vcos(x), x


def test_blocks_switch_between_the_small_angle_and_general_kernels_exactly():
    """hyd-step by 0.4 rad up and down from 0.2 rad (all the time below SMALL_X), 0.5 rad
    (leaves it and comes back) and 0.8 rad (never below): the lanes equal the exact loop to
    1e-12 rad, and equal bit for bit a build that never takes the small-angle kernel."""
    import numba

    from jointlab.fast import lanes
    from jointlab.jit.cache import rebind

    # ideal sensors: with others every block takes the general kernel (a measured angle
    # may stray past SMALL_X)
    variants = [{"step_rad": 0.4, "start_rad": s, "k_pos": k, "sensing": "ideal"}
                for s in (0.2, 0.5, 0.8) for k in np.linspace(2000.0, 12000.0, 50)]
    by_start: dict[float, list] = {}
    for v in variants:
        by_start.setdefault(v["start_rad"], []).append(v)
    general = numba.njit(parallel=True)(rebind(lanes.run_lanes.py_func, {"SMALL_X": -1.0},
                                               "run_lanes_general_only"))
    # and one that always takes it: past pi/4 its sin/cos are no longer the general ones
    # (only ~1e-16 off at 0.9 rad, but off), so the threshold is what keeps the bits
    small = numba.njit(parallel=True)(rebind(lanes.run_lanes.py_func, {"SMALL_X": 10.0},
                                             "run_lanes_small_only"))
    kinds = set()
    for vs in by_start.values():
        jobs = _jobs("hyd-step", vs)
        theta, status = simulate_lanes(jobs)
        assert (status == -1).all()
        for i, r in enumerate(run_jobs(_jobs("hyd-step", vs))):
            assert np.max(np.abs(theta[:, i] - r["theta"])) <= 1e-12
        args = lanes.pack(jobs)
        out = np.empty_like(theta)
        general(*args, out, np.empty(len(jobs), dtype=np.int64))
        assert np.array_equal(out, theta)
        small(*args, out, np.empty(len(jobs), dtype=np.int64))
        below = np.abs(theta) < lanes.SMALL_X
        if below.all():
            assert np.array_equal(out, theta)
        else:
            assert not np.array_equal(out, theta)
        kinds.add((bool(below.any()), bool(below.all())))
    assert kinds == {(True, True), (True, False), (False, False)}
