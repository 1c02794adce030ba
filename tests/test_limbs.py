"""The limb plant, the controller's model, the actuator map and the limb experiments (issue 14),
on small test chains in tests/data (a pendulum, a 2-link arm, a 2-link hydraulic leg)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from jointlab.cli import main
from jointlab.errors import JointlabError
from jointlab.experiments import run_experiment
from jointlab.limbs.actuators import actuator_map
from jointlab.limbs.chain import LimbPlant
from jointlab.limbs.robots import SHIPPED, load_robot
from jointlab.limbs.urdf import read_description
from jointlab.plants.electric import ElectricArmar6, ElectricJointParams

DATA = Path(__file__).parent / "data"
IDEAL = {"time_constant_s": 0.002, "torque_limit_nm": 50.0}
ARM = {"robot": str(DATA / "two_link.urdf"), "actuators": str(DATA / "two_link_actuators.json")}
LEG = {"robot": str(DATA / "leg.urdf"), "actuators": str(DATA / "leg_actuators.json")}


def _robots():
    out = [load_robot(ARM["robot"], ARM["actuators"]), load_robot(LEG["robot"], LEG["actuators"])]
    out += [load_robot(n) for n in SHIPPED]
    return out


def test_one_link_limb_is_the_single_electric_joint():
    """The limb plant's actuator core against MuJoCo's link is electric_step's joint."""
    d = read_description(DATA / "pendulum.urdf")
    acts = actuator_map({"elbow": {"family": "electric", "params": {"torque_noise_nm": 0}}},
                        d.joint_names, "test")
    limb = LimbPlant(d, acts)
    single = ElectricArmar6(replace(ElectricJointParams(), torque_noise_nm=0.0))
    single.reset(0.3, 0.0, None)
    limb.reset(np.array([0.3]))
    worst = 0.0
    for k in range(1500):
        u = 2.0 * np.sin(0.01 * k)
        a, b = single.step(u), limb.step(np.array([u]))
        worst = max(worst, abs(a.theta - b.theta[0]), abs(a.tau - b.tau[0]) / 10.0)
    assert abs(a.theta - 0.3) > 0.1  # it moved
    assert worst < 1e-9


@pytest.mark.parametrize("robot", _robots(), ids=lambda r: r.name)
def test_pinocchio_and_mujoco_agree(robot):
    """g(q), M(q) and forward dynamics of the controller's model (Pinocchio) against the
    plant's (MuJoCo) on random configurations, to 1e-9."""
    model, plant = robot.model(), robot.plant()
    m = plant.model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    lo = np.array([j.lower_rad if j.lower_rad is not None else -3.0
                   for j in robot.description.joints])
    hi = np.array([j.upper_rad if j.upper_rad is not None else 3.0
                   for j in robot.description.joints])
    for _ in range(5):
        q = rng.uniform(lo + 0.05, hi - 0.05)
        qd = rng.normal(size=q.size)
        tau = rng.normal(size=q.size) * 5.0
        assert np.allclose(model.gravity(q), plant.gravity_torque(q), atol=1e-9, rtol=0)
        d.qpos[plant._qa], d.qvel[:] = q, 0.0
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        assert np.allclose(model.mass_matrix(q), M[np.ix_(plant._va, plant._va)], atol=1e-9)
        d.qvel[plant._va], d.qfrc_applied[plant._va] = qd, tau
        mujoco.mj_forward(m, d)
        # the plant's MuJoCo model carries each electric joint's link damping (integrated
        # implicitly; the actuator adds it back): the rigid body sees tau - damping qd
        damp = m.dof_damping[plant._va]
        assert np.allclose(model.forward_dynamics(q, qd, tau - damp * qd), d.qacc[plant._va],
                           atol=1e-9)


def test_point_jacobians_agree():
    robot = load_robot(ARM["robot"], ARM["actuators"])
    model, plant = robot.model(), robot.plant()
    q = np.array([0.4, 0.9])
    plant.reset(q)
    off = np.array([0.01, 0.0, -0.2])
    x, _, J = plant.point_state(plant.body_id("fore"), off)
    assert np.allclose(model.jacobian("fore", off, q), J, atol=1e-12)
    assert np.allclose(model.point("fore", off, q), x, atol=1e-12)


def _write(tmp: Path, name: str, text: str) -> str:
    p = tmp / name
    p.write_text(text)
    return str(p)


def test_description_and_map_errors(tmp_path):
    urdf = (DATA / "two_link.urdf").read_text()
    bad_type = _write(tmp_path, "p.urdf", urdf.replace('name="elbow" type="revolute"',
                                                       'name="elbow" type="prismatic"'))
    with pytest.raises(JointlabError, match="'elbow' has type 'prismatic'"):
        read_description(bad_type)
    no_inertia = urdf.replace('<mass value="1.5"/>', "").replace(
        '<inertia ixx="0.009" iyy="0.01" izz="0.002" ixy="0" ixz="0" iyz="0"/>', "")
    with pytest.raises(JointlabError, match="link 'fore'.*<mass> and <inertia>"):
        read_description(_write(tmp_path, "i.urdf", no_inertia))
    with pytest.raises(JointlabError, match="no <limit>"):
        read_description(_write(tmp_path, "l.urdf", urdf.replace(
            '<limit lower="-0.1" upper="2.6" effort="60" velocity="3"/>', "")))
    joints = ("shoulder", "elbow")
    with pytest.raises(JointlabError, match="joint 'elbow' has no actuator"):
        actuator_map({"shoulder": {"family": "ideal", "params": IDEAL}}, joints, "map")
    with pytest.raises(JointlabError, match="no joint 'wrist' in the limb"):
        actuator_map({"shoulder": {"family": "ideal", "params": IDEAL},
                      "wrist": {"family": "ideal", "params": IDEAL}}, joints, "map")
    with pytest.raises(JointlabError, match="family 'pneumatic' is not one of"):
        actuator_map({"shoulder": {"family": "pneumatic"},
                      "elbow": {"family": "ideal", "params": IDEAL}}, joints, "map")
    with pytest.raises(JointlabError, match="unknown electric parameter 'gear_ration'"):
        actuator_map({"shoulder": {"family": "electric", "params": {"gear_ration": 100}},
                      "elbow": {"family": "ideal", "params": IDEAL}}, joints, "map")
    with pytest.raises(JointlabError, match="needs an actuator map"):
        load_robot(ARM["robot"])


def test_cli_robot_errors_are_one_line_exit_2(tmp_path, capsys):
    missing = str(tmp_path / "nope.urdf")
    assert main(["run", "arm-gravity-hold", "--set", f"robot={missing}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0]
    amap = _write(tmp_path, "a.json", json.dumps({"actuators": {"shoulder": {
        "family": "ideal", "params": IDEAL}}}))
    assert main(["run", "arm-gravity-hold", "--set", f"robot={ARM['robot']}",
                 "--set", f"actuators={amap}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "joint 'elbow' has no actuator" in err[0]


def test_gravity_hold_and_its_mass_error():
    r = run_experiment("arm-gravity-hold", {**ARM, "n_configs": 2, "hold_s": 0.5},
                       plots=False)
    m = r.metrics
    assert m["max_abs_velocity_rad_s"] <= 0.01 and all(c["holds"] for c in r.claims)
    # the heavier true arm sags under the nominal model's compensation
    assert m["max_drift_mass_error_rad"] > 10 * max(m["max_drift_rad"], 1e-4)


def test_tbvc_contact_claims_and_pictures(tmp_path):
    r = run_experiment("arm-tbvc-contact", {**ARM, "start_rad": "0.3,0.5", "rest_s": 1.0,
                                            "contact_s": 1.0}, out_dir=tmp_path)
    assert all(c["holds"] for c in r.claims), r.claims
    assert 1.0 < r.metrics["contact_force_n"] < 140.0  # the hand does hold the arm
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == ["arm-tbvc-contact_contact_joints.png", "arm-tbvc-contact_contact_limb.png"]


def test_leg_stiffness_and_quintic():
    r = run_experiment("leg-stiffness", {**LEG, "start_rad": "0.3,-0.6", "k_pos": "4500,1000",
                                         "k_vel": "250,50", "duration_s": 1.5}, plots=False)
    assert r.metrics["stiffness_error_rel"] < 0.1
    # a knee 10 x less stiff than the hip: the measured x-x stiffness follows it
    r2 = run_experiment("leg-stiffness", {**LEG, "start_rad": "0.3,-0.6", "k_pos": "4500,500",
                                          "k_vel": "250,30", "duration_s": 1.5}, plots=False)
    assert (r2.metrics["stiffness_xx_measured_n_per_m"]
            < 0.9 * r.metrics["stiffness_xx_measured_n_per_m"])
    q = run_experiment("leg-quintic", {**LEG, "start_rad": "0,-0.3", "to_rad": "0.8,-1.2",
                                       "k_pos": "4500,1000", "k_vel": "250,50"}, plots=False)
    assert q.metrics["hip_to_single_error_ratio"] < 1.5
    assert q.metrics["max_tracking_error_rad"] < 0.02


def test_leg_quintic_inverse_dynamics_over_the_servo_dc_gain():
    """The controller's model of its own P servo (DC gain 0.92) in the feed-forward: the hip
    tracks better than with the rigid-body terms alone, and beside the single hip."""
    full = run_experiment("leg-quintic", {"feedforward": "inverse-dynamics"}, plots=False)
    rigid = run_experiment("leg-quintic", {"feedforward": "inertia+coriolis",
                                           "compare_single": False}, plots=False)
    hip = "max_tracking_error_hip_pitch_rad"
    assert full.metrics[hip] < 0.7 * rigid.metrics[hip]
    assert full.metrics["hip_to_single_error_ratio"] < 1.5


def test_active_damping_gains_choice_is_checked(capsys):
    assert main(["run", "arm-active-damping", "--set", "gains=tuned"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "designed, elbow-scaled" in err[0]


def test_light_distal_links_are_integrated_stably():
    """The forearm rotation's link damping (h s / J ~ 1.2 at the arm's 31 sub-steps, its
    friction at its steepest) is MuJoCo's implicit joint damping, at the friction's slope at
    each sub-step's velocity; the stiffer-damped joints only. Held at its gravity currents
    and nudged, the open-loop arm settles instead of ringing in a limit cycle of the
    explicit friction."""
    from jointlab.limbs.chain import IMPLICIT_DAMPING_AT
    from jointlab.plants import electric as el

    robot = load_robot("armar6-arm")
    plant = robot.plant()
    m = plant.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    minv = np.diag(np.linalg.inv(M))
    implicit = []
    for p, i in zip(plant._pe, plant._elec, strict=True):
        s = p[el.P_BL] + p[el.P_CL] / p[el.P_WS] + p[el.P_D]
        stiff = plant.h * s * minv[plant._va[i]] > IMPLICIT_DAMPING_AT
        assert m.dof_damping[plant._va[i]] == (s if stiff else 0.0)
        if stiff:
            implicit.append(robot.joints[i])
    assert "ArmL6_Elb2" in implicit and "ArmL2_Sho1" not in implicit
    q0 = np.array([0.2, 0.3, 0.1, 0.2, 0.8, 0.1, 0.1, 0.1])
    qd0 = np.zeros(8)
    qd0[6:] = 0.02  # nudge the wrists [rad/s]
    plant.reset(q0, qd0)
    u = plant._xe[:, el.X_I].copy()  # the currents that hold the arm [A]
    w = []
    for _ in range(400):
        w.append(plant.true_state().theta_dot[5:])  # the forearm rotation and the wrists
        plant.step(u)
    # the last 100 ms: no oscillation (peak to peak), where the explicit friction rang at
    # 0.005-0.05 rad/s peak to peak without end (the forearm rotation even un-nudged); the
    # nudged wrists creep on at a constant few mrad/s, open loop
    ptp = np.ptp(np.array(w[300:]), axis=0)
    assert ptp.max() < 1e-4, ptp
    # the implicit damping is the friction's slope at the last sub-step's start
    k = robot.joints.index("ArmL6_Elb2")
    e = plant._elec.index(k)
    assert m.dof_damping[plant._va[k]] > 0.0
    assert m.dof_damping[plant._va[k]] < plant._sd[e]  # (not its steepest: it moves)


def test_the_limb_arena_holds_every_limit_at_once():
    """``mujoco_model.ARENA`` (1 MB instead of MuJoCo's 13.6 MB default): the arm driven past every
    joint limit at once steps without a MuJoCo warning (no arena overflow)."""
    import mujoco

    from jointlab.limbs.mujoco_model import ARENA
    from jointlab.limbs.robots import load_robot

    m = load_robot("armar6-arm").plant().model
    assert ARENA == "1M" and m.narena == 2**20  # applied (MuJoCo: 13.6 MB)
    d = mujoco.MjData(m)
    d.qpos[:] = m.jnt_range[:, 1] + 0.01
    d.qvel[:] = 5.0
    for _ in range(100):
        mujoco.mj_step(m, d)
    assert d.nefc == m.njnt
    assert all(w.number == 0 for w in d.warning)
