"""The hydraulic leg (sarcos-leg) in the compiled limb kernel against the Python limb loop.

The kernel runs each hydraulic joint as ``LimbPlant.step`` does (the paper plant's
``free_step`` torque state once a period, held, less the viscous friction) and each joint's
``HydraulicTorqueServo`` (K_torque, K_od) on its torque sum of ``PositionVelocity`` and the
chain terms; the rigid-body sums are ``rbd``'s where the Python loop has MuJoCo and
Pinocchio, so the logs agree to ~1e-11 of each column's scale, not bit for bit (as the arm's,
``test_fast_limb_loop``).

With the realistic sensors the leg's loop amplifies a last-bit difference tenfold every
~0.1 s: between two counts of the angle encoder (9.6e-5 rad) and of the torque ADC
(0.0092 N m) the servo sees neither, and the velocity path alone, one period late, is
unstable in the small until a count changes (a one-ulp change of a start angle does the
same to the Python loop against itself: ``test_the_realistic_leg_loop_amplifies_a_last_bit``).
So the realistic runs are compared over 0.25 s, where that growth leaves a last-bit
difference ~1e-5 of the tolerance; the ideal-sensor runs over the experiments' whole runs.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from fast_util import limb_compiled, limb_python
from test_fast_limb_loop import assert_same_log

from jointlab import experiments
from jointlab.batch import run_batch
from jointlab.fast import Unsupported, prepare
from jointlab.fast import limb_loop as ll
from jointlab.limbs.loop import JointReferences
from jointlab.trajectories import Quintic

QUINTIC = {"compare_single": False}


def _case(name: str, sets: dict, i: int = 0):
    return experiments.build_cases(name, sets).cases[i]


@pytest.mark.parametrize("name,sets", [
    ("leg-quintic", {**QUINTIC, "sensing": "ideal"}),  # inverse dynamics over the DC gain
    ("leg-quintic", {**QUINTIC, "sensing": "ideal", "feedforward": "inertia+coriolis",
                     "k_pos": "3000,800", "k_vel": "40,12", "move_s": 0.6}),
    ("leg-stiffness", {"sensing": "ideal", "force_n": 60.0}),
])
def test_ideal_sensor_leg_runs_match_the_python_loop(name, sets):
    for i, case in enumerate(experiments.build_cases(name, sets).cases):
        a, b = limb_python(case), limb_compiled(_case(name, sets, i))
        assert_same_log(a, b)
        u = b["hip_pitch_u"]
        assert np.all(np.isfinite(u)) and np.ptp(u) > 1.0  # the servos worked
        if name == "leg-stiffness":  # the force came on at the foot and moved it
            on = b["t"] >= 0.6
            assert np.allclose(b["contact_force_n"][on], sets["force_n"])
            assert np.ptp(b["contact_x_m"] + b["contact_z_m"]) > 1e-4


def _early(case, name: str):
    """The case with its events inside 0.25 s: the move from 0.05 s over 0.2 s, the force
    on at 0.1 s (see the module docstring)."""
    if name == "leg-quintic":
        refs = tuple(Quintic(r.theta0, r.theta1, 0.2, 0.05) for r in case.reference.refs)
        case = replace(case, reference=JointReferences(refs))
    else:
        case = replace(case, disturbance=replace(case.disturbance, t_on_s=0.1))
    return replace(case, duration=0.25)


@pytest.mark.parametrize("name,sets", [("leg-quintic", QUINTIC), ("leg-stiffness", {})])
def test_realistic_sensor_leg_runs_match_the_python_loop(name, sets):
    case = _early(_case(name, sets), name)
    assert all(not sp.is_ideal for sp in case.plant.joint_sensing)
    a, b = limb_python(case), limb_compiled(_early(_case(name, sets), name))
    assert_same_log(a, b)
    assert a.meta["sensing"] == b.meta["sensing"]
    q = case.plant.joint_sensing[0].theta_quantum_rad
    c = b["knee_pitch_theta_rad"] / q  # the controller saw encoder counts
    assert np.max(np.abs(c - np.round(c))) < 1e-6
    assert np.ptp(c) >= 2.0


def _ulp_gap(sensing: str) -> np.ndarray:
    """|u| gap [valve units] per 100 periods between two compiled leg-stiffness runs (2 s)
    whose hip start angles differ by one ulp."""
    sets = {"sensing": sensing}
    a = limb_compiled(_case("leg-stiffness", sets))
    case = _case("leg-stiffness", sets)
    th = np.array(case.x0.theta, float)
    th[0] = np.nextafter(th[0], 1.0)
    b = limb_compiled(replace(case, x0=replace(case.x0, theta=th)))
    d = np.abs(a["hip_pitch_u"] - b["hip_pitch_u"])
    return d[:2000].reshape(20, 100).max(axis=1)


def test_the_realistic_leg_loop_amplifies_a_last_bit():
    """Why the realistic comparison is windowed: one ulp of a start angle grows by more than
    1e4 within 0.6 s with the realistic sensors (in the second second, to a torque count's
    worth of valve command, K_torque x 0.0092 N m = 0.8) and stays below 1e-9 with ideal
    ones."""
    real, ideal = _ulp_gap("realistic"), _ulp_gap("ideal")
    assert real[5] > 1e4 * max(real[0], 1e-15)
    assert real[10:].max() > 0.1
    assert ideal.max() < 1e-9


def test_leg_batch_is_compiled_and_is_the_python_loop():
    """run_batch takes the leg's cases compiled (fast = True, no fallback said) and gives the
    Python loop's metrics (ideal sensors: rtol 1e-9)."""
    said: list[str] = []
    vs = [{"sensing": "ideal", "duration_s": 1.0, "force_n": f} for f in (10.0, 40.0)]
    fast = run_batch("leg-stiffness", vs, margins=False,
                     on_fallback=lambda n, r: said.append(r))
    slow = run_batch("leg-stiffness", vs, margins=False, fast=False)
    assert fast["fast"].all() and not said
    num = [c for c in fast.columns if fast[c].dtype == float and c != "force_n"]
    np.testing.assert_allclose(fast[num].to_numpy(), slow[num].to_numpy(), rtol=1e-9,
                               atol=1e-12)
    assert fast["stiffness_error_rel"].notna().all()


def test_what_the_kernel_does_not_know_says_so(tmp_path):
    """Ideal limb joints, and servo stacks whose torque sums differ between joints."""
    m = tmp_path / "ideal_knee.json"
    m.write_text(json.dumps({"actuators": {"hip_pitch": {"family": "hydraulic", "params": {}},
                                           "knee_pitch": {"family": "ideal", "params": {
        "time_constant_s": 0.002, "torque_limit_nm": 100.0}}}}))
    case = _case("leg-stiffness", {"actuators": str(m)})
    with pytest.raises(Unsupported, match="ideal"):
        prepare(case.plant, case.controller, case.reference, 0.1)
    case = _case("leg-stiffness", {})
    c = case.controller
    knee = c.joints[1]
    short = replace(knee, torque=replace(knee.torque, laws=knee.torque.laws[:1]))
    mixed = type(c)((c.joints[0], short), c.terms)
    with pytest.raises(Unsupported, match="differ"):
        prepare(case.plant, mixed, case.reference, 0.1)
    job = prepare(case.plant, c, case.reference, 0.1)
    assert isinstance(job, ll.LimbJob)
