"""Limb experiments (issue 14): the ARMAR-6 arm and the Sarcos leg as chains.

Each runs the limb plant (MuJoCo + the project's actuator cores, ``jointlab.limbs.chain``)
under per-joint stacks of the existing blocks with the chain terms from the controller's own
model (Pinocchio on the nominal description). ``robot`` is a shipped model or a URDF with
``actuators=PATH.json``. Metrics are SI with unit suffixes; per-joint columns end in the
joint's name before the unit (``max_abs_velocity_<joint>_rad_s``).
"""

from __future__ import annotations

import functools
import math
import weakref

import numpy as np

from jointlab.contact import ISO_HAND_FORCE_LIMIT_N
from jointlab.control.base import FeedForwardTorque, TorqueLaw, TorqueSum
from jointlab.control.tbvc import TBVC, ActiveDamping
from jointlab.convergence import SUBSTEP_OPTION
from jointlab.design.lltc import elbow_scaled
from jointlab.errors import JointlabError
from jointlab.experiments import register
from jointlab.experiments.metrics import (
    STILLNESS_WINDOW_S,
    angle_velocity_floor,
    noise_max_floor,
    rms,
    stillness_metrics,
)
from jointlab.experiments.spec import NOISE_SEED, Case, Claim, Experiment, Param
from jointlab.experiments.tbvc import VelocityTorque
from jointlab.limbs.actuators import ElectricActuator, limb_sensing
from jointlab.limbs.chain import MASS_SCALE_RANGE, PAYLOAD_RANGE
from jointlab.limbs.control import (
    ChainGravity,
    LimbController,
    joint_stack,
)
from jointlab.limbs.loop import (
    GraspingHand,
    JointReferences,
    joint_array,
    joint_columns,
)
from jointlab.limbs.plots import limb_plot
from jointlab.limbs.records import ARM_START_RAD
from jointlab.limbs.robots import Robot, load_robot
from jointlab.limbs.terms import JointTerm
from jointlab.log import Log
from jointlab.sensing import SENSING_OPTION
from jointlab.signals import StartState
from jointlab.trajectories import Hold

DT = 1e-3


@functools.lru_cache(maxsize=8)
def _robot(name: str, actuators: str) -> Robot:
    return load_robot(name, actuators)


def robot_of(p: dict) -> Robot:
    """The robot the parameters name (read once per name and map)."""
    return _robot(p["robot"], p["actuators"])


def common_params(robot: str) -> tuple[Param, ...]:
    return (Param("robot", robot, "armar6-arm, sarcos-leg, or a path to a .urdf file",
                  kind="str"),
            Param("actuators", "", "actuator map file (JSON) for a URDF robot; empty: the "
                  "shipped record's", kind="str"),
            Param("mass_scale", 1.0, "true link masses / the description's [-]",
                  *MASS_SCALE_RANGE),
            Param("payload_kg", 0.0, "payload on the last link, unknown to the controller "
                  "[kg]", *PAYLOAD_RANGE),
            SUBSTEP_OPTION, SENSING_OPTION)


#: the plants ``plant_of`` built that are still alive, by (robot, actuators, mass scale,
#: payload): what the metrics ask of the true robot (g(q), points) comes from the plant the
#: case ran (its rigid-body queries use their own MjData, never the run's state)
_BUILT: weakref.WeakValueDictionary = weakref.WeakValueDictionary()


def plant_of(p: dict, robot: Robot, mass_scale: float | None = None):
    """The true robot of a case: the description with the keys' mass scale and payload."""
    ms = p["mass_scale"] if mass_scale is None else mass_scale
    plant = robot.plant(mass_scale=ms, payload_kg=p["payload_kg"],
                        substep_scale=p["substep_scale"], sensing=p["sensing"])
    _BUILT[(p["robot"], p["actuators"], ms, p["payload_kg"], p["substep_scale"])] = plant
    return plant


def true_plant(p: dict, robot: Robot, mass_scale: float | None = None):
    """The true robot for a metric: the plant a case of these keys was built with, while
    it is alive, else a new one (the same model)."""
    ms = p["mass_scale"] if mass_scale is None else mass_scale
    plant = _BUILT.get((p["robot"], p["actuators"], ms, p["payload_kg"], p["substep_scale"]))
    return plant if plant is not None else plant_of(p, robot, mass_scale)


#: experiment settings of the shipped robots (a user's URDF: zeros, and --set keys)
DEFAULTS: dict[str, dict] = {
    # arm: upper arm forward and out, elbow bent, inside every limit after a 1 rad move
    "armar6-arm": {"start_rad": ARM_START_RAD,
                   # flexion, abduction and elbow: the three that place the forearm point
                   "moving": "ArmL2_Sho1,ArmL3_Sho2,ArmL5_Elb1"},
    # leg: hip flexed, knee bent (its stiffer hip, the paper's gains; the knee's lighter
    # shank takes ~ a fifth: 4500 N m/rad at the knee rings, see docs/limbs.md)
    # (a bent knee: near the straight leg the foot's z stiffness is ~1e5 N/m and the
    # second-order geometry of a 100 N test shows as a 30 % error, see docs/limbs.md)
    "sarcos-leg": {"start_rad": (0.6, 1.2), "to_rad": (1.2, 0.5),
                   "k_pos": (4500.0, 1000.0), "k_vel": (250.0, 50.0)},
}


def robot_setting(robot: Robot, key: str, default):
    """A shipped robot's experiment setting (``DEFAULTS``), else ``default``."""
    return DEFAULTS.get(robot.name, {}).get(key, default)


def frame_point(robot: Robot, plant, frame: str) -> tuple[str, np.ndarray]:
    """The record's frame ``frame`` (its link, offset [m]), else the last link's centre of
    mass."""
    f = robot.frame(frame)
    if f is not None:
        return f[0], np.asarray(f[1], float)
    link = robot.description.joints[-1].child
    return link, plant.link_com(link)


def start_angles(robot: Robot, p: dict, key: str = "start_rad") -> np.ndarray:
    q = p.get(key) or robot_setting(robot, key, None)
    q = np.zeros(len(robot.joints)) if q is None else np.asarray(q, float)
    if q.shape != (len(robot.joints),):
        raise JointlabError(f"{key}: {q.size} angles for the {len(robot.joints)} joints of "
                            f"{robot.name} ({', '.join(robot.joints)})")
    return q


def _gravity_stack(robot: Robot, k_d: float = 0.0) -> LimbController:
    """Each joint's torque loop on chain gravity + tau_ff [- k_d theta_dot]."""
    g = ChainGravity(robot.model())
    laws: list[TorqueLaw]
    stacks = []
    for j, a in enumerate(robot.actuators):
        laws = [JointTerm(g, j), FeedForwardTorque()]
        if k_d > 0:
            laws.append(ActiveDamping(k_d))
        stacks.append(joint_stack(a, TorqueSum(tuple(laws)), DT, k_d))
    return LimbController(tuple(stacks), (g,))


def per_joint(robot: Robot, name: str, unit: str, values) -> dict[str, float]:
    return {f"{name}_{j}_{unit}": float(v) for j, v in zip(robot.joints, values, strict=True)}


# -- arm-gravity-hold ----------------------------------------------------------------------------
def _random_configs(robot: Robot, n: int, seed: int) -> np.ndarray:
    """n configurations uniform within the joints' limits less 15 % at each end (continuous
    joints: within +-pi)."""
    rng = np.random.default_rng(seed)
    lo = np.array([-math.pi if j.lower_rad is None else j.lower_rad
                   for j in robot.description.joints])
    hi = np.array([math.pi if j.upper_rad is None else j.upper_rad
                   for j in robot.description.joints])
    m = 0.15 * (hi - lo)
    return rng.uniform(lo + m, hi - m, size=(n, len(lo)))


def _hold_build(p: dict) -> list[Case]:
    robot = robot_of(p)
    zero = JointReferences(tuple(Hold() for _ in robot.joints))
    dur = p["settle_s"] + p["hold_s"]
    cases = []
    for i, q in enumerate(_random_configs(robot, p["n_configs"], p["seed"])):
        x0 = StartState(q, np.zeros_like(q), None)
        # the sensor noise seeded per configuration: a run is repeatable
        cases.append(Case(f"c{i}", plant_of(p, robot), _gravity_stack(robot, p["k_d"]), zero,
                          dur, None, x0, seed=p["seed"] + i))
        cases.append(Case(f"c{i}_mass_error", plant_of(p, robot, p["mass_scale"]
                                                     * (1.0 + p["mass_error"])),
                          _gravity_stack(robot, p["k_d"]), zero, dur, None, x0,
                          seed=p["seed"] + i))
    return cases


def _hold_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    """The holds after settle_s, worst joint over the configurations, as the joints' sensors
    read them (``sensing``): max_abs_velocity_rad_s, the velocity sensor's largest reading
    (floor: its noise's largest draw); stillness from the encoder angle as a lab reads it
    (``metrics.stillness_metrics``, the single joint's hold): max_window_velocity_rad_s,
    the angle's change over STILLNESS_WINDOW_S (floor: one count over the window), and
    max_drift_rad, |theta(end) - theta(0)| over the run (floor: one count). With
    ``sensing=ideal`` the logs are the true state and the floors 0. Each worst-joint value
    carries the floor of the joint that gives it."""
    robot = robot_of(p)
    J = robot.joints
    sps = limb_sensing(robot.actuators, p["sensing"])
    q = np.array([sp.theta_quantum_rad for sp in sps])
    sig = np.array([sp.theta_dot_noise_rad_s for sp in sps])
    out: dict[str, float] = {}
    for tag, suffix in (("", ""), ("_mass_error", "_mass_error")):
        vmax = np.zeros(len(J))
        drift = np.zeros(len(J))
        wvel = np.zeros(len(J))
        n, win = 0, STILLNESS_WINDOW_S
        for i in range(p["n_configs"]):
            lg = logs[f"c{i}{tag}"]
            t = lg["t"]
            after = t >= p["settle_s"]
            om = joint_array(lg, J, "theta_dot_rad_s")
            th = joint_array(lg, J, "theta_rad")
            vmax = np.maximum(vmax, np.abs(om[:, after]).max(axis=1))
            drift = np.maximum(drift, np.abs(th[:, -1] - th[:, 0]))
            for j in range(len(J)):
                still = stillness_metrics(t[after], th[j, after], q[j])
                wvel[j] = max(wvel[j], still["window_velocity_rad_s"])
                win = min(win, still["window_s"])
            n += int(after.sum())
        jv, jw, jd = int(np.argmax(vmax)), int(np.argmax(wvel)), int(np.argmax(drift))
        out[f"max_abs_velocity{suffix}_rad_s"] = float(vmax[jv])
        out[f"max_abs_velocity{suffix}_rad_s_floor"] = noise_max_floor(float(sig[jv]), n)
        out[f"max_window_velocity{suffix}_rad_s"] = float(wvel[jw])
        out[f"max_window_velocity{suffix}_rad_s_floor"] = angle_velocity_floor(float(q[jw]),
                                                                               win)
        out[f"max_drift{suffix}_rad"] = float(drift[jd])
        out[f"max_drift{suffix}_rad_floor"] = float(q[jd])
        out["stillness_window_s"] = win
        out.update(per_joint(robot, f"max_abs_velocity{suffix}", "rad_s", vmax))
        out.update(per_joint(robot, f"max_window_velocity{suffix}", "rad_s", wvel))
        out.update(per_joint(robot, f"max_drift{suffix}", "rad", drift))
    return out


register(Experiment(
    "arm-gravity-hold", "The arm held at random configurations by chain gravity compensation",
    "001", "Sec. 2.1 (gravity compensation over the chain)",
    (*common_params("armar6-arm"),
     Param("n_configs", 20, "random configurations [-]", 1, 200, kind="int"),
     Param("seed", 1, "seed of the configurations and of their sensor noise (configuration "
           "i: seed + i) [-]", 0, 2**31 - 1, kind="int"),
     Param("mass_error", 0.1, "true mass / model mass - 1 of the second run [-]", -0.5, 1.0),
     Param("settle_s", 0.3, "settling time before the check [s]", 0.0, 10.0),
     Param("hold_s", 0.5, "checked hold [s] (0.5: without sensor noise the arm is still "
           "to 1e-4 rad/s from 0.3 s on; a longer window only samples more noise)", 0.01,
           60.0),
     Param("k_d", 0.0, "active damping of every joint (0: gravity compensation alone) "
           "[N m s/rad]", 0.0, 100.0)),
    _hold_build, _hold_metrics, limb_plot(robot_of, ("c0", "c0_mass_error")),
    (Claim("max_window_velocity_rad_s", "gravity compensation 'by summing over the cross "
           "product of the gravitational forces and vectors from the rotational axis ... to "
           "the centre of masses of all following links' holds the arm motionless (<= 0.01 "
           "rad/s; we read each joint's encoder angle over 0.1 s, as the single joint's hold)",
           None, hi=0.01,
           why="the distal joints ring: with the one-period sensing delay the forearm "
               "rotation's torque loop rings at ~120 Hz (0.026 rad/s rms, 37x the delay-free "
               "loop's) and the wrists' at ~90 Hz, driven by the strain gauge's 0.05 N m "
               "noise; the velocity sensor's largest reading (max_abs_velocity_rad_s, no "
               "longer claimed) is that motion; docs/limbs.md, 'Distal jitter'"),),
    description="Cases c<i>: nominal; c<i>_mass_error: the true links (1 + mass_error) times "
                "the model's. The drift and the velocity sensor's largest reading are "
                "reported, not claimed."))


# -- arm-tbvc-contact ----------------------------------------------------------------------------
def _contact_site(robot: Robot, plant) -> tuple[str, np.ndarray]:
    return frame_point(robot, plant, "forearm_contact")


def tbvc_params() -> tuple[Param, ...]:
    """The keys of a TBVC arm run (``tbvc_parts``)."""
    return (*common_params("armar6-arm"),
            Param("omega_des_rad_s", 0.3, "desired velocity of the joints that move the "
                  "forearm [rad/s]", 0.01, 2.0),
            Param("tau_des_nm", 3.0, "desired torque of those joints [N m]", 0.0, 50.0),
            Param("kd_max", 50.0, "TBVC's k_d cap (the elbow's 150 makes the light wrists "
                  "ring) [N m s/rad]", 1e-3, 1e5),
            Param("contact_s", 2.0, "free motion until the hand [s]", 0.3, 10.0),
            Param("start_rad", (), "start angles [rad] (empty: the record's)", -math.pi,
                  math.pi, kind="floats"),
            Param("moving", "", "the joints that move (comma-separated names; empty: the "
                  "robot's default, else every joint that moves the contact link)", kind="str"),
            NOISE_SEED)


def tbvc_parts(p: dict) -> dict:
    """What a TBVC arm run needs: the robot, a plant, the contact link and point, the joints
    that move it, the start, the desired velocities, where and from which side the hand meets
    the point at contact_s (nominal kinematics), the TBVC stacks and their reference."""
    robot = robot_of(p)
    plant = plant_of(p, robot)
    model = robot.model()
    link, off = _contact_site(robot, plant)
    moving = plant.upstream(link)
    names = p["moving"] or robot_setting(robot, "moving", ())
    if names:
        unknown = [n for n in names.split(",") if n not in robot.joints]
        if unknown:
            raise JointlabError(f"moving: no joint {unknown[0]!r} in {robot.name}; joints: "
                                f"{', '.join(robot.joints)}")
        moving = np.array([j in names.split(",") for j in robot.joints])
    q0 = start_angles(robot, p)
    w = np.where(moving, p["omega_des_rad_s"], 0.0)
    q_c = q0 + w * p["contact_s"]
    x_c = model.point(link, off, q_c)
    v_c = model.jacobian(link, off, q_c) @ w
    g = ChainGravity(model)
    stacks = []
    for j, a in enumerate(robot.actuators):
        if not isinstance(a, ElectricActuator):
            raise JointlabError(f"{robot.name}: joint {robot.joints[j]!r} is {a.family}; "
                                "TBVC needs electric joints")
        # TBVC keeps the elbow's TBVC-tuned loop (scaled by N k_t): its k_d-adaptive gains
        # are tuned for the k_d range of TBVC (jointlab tune); the map's lltc gains are the
        # torque-control design at k_d = 0 (docs/limbs.md)
        stacks.append(TBVC(gravity=JointTerm(g, j), loop=elbow_scaled(a.params),
                           kd_max=p["kd_max"]))
    tau = np.where(moving, p["tau_des_nm"], 0.0)
    ref = JointReferences(tuple(VelocityTorque(wj, tj) for wj, tj in zip(w, tau, strict=True)))
    return {"robot": robot, "plant": plant, "link": link, "offset": tuple(off),
            "moving": moving, "q0": q0, "omega": w, "hand_at": tuple(x_c),
            "normal": tuple(-v_c / np.linalg.norm(v_c)), "reference": ref,
            "controller": LimbController(tuple(stacks), (g,)),
            "x0": StartState(q0, np.zeros_like(q0), None)}  # type: ignore[arg-type]


def _tbvc_build(p: dict) -> list[Case]:
    s = tbvc_parts(p)
    hand = GraspingHand(s["link"], s["offset"], s["hand_at"], s["normal"])
    return [Case("contact", s["plant"], s["controller"], s["reference"],
                 p["contact_s"] + p["rest_s"], hand, s["x0"], seed=p["seed"])]


def _rows(lg: Log, joints: tuple[str, ...], quantity: str, mask: np.ndarray) -> np.ndarray:
    """The values of ``joint_array(lg, joints, quantity)[:, mask]``, copying only the masked
    samples (each row the same values; not its memory layout: for reductions row by row
    or free of order, such as max)."""
    return np.array([lg[c][mask] for c in joint_columns(joints, quantity)])


def _tbvc_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    robot = robot_of(p)
    J = robot.joints
    lg = logs["contact"]
    t = lg["t"]
    w_des = np.array([lg[c][0] for c in joint_columns(J, "theta_dot_ref_rad_s")])
    moving = np.abs(w_des) > 0
    touch = np.nonzero(lg["contact_force_n"] > 0)[0]
    t_touch = t[touch[0]] if touch.size else t[-1]
    free = (t >= 0.5 * p["contact_s"]) & (t < min(t_touch, p["contact_s"]) - 0.05)
    om = _rows(lg, J, "theta_dot_rad_s", free)
    err = np.array([rms(om[i] - w_des[i]) / abs(w_des[i]) if moving[i] else 0.0
                    for i in range(len(J))])
    rest = t >= t[-1] - 0.3
    plant = true_plant(p, robot)
    # (the means on joint_array's own layout: their sums in its order)
    th = joint_array(lg, J, "theta_rad")[:, rest].mean(axis=1)
    expected = plant.gravity_torque(th) + np.where(moving, p["tau_des_nm"], 0.0)
    tau = joint_array(lg, J, "tau_nm")[:, rest].mean(axis=1)
    tq_err = np.abs(tau - expected)
    tol = np.maximum(0.5, 0.05 * np.abs(expected))
    # the floors of the joint that gives the worst value (the velocity sensor's noise: its
    # rms over |omega_des|, its largest draw at rest; 0 with sensing=ideal)
    sig = np.array([sp.theta_dot_noise_rad_s for sp in limb_sensing(robot.actuators,
                                                                    p["sensing"])])
    jw = int(np.argmax(err))
    om_rest = np.abs(_rows(lg, J, "theta_dot_rad_s", rest))
    jr = int(np.argmax(om_rest.max(axis=1)))
    out = {"velocity_rms_error_rel": float(err.max()),
           "velocity_rms_error_rel_floor": float(sig[jw] / abs(w_des[jw])) if moving[jw]
           else 0.0,
           "max_abs_velocity_rad_s_floor": noise_max_floor(float(sig[jr]), int(rest.sum())),
           "contact_torque_error_nm": float(tq_err.max()),
           "contact_torque_error_frac_of_tolerance": float((tq_err / tol).max()),
           "contact_force_n": float(lg["contact_force_n"][rest].mean()),
           **contact_wrench_metrics(p, robot, lg, rest),
           "max_abs_velocity_rad_s": float(om_rest.max()),
           "contact_time_s": float(t_touch)}
    out.update(per_joint(robot, "velocity_rms_error", "rel", err))
    out.update(per_joint(robot, "contact_torque_error", "nm", tq_err))
    return out


def contact_wrench_metrics(p: dict, robot: Robot, lg: Log, rest: np.ndarray
                           ) -> dict[str, float]:
    """The hand's whole wrench at rest (the samples ``rest``): contact_moment_nm, the mean
    |M| [N m] of its moment about the point; the largest |tau_ext - J^T w| [N m] over the
    joints and samples, with w = (F, M) (contact_wrench_residual_nm: the log's wrench
    accounts for the joint torques) and with the force alone
    (contact_force_only_residual_nm: the part of tau_ext that the moment carries). J: the
    6 x n Jacobian of the point on the nominal model at the logged angles (NaN without the
    moment columns, e.g. the robot path's contact sensor)."""
    if "contact_mx_nm" not in lg:
        return dict.fromkeys(("contact_moment_nm", "contact_wrench_residual_nm",
                              "contact_force_only_residual_nm"), math.nan)
    J = robot.joints
    link, off = _contact_site(robot, true_plant(p, robot))
    model = robot.model()
    F = np.array([lg[f"contact_f{a}_n"][rest] for a in "xyz"])
    M = np.array([lg[f"contact_m{a}_nm"][rest] for a in "xyz"])
    th = joint_array(lg, J, "theta_rad")[:, rest]
    te = joint_array(lg, J, "tau_ext_nm")[:, rest]
    full, force_only = 0.0, 0.0
    for k in range(th.shape[1]):
        Jw = model.wrench_jacobian(link, off, th[:, k])
        jf = Jw[:3].T @ F[:, k]
        full = max(full, float(np.abs(te[:, k] - jf - Jw[3:].T @ M[:, k]).max()))
        force_only = max(force_only, float(np.abs(te[:, k] - jf).max()))
    return {"contact_moment_nm": float(np.linalg.norm(M, axis=0).mean()) if M.size else
            math.nan, "contact_wrench_residual_nm": full,
            "contact_force_only_residual_nm": force_only}


register(Experiment(
    "arm-tbvc-contact", "Every joint in TBVC; a hand blocks the forearm", "001",
    "Sec. 3 (TBVC, chain form)",
    (*tbvc_params(), Param("rest_s", 1.5, "time in contact [s]", 0.5, 30.0)),
    _tbvc_build, _tbvc_metrics, limb_plot(robot_of),
    (Claim("velocity_rms_error_rel", "in free motion each joint moves at its desired velocity "
           "(within 5 %)", None, hi=0.05),
     Claim("contact_torque_error_frac_of_tolerance", "at rest each joint's torque is its "
           "gravity torque plus its tau_des (within max(0.5 N m, 5 %))", None, hi=1.0),
     Claim("contact_force_n", "the contact force stays under the ISO/TS 15066 hand limit",
           ISO_HAND_FORCE_LIMIT_N, hi=ISO_HAND_FORCE_LIMIT_N)),
    description="The joints that move the contact link run at omega_des with tau_des, the "
                "others at 0; the hand grasps the forearm where the nominal motion puts it "
                "at contact_s (force and moment, ISO hand stiffness)."))
