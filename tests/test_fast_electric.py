"""The compiled TBVC loop of the electric elbow against the Python loop."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from fast_util import fast_logs_equal_simulate

from jointlab import experiments
from jointlab.batch import run_batch, run_one_by_one
from jointlab.control import laws
from jointlab.fast import Unsupported, prepare, simulate_fast

fe = pytest.importorskip("jointlab.fast.electric")
tbvc = pytest.importorskip("jointlab.experiments.tbvc")


def test_the_same_plant_and_laws_are_compiled():
    from jointlab import contact
    from jointlab.plants import electric as el

    assert fe.electric_step.py_func is el.electric_step
    assert fe.tbvc_step.py_func.__code__ is laws.tbvc_step.__code__
    assert fe.contact_torque.py_func is contact.contact_torque
    for name, d in fe._LAW_PARTS.items():
        assert d.py_func is getattr(laws, name)


def _cases(name: str, sets: dict):
    return experiments.build_cases(name, sets).cases


@pytest.mark.parametrize("name,sets", [
    ("tbvc-torque", {"seed": 5}),  # hand blocks the forearm; sensor noise
    ("tbvc-session", {}),  # a person pushes back (Sum of PersonPush and HandBlock)
    ("tbvc-naive-vs-proposed", {"friction_scale": 2.0, "mass_scale": 1.3}),
])
def test_fast_log_equals_simulate(name, sets):
    logs = fast_logs_equal_simulate(name, sets)
    assert any(np.any(b["tau_ext"] != 0.0) for b in logs)  # the contact models were exercised


def test_noise_follows_the_seed():
    c = _cases("tbvc-torque", {"seed": 1, "tau_des": 5.0})[0]
    a = simulate_fast(c.plant, c.controller, c.reference, c.duration, c.disturbance, c.x0,
                      seed=1)
    c = _cases("tbvc-torque", {"seed": 1, "tau_des": 5.0})[0]
    b = simulate_fast(c.plant, c.controller, c.reference, c.duration, c.disturbance, c.x0,
                      seed=2)
    assert not np.array_equal(a["tau"], b["tau"])
    # noise of 0.05 N m std through a 200 Hz filter: small against the torque itself
    assert np.std(a["tau"][-200:] - b["tau"][-200:]) < 0.1


def test_batch_equals_one_by_one():
    vs = [{"mass_scale": 0.8, "seed": 3}, {"friction_scale": 1.5, "mode": "naive"}]
    a = run_batch("tbvc-torque", vs)
    b = run_one_by_one("tbvc-torque", vs)
    assert a["fast"].all()
    pd.testing.assert_frame_equal(a.drop(columns="fast"), b.drop(columns="fast"),
                                  check_exact=True)


def test_encoder_noise_is_unsupported():
    c = _cases("tbvc-torque", {})[0]
    c.plant.set_sensor_noise(theta_std=1e-4, tau_std=0.05)
    with pytest.raises(Unsupported):
        prepare(c.plant, c.controller, c.reference, c.duration, c.disturbance, c.x0)
