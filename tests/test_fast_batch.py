"""run_batch gives the table that run_experiment gives variant by variant."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import jointlab.experiments.hydraulic  # noqa: F401
from jointlab import experiments
from jointlab.batch import run_batch, run_one_by_one
from jointlab.errors import JointlabError

STEP_VARIANTS = [
    {"k_pos": 4500.0, "k_vel": 250.0},
    {"k_pos": 12000.0, "k_vel": 100.0, "mass_scale": 1.2},
    {"k_torque": 60.0, "leakage_scale": 1.5, "valve_gain_scale": 0.7},
    {"k_od": 0.0, "gravity_model": "load-cell", "gravity_model_error": 0.05},
    {"k_torque": 5000.0},  # unstable: diverges
]


def _same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    a, b = a.drop(columns="fast"), b.drop(columns="fast")
    assert a.columns.tolist() == b.columns.tolist()
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_step_batch_equals_one_by_one_including_a_diverged_variant():
    a = run_batch("hyd-step", STEP_VARIANTS)
    b = run_one_by_one("hyd-step", STEP_VARIANTS)
    _same(a, b)
    assert a["fast"].all() and not b["fast"].any()
    assert a["diverged"].tolist() == [False, False, False, False, True]
    assert "diverged" in a["error"].iloc[-1] and np.isnan(a["t90_s"].iloc[-1])
    assert not a["claims_hold"].iloc[-1]
    # the paper's gains meet the paper's step claims; the metrics are the experiment's own
    r = experiments.run_experiment("hyd-step", STEP_VARIANTS[0], plots=False)
    assert a["t90_s"].iloc[0] == r.metrics["t90_s"]
    assert a["claims_hold"].iloc[0] == all(c["holds"] for c in r.claims)


@pytest.mark.parametrize("name,variants", [
    ("hyd-drop-ff", [{"k_od": 1700.0, "duration_s": 4.0}, {"k_od": 1000.0, "duration_s": 4.0,
                                                            "mass_scale": 0.8}]),
    ("hyd-drop", [{"duration_s": 3.0}, {"duration_s": 3.0, "release_rad": 0.5}]),
    ("hyd-stiffness", [{"segment_s": 0.3}, {"segment_s": 0.3, "k_pos": 9000.0}]),
])
def test_other_experiments_equal_one_by_one(name, variants):
    _same(run_batch(name, variants), run_one_by_one(name, variants))


def test_linear_plant_agrees_to_rounding():
    vs = [{"plant": "hydraulic-paper-linear", "k_pos": kp} for kp in (3000.0, 6000.0)]
    a, b = run_batch("hyd-step", vs), run_one_by_one("hyd-step", vs)
    num = [c for c in a.columns if pd.api.types.is_float_dtype(a[c])]
    np.testing.assert_allclose(a[num].to_numpy(), b[num].to_numpy(), rtol=1e-9, atol=1e-12)


def test_fallback_to_run_experiment(monkeypatch):
    from jointlab.fast import hydraulic as fh

    def refuse(plant):
        raise fh.Unsupported("test")

    monkeypatch.setattr(fh, "plant_vector", refuse)
    a = run_batch("hyd-step", STEP_VARIANTS[:2])
    assert not a["fast"].any()
    _same(a, run_one_by_one("hyd-step", STEP_VARIANTS[:2]))


def test_bad_variant_is_refused_before_running():
    with pytest.raises(JointlabError, match="k_pos"):
        run_batch("hyd-step", [{"k_pos": 1.0}, {"k_pos": -5.0}])
    with pytest.raises(JointlabError, match="valid keys"):
        run_batch("hyd-step", [{"no_such_key": 1.0}])


def test_margins_can_be_left_out():
    a = run_batch("hyd-step", STEP_VARIANTS[:1], margins=False)
    b = run_batch("hyd-step", STEP_VARIANTS[:1])
    assert "position_loop_phase_margin_deg" not in a and "position_loop_phase_margin_deg" in b
    assert a["t90_s"].iloc[0] == b["t90_s"].iloc[0]


def test_a_fallback_to_python_is_said_once_with_its_reason(caplog):
    """A batch whose loop the compiled path does not know runs in Python and says so once,
    naming the block (not silently)."""
    import logging

    from jointlab import batch

    batch._SAID.clear()
    with caplog.at_level(logging.WARNING, logger="jointlab.batch"):
        df = batch.run_batch("ident-valve", [{"plant": "hydraulic-paper", "duration_s": 2.0}]
                             * 2, margins=False)  # its plant's sensor noise: not compiled
    assert not df["fast"].any()
    said = [r.getMessage() for r in caplog.records if r.name == "jointlab.batch"]
    assert len(said) == 1 and "sensor noise" in said[0]
