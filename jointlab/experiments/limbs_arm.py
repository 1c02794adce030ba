"""Arm experiments on the chain's own dynamics (issue 14, 21): active damping and back-driving.

``arm-active-damping`` tests the ARMAR-6 paper's reason for active damping: "torque control in
a kinematic chain where all the joints along the chain influence each other can lead to
oscillations even if each joint-level torque controller on its own is stable", and that active
damping suppresses them. The arm stands on a compliant mounting (its torso and platform: a
body on a spring-damper joint at the arm's root, ``limbs.oscillation.ARMAR6_MOUNT``, a
labelled estimate; ``mount_stiffness_nm_per_rad=0``: a rigid base). Each joint's LLTC runs at
``gain_scale`` times its gains; each joint is checked alone (the other joints welded at q0,
``lock_joints``; the mounting kept: it is the robot's), then the chain, then the chain with
active damping. The ONLY difference between "chain" and "chain_damped" is the torque law's
-k_d theta_dot: the LLTC gains are the same (its k_d-adaptive scale is left at k_d = 0; the
controllers' parameters are asserted equal in tests/test_active_damping.py). The oscillation
is measured as itself: the rms of each joint's velocity and torque error inside the band
``band_lo_hz`` .. ``band_hi_hz`` after the pulse (``oscillation.band_rms``), besides the
linearised closed loop's poles (``oscillation.chain_poles`` / ``joint_poles``: Coulomb terms
off). docs/limbs.md has the evidence; the claims hold or fail as the physics gives them.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from jointlab.contact import ISO_HAND_FORCE_LIMIT_N
from jointlab.control.base import FeedForwardTorque, TorqueSum
from jointlab.control.lltc import LowLevelTorqueControl
from jointlab.control.tbvc import ActiveDamping
from jointlab.design.lltc import elbow_scaled
from jointlab.errors import JointlabError
from jointlab.experiments import register
from jointlab.experiments.limbs import (
    DT,
    common_params,
    per_joint,
    robot_of,
    start_angles,
    tbvc_params,
    tbvc_parts,
)
from jointlab.experiments.metrics import rms
from jointlab.experiments.spec import Case, Claim, Experiment, Param
from jointlab.limbs import oscillation as osc
from jointlab.limbs.actuators import ElectricActuator
from jointlab.limbs.chain import LimbPlant
from jointlab.limbs.control import ChainGravity, LimbController, electric_loop
from jointlab.limbs.loop import JointReferences, PushingHand, joint_array
from jointlab.limbs.model import ChainModel
from jointlab.limbs.plots import limb_plot
from jointlab.limbs.terms import JointTerm
from jointlab.limbs.urdf import Description, add_point_mass, lock_joints
from jointlab.log import Log
from jointlab.signals import StartState
from jointlab.trajectories import TorqueProfile

#: the torque pulse on every joint [s] and the windows: tracking over the pulse and its
#: ring-down, oscillation after it
PULSE_S = (0.2, 0.25)
TRACK_S = (0.2, 0.4)
LATE_S = 0.4
#: the trend taken off a window before its band rms: a cubic (the free joints' drift after
#: the pulse, slowed by friction, is smooth; a mode of >= 3 Hz has >= 3 periods in the window)
DETREND = 3
#: chain_band_velocity_to_floor's cap (no floor: a noise-free run) [-]
FLOOR_RATIO_CAP = 1e6


#: the LLTC gains arm-active-damping can run: each joint's own (the actuator map's, designed
#: by the margins) or the elbow's tuned gains scaled by N k_t on every joint
GAINS = ("designed", "elbow-scaled")


def damping_loop(a: ElectricActuator, scale: float, gains: str):
    """A joint's LLTC in arm-active-damping: its designed gains or the elbow-scaled ones,
    kp, ki and kdt times ``scale`` (the loop's shape kept, its gain moved)."""
    lp = electric_loop(a, DT) if gains == "designed" else elbow_scaled(a.params)
    return replace(lp, kp=lp.kp * scale, ki=lp.ki * scale, kdt=lp.kdt * scale)


def damping_stack(model_description: Description, actuators, gain_scale: float, k_d: float,
                  gains: str) -> LimbController:
    """LLTC per joint (gains times gain_scale, never changed by k_d) on the controller's
    chain gravity + tau_ff - k_d theta_dot (k_d [N m s/rad])."""
    g = ChainGravity(ChainModel(model_description))
    stacks = tuple(LowLevelTorqueControl(
        loop=damping_loop(a, gain_scale, gains), k_d=0.0,
        torque=TorqueSum((JointTerm(g, j), FeedForwardTorque(), ActiveDamping(k_d))))
        for j, a in enumerate(actuators))
    return LimbController(stacks, (g,))


def mount_of(p: dict) -> osc.Mount | None:
    """The arm's mounting of these keys (None: a rigid base)."""
    if p["mount_stiffness_nm_per_rad"] == 0.0:
        return None
    return osc.Mount(p["mount_stiffness_nm_per_rad"], p["mount_inertia_kgm2"],
                     p["mount_damping_ratio"], osc.ARMAR6_MOUNT.axis, osc.ARMAR6_MOUNT.source)


def _descriptions(p: dict, q0: np.ndarray) -> tuple[Description, Description]:
    """(the true robot's description, mounted if so, with the payload; the controller's,
    rigid, without it). The payload is a point mass in the description
    (``urdf.add_point_mass`` at the last link's origin, before any joint is welded:
    ``LimbPlant``'s payload_kg would go to the last *driven* joint's link, which welding
    makes each locked joint's own), its mass over ``mass_scale``, which the plant applies to
    every body."""
    robot = robot_of(p)
    m = mount_of(p)
    true = robot.description if m is None else osc.mounted(robot.description, m, q0)
    if p["payload_kg"] > 0.0:
        true = add_point_mass(true, p["payload_kg"] / p["mass_scale"])
    return true, robot.description


def pulse_torques(description: Description, q0: np.ndarray, kick_rad_s: float) -> np.ndarray:
    """Per joint the pulse [N m] that gives its link, alone, the velocity ``kick_rad_s``
    [rad/s] over the pulse: kick M_ii(q0) / (pulse length). One torque for every joint
    would send the light distal links swinging (1 N m for 50 ms on the 0.0007 kg m^2 wrist:
    0.47 rad at 3 rad/s), a motion k_d damps but no oscillation."""
    M = ChainModel(description).mass_matrix(np.asarray(q0, float))
    return kick_rad_s * np.diag(M) / (PULSE_S[1] - PULSE_S[0])


def _band(p: dict) -> tuple[float, float]:
    lo, hi = p["band_lo_hz"], p["band_hi_hz"]
    if not lo < hi:
        raise JointlabError(f"band_lo_hz={lo:g} must be below band_hi_hz={hi:g} [Hz]")
    return lo, hi


def damping_n_sub(p: dict, true: Description, robot) -> int:
    """The sub-steps per period [-] of every arm-active-damping plant, the linear model's
    too: ``n_sub``, or (0) the whole chain's rule, so that each joint alone (welded: its own
    rule may take fewer) is integrated at the chain's step; not yet times ``substep_scale``."""
    if p["n_sub"]:
        return int(p["n_sub"])
    return LimbPlant(true, robot.actuators, mass_scale=p["mass_scale"]).n_sub


def _damping_build(p: dict) -> list[Case]:
    robot = robot_of(p)
    q0 = start_angles(robot, p)
    _band(p)
    for j, a in enumerate(robot.actuators):
        if not isinstance(a, ElectricActuator):
            raise JointlabError(f"arm-active-damping: joint {robot.joints[j]!r} is "
                                f"{a.family}; this experiment needs electric joints")
    true, nominal = _descriptions(p, q0)
    tau = pulse_torques(nominal, q0, p["pulse_rad_s"])
    pulses = [TorqueProfile((0.0, *PULSE_S), (0.0, float(x), 0.0)) for x in tau]
    dur, seed = p["duration_s"], p["seed"]
    opts = {"mass_scale": p["mass_scale"],  # the payload is in ``true`` (_descriptions)
            "n_sub": damping_n_sub(p, true, robot), "substep_scale": p.get("substep_scale", 1),
            "sensing": p.get("sensing", "ideal")}
    cases = []
    for i, name in enumerate(robot.joints):  # each joint alone, the others welded at q0
        weld = {j: float(q0[k]) for k, j in enumerate(robot.joints) if k != i}
        plant = LimbPlant(lock_joints(true, weld), (robot.actuators[i],),
                          name=f"{robot.name} ({name} alone)", **opts)
        cases.append(Case(f"locked_{name}", plant,
                          damping_stack(lock_joints(nominal, weld), (robot.actuators[i],),
                                        p["gain_scale"], 0.0, p["gains"]),
                          JointReferences((pulses[i],)), dur, None,
                          StartState(q0[i:i + 1], np.zeros(1), None),  # type: ignore
                          seed=seed))
    ref = JointReferences(tuple(pulses))
    quiet = JointReferences(tuple(TorqueProfile((0.0, 1.0), (0.0, 0.0)) for _ in pulses))
    # chain_quiet: no pulse, the same noise seed: each joint's floor of the band metric
    for label, kd, r in (("chain", 0.0, ref), ("chain_damped", p["k_d"], ref),
                         ("chain_quiet", 0.0, quiet)):
        cases.append(Case(label, LimbPlant(true, robot.actuators, name=robot.name, **opts),
                          damping_stack(nominal, robot.actuators, p["gain_scale"], kd,
                                        p["gains"]),
                          r, dur, None, StartState(q0, np.zeros_like(q0), None),  # type: ignore
                          seed=seed))
    return cases


def _err(lg: Log, joints, lo: float, hi: float) -> np.ndarray:
    """Per joint: rms of tau - tau_des [N m] over [lo, hi) [s]."""
    t = lg["t"]
    w = (t >= lo) & (t < hi)
    e = joint_array(lg, joints, "tau_nm") - joint_array(lg, joints, "tau_des_nm")
    return np.array([rms(x[w]) for x in e])


def band_amplitudes(lg: Log, joints, t0: float, band: tuple[float, float]
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per joint from t0 [s] on: the band rms (``oscillation.band_rms``) of the velocity
    [rad/s] and of the torque error tau - tau_des [N m]."""
    t = lg["t"]
    w = t >= t0
    om = joint_array(lg, joints, "theta_dot_rad_s")
    e = joint_array(lg, joints, "tau_nm") - joint_array(lg, joints, "tau_des_nm")
    return (np.array([osc.band_rms(x[w], DT, band, DETREND) for x in om]),
            np.array([osc.band_rms(x[w], DT, band, DETREND) for x in e]))


def _linear(p: dict) -> dict[str, float]:
    """The linearised closed loop (Coulomb terms off, no noise): the chain's least-damped
    oscillatory pole without and with k_d, and the worst joint alone."""
    robot = robot_of(p)
    q0 = start_angles(robot, p)
    true, nominal = _descriptions(p, q0)
    loops = tuple(damping_loop(a, p["gain_scale"], p["gains"]) for a in robot.actuators
                  if isinstance(a, ElectricActuator))  # (the build refused any other)
    n_sub = damping_n_sub(p, true, robot) * p.get("substep_scale", 1)
    out: dict[str, float] = {}
    for tag, kd in (("chain", 0.0), ("damped", p["k_d"])):
        pc = osc.chain_poles(true, robot.actuators, loops, q0, kd, model_description=nominal,
                             n_sub=n_sub)
        out[f"linear_{tag}_pole_abs"] = pc.osc_abs
        out[f"linear_{tag}_pole_hz"] = pc.osc_hz
        out[f"linear_{tag}_pole_damping_ratio"] = pc.osc_zeta
    alone = osc.joint_poles(true, robot.actuators, loops, q0, 0.0, model_description=nominal,
                            n_sub=n_sub)
    worst = max(alone, key=lambda x: x.osc_abs)
    out["linear_locked_pole_abs"] = worst.osc_abs
    out["linear_locked_pole_hz"] = worst.osc_hz
    out.update(per_joint(robot, "linear_locked_pole_abs", "", [x.osc_abs for x in alone]))
    return {k.rstrip("_"): v for k, v in out.items()}


def _damping_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    robot = robot_of(p)
    J = robot.joints
    band = _band(p)
    t0 = LATE_S
    lv, le = zip(*(band_amplitudes(logs[f"locked_{j}"], (j,), t0, band) for j in J),
                 strict=True)
    locked_v, locked_e = np.concatenate(lv), np.concatenate(le)
    chain_v, chain_e = band_amplitudes(logs["chain"], J, t0, band)
    damped_v, damped_e = band_amplitudes(logs["chain_damped"], J, t0, band)
    floor_v, floor_e = band_amplitudes(logs["chain_quiet"], J, t0, band)
    tiny = 1e-12
    # the joint whose band velocity in the chain stands highest above its own floor (the
    # joints' floors differ 100 x: a worst-joint maximum would read the wrists' noise)
    k = int(np.argmax(chain_v / np.maximum(floor_v, tiny)))
    # tracking over the pulse, on the joints whose pulse is >= 10 x their sensor noise (the
    # others' error over the pulse is the noise; none such: every joint)
    q0 = start_angles(robot, p)
    tau = pulse_torques(robot.description, q0, p["pulse_rad_s"])
    noise = np.array([a.params.torque_noise_nm for a in robot.actuators
                      if isinstance(a, ElectricActuator)])
    sig = tau >= 10.0 * noise
    sig = sig if sig.any() else np.ones_like(sig)
    locked_trk = np.concatenate([_err(logs[f"locked_{j}"], (j,), *TRACK_S) for j in J])
    damped_trk = _err(logs["chain_damped"], J, *TRACK_S)
    chain_trk = _err(logs["chain"], J, *TRACK_S)
    out = {"band_lo_hz": band[0], "band_hi_hz": band[1],
           "oscillation_joint": float(k),
           "locked_band_velocity_rad_s": float(locked_v[k]),
           "chain_band_velocity_rad_s": float(chain_v[k]),
           "damped_band_velocity_rad_s": float(damped_v[k]),
           "floor_band_velocity_rad_s": float(floor_v[k]),
           # (capped: a run without sensor noise has no floor)
           "chain_band_velocity_to_floor": float(min(chain_v[k] / max(floor_v[k], tiny),
                                                     FLOOR_RATIO_CAP)),
           "locked_band_torque_error_nm": float(locked_e[k]),
           "chain_band_torque_error_nm": float(chain_e[k]),
           "damped_band_torque_error_nm": float(damped_e[k]),
           "floor_band_torque_error_nm": float(floor_e[k]),
           "chain_to_locked_oscillation_ratio": float(chain_v[k] / max(locked_v[k], tiny)),
           "oscillation_reduction_ratio": float(chain_v[k] / max(damped_v[k], tiny)),
           "torque_error_reduction_ratio": float(chain_e[k] / max(damped_e[k], tiny)),
           "tracking_ratio_to_locked": float((damped_trk / locked_trk)[sig].max()),
           "chain_tracking_ratio_to_locked": float((chain_trk / locked_trk)[sig].max()),
           "tracking_joints": float(sig.sum())}
    out.update(per_joint(robot, "locked_band_velocity", "rad_s", locked_v))
    out.update(per_joint(robot, "chain_band_velocity", "rad_s", chain_v))
    out.update(per_joint(robot, "damped_band_velocity", "rad_s", damped_v))
    out.update(per_joint(robot, "floor_band_velocity", "rad_s", floor_v))
    out.update(per_joint(robot, "chain_band_torque_error", "nm", chain_e))
    out.update(per_joint(robot, "damped_band_torque_error", "nm", damped_e))
    out.update(per_joint(robot, "tracking_ratio_to_locked", "", damped_trk / locked_trk))
    out = {key.rstrip("_"): v for key, v in out.items()}
    if p["linear"]:
        out.update(_linear(p))
        out["linear_locked_stable"] = float(out["linear_locked_pole_abs"] < 1.0)
    return out


register(Experiment(
    "arm-active-damping", "Chain oscillation with each joint's torque loop stable alone, and "
    "active damping (the velocity term the only change)", "001", "Sec. 2.1 (active damping)",
    (*common_params("armar6-arm"),
     Param("gains", "designed", "LLTC gains: designed (each joint's own, the actuator "
           "map's) or elbow-scaled (the elbow's tuned gains on every joint)", kind="str",
           choices=GAINS),
     Param("gain_scale", 1.0, "kp, ki and kdt / the chosen gains' [-]", 0.1, 10.0),
     Param("k_d", 2.0, "active damping k_d of the damped chain [N m s/rad]", 0.0, 100.0),
     Param("mount_stiffness_nm_per_rad", osc.ARMAR6_MOUNT.stiffness_nm_per_rad,
           "the arm's mounting (torso/platform twist about the vertical, a labelled "
           "estimate) [N m/rad]; 0: a rigid base", 0.0, 1e7),
     Param("mount_inertia_kgm2", osc.ARMAR6_MOUNT.inertia_kgm2, "the mounting's inertia about "
           "its axis (estimate) [kg m^2]", 1e-3, 100.0),
     Param("mount_damping_ratio", osc.ARMAR6_MOUNT.damping_ratio, "the mounting's damping, "
           "of critical with the arm at its start pose (estimate) [-]", 0.0, 2.0),
     Param("band_lo_hz", 3.0, "oscillation band, lower edge [Hz] (above the drift after the "
           "pulse; the mounting's modes are 4-8 Hz)", 0.0, 499.0),
     Param("band_hi_hz", 100.0, "oscillation band, upper edge [Hz] (the gear-coupling modes "
           "of the chain are 40-110 Hz; the strain-gauge noise and the distal 500 Hz jitter "
           "above are left out)", 1.0, 500.0),
     Param("pulse_rad_s", 0.2, "the torque pulse on every joint, as the velocity it gives "
           "the joint's link alone: tau = pulse_rad_s M_ii(q0) / 0.05 s [rad/s]", 0.0, 10.0),
     Param("duration_s", 1.5, "each run [s]", 0.7, 30.0),
     Param("n_sub", 0, "MuJoCo sub-steps per period of every plant and of the linear model "
           "(0: the whole chain's rule, for each joint alone too) [-]", 0,
           1000, kind="int"),
     Param("linear", 1, "also the linearised closed loop's poles (1) or not (0: the claim "
           "on the joints alone then has no metric) [-]", 0, 1, kind="int"),
     Param("seed", 1, "sensor noise seed [-]", 0, 2**31 - 1, kind="int"),
     Param("start_rad", (), "configuration [rad] (empty: the record's)", -np.pi, np.pi,
           kind="floats")),
    _damping_build, _damping_metrics, limb_plot(robot_of, ("chain", "chain_damped")),
    (Claim("linear_locked_pole_abs", "each joint-level torque controller on its own is stable "
           "(the others welded: every closed-loop pole of the linearised loop inside |z| = 1)",
           None, hi=1.0),
     Claim("chain_to_locked_oscillation_ratio", "torque control in a kinematic chain ... can "
           "lead to oscillations (the chain's band velocity >= 5 x the locked joints')", None,
           lo=5.0,
           why="on this arm the chain oscillates no more than its locked joints (1.00 x; "
               "rigid base 1.11 x): with the loops designed for the mounting, no chain mode "
               "is worse than the worst welded joint (the chain's 6.9 Hz mounting mode at "
               "4.5 % damping); the planar two-link counterexample "
               "(tests/data/chain_oscillation*) shows the effect (158 x); docs/limbs.md, "
               "'Chain oscillation'"),
     Claim("oscillation_reduction_ratio", "active damping suppresses them (band velocity >= "
           "5 x less with k_d, the gains unchanged)", None, lo=5.0,
           why="with no chain oscillation to suppress, k_d = 2 only damps the mounting's "
               "mode a little (damping 4.5 -> 5.6 %, 1.16 x less band velocity); on the "
               "two-link counterexample k_d makes the gear-coupling mode worse; "
               "docs/limbs.md, 'Chain oscillation'"),
     Claim("tracking_ratio_to_locked", "torque tracking over the pulse stays within 10 % of "
           "the single-joint loop's", None, hi=1.1,
           why="the chain tracks the pulse 1.15 x worse than its locked loops (ideal sensing "
               "too; rigid base 1.11 x), with or without k_d: the neighbours' "
               "reaction through M_12; docs/limbs.md, 'Chain oscillation'")),
    description="Oscillation: the rms inside [band_lo_hz, band_hi_hz] of each joint's "
                "velocity and torque error from 0.4 s on (the pulse ends at 0.25 s), at the "
                "joint that stands highest above its floor (floor_*: the chain without the "
                "pulse, the same noise); tracking: the rms of the torque error over the "
                "pulse and 150 ms after, on the joints whose pulse is >= 10 x their sensor "
                "noise. linear_*: the linearised closed loop's least-damped oscillatory "
                "pole (Coulomb terms off)."))


# -- arm-backdrive ---------------------------------------------------------------------------------
def _backdrive_build(p: dict) -> list[Case]:
    s = tbvc_parts(p)
    t_push = p["contact_s"] + 0.3
    hand = PushingHand(s["link"], s["offset"], s["hand_at"], s["normal"], push_at_s=t_push,
                       push_s=p["push_s"], speed_m_s=p["push_speed_m_s"],
                       release_s=t_push + p["push_s"] + 0.3)
    return [Case("backdrive", s["plant"], s["controller"], s["reference"],
                 t_push + p["push_s"] + 0.3 + p["resume_s"], hand, s["x0"], seed=p["seed"])]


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
