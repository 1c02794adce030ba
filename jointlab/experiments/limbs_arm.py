"""Arm experiments on the chain's own dynamics (issue 14): active damping and back-driving.

``arm-active-damping`` tests the ARMAR-6 paper's reason for active damping: "torque control in
a kinematic chain where all the joints along the chain influence each other can lead to
oscillations even if each joint-level torque controller on its own is stable". Each joint's
LLTC runs at ``gain_scale`` times the tuned gains; each is checked alone, the other joints
welded at q0 (``lock_joints``: the same URDF with fixed joints, so the joint sees M_ii(q0)
and its gravity), then all together in the chain, then in the chain with active damping k_d
(its torque law -k_d theta_dot and the k_d-adaptive gains of the LLTC, paper 001 Sec. 3).
The same torque pulse excites all runs. ``gains``: each joint's designed LLTC (the actuator
map's ``lltc``) or the elbow's tuned gains scaled by N k_t on every joint (joint-by-joint
tuning of one joint, the paper's situation). docs/limbs.md: in this model a joint in the chain
never sees more link inertia than welded, and its loop only loses stability with more; the
claim of a chain oscillation fails.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from jointlab.contact import ISO_HAND_FORCE_LIMIT_N
from jointlab.control.base import FeedForwardTorque, TorqueSum
from jointlab.control.lltc import LowLevelTorqueControl
from jointlab.control.tbvc import ActiveDamping
from jointlab.errors import JointlabError
from jointlab.experiments import register
from jointlab.experiments.limbs import (
    DT,
    common_params,
    per_joint,
    plant_of,
    robot_of,
    start_angles,
    tbvc_params,
    tbvc_parts,
)
from jointlab.experiments.metrics import rms
from jointlab.experiments.spec import Case, Claim, Experiment, Param
from jointlab.limbs.actuators import ElectricActuator
from jointlab.limbs.chain import LimbPlant
from jointlab.limbs.control import ChainGravity, JointTerm, LimbController, electric_loop
from jointlab.limbs.lltc_design import elbow_scaled
from jointlab.limbs.loop import JointReferences, PushingHand, joint_array
from jointlab.limbs.model import ChainModel
from jointlab.limbs.plots import limb_plot
from jointlab.limbs.urdf import lock_joints
from jointlab.log import Log
from jointlab.signals import StartState
from jointlab.trajectories import TorqueProfile

#: the torque pulse on every joint [s] and the windows: tracking over the pulse and its
#: ring-down, oscillation after it
PULSE_S = (0.2, 0.25)
TRACK_S = (0.2, 0.4)
LATE_S = 0.6


#: the LLTC gains arm-active-damping can run: each joint's own (the actuator map's, designed
#: by the margins) or the elbow's tuned gains scaled by N k_t on every joint
GAINS = ("designed", "elbow-scaled")


def _loop(a: ElectricActuator, scale: float, gains: str):
    lp = electric_loop(a, DT) if gains == "designed" else elbow_scaled(a.params)
    return replace(lp, kp=lp.kp * scale, kdt=lp.kdt * scale)


def _stack(description, actuators, gain_scale: float, k_d: float, gains: str
           ) -> LimbController:
    """LLTC per joint (gains times gain_scale) on chain gravity + tau_ff - k_d theta_dot."""
    g = ChainGravity(ChainModel(description))
    stacks = tuple(LowLevelTorqueControl(
        loop=_loop(a, gain_scale, gains), k_d=k_d,
        torque=TorqueSum((JointTerm(g, j), FeedForwardTorque(), ActiveDamping(k_d))))
        for j, a in enumerate(actuators))
    return LimbController(stacks, (g,))


def _damping_build(p: dict) -> list[Case]:
    robot = robot_of(p)
    q0 = start_angles(robot, p)
    for j, a in enumerate(robot.actuators):
        if not isinstance(a, ElectricActuator):
            raise JointlabError(f"arm-active-damping: joint {robot.joints[j]!r} is "
                                f"{a.family}; this experiment needs electric joints")
    pulse = TorqueProfile((0.0, *PULSE_S), (0.0, p["pulse_nm"], 0.0))
    dur, seed = p["duration_s"], p["seed"]
    cases = []
    for i, name in enumerate(robot.joints):  # each joint alone, the others welded at q0
        desc = lock_joints(robot.description, {j: float(q0[k]) for k, j in
                                               enumerate(robot.joints) if k != i})
        plant = LimbPlant(desc, (robot.actuators[i],), mass_scale=p["mass_scale"],
                          payload_kg=p["payload_kg"], name=f"{robot.name} ({name} alone)",
                          substep_scale=p["substep_scale"])
        cases.append(Case(f"locked_{name}", plant,
                          _stack(desc, (robot.actuators[i],), p["gain_scale"], 0.0,
                                 p["gains"]),
                          JointReferences((pulse,)), dur, None,
                          StartState(q0[i:i + 1], np.zeros(1), None),  # type: ignore
                          seed=seed))
    ref = JointReferences(tuple(pulse for _ in robot.joints))
    for label, kd in (("chain", 0.0), ("chain_damped", p["k_d"])):
        cases.append(Case(label, plant_of(p, robot),
                          _stack(robot.description, robot.actuators, p["gain_scale"], kd,
                                 p["gains"]),
                          ref, dur, None, StartState(q0, np.zeros_like(q0), None),  # type: ignore
                          seed=seed))
    return cases


def _err(lg: Log, joints, lo: float, hi: float) -> np.ndarray:
    """Per joint: rms of tau - tau_des [N m] over [lo, hi) [s]."""
    t = lg["t"]
    w = (t >= lo) & (t < hi)
    e = joint_array(lg, joints, "tau_nm") - joint_array(lg, joints, "tau_des_nm")
    return np.array([rms(x[w]) for x in e])


def _damping_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    robot = robot_of(p)
    J = robot.joints
    end = p["duration_s"]
    locked_osc = np.concatenate([_err(logs[f"locked_{j}"], (j,), LATE_S, end) for j in J])
    locked_trk = np.concatenate([_err(logs[f"locked_{j}"], (j,), *TRACK_S) for j in J])
    chain_osc = _err(logs["chain"], J, LATE_S, end)
    damped_osc = _err(logs["chain_damped"], J, LATE_S, end)
    damped_trk = _err(logs["chain_damped"], J, *TRACK_S)
    out = {"locked_oscillation_nm": float(locked_osc.max()),
           "chain_oscillation_nm": float(chain_osc.max()),
           "damped_oscillation_nm": float(damped_osc.max()),
           "chain_to_locked_oscillation_ratio": float(chain_osc.max() / locked_osc.max()),
           "oscillation_reduction_ratio": float(chain_osc.max() / damped_osc.max()),
           "tracking_ratio_to_locked": float((damped_trk / locked_trk).max())}
    out.update(per_joint(robot, "locked_oscillation", "nm", locked_osc))
    out.update(per_joint(robot, "chain_oscillation", "nm", chain_osc))
    out.update(per_joint(robot, "damped_oscillation", "nm", damped_osc))
    return out


register(Experiment(
    "arm-active-damping", "Chain oscillation with each joint's torque loop stable alone, and "
    "active damping", "001", "Sec. 2.1 (active damping)",
    (*common_params("armar6-arm"),
     Param("gains", "designed", "LLTC gains: designed (each joint's own, the actuator "
           "map's) or elbow-scaled (the elbow's tuned gains on every joint)", kind="str",
           choices=GAINS),
     Param("gain_scale", 1.0, "kp and kdt / the chosen gains' [-]", 0.1, 10.0),
     Param("k_d", 2.0, "active damping k_d [N m s/rad]", 0.0, 100.0),
     Param("pulse_nm", 1.0, "torque pulse on every joint [N m]", 0.0, 50.0),
     Param("duration_s", 1.5, "each run [s]", 0.7, 30.0),
     Param("seed", 1, "sensor noise seed [-]", 0, 2**31 - 1, kind="int"),
     Param("start_rad", (), "configuration [rad] (empty: the record's)", -np.pi, np.pi,
           kind="floats")),
    _damping_build, _damping_metrics, limb_plot(robot_of, ("chain", "chain_damped")),
    (Claim("locked_oscillation_nm", "each joint-level torque controller on its own is stable "
           "(with the others locked: torque error after the pulse at the noise level, "
           "<= 0.1 N m rms)", None, hi=0.1),
     Claim("chain_to_locked_oscillation_ratio", "torque control in a kinematic chain ... can "
           "lead to oscillations (the chain's error >= 5 x the locked joints')", None, lo=5.0),
     Claim("oscillation_reduction_ratio", "active damping suppresses them (>= 5 x less)", None,
           lo=5.0),
     Claim("tracking_ratio_to_locked", "torque tracking over the pulse stays within 10 % of "
           "the single-joint loop's", None, hi=1.1)),
    description="Oscillation: rms of tau - tau_des after the pulse (worst joint); tracking: "
                "its rms over the pulse and 150 ms after."))


# -- arm-backdrive ---------------------------------------------------------------------------------
def _backdrive_build(p: dict) -> list[Case]:
    s = tbvc_parts(p)
    t_push = p["contact_s"] + 0.3
    hand = PushingHand(s["link"], s["offset"], s["hand_at"], s["normal"], push_at_s=t_push,
                       push_s=p["push_s"], speed_m_s=p["push_speed_m_s"],
                       release_s=t_push + p["push_s"] + 0.3)
    return [Case("backdrive", s["plant"], s["controller"], s["reference"],
                 t_push + p["push_s"] + 0.3 + p["resume_s"], hand, s["x0"], seed=0)]


def _backdrive_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    robot = robot_of(p)
    lg = logs["backdrive"]
    t = lg["t"]
    om = joint_array(lg, robot.joints, "theta_dot_rad_s")
    w_des = joint_array(lg, robot.joints, "theta_dot_ref_rad_s")[:, 0]
    moving = np.abs(w_des) > 0
    t_push = p["contact_s"] + 0.3
    release = t_push + p["push_s"] + 0.3
    during = (t >= t_push + min(0.1, 0.5 * p["push_s"])) & (t < t_push + p["push_s"])
    after = t >= release + 0.5
    rel = om[moving] / w_des[moving, None]
    resume = np.array([rms(r[after] - 1.0) for r in rel])
    return {"min_velocity_rel": float(rel[:, during].mean(axis=1).min()),
            "velocity_rms_error_rel": float(resume.max()),
            # (nanmax: a robot-path log has no contact reading before its first measurement)
            "contact_force_n": float(np.nanmax(lg["contact_force_n"])),
            **per_joint(robot, "velocity_during_push", "rel",
                        np.where(moving, om[:, during].mean(axis=1)
                                 / np.where(moving, w_des, 1.0), 0.0))}


register(Experiment(
    "arm-backdrive", "A person pushes the hand against the motion; the arm yields and resumes",
    "001", "Sec. 3 (back-driving under TBVC, chain form)",
    (*tbvc_params(),
     Param("push_s", 1.0, "how long the hand moves against the motion [s]", 0.1, 10.0),
     Param("push_speed_m_s", 0.05, "the hand's speed against the motion [m/s]", 0.001, 1.0),
     Param("resume_s", 1.5, "time after the release [s]", 0.6, 30.0)),
    _backdrive_build, _backdrive_metrics, limb_plot(robot_of),
    (Claim("min_velocity_rel", "the arm yields: the joints move back while pushed (mean "
           "velocity against omega_des)", None, hi=0.0),
     Claim("velocity_rms_error_rel", "and resumes its desired velocity after the release "
           "(within 5 %)", None, hi=0.05),
     Claim("contact_force_n", "the push stays under the ISO/TS 15066 hand limit",
           ISO_HAND_FORCE_LIMIT_N, hi=ISO_HAND_FORCE_LIMIT_N)),
    description="The hand meets the forearm where the nominal motion puts it at contact_s, "
                "pushes back along the contact normal, and lets go."))
