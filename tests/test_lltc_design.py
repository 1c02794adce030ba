"""Per-joint LLTC gains of the shipped arm (jointlab.design.lltc) and the actuator map's
``lltc`` key."""

from __future__ import annotations

import pytest

from jointlab.design.lltc import (
    DM_MIN_PERIODS,
    GM_MIN_DB,
    PM_MIN_DEG,
    elbow_scaled,
    inertia_range,
    loop_design_margins,
    worst_margins,
)
from jointlab.errors import JointlabError
from jointlab.limbs.actuators import ElectricActuator, actuator_map
from jointlab.limbs.control import electric_loop
from jointlab.limbs.robots import load_robot

GAINS = {"kp_a_per_nm": 0.5, "ki_a_per_nms": 10.0, "kdt_as_per_nm": 1e-3}


@pytest.fixture(scope="module")
def arm():
    robot = load_robot("armar6-arm")
    return robot, inertia_range(robot.description.text)


def test_every_arm_joint_meets_the_margins_with_its_record_gains(arm):
    robot, ranges = arm
    for name, a, rng in zip(robot.joints, robot.actuators, ranges, strict=True):
        assert isinstance(a, ElectricActuator) and a.lltc is not None, name
        lp = electric_loop(a, a.params.dt)
        assert (lp.kp, lp.ki, lp.kdt) == a.lltc
        d = loop_design_margins(a.params, rng, lp)  # friction removed, the delay in
        assert d.gm_db >= GM_MIN_DB and d.pm_deg >= PM_MIN_DEG, (name, d)
        assert d.dm_s >= DM_MIN_PERIODS * a.params.dt, (name, d)
        src = robot.record.actuators[name].lltc_source  # type: ignore[union-attr]
        assert src.startswith("designed by jointlab.design.lltc")
        assert f"{rng[0]:.4g} .. {rng[1]:.4g} kg m^2" in src, src


def test_the_elbow_scaled_gains_miss_the_margins(arm):
    """The design is needed: with the sensing delay the elbow's own default LLTC is unstable
    with friction removed (negative margins, docs/limbs.md), and the shoulders' scaled copies
    miss the phase margin."""
    robot, ranges = arm
    elbow = robot.joints.index("ArmL5_Elb1")
    a = robot.actuators[elbow]
    gm, pm, _ = worst_margins(a.params, ranges[elbow], elbow_scaled(a.params))  # type: ignore
    assert gm < 0.0 and pm < 0.0
    a0 = robot.actuators[0]
    assert worst_margins(a0.params, ranges[0], elbow_scaled(a0.params))[1] < PM_MIN_DEG  # type: ignore


def test_inertia_range_brackets_the_single_joint_pose(arm):
    robot, ranges = arm
    lo, hi = ranges[robot.joints.index("ArmL5_Elb1")]
    assert lo <= 0.2 + 1e-9 and hi >= 0.19  # 0.2 kg m^2 about the elbow (the single joint)
    assert all(0.0 < a <= b for a, b in ranges)


def test_lltc_in_an_actuator_map_and_its_errors():
    joints = ("j",)
    (a,) = actuator_map({"j": {"family": "electric", "lltc": {**GAINS, "source": "mine"}}},
                        joints, "map")
    assert isinstance(a, ElectricActuator) and a.lltc == (0.5, 10.0, 1e-3)
    lp = electric_loop(a, 1e-3)
    assert (lp.kp, lp.ki, lp.kdt) == (0.5, 10.0, 1e-3)
    (b,) = actuator_map({"j": {"family": "electric"}}, joints, "map")
    assert electric_loop(b, 1e-3).kp == elbow_scaled(b.params).kp  # type: ignore[union-attr]
    bad = [({"kp": 1}, "unknown lltc key 'kp'"),
           ({"kp_a_per_nm": 1.0}, "lltc needs ki_a_per_nms, kdt_as_per_nm"),
           ({**GAINS, "kp_a_per_nm": -1.0}, "kp_a_per_nm"),
           ({**GAINS, "ki_a_per_nms": float("nan")}, "finite number")]
    for raw, msg in bad:
        with pytest.raises(JointlabError, match=msg):
            actuator_map({"j": {"family": "electric", "lltc": raw}}, joints, "map")
    with pytest.raises(JointlabError, match="electric joints only"):
        actuator_map({"j": {"family": "ideal", "lltc": GAINS, "params": {
            "time_constant_s": 0.002, "torque_limit_nm": 5.0}}}, joints, "map")


def test_gear_damping_scales_with_the_gear_stiffness(arm):
    """Same gear design at every size: the loss time constant D / k is the elbow's."""
    robot, _ = arm
    tc = {a.params.gear_damping_nms_per_rad / a.params.gear_stiffness_nm_per_rad  # type: ignore
          for a in robot.actuators}
    assert max(tc) - min(tc) < 1e-12
    sizes = {a.params.gear_stiffness_nm_per_rad for a in robot.actuators}  # type: ignore
    assert len(sizes) == 3  # large, medium, small
