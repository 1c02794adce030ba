"""Sweep variants and backends: local processes and a local Ray give run_batch's table."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import jointlab.experiments.hydraulic  # noqa: F401
from jointlab.batch import run_batch
from jointlab.errors import JointlabError
from jointlab.sweep import build_variants, grid_values, run_sweep, sample_variants

SETS = {"settle_s": 0.3}


def test_grid_is_the_product_of_linspaces():
    vs, keys = build_variants("hyd-step", ["k_pos=1000:5000:3", "k_vel=100,300"], sets=SETS)
    assert keys == ["k_pos", "k_vel"]
    assert [(v["k_pos"], v["k_vel"]) for v in vs] == [
        (1000.0, 100.0), (1000.0, 300.0), (3000.0, 100.0), (3000.0, 300.0),
        (5000.0, 100.0), (5000.0, 300.0)]
    assert all(v["settle_s"] == 0.3 for v in vs)
    assert grid_values("hyd-step", "plant", "hydraulic-paper,hydraulic-paper-linear") == [
        "hydraulic-paper", "hydraulic-paper-linear"]


@pytest.mark.parametrize("grid,perturb,samples,match", [
    (["k_pos=1:2"], [], None, "START:STOP:N"),
    (["k_pos=0:2e6:3"], [], None, "k_pos"),  # beyond the key's range
    (["nope=1:2:3"], [], None, "valid keys"),
    ([], ["mass_scale=0.2"], None, "--samples"),
    ([], [], 10, "--perturb"),
    ([], ["leakage_scale=0.5"], 10, None),
    ([], ["gravity_model_error=0.1"], 10, "nominal value is 0"),
    ([], ["mass_scale=50"], 10, "FRACTION"),
    ([], ["valve_gain_scale=0.9"], 10, None),
    ([], ["k_torque=5"], 10, "outside the allowed"),
    ([], [], None, "at least one"),
])
def test_bad_sweep_specs_name_the_problem(grid, perturb, samples, match):
    if match is None:
        build_variants("hyd-step", grid, perturb, samples)
        return
    with pytest.raises(JointlabError, match=match):
        build_variants("hyd-step", grid, perturb, samples)


def test_samples_are_uniform_in_the_band_and_seeded():
    a = sample_variants("hyd-step", {"mass_scale": 0.2, "leakage_scale": 0.5}, 4000, seed=7)
    b = sample_variants("hyd-step", {"mass_scale": 0.2, "leakage_scale": 0.5}, 4000, seed=7)
    c = sample_variants("hyd-step", {"mass_scale": 0.2, "leakage_scale": 0.5}, 4000, seed=8)
    assert a == b and a != c
    m = np.array([v["mass_scale"] for v in a])
    leak = np.array([v["leakage_scale"] for v in a])
    assert 0.8 <= m.min() < 0.81 and 1.19 < m.max() <= 1.2
    assert 0.5 <= leak.min() < 0.52 and abs(leak.mean() - 1.0) < 0.02
    assert abs(np.corrcoef(m, leak)[0, 1]) < 0.05


def _variants():
    vs, _ = build_variants("hyd-step", ["k_vel=60:300:3"], ["mass_scale=0.2"], samples=2,
                           seed=1, sets=SETS)
    vs.append({**SETS, "k_vel": 250.0, "k_torque": 5000.0})  # diverges
    return vs


def test_local_processes_give_the_run_batch_table():
    vs = _variants()
    ref = run_batch("hyd-step", vs, keys=["k_vel", "mass_scale", "settle_s", "k_torque"])
    df = run_sweep("hyd-step", vs, backend="local", workers=2, chunk_size=3,
                   keys=["k_vel", "mass_scale"])
    pd.testing.assert_frame_equal(df, ref, check_exact=True)
    assert df["diverged"].sum() == 1


def test_ray_backend_gives_the_local_table(monkeypatch):
    """On a private local Ray (address="local"), never one already running on the machine:
    a RAY_ADDRESS pointing elsewhere is not followed."""
    ray = pytest.importorskip("ray")
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")  # joining it would fail
    vs = _variants()
    local = run_sweep("hyd-step", vs, backend="local", workers=1, chunk_size=3)
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = run_sweep("hyd-step", vs, backend="ray", chunk_size=3)
    finally:
        ray.shutdown()
    pd.testing.assert_frame_equal(remote, local, check_exact=True)
    # the backend's own local Ray is private too
    alone = run_sweep("hyd-step", vs[:2], backend="ray", workers=1, chunk_size=1)
    pd.testing.assert_frame_equal(alone, local.iloc[:2][alone.columns], check_exact=True)


def test_unknown_backend():
    with pytest.raises(JointlabError, match="available: local, ray"):
        run_sweep("hyd-step", [SETS], backend="dask")
    with pytest.raises(JointlabError, match="--backend ray"):
        run_sweep("hyd-step", [SETS], backend="local", address="ray://x:1")


def test_a_dead_ray_address_fails_at_once():
    """Ray retries a dead address for minutes; the sweep says so in one line within ~3 s."""
    import socket
    import time

    pytest.importorskip("ray")
    with socket.socket() as s:  # a port nothing listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        t0 = time.perf_counter()
        with pytest.raises(JointlabError, match=f"127.0.0.1:{port}.*nothing answers"):
            run_sweep("hyd-step", [SETS], backend="ray", address=f"127.0.0.1:{port}")
        assert time.perf_counter() - t0 < 10.0
    for bad in ("127.0.0.1", "127.0.0.1:0", "127.0.0.1:http", ":80"):
        with pytest.raises(JointlabError, match="expected HOST:PORT"):
            run_sweep("hyd-step", [SETS], backend="ray", address=bad)
