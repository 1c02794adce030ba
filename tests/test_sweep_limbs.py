"""Sweeps of the limb experiments: local processes, Ray and the Python loop give one table;
the CLI writes it; a leg with an ideal joint (which the compiled kernel does not know) runs
in Python and says so."""

from __future__ import annotations

import json
import logging

import numpy as np
import pandas as pd
import pytest

import jointlab.experiments.limbs  # noqa: F401
from jointlab import batch
from jointlab.cli import main
from jointlab.sweep import build_variants, run_sweep

ARM = "arm-tbvc-contact"
#: short arm runs (1 s) for the backend checks
SHORT = {"contact_s": 0.5, "rest_s": 0.5}
#: the 2 s runs of bench/bench_limb_sweep.py and docs/speed.md
#: (0.8 s in contact: the motors' stick-slip friction holds a joint's torque until the PI's
#: integral breaks it loose, so 0.5 s leaves the clavicle 0.58 N m off, over the claim's 0.5)
TWO_S = {"contact_s": 1.5, "rest_s": 0.8, "kd_max": 20.0}
LEG = {"duration_s": 1.0}
#: the leg's knee an ideal torque source (limb joints the compiled kernel does not know)
IDEAL_KNEE = {"actuators": {"hip_pitch": {"family": "hydraulic", "params": {}},
                            "knee_pitch": {"family": "ideal", "params": {
                                "time_constant_s": 0.002, "torque_limit_nm": 100.0}}}}


@pytest.fixture()
def ideal_leg(tmp_path) -> dict:
    """leg-stiffness's short runs with the ideal knee's actuator map."""
    m = tmp_path / "ideal_knee.json"
    m.write_text(json.dumps(IDEAL_KNEE))
    return {**LEG, "actuators": str(m)}


def _arm_variants() -> tuple[list[dict], list[str]]:
    return build_variants(ARM, ["payload_kg=0:0.4:2"], ["mass_scale=0.1"], samples=2, seed=3,
                          sets=SHORT)


@pytest.fixture(scope="module")
def local_table() -> pd.DataFrame:
    vs, keys = _arm_variants()
    return run_sweep(ARM, vs, backend="local", workers=2, chunk_size=2, keys=keys,
                     margins=False)


def test_arm_sweep_on_local_workers_is_the_python_loop(local_table):
    """Compiled in two worker processes vs the Python loop (MuJoCo + Pinocchio) one by one:
    every metric within rtol 1e-9 (the kernel's chain sums differ in the last bits)."""
    vs, keys = _arm_variants()
    slow = run_sweep(ARM, vs, backend="local", workers=1, keys=keys, margins=False, fast=False)
    assert local_table["fast"].all() and not slow["fast"].any()
    assert not local_table["diverged"].any() and (local_table["error"] == "").all()
    assert len(local_table) == 4 and local_table["variant"].tolist() == [0, 1, 2, 3]
    num = [c for c in local_table.columns if local_table[c].dtype == float
           and c not in keys]
    assert len(num) > 20  # the per-joint metrics are there
    np.testing.assert_allclose(local_table[num].to_numpy(), slow[num].to_numpy(), rtol=1e-9,
                               atol=1e-12)
    rest = [c for c in local_table.columns if c not in num and c != "fast"]
    pd.testing.assert_frame_equal(local_table[rest], slow[rest], check_exact=True)
    # the variants differ: the table is not one run repeated
    assert local_table["contact_torque_error_nm"].nunique() == 4


def test_ray_gives_the_local_table_and_passes_on_the_leg_fallback(local_table, monkeypatch,
                                                                  caplog, ideal_leg):
    """On a private local Ray: the arm's table equals the local processes' exactly; a sweep
    of the leg with an ideal knee runs in Python on the Ray workers and the caller says so
    (Ray's own worker logs are not forwarded)."""
    ray = pytest.importorskip("ray")
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")  # never join another Ray
    vs, keys = _arm_variants()
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = run_sweep(ARM, vs, backend="ray", chunk_size=2, keys=keys, margins=False)
        batch._SAID.clear()
        with caplog.at_level(logging.WARNING, logger="jointlab.batch"):
            leg = run_sweep("leg-stiffness", [{**ideal_leg, "force_n": 20.0}], backend="ray",
                            chunk_size=1, margins=False)
    finally:
        ray.shutdown()
    pd.testing.assert_frame_equal(remote, local_table, check_exact=True)
    said = [r.getMessage() for r in caplog.records if r.name == "jointlab.batch"]
    assert len(said) == 1 and "ideal" in said[0] and "fast = False" in said[0]
    assert not leg["fast"].any() and (leg["error"] == "").all()


def test_leg_sweep_falls_back_to_python_said_once(caplog, ideal_leg):
    """Two local workers each run a leg variant (ideal knee) in Python: one warning, not one
    a worker; the sarcos leg itself is compiled and says nothing."""
    batch._SAID.clear()
    vs = [{**ideal_leg, "force_n": f} for f in (10.0, 30.0)]
    with caplog.at_level(logging.WARNING, logger="jointlab.batch"):
        df = run_sweep("leg-stiffness", vs, backend="local", workers=2, chunk_size=1,
                       margins=False)
    said = [r.getMessage() for r in caplog.records if r.name == "jointlab.batch"]
    assert len(said) == 1 and "leg-stiffness" in said[0] and "ideal" in said[0]
    assert not df["fast"].any() and not df["diverged"].any()
    assert df["stiffness_error_rel"].notna().all()
    with caplog.at_level(logging.WARNING, logger="jointlab.batch"):
        caplog.clear()
        leg = run_sweep("leg-stiffness", [{**LEG, "force_n": 10.0}], backend="local",
                        workers=1, margins=False)
    assert leg["fast"].all() and not leg["diverged"].any()
    assert not [r for r in caplog.records if r.name == "jointlab.batch"]


def test_cli_sweep_of_the_arm_writes_the_batch_table(tmp_path, capsys):
    """``jointlab sweep arm-tbvc-contact`` (2 s runs, a kd_max grid and a mass Monte Carlo):
    its table is run_batch's for the same variants, compiled, with the claims; at nominal
    the 2 s keys hold every claim."""
    out = tmp_path / "arm"
    argv = ["sweep", ARM, "--grid", "kd_max=20,40", "--perturb", "mass_scale=0.02",
            "--samples", "2", "--seed", "5", "--no-margins", "--out", str(out), "-q"]
    for k, v in TWO_S.items():
        if k != "kd_max":
            argv += ["--set", f"{k}={v:g}"]
    assert main(argv) == 0
    df = pd.read_parquet(out / "results.parquet")
    vs, keys = build_variants(ARM, ["kd_max=20,40"], ["mass_scale=0.02"], 2, 5,
                              {k: v for k, v in TWO_S.items() if k != "kd_max"})
    ref = batch.run_batch(ARM, vs, margins=False, keys=keys)
    assert len(df) == 4 and df["fast"].all()
    np.testing.assert_array_equal(df["contact_force_n"], ref["contact_force_n"])
    np.testing.assert_array_equal(df["velocity_rms_error_rel"], ref["velocity_rms_error_rel"])
    assert {"claim_velocity_rms_error_rel", "claim_contact_force_n", "claims_hold"} <= set(df)
    text = capsys.readouterr().out
    assert "4 variants on local" in text and "claim contact_force_n" in text
    nominal = batch.run_batch(ARM, [TWO_S], margins=False).iloc[0]
    assert nominal["fast"] and nominal["claims_hold"], nominal.filter(like="claim")
    assert nominal["contact_time_s"] < TWO_S["contact_s"] + 0.2  # the hand was met


def test_a_run_that_meets_a_joint_limit_is_a_python_row(caplog):
    """The elbow driven into its upper limit: the kernel hands the run to MuJoCo, and the
    row says fast = False (with the reason once) and equals the Python loop's."""
    batch._SAID.clear()
    into_limit = {"contact_s": 1.0, "rest_s": 0.5, "moving": "ArmL5_Elb1",
                  "start_rad": (0.0, 0.4, 0.3, 0.0, 2.4, 0.0, 0.0, 0.0)}
    with caplog.at_level(logging.WARNING, logger="jointlab.batch"):
        df = batch.run_batch(ARM, [into_limit, SHORT], margins=False)
    said = [r.getMessage() for r in caplog.records if r.name == "jointlab.batch"]
    assert len(said) == 1 and "joint limit" in said[0]
    assert df["fast"].tolist() == [False, True]
    slow = batch.run_one_by_one(ARM, [into_limit, SHORT])
    pd.testing.assert_frame_equal(df.iloc[:1].drop(columns="fast"),
                                  slow.iloc[:1].drop(columns="fast"), check_exact=True)


def test_plants_of_one_description_share_a_scratch_but_not_its_state():
    """A sweep's plants share one scratch MjData per thread for their rigid-body queries:
    each query sets what it reads, so a plant's g(q) and M at zero are its own whatever the
    queries before it; another thread gets its own scratch."""
    import threading

    import mujoco

    from jointlab import experiments
    from jointlab.experiments.limbs import robot_of

    robot = robot_of(experiments.get(ARM).resolve({}))
    a = robot.plant(mass_scale=1.0)
    q = np.linspace(-0.6, 0.6, a.n)
    g1 = a.gravity_torque(q)
    b = robot.plant(mass_scale=2.0)  # built after a query left the scratch at q
    assert a._scratch is b._scratch
    np.testing.assert_allclose(b.gravity_torque(q), 2.0 * g1, rtol=1e-12, atol=1e-12)
    assert np.array_equal(a.gravity_torque(q), g1)
    a.gravity_torque(-q)
    own = mujoco.MjData(b.model)  # M at qpos0 on a fresh MjData of b's own model
    mujoco.mj_forward(b.model, own)
    M = np.zeros((b.n, b.n))
    mujoco.mj_fullM(b.model, own, M)
    assert np.array_equal(b._mass_matrix_at_zero(b.model), M)
    other: list = []
    t = threading.Thread(target=lambda: other.append(a._scratch))
    t.start()
    t.join()
    assert other[0] is not a._scratch
