"""The limb's sensors (issue 21 item 5): every joint gets its family's single-joint record
(encoder count, velocity noise, torque ADC count, the one-period delay) through the same
``jointlab.sensing`` core, in the Python limb loop and the compiled kernel; the controller,
its chain gravity included, sees only the measured values."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from fast_util import limb_compiled, limb_python
from test_fast_limb_loop import assert_same_log

from jointlab import experiments
from jointlab.cli import main
from jointlab.errors import JointlabError
from jointlab.limbs.actuators import limb_sensing, sensing_of
from jointlab.limbs.loop import JointReferences, joint_array, simulate_limb
from jointlab.limbs.robots import load_robot
from jointlab.plants.electric import ARMAR6_SENSING
from jointlab.plants.hydraulic_paper import SARCOS_SENSING
from jointlab.sensing import (
    LimbSensors,
    SensingParams,
    Sensors,
    limb_noise_sequence,
    limb_vectors,
    noise_sequence,
)
from jointlab.signals import Command, JointState
from jointlab.trajectories import Hold


def _row(m: JointState) -> list:
    return [m.theta, m.theta_dot, m.tau]


def test_each_joints_block_is_the_single_joints_bit_for_bit():
    """A limb's block on joint j is ``Sensors`` with joint j's record on column j of the
    draws (one joint: the single joint's own sequence)."""
    recs = (SARCOS_SENSING, ARMAR6_SENSING, replace(SARCOS_SENSING, theta_noise_rad=1e-4))
    n = 300
    noise = limb_noise_sequence(n, len(recs), 11)
    assert np.array_equal(limb_noise_sequence(n, 1, 11)[:, 0, :], noise_sequence(n, 11))
    rng = np.random.default_rng(0)
    states = [JointState(*rng.uniform(-2, 2, (3, len(recs)))) for _ in range(n)]
    blk = LimbSensors(limb_vectors(recs), noise)
    blk.start(states[0])
    got = np.array([_row(blk.read(s)) for s in states])
    for j, sp in enumerate(recs):
        one = Sensors(sp, np.ascontiguousarray(noise[:, j, :]))
        one.start(JointState(*(float(getattr(states[0], f)[j])
                               for f in ("theta", "theta_dot", "tau"))))
        want = np.array([_row(one.read(JointState(float(s.theta[j]), float(s.theta_dot[j]),
                                                  float(s.tau[j])))) for s in states])
        assert np.array_equal(got[:, :, j], want)


class _Fixed:
    """Zero commands whatever the measurement: the plant runs the same under any sensors."""

    def reset(self) -> None:
        pass

    def step(self, meas, ref) -> Command:
        return Command(u=np.zeros(len(meas.theta)), tau_des=np.zeros(len(meas.theta)))


def test_the_delay_shifts_every_joint_by_one_period_and_angles_land_on_counts():
    robot = load_robot("armar6-arm")
    q0 = np.array([0.0, 0.4, 0.3, 0.0, 1.0, 0.0, 0.0, 0.0])
    ref = JointReferences(tuple(Hold() for _ in robot.joints))
    logs = {}
    for tag, sp in (("none", SensingParams()), ("delay", SensingParams(delay_periods=1)),
                    ("full", ARMAR6_SENSING)):
        plant = robot.plant()
        plant.joint_sensing = tuple(sp for _ in robot.joints)
        logs[tag] = simulate_limb(plant, _Fixed(), ref, 0.05, x0=JointState(q0, 0 * q0, None),
                                  seed=4)
    for qty in ("theta_rad", "theta_dot_rad_s", "tau_nm"):
        a = joint_array(logs["none"], robot.joints, qty)
        b = joint_array(logs["delay"], robot.joints, qty)
        assert np.array_equal(b[:, 1:], a[:, :-1]) and np.array_equal(b[:, 0], a[:, 0])
    assert not np.array_equal(joint_array(logs["none"], robot.joints, "theta_rad"),
                              joint_array(logs["delay"], robot.joints, "theta_rad"))
    th = joint_array(logs["full"], robot.joints, "theta_rad")
    c = th / ARMAR6_SENSING.theta_quantum_rad
    assert np.max(np.abs(c - np.round(c))) < 1e-6  # whole counts
    # the velocity reads the sample of one period before plus the record's noise
    om = joint_array(logs["full"], robot.joints, "theta_dot_rad_s")[:, 1:]
    om_true = joint_array(logs["none"], robot.joints, "theta_dot_rad_s")[:, :-1]
    e = (om - om_true).ravel()
    assert abs(e.std() - ARMAR6_SENSING.theta_dot_noise_rad_s) < 0.2 * 0.002
    assert logs["full"].meta["sensing"]["ArmL5_Elb1"]["delay_periods"] == 1
    assert "sensing" not in logs["none"].meta


def _coarse_hold(k_d: float = 0.0):
    """arm-gravity-hold's first case with a coarse encoder (0.01 rad) on every joint: g(q)
    at the measured and at the true angles then differ by ~0.1-1 N m."""
    case = experiments.build_cases("arm-gravity-hold", {"n_configs": 1, "settle_s": 0.1,
                                                        "hold_s": 0.2, "k_d": k_d}).cases[0]
    case.plant.joint_sensing = tuple(replace(sp, theta_quantum_rad=0.01)
                               for sp in case.plant.joint_sensing)
    return case


def test_the_controller_and_its_gravity_see_only_the_measured_angles():
    case = _coarse_hold()
    robot = load_robot("armar6-arm")
    model = robot.model()
    for lg in (limb_python(case), limb_compiled(case)):
        th = joint_array(lg, robot.joints, "theta_rad")
        des = joint_array(lg, robot.joints, "tau_des_nm")
        for k in (0, 57, th.shape[1] - 1):  # tau_des = g(the logged, measured angles)
            assert np.allclose(des[:, k], model.gravity(th[:, k]), rtol=0, atol=1e-9)
        c = th / 0.01
        assert np.max(np.abs(c - np.round(c))) < 1e-9


@pytest.mark.parametrize("name,sets", [
    ("arm-gravity-hold", {"n_configs": 1, "settle_s": 0.1, "hold_s": 0.3, "k_d": 1.5}),
    ("arm-tbvc-contact", {"contact_s": 0.5, "rest_s": 0.5}),
])
def test_compiled_equals_python_with_the_sensors_on_and_is_seeded(name, sets):
    case = experiments.build_cases(name, {**sets, "sensing": "realistic"}).cases[0]
    assert all(not sp.is_ideal for sp in case.plant.joint_sensing)
    a, b = limb_python(case), limb_compiled(case)
    assert_same_log(a, b)
    assert a.meta["sensing"] == b.meta["sensing"]
    again = limb_compiled(case)
    for c in b.columns:
        assert np.array_equal(b[c], again[c], equal_nan=True), c
    other = limb_compiled(replace(case, seed=case.seed + 1))
    assert not np.array_equal(b["ArmL5_Elb1_theta_dot_rad_s"],
                              other["ArmL5_Elb1_theta_dot_rad_s"])


def test_coarse_encoder_kernel_matches_python():
    """With g(q) from the true angles the kernel's tau_des would be off by ~0.1-1 N m."""
    case = _coarse_hold(k_d=1.0)
    assert_same_log(limb_python(case), limb_compiled(case))


def test_each_family_gets_its_single_joint_record():
    robot = load_robot("armar6-arm")
    assert limb_sensing(robot.actuators, "realistic") == (ARMAR6_SENSING,) * 8
    assert all(sp.is_ideal for sp in limb_sensing(robot.actuators, "ideal"))
    leg = load_robot("sarcos-leg")
    assert limb_sensing(leg.actuators, "realistic") == (SARCOS_SENSING,) * 2
    a = robot.actuators[4]
    geared = replace(a, params=replace(a.params, gear_ratio=100.0))
    assert sensing_of(geared).theta_dot_noise_rad_s == pytest.approx(0.002 * 160 / 100)
    with pytest.raises(JointlabError, match="sensing"):
        limb_sensing(robot.actuators, "perfect")


def test_a_bad_limb_sensing_value_is_one_line(capsys):
    assert main(["run", "arm-gravity-hold", "--set", "sensing=perfect"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sensing" in err[0] and "realistic" in err[0]


@pytest.mark.parametrize("name, sets", [("leg-stiffness", {"duration_s": "1"}),
                                        ("arm-tbvc-contact", {"contact_s": "0.5",
                                                              "rest_s": "0.5"})])
def test_every_limb_run_takes_its_noise_seed(name, sets):
    """The limb experiments with one noise draw take ``seed`` (0, the default: the draw
    before the key); another seed is another draw of the same sensors."""
    cases = experiments.build_cases(name, sets).cases
    assert all(c.seed == 0 for c in cases)
    assert all(c.seed == 7 for c in experiments.build_cases(name, {**sets, "seed": "7"}).cases)
    a = experiments.run_experiment(name, sets, plots=False).metrics
    b = experiments.run_experiment(name, {**sets, "seed": "7"}, plots=False).metrics
    assert a != b and a.keys() == b.keys()
