"""The shipped limb models: MuJoCo and Pinocchio read the same robot from each URDF (gravity,
M(q), forward dynamics, limits, masses and inertias), the records match the URDFs, and each
limb reproduces its single-joint plant at the single-joint pose."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from jointlab.errors import JointlabError
from jointlab.limbs import models, records
from jointlab.plants import make_plant

NAMES = tuple(models.MODELS)
N_RANDOM = 50
TOL = 1e-9


class Pair:
    """One model loaded three ways: the record, MuJoCo and Pinocchio."""

    def __init__(self, name: str) -> None:
        self.rec = models.load_model(name)
        path = str(self.rec.urdf_path)
        self.mj = mujoco.MjModel.from_xml_path(path)
        self.md = mujoco.MjData(self.mj)
        self.pm = pin.buildModelFromUrdf(path)
        self.pd = self.pm.createData()

    def mj_terms(self, q, qd, tau):
        """(g(q), M(q), qdd) from MuJoCo: bias at rest, full inertia, unconstrained qacc."""
        m, d = self.mj, self.md
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q, 0.0, 0.0
        mujoco.mj_forward(m, d)
        g = d.qfrc_bias.copy()
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        d.qvel[:], d.qfrc_applied[:] = qd, tau
        mujoco.mj_forward(m, d)
        return g, full, d.qacc_smooth.copy()

    def pin_terms(self, q, qd, tau):
        m, d = self.pm, self.pd
        g = pin.computeGeneralizedGravity(m, d, q).copy()
        full = pin.crba(m, d, q).copy()
        full = np.triu(full) + np.triu(full, 1).T
        return g, full, pin.aba(m, d, q, qd, tau).copy()

    def random_q(self, rng):
        lo = np.array([max(j.lower_rad, -math.pi) for j in self.rec.joints])
        hi = np.array([min(j.upper_rad, math.pi) for j in self.rec.joints])
        return rng.uniform(lo, hi)


@pytest.fixture(scope="module", params=NAMES)
def pair(request) -> Pair:
    return Pair(request.param)


def test_committed_files_are_the_derivation():
    """Every file is the derivation's text; the arm's LLTC gains (a numerical design) are
    taken from the file and checked against the design to its stated tolerances
    (``design.lltc.check_design``), so the test holds on any machine's floating point."""
    files = records.outputs(records.committed_lltc(), records.committed_conditions())
    for name, text in files.items():
        assert (records.HERE / name).read_text(encoding="utf-8") == text, name
    assert records.check_lltc() == []


def test_both_libraries_see_the_same_joints_and_nothing_added(pair):
    names = pair.rec.joint_names
    n = len(names)
    assert pair.mj.nq == pair.mj.nv == pair.pm.nq == pair.pm.nv == n
    assert tuple(pair.mj.joint(i).name for i in range(pair.mj.njnt)) == names
    assert tuple(pair.pm.names)[1:] == names
    # no armature, damping, friction loss or actuator the URDF did not ask for
    for arr in (pair.mj.dof_armature, pair.mj.dof_damping, pair.mj.dof_frictionloss,
                pair.pm.armature, pair.pm.damping, pair.pm.friction):
        assert np.all(np.asarray(arr) == 0.0)
    assert pair.mj.nu == 0
    assert np.allclose(pair.mj.opt.gravity, [0, 0, -pair.rec.gravity_m_s2], atol=0)
    assert np.allclose(pair.pm.gravity.linear, [0, 0, -pair.rec.gravity_m_s2], atol=0)


def test_gravity_inertia_and_forward_dynamics_agree(pair):
    rng = np.random.default_rng(14)
    n = len(pair.rec.joints)
    for _ in range(N_RANDOM):
        q, qd = pair.random_q(rng), rng.normal(0.0, 1.0, n)
        tau = rng.normal(0.0, 20.0, n)
        g_mj, m_mj, a_mj = pair.mj_terms(q, qd, tau)
        g_pin, m_pin, a_pin = pair.pin_terms(q, qd, tau)
        scale_g = max(1.0, np.abs(g_pin).max())
        assert np.abs(g_mj - g_pin).max() <= TOL * scale_g
        assert np.abs(m_mj - m_pin).max() <= TOL * np.abs(m_pin).max()
        assert np.all(np.linalg.eigvalsh(m_pin) > 0)
        # qdd = M^-1 (tau - C qd - g), with C qd + g from Pinocchio's RNEA at zero acceleration
        bias = pin.rnea(pair.pm, pair.pd, q, qd, np.zeros(n))
        a_formula = np.linalg.solve(m_pin, tau - bias)
        scale_a = max(1.0, np.abs(a_formula).max())
        assert np.abs(a_pin - a_formula).max() <= TOL * scale_a
        assert np.abs(a_mj - a_formula).max() <= TOL * scale_a


def test_limits_read_equal(pair):
    rng = pair.mj.jnt_range
    for i, j in enumerate(pair.rec.joints):
        assert pair.mj.jnt_limited[i]
        assert tuple(rng[i]) == (j.lower_rad, j.upper_rad)
        assert pair.pm.lowerPositionLimit[i] == j.lower_rad
        assert pair.pm.upperPositionLimit[i] == j.upper_rad
        assert pair.pm.velocityLimit[i] == j.velocity_rad_s
        assert pair.pm.effortLimit[i] == j.effort_nm
        assert tuple(pair.mj.jnt_actfrcrange[i]) == (-j.effort_nm, j.effort_nm)


def _urdf_inertials(path: Path) -> dict[str, tuple[float, list[float], np.ndarray]]:
    out = {}
    for lk in ET.parse(path).getroot().iter("link"):
        ine = lk.find("inertial")
        if ine is None:
            continue
        t = {k: float(v) for k, v in ine.find("inertia").attrib.items()}
        tensor = np.array([[t["ixx"], t["ixy"], t["ixz"]], [t["ixy"], t["iyy"], t["iyz"]],
                           [t["ixz"], t["iyz"], t["izz"]]])
        com = [float(x) for x in ine.find("origin").attrib["xyz"].split()]
        out[lk.attrib["name"]] = (float(ine.find("mass").attrib["value"]), com, tensor)
    return out


def test_masses_and_inertias_equal_in_record_urdf_mujoco_and_pinocchio(pair):
    urdf = _urdf_inertials(pair.rec.urdf_path)
    moving = {j.child: pair.pm.getJointId(j.name) for j in pair.rec.joints}
    for lk in pair.rec.links:
        tensor = np.array(lk.inertia_kgm2)
        if lk.mass_kg == 0.0:
            assert lk.name not in urdf and lk.name not in moving
            continue
        m, com, ten = urdf[lk.name]
        assert (m, com) == (lk.mass_kg, list(lk.com_m)) and np.array_equal(ten, tensor)
        b = pair.mj.body(lk.name)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, b.iquat)
        r = rot.reshape(3, 3)
        assert b.mass[0] == lk.mass_kg
        assert np.abs(b.ipos - lk.com_m).max() <= 1e-15
        assert np.abs(r @ np.diag(b.inertia) @ r.T - tensor).max() <= 1e-15
        pi = pair.pm.inertias[moving[lk.name]]
        assert pi.mass == lk.mass_kg
        assert np.abs(pi.lever - lk.com_m).max() <= 1e-15
        assert np.abs(pi.inertia - tensor).max() <= 1e-15
    assert math.isclose(pair.mj.body_mass.sum(), pair.rec.total_mass_kg, rel_tol=1e-15)


def test_frames_sit_at_the_same_place_in_both(pair):
    rng = np.random.default_rng(2)
    for _ in range(5):
        q = pair.random_q(rng)
        pair.md.qpos[:] = q
        mujoco.mj_kinematics(pair.mj, pair.md)
        pin.framesForwardKinematics(pair.pm, pair.pd, q)
        for f in pair.rec.frames:
            p_pin = pair.pd.oMf[pair.pm.getFrameId(f.name)].translation
            assert np.abs(pair.md.body(f.name).xpos - p_pin).max() <= 1e-12


def test_each_limb_reproduces_its_single_joint_plant(pair):
    plant = make_plant(pair.rec.single_joint_plant)
    k = pair.rec.joint_names.index(pair.rec.single_joint)
    j = pair.rec.joint(pair.rec.single_joint)
    inertia = getattr(plant.params, "link_inertia_kgm2", None) or plant.params.inertia_kgm2
    for theta in np.linspace(j.lower_rad, j.upper_rad, 13):
        q = pair.rec.single_joint_q(theta)
        g, m, _ = pair.pin_terms(q, np.zeros_like(q), np.zeros_like(q))
        g_mj, m_mj, _ = pair.mj_terms(q, np.zeros_like(q), np.zeros_like(q))
        # the plants' gravity_torque is the torque gravity exerts; g(q) is what holds it
        assert abs(-g[k] - plant.gravity_torque(theta)) <= TOL
        assert abs(-g_mj[k] - plant.gravity_torque(theta)) <= TOL
        assert abs(m[k, k] - inertia) <= TOL and abs(m_mj[k, k] - inertia) <= TOL


def test_the_arms_elbow_does_not_depend_on_forearm_rotation():
    p = Pair("armar6-arm")
    k, r = p.rec.joint_names.index("ArmL5_Elb1"), p.rec.joint_names.index("ArmL6_Elb2")
    e = make_plant("electric-armar6").params
    for theta, roll in ((0.3, 1.0), (1.2, -2.5), (2.0, 3.0)):
        q = p.rec.single_joint_q(theta)
        q[r] = roll
        g, m, _ = p.pin_terms(q, np.zeros_like(q), np.zeros_like(q))
        assert abs(g[k] - e.mgl_nm * math.sin(theta)) <= TOL
        assert abs(m[k, k] - e.link_inertia_kgm2) <= TOL


@pytest.mark.parametrize("model, frame, joint, axis, sign", [
    ("armar6-arm", "hand_tcp", "ArmL2_Sho1", 0, 1),   # flexion: the hand goes forward
    ("armar6-arm", "hand_tcp", "ArmL3_Sho2", 1, 1),   # abduction: out to the left
    ("armar6-arm", "hand_tcp", "ArmL5_Elb1", 0, 1),   # elbow flexion: forward
    ("armar6-arm", "hand_tcp", "ArmL1_Cla1", 0, 1),   # clavicle: the shoulder forward
    ("sarcos-leg", "foot", "hip_pitch", 0, 1),        # paper 000: + is forward
    ("sarcos-leg", "foot", "knee_pitch", 0, -1),      # knee flexion: the foot goes back
])
def test_positive_joint_motion_goes_where_the_record_says(model, frame, joint, axis, sign):
    p = Pair(model)
    q = np.zeros(p.pm.nq)
    q[p.rec.joint_names.index(joint)] = 0.3
    pin.framesForwardKinematics(p.pm, p.pd, q)
    moved = p.pd.oMf[p.pm.getFrameId(frame)].translation.copy()
    pin.framesForwardKinematics(p.pm, p.pd, np.zeros(p.pm.nq))
    rest = p.pd.oMf[p.pm.getFrameId(frame)].translation
    assert sign * (moved[axis] - rest[axis]) > 0.01


def test_every_actuator_holds_its_limb_anywhere(pair):
    rng = np.random.default_rng(7)
    effort = np.array([j.effort_nm for j in pair.rec.joints])
    worst = np.zeros(len(effort))
    for _ in range(500):
        g = pin.computeGeneralizedGravity(pair.pm, pair.pd, pair.random_q(rng))
        worst = np.maximum(worst, np.abs(g))
    assert np.all(worst < effort), dict(zip(pair.rec.joint_names, worst.round(2), strict=True))


def test_leg_scaling_gives_the_papers_straight_leg():
    leg = models.load_model("sarcos-leg")
    hip = make_plant("hydraulic-paper").params
    p = Pair("sarcos-leg")
    q = leg.single_joint_q(0.5)
    _, m, _ = p.pin_terms(q, np.zeros(2), np.zeros(2))
    assert abs(m[0, 0] - hip.inertia_kgm2) <= TOL
    # a bent knee brings the shank closer to the hip axis: less inertia, less gravity torque
    q_bent = np.array([0.5, 1.0])
    g_b, m_b, _ = p.pin_terms(q_bent, np.zeros(2), np.zeros(2))
    assert m_b[0, 0] < hip.inertia_kgm2
    assert g_b[0] < hip.mgl_nm * math.sin(0.5)
    assert leg.joint("hip_pitch").lower_rad == -0.464
    assert all(a.family == "hydraulic" for a in leg.actuators.values())


def _record(name: str) -> dict:
    return json.loads((records.HERE / models.MODELS[name]).read_text(encoding="utf-8"))


@pytest.mark.parametrize("edit, message", [
    (lambda a: a.pop("ArmL7_Wri1"), "joint 'ArmL7_Wri1' has no actuator"),
    (lambda a: a.update(ArmL9=a["ArmL1_Cla1"]), "no joint 'ArmL9'"),
    (lambda a: a["ArmL5_Elb1"].update(family="pneumatic"), "family 'pneumatic' is not one of"),
    (lambda a: a["ArmL5_Elb1"]["params"].update(gear_ration=100.0),
     "unknown electric parameter 'gear_ration' (did you mean 'gear_ratio'?)"),
    (lambda a: a["ArmL5_Elb1"]["params"].update(link_mass_kg=3.0),
     "unknown electric parameter 'link_mass_kg'"),
    (lambda a: a["ArmL5_Elb1"]["params"].update(gear_ratio=0.5), "gear_ratio=0.5 is out of range"),
    (lambda a: a["ArmL5_Elb1"]["params"].update(gear_ratio=float("nan")), "finite number"),
    (lambda a: a.update(ArmL8_Wri2={"family": "ideal", "params": {"time_constant_s": 0.01}}),
     "the ideal family needs torque_limit_nm"),
    (lambda a: a["ArmL5_Elb1"]["lltc"].update(mount_conditions={"theta_rad": [0.0]}),
     "mount_conditions: expected a list"),
    (lambda a: a["ArmL5_Elb1"]["lltc"]["mount_conditions"][0].update(payload_kg=-1.0),
     "payload_kg=-1.0 is out of range"),
    (lambda a: a["ArmL5_Elb1"]["lltc"]["mount_conditions"][0].update(theta_rad=["x"]),
     "theta_rad"),
    (lambda a: a["ArmL5_Elb1"]["lltc"]["mount_conditions"].append({"q": [0.0]}),
     "expected {theta_rad"),
])
def test_bad_actuator_maps_are_one_line_errors(edit, message):
    rec = _record("armar6-arm")
    edit(rec["actuators"])
    with pytest.raises(JointlabError) as e:
        models.parse_actuator_map(rec["actuators"], models.load_model("armar6-arm").joint_names)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_actuator_map_file_and_ideal_family(tmp_path):
    names = models.load_model("sarcos-leg").joint_names
    f = tmp_path / "map.json"
    f.write_text(json.dumps({"actuators": {
        "hip_pitch": {"family": "ideal", "params": {"time_constant_s": 0.005,
                                                    "torque_limit_nm": 200.0}},
        "knee_pitch": {"family": "hydraulic", "params": {"d2_per_s": 20.0}}}}))
    amap = models.load_actuator_map(f, names)
    assert amap["hip_pitch"].family == "ideal" and amap["knee_pitch"].params == {"d2_per_s": 20.0}
    f.write_text("{not json")
    with pytest.raises(JointlabError, match="not JSON"):
        models.load_actuator_map(f, names)
    with pytest.raises(JointlabError, match="does not exist"):
        models.load_actuator_map(tmp_path / "nope.json", names)


def test_bad_records_are_one_line_errors(tmp_path):
    rec = _record("armar6-arm")
    rec["links"][1]["inertia_kgm2"]["value"].update(ixx=1.0)  # A + B < C
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(rec))
    with pytest.raises(JointlabError, match="not a physical inertia"):
        models.load_record(f)
    rec = _record("armar6-arm")
    rec["joints"][0]["type"] = "continuous"
    f.write_text(json.dumps(rec))
    with pytest.raises(JointlabError, match="'continuous' is not supported"):
        models.load_record(f)
    with pytest.raises(JointlabError, match="no limb model 'armar7-arm'.*armar6-arm"):
        models.load_model("armar7-arm")
