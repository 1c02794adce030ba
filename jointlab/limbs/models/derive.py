"""How the shipped limb models follow from their sources (the derivation, written once).

This module builds the records from their sources (pure data); ``jointlab.limbs.records``
adds the arm's designed LLTC gains and writes the files: ``python -m jointlab.limbs.records``
rewrites ``armar6_arm.{urdf,json}`` and ``sarcos_leg.{urdf,json}`` next to this file;
``--check`` only compares (a test does the same, so the committed files are the derivation's
output and nobody edits one without the other).

Conventions of both models: SI units; base frame x forward, y left, z up; every link frame is
parallel to the base frame at q = 0 (all origins have rpy = 0), so an axis reads in base
coordinates at the zero pose. The zero pose is the limb hanging straight down: the arm with
the elbow extended (the single-joint ``electric-armar6`` experiment's start, paper 001 Fig. 1),
the leg straight (paper 000: "0.0 radians is straight down, positive movement is forward").
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from jointlab.plants.electric import GRAVITY, ElectricJointParams
from jointlab.plants.hydraulic_paper import PAPER_STOP_RAD, HydraulicPaperParams
from jointlab.plants.hydraulic_physical_params import HydraulicPhysicalParams

HERE = Path(__file__).resolve().parent
SCHEMA = "jointlab-limb-model/1"
#: range given to joints the robot turns without end (see ``_UNLIMITED``) [rad]
TWO_PI = 2.0 * math.pi

REFERENCES = {
    "asfour2019": "T. Asfour et al., ARMAR-6: A High-Performance Humanoid for Human-Robot "
                  "Collaboration in Real-World Scenarios, IEEE Robotics & Automation Magazine "
                  "26(4), 2019 (8-DoF arms incl. a clavicle joint, joint torque control in "
                  "every arm joint)",
    "armarx": "KIT ArmarX robot interface of ARMAR-6: arm joint names and order ArmL1_Cla1, "
              "ArmL2_Sho1, ArmL3_Sho2, ArmL4_Sho3, ArmL5_Elb1, ArmL6_Elb2, ArmL7_Wri1, "
              "ArmL8_Wri2",
    "iai": "IAI Bremen ARMAR-6 URDF (package iai_armar6_description, as shipped in the "
           "cram2/pycram repository, resources/robots/Armar6.urdf): a third-party model, not "
           "KIT's own table; link masses, centres of mass, inertias, offsets and limits",
    "rader2017": "S. Rader, L. Kaul, P. Weiner, T. Asfour, Highly Integrated Sensor-Actuator-"
                 "Controller Units for Modular Robot Design, IEEE AIM 2017 (slip rings: the "
                 "units turn without end)",
    "paper001": "paper 001 (TBVC on the ARMAR-6 elbow), Sec. 2.1: BLDC motor, strain-wave gear "
                "1:160, strain-gauge output torque sensor",
    "electric": "jointlab plant electric-armar6 (ElectricJointParams, docs/electric.md)",
    "paper000": "paper 000 (Sarcos hip pitch joint): identified A, B at 0.5 rad, I = 4.25 kg m^2, "
                "metal hard stop at -0.464 rad, 0 rad = straight down, + = forward",
    "hydraulic": "jointlab plant hydraulic-paper (HydraulicPaperParams.from_paper, "
                 "docs/hydraulic_paper.md)",
    "physical": "jointlab plant hydraulic-physical (HydraulicPhysicalParams, "
                "docs/hydraulic_physical.md)",
    "winter": "D. A. Winter, Biomechanics and Motor Control of Human Movement, anthropometric "
              "table (segment lengths / body height, masses / body mass, centre-of-mass and "
              "radius-of-gyration / segment length)",
}

_UNLIMITED = ("unlimited on the robot (rader2017: slip rings; 'continuous' in iai); +-2 pi here "
              "so that Pinocchio keeps one coordinate per joint (it models a URDF continuous "
              "joint with (cos q, sin q))")


def sourced(value, source: str) -> dict:
    """A value with its source (citation key from ``REFERENCES``, or 'estimate: how')."""
    return {"value": value, "source": source}


def inertia(ixx: float, iyy: float, izz: float) -> dict[str, float]:
    """A diagonal inertia tensor about the centre of mass, link axes [kg m^2]."""
    return {"ixx": ixx, "iyy": iyy, "izz": izz, "ixy": 0.0, "ixz": 0.0, "iyz": 0.0}


def link(name: str, mass: float, com: list[float], tensor: dict, src_mass: str, src_com: str,
         src_inertia: str) -> dict:
    return {"name": name, "mass_kg": sourced(mass, src_mass), "com_m": sourced(com, src_com),
            "inertia_kgm2": sourced(tensor, src_inertia)}


def joint(name: str, parent: str, child: str, origin: list[float], src_origin: str,
          axis: list[float], meaning: str, lower: float, upper: float, src_range: str,
          velocity: float, src_velocity: str, effort: float, src_effort: str) -> dict:
    velocity, effort = float(f"{velocity:.6g}"), float(f"{effort:.6g}")
    return {"name": name, "type": "revolute", "parent": parent, "child": child,
            "origin_m": sourced(origin, src_origin), "axis": axis, "positive": meaning,
            "lower_rad": sourced(lower, src_range), "upper_rad": sourced(upper, src_range),
            "velocity_rad_s": sourced(velocity, src_velocity),
            "effort_nm": sourced(effort, src_effort)}


# -- ARMAR-6 arm ---------------------------------------------------------------------------
#: peak output torque of each electric actuator size [N m] and where the number comes from
ARM_SIZES = {
    "large": (176.0, "estimate: the order of KIT's large SAC unit (rader2017, from memory, "
                     "not checked against its table)"),
    "medium": (None, "electric: the single-joint elbow actuator unchanged"),
    "small": (20.0, "estimate: holds a 10 kg object 0.1 m from the wrist (asfour2019's 10 kg "
                    "payload per arm, from memory)"),
}
#: ElectricJointParams fields scaled with the size factor s = peak torque / the elbow's
#: (the gear damping with its stiffness: the same loss time constant D / k = 0.5 ms)
ELECTRIC_SCALED = ("torque_constant_nm_per_a", "rotor_inertia_kgm2", "gear_stiffness_nm_per_rad",
                   "gear_damping_nms_per_rad", "motor_viscous_nms_per_rad", "motor_coulomb_nm",
                   "link_viscous_nms_per_rad",
                   "link_coulomb_nm")


def electric_actuator(size: str) -> tuple[dict, float, float]:
    """(actuator entry, peak torque [N m], no-load speed [rad/s]) of an arm actuator size."""
    base = ElectricJointParams()
    peak, why = ARM_SIZES[size]
    s = 1.0 if peak is None else peak / base.peak_torque_nm
    params: dict[str, Any] = {"gear_ratio": base.gear_ratio}
    params.update({k: getattr(base, k) * s for k in ELECTRIC_SCALED})
    p = ElectricJointParams(**params)
    speed = p.bus_voltage_v / p.torque_per_amp_nm_per_a
    scaling = ("none: the single joint's parameters" if s == 1.0 else
               f"estimate: s = {s:.6g} = peak torque / the elbow's {base.peak_torque_nm:g} N m "
               f"scales {', '.join(ELECTRIC_SCALED)} (a bigger motor, gear and bearing of the "
               "same design); current limit, bus, current loop and sensor unchanged")
    entry = {"family": "electric", "size": size, "params": params,
             "source": f"paper001 (gear 1:160); peak torque: {why}; scaling: {scaling}"}
    return entry, p.peak_torque_nm, speed


def _distal(forearm_joint_to_wrist: float) -> list[dict]:
    """The elbow's subtree (elbow link, forearm, wrist, hand), made to equal the single
    joint's forearm: total mass m, centre of mass l on the forearm axis and inertia I_c about
    that centre (elbow axis direction). The wrist and hand are set and the forearm's centre of
    mass and transverse inertia solve the two remaining equations."""
    e = ElectricJointParams()
    m, lc, ic = e.link_mass_kg, e.link_com_m, e.link_inertia_com_kgm2
    w = forearm_joint_to_wrist
    fixed = [  # name, mass [kg], CoM along the forearm from the elbow [m], (ixx, iyy, izz)
        ("elbow", 0.9, 0.08, (8e-4, 8e-4, 8e-4)),
        ("wrist", 0.2, w, (1e-4, 1e-4, 1e-4)),
        ("hand", 0.35, w + 0.056, (4e-4, 4e-4, 3e-4)),
    ]
    m_f = m - sum(f[1] for f in fixed)
    r_f = (m * lc - sum(f[1] * f[2] for f in fixed)) / m_f
    spread = sum(f[1] * (f[2] - lc) ** 2 for f in fixed) + m_f * (r_f - lc) ** 2
    i_f = ic - spread - sum(f[3][1] for f in fixed)
    if not (m_f > 0 and 0 < r_f < w and i_f > 0):
        raise AssertionError("the single joint's forearm admits no such split")
    why = (f"estimate: the subtree of ArmL5_Elb1 equals the electric-armar6 forearm (m = {m:g} "
           f"kg, l = {lc:g} m, I_c = {ic:g} kg m^2); iai's own distal links weigh 8.4 kg (with its "
           "0.93 kg hand) with their centre of mass about 0.27 m from the elbow (m g l about "
           "22 N m against the single joint's 7.85 N m), and I_c = 0.04 kg m^2 (radius of "
           "gyration 0.10 m) leaves room for only a light hand close to the wrist")
    solved = "; forearm centre of mass and transverse inertia solved from the two equations"
    out = []
    for name, mass, r, (ixx, iyy, izz) in (fixed[0], ("forearm", m_f, r_f, (i_f, i_f, 1.5e-3)),
                                           *fixed[1:]):
        # CoM in the frame of the body's own joint (the wrist and hand sit at the wrist)
        z = r if name in ("elbow", "forearm") else r - w
        out.append(link(name, mass, [0.0, 0.0, 0.0 - z], inertia(ixx, iyy, izz), why,
                        why + (solved if name == "forearm" else ""), why + (
                            solved if name == "forearm" else "")))
    return out


def arm_record() -> dict:
    """The ``armar6-arm`` record (left arm; see the module docstring for the frames)."""
    c15, s15 = 0.3 * math.cos(math.radians(15.0)), 0.3 * math.sin(math.radians(15.0))
    drop = "products of inertia (at most 4.1e-3 kg m^2) dropped"
    links = [
        {"name": "torso", "mass_kg": sourced(0.0, "fixed base"),
         "com_m": sourced([0.0, 0.0, 0.0], "fixed base"),
         "inertia_kgm2": sourced(inertia(0.0, 0.0, 0.0), "fixed base")},
        link("clavicle", 3.5488, [0.0, 0.1419, 0.0283], inertia(0.018383, 0.014306, 0.010714),
             "iai: arm_t12", "iai: arm_t12 (lateral, up)", f"iai: arm_t12 diagonal; {drop}"),
        link("shoulder1", 3.03804, [0.0, 0.0211, 0.0], inertia(0.009401, 0.013138, 0.012958),
             "iai: arm_t23", "iai: arm_t23, 21 mm along the ArmL2_Sho1 axis (a 4 mm offset "
             "dropped)", f"iai: arm_t23 diagonal (iyy about the joint axis); {drop}"),
        link("shoulder2", 3.46206, [0.0, 0.0, -0.11], inertia(0.015225, 0.009438, 0.011775),
             "iai: arm_t34", "iai: arm_t34, 0.11 m down the upper arm (13 mm offset dropped)",
             f"iai: arm_t34 diagonal (izz about the arm axis); {drop}"),
        link("upperarm", 3.31477, [-0.0332, 0.0163, -0.315],
             inertia(0.011775, 0.018629, 0.017761), "iai: arm_t45",
             "iai: arm_t45 (0.315 m down the arm, 33 mm toward the elbow offset)",
             f"iai: arm_t45 diagonal; {drop}"),
    ]
    wrist_m = 0.364
    links += _distal(wrist_m)
    large, peak_l, speed_l = electric_actuator("large")
    medium, peak_m, speed_m = electric_actuator("medium")
    small, peak_s, speed_s = electric_actuator("small")
    spd = "electric: no-load speed bus_voltage / (N k_t) of its actuator (iai lists 1.71 rad/s)"
    eff = "the actuator's peak torque N k_t i_max"
    specs = [  # name, parent, child, origin, origin source, axis, meaning, lo, hi, range
        ("ArmL1_Cla1", "torso", "clavicle", [0.0, 0.0, 0.0], "base at the clavicle axis",
         [0.0, 0.0, -1.0], "clavicle swings the shoulder forward (vertical axis)",
         -1.3962634016, 1.3962634016, "iai: +-80 deg", large, peak_l, speed_l),
        ("ArmL2_Sho1", "clavicle", "shoulder1", [0.0, c15, s15],
         "iai: 0.3 m from the clavicle axis, 15 deg up; the 15 deg tilt of iai's ArmL2_Sho1 "
         "axis is dropped (estimate: keeps the zero pose a hanging arm)",
         [0.0, -1.0, 0.0], "flexion: the hanging arm swings forward", -TWO_PI, TWO_PI,
         _UNLIMITED, large, peak_l, speed_l),
        ("ArmL3_Sho2", "shoulder1", "shoulder2", [0.0, 0.0, 0.0], "iai: same point",
         [1.0, 0.0, 0.0], "abduction: the arm swings out to the left", -0.24, 3.1, "iai",
         large, peak_l, speed_l),
        ("ArmL4_Sho3", "shoulder2", "upperarm", [0.0, 0.0, 0.0], "iai: same point",
         [0.0, 0.0, 1.0], "upper-arm rotation", -TWO_PI, TWO_PI, _UNLIMITED, large, peak_l,
         speed_l),
        ("ArmL5_Elb1", "upperarm", "elbow", [-0.055, 0.0, -0.409],
         "iai: 0.409 m down the upper arm, 55 mm off its axis (behind it: estimate)",
         [0.0, -1.0, 0.0], "elbow flexion, 0 = extended (electric-armar6's theta)", 0.0, 2.51,
         "iai", medium, peak_m, speed_m),
        ("ArmL6_Elb2", "elbow", "forearm", [0.0, 0.0, 0.0], "iai: same point",
         [0.0, 0.0, 1.0], "forearm rotation", -TWO_PI, TWO_PI, _UNLIMITED, medium, peak_m,
         speed_m),
        ("ArmL7_Wri1", "forearm", "wrist", [0.0, 0.0, -wrist_m], "iai: forearm 0.364 m",
         [1.0, 0.0, 0.0], "wrist 1 (which wrist axis is first: estimate)", -0.64, 0.64, "iai",
         small, peak_s, speed_s),
        ("ArmL8_Wri2", "wrist", "hand", [0.0, 0.0, 0.0], "iai: same point",
         [0.0, -1.0, 0.0], "wrist 2, the hand swings forward", -1.52, 1.52, "iai", small,
         peak_s, speed_s),
    ]
    joints, actuators = [], {}
    for (name, parent, child, origin, src_o, axis, meaning, lo, hi, src_r, act, peak,
         speed) in specs:
        joints.append(joint(name, parent, child, origin, src_o, axis, meaning, lo, hi, src_r,
                            speed, spd, peak, eff))
        actuators[name] = act
    frames = [
        {"name": "forearm_contact", "parent": "forearm",
         "origin_m": sourced([0.0, 0.0, -0.25], "electric: the hand's lever arm 0.25 m (mid "
                             "forearm) of HandBlock / PersonPush, docs/electric.md")},
        {"name": "hand_tcp", "parent": "hand",
         "origin_m": sourced([0.0, 0.0, -0.15], "estimate: palm centre, as iai's tool frame "
                             "(0.15 m from the hand root)")},
    ]
    return {
        "schema": SCHEMA, "name": "armar6-arm", "urdf": "armar6_arm.urdf",
        "summary": "ARMAR-6's left arm: clavicle, 3 shoulder, elbow, forearm rotation and 2 "
                   "wrist joints (armarx order), every joint an electric actuator (BLDC, "
                   "current loop, strain-wave gear, torque sensor); kinematics and the proximal "
                   "masses from iai, the elbow's subtree equal to the electric-armar6 forearm",
        "gravity_m_s2": GRAVITY, "references": REFERENCES, "links": links, "joints": joints,
        "frames": frames, "actuators": actuators,
        "single_joint": {"joint": "ArmL5_Elb1", "plant": "electric-armar6",
                         "other_joints_rad": {j["name"]: 0.0 for j in joints
                                              if j["name"] != "ArmL5_Elb1"},
                         "note": "paper 001's experiment: the upper arm hangs, the elbow axis "
                                 "is horizontal, the forearm swings in the vertical plane"},
    }


# -- Sarcos leg ----------------------------------------------------------------------------
#: Winter's table (fractions of body height H / body mass / segment length)
WINTER = {"thigh_len": 0.245, "shank_len": 0.246, "ankle_height": 0.039, "foot_len": 0.152,
          "thigh_mass": 0.100, "shank_mass": 0.0465, "foot_mass": 0.0145, "thigh_com": 0.433,
          "shank_com": 0.433, "thigh_gyr": 0.323, "shank_gyr": 0.302, "foot_gyr": 0.475}
#: axial radius of gyration of thigh and shank / segment length (estimate: a cylinder of a
#: sixth of its length in radius)
AXIAL_GYR = 0.12


def _leg_segments() -> dict:
    """Segment geometry and masses of a human-proportioned leg whose straight-leg inertia
    about the hip and M g l are the paper's (two equations fix body height H and leg mass M)."""
    w = WINTER
    hyd = HydraulicPaperParams.from_paper()
    ml = hyd.mgl_nm / GRAVITY
    f_leg = w["thigh_mass"] + w["shank_mass"] + w["foot_mass"]
    lt, ls, ha = w["thigh_len"], w["shank_len"], w["ankle_height"]
    parts = [  # mass fraction of the leg, CoM below the hip / H, radius of gyration / H
        (w["thigh_mass"] / f_leg, w["thigh_com"] * lt, w["thigh_gyr"] * lt),
        (w["shank_mass"] / f_leg, lt + w["shank_com"] * ls, w["shank_gyr"] * ls),
        (w["foot_mass"] / f_leg, lt + ls + 0.5 * ha, w["foot_gyr"] * w["foot_len"]),
    ]
    alpha = sum(f * c for f, c, _ in parts)
    beta = sum(f * (c * c + k * k) for f, c, k in parts)
    h = hyd.inertia_kgm2 / ml * alpha / beta
    mass = ml / (h * alpha)
    return {"H": h, "M": mass, "hyd": hyd, "parts": parts, "f_leg": f_leg}


def leg_record() -> dict:
    """The ``sarcos-leg`` record: hip pitch (the paper's joint) and knee, sagittal."""
    seg = _leg_segments()
    h, mass, hyd, w = seg["H"], seg["M"], seg["hyd"], WINTER
    lt, ls, ha = w["thigh_len"] * h, w["shank_len"] * h, w["ankle_height"] * h
    scale = (f"estimate: Winter's proportions scaled so that the straight leg has the paper's "
             f"I = {hyd.inertia_kgm2:.6g} kg m^2 about the hip and M g l = {hyd.mgl_nm:.6g} N m "
             f"(hydraulic): body height H = {h:.4g} m, leg mass M = {mass:.4g} kg (a "
             f"{mass / seg['f_leg']:.0f} kg body)")
    (ft, ct, kt), (fs, cs, ks), (ff, cf, kf) = seg["parts"]
    m_t = ft * mass
    thigh = link("thigh", m_t, [0.0, 0.0, -ct * h],
                 inertia((kt * h) ** 2 * m_t, (kt * h) ** 2 * m_t, (AXIAL_GYR * lt) ** 2 * m_t),
                 scale, scale, scale + f"; axial radius of gyration {AXIAL_GYR} L (estimate)")
    # shank + foot (fused: no ankle joint), CoM below the knee
    m_s, m_f = fs * mass, ff * mass
    z_s, z_f = cs * h - lt, cf * h - lt
    m_sf = m_s + m_f
    z_c = (m_s * z_s + m_f * z_f) / m_sf
    i_tr = m_s * ((ks * h) ** 2 + (z_s - z_c) ** 2) + m_f * ((kf * h) ** 2 + (z_f - z_c) ** 2)
    i_ax = m_s * (AXIAL_GYR * ls) ** 2 + m_f * (kf * h) ** 2
    shank = link("shank", m_sf, [0.0, 0.0, -z_c], inertia(i_tr, i_tr, i_ax),
                 scale + "; shank and foot in one link (foot centre of mass half the ankle "
                 "height below the ankle, on the leg axis)", scale, scale)
    links = [{"name": "pelvis", "mass_kg": sourced(0.0, "fixed base (paper000: the robot is "
                                                   "held at the pelvis in a test stand)"),
              "com_m": sourced([0.0, 0.0, 0.0], "fixed base"),
              "inertia_kgm2": sourced(inertia(0.0, 0.0, 0.0), "fixed base")}, thigh, shank]
    phys = HydraulicPhysicalParams()
    dp = phys.supply_pressure_pa - phys.return_pressure_pa
    arm = phys.moment_arm_m(hyd.theta_op_rad)
    effort = dp * phys.area_a_m2 * arm
    flow = phys.rated_flow_m3_per_s * math.sqrt(dp / phys.rated_drop_pa)
    speed = flow / (phys.area_a_m2 * arm)
    src_eff = (f"physical: (p_supply - p_return) A a(0.5 rad) = {dp:.4g} Pa x "
               f"{phys.area_a_m2:.4g} m^2 x {arm:.4g} m")
    src_spd = (f"physical: no-load valve flow / (A a(0.5 rad)), the rated "
               f"{phys.rated_flow_m3_per_s:.4g} m^3/s at {phys.rated_drop_pa:.4g} Pa drop "
               "scaled to the full supply drop")
    act_params = {"d2_per_s": hyd.d2_per_s, "a2d3_nm_per_rad": hyd.a2d3_nm_per_rad,
                  "ak_nm_per_s": hyd.ak_nm_per_s, "valve_ratio": hyd.valve_ratio,
                  "viscous_nms_per_rad": hyd.viscous_nms_per_rad,
                  "stop_stiffness_nm_per_rad": hyd.stop_stiffness_nm_per_rad,
                  "stop_damping_nms_per_rad": hyd.stop_damping_nms_per_rad}
    hip_act = {"family": "hydraulic", "params": act_params,
               "source": "hydraulic: the paper's identified actuator (d2, a^2 d3, a k, valve "
                         "ratio; viscous friction b = d1 I), unscaled"}
    knee_act = {"family": "hydraulic", "params": dict(act_params),
                "source": "estimate: the hip's actuator unscaled (paper000 Sec. II: all its "
                          "hydraulic joints use the same linear actuator, hip pitch and knee "
                          "the same linkage; no knee data is given)"}
    joints = [
        joint("hip_pitch", "pelvis", "thigh", [0.0, 0.0, 0.0], "base at the hip axis",
              [0.0, -1.0, 0.0], "forward (paper000)", PAPER_STOP_RAD, hyd.stop_upper_rad,
              "paper000: rear hard stop -0.464 rad; hydraulic: forward stop 1.8 rad "
              "(assumed there)", speed, src_spd, effort, src_eff),
        joint("knee_pitch", "thigh", "shank", [0.0, 0.0, -lt], scale + " (thigh length)",
              [0.0, 1.0, 0.0], "flexion: the shank swings backward", 0.0, 2.1,
              "estimate: straight to a human knee's ~120 deg flexion", speed,
              "estimate: the hip's actuator", effort, "estimate: the hip's actuator"),
    ]
    frames = [{"name": "foot", "parent": "shank",
               "origin_m": sourced([0.0, 0.0, -(ls + ha)], scale + " (shank + ankle height: "
                                   "the sole)")}]
    return {
        "schema": SCHEMA, "name": "sarcos-leg", "urdf": "sarcos_leg.urdf",
        "summary": "A sagittal Sarcos leg: the paper's hip pitch joint and a knee, both the "
                   "paper's hydraulic actuator; no ankle (the foot is fused into the shank: "
                   "hip and knee span the foot's sagittal position, so the foot Jacobian is "
                   "square, and the paper gives nothing to scale an ankle from)",
        "gravity_m_s2": GRAVITY, "references": REFERENCES, "links": links, "joints": joints,
        "frames": frames, "actuators": {"hip_pitch": hip_act, "knee_pitch": knee_act},
        "single_joint": {"joint": "hip_pitch", "plant": "hydraulic-paper",
                         "other_joints_rad": {"knee_pitch": 0.0},
                         "note": "paper 000's tests move the whole straight leg about the hip"},
    }
