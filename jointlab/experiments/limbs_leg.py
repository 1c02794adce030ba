"""Leg experiments (issue 14): the Sarcos leg as a chain, position-controlled
(``leg-stiffness``: the static stiffness of a PD stack with its feed-forwards;
``leg-quintic``: quintic trajectories). The limbs' shared parameters and plant
(``common_params``, ``plant_of``, ``robot_of``) are in ``jointlab.experiments.limbs``, which
holds the arm's gravity-hold and TBVC-contact experiments.
"""

from __future__ import annotations

import math

import numpy as np

from jointlab.control.base import TorqueLaw, TorqueSum
from jointlab.control.impedance import PositionVelocity
from jointlab.errors import JointlabError
from jointlab.experiments import register
from jointlab.experiments.limbs import (
    DT,
    common_params,
    frame_point,
    per_joint,
    plant_of,
    robot_of,
    robot_setting,
    start_angles,
    true_plant,
)
from jointlab.experiments.spec import NOISE_SEED, Case, Claim, Experiment, Param
from jointlab.limbs.control import (
    ChainGravity,
    CoriolisFeedForward,
    InertiaFeedForward,
    LimbController,
    ServoCompensated,
    joint_stack,
    servo_dc_gain,
)
from jointlab.limbs.loop import (
    JointReferences,
    PointForce,
    joint_array,
)
from jointlab.limbs.plots import limb_plot
from jointlab.limbs.robots import Robot
from jointlab.limbs.terms import JointTerm
from jointlab.log import Log
from jointlab.signals import StartState
from jointlab.trajectories import Hold, Quintic


# -- leg-stiffness ---------------------------------------------------------------------------------
def _foot(robot: Robot, plant) -> tuple[str, np.ndarray]:
    return frame_point(robot, plant, "foot")


def _gains(robot: Robot, p: dict, key: str) -> np.ndarray:
    """Per-joint gains: one value for all joints, one per joint, or (empty) the record's."""
    v = p[key] or robot_setting(robot, key, None)
    if v is None:
        raise JointlabError(f"{key}: {robot.name}'s record gives no default; set one value or "
                            f"one per joint ({', '.join(robot.joints)})")
    v = np.broadcast_to(np.asarray(v, float), (len(robot.joints),)) if np.size(v) == 1 else \
        np.asarray(v, float)
    if v.shape != (len(robot.joints),):
        raise JointlabError(f"{key}: {v.size} values for the {len(robot.joints)} joints of "
                            f"{robot.name} ({', '.join(robot.joints)}); give one or one each")
    return v


#: leg-quintic's feed-forward choices besides the PD: the chain's M(q) q_ddot_ref (+ C q_dot)
#: with g(q), or the full inverse dynamics with the servo's DC gain compensated
FEEDFORWARDS = ("inertia", "inertia+coriolis", "inverse-dynamics")


def _pd_stack(robot: Robot, p: dict, feedforward: str = "") -> LimbController:
    """PositionVelocity + chain gravity [+ M(q) q_ddot_ref [+ C q_dot_ref]] per joint, in
    the joint's torque loop; ``inverse-dynamics``: M q_ddot_ref + C q_dot_ref + g, each over
    the joint servo's DC gain."""
    model = robot.model()
    terms: list = [ChainGravity(model)]
    kp, kv = _gains(robot, p, "k_pos"), _gains(robot, p, "k_vel")
    if "inertia" in feedforward or feedforward == "inverse-dynamics":
        terms.append(InertiaFeedForward(model))
    if "coriolis" in feedforward or feedforward == "inverse-dynamics":
        terms.append(CoriolisFeedForward(model))
    if feedforward == "inverse-dynamics":
        dc = np.array([servo_dc_gain(a) for a in robot.actuators])
        terms = [ServoCompensated(t, dc) for t in terms]
    stacks = []
    for j, a in enumerate(robot.actuators):
        laws: list[TorqueLaw] = [PositionVelocity(float(kp[j]), float(kv[j]))]
        laws += [JointTerm(t, j) for t in terms]
        stacks.append(joint_stack(a, TorqueSum(tuple(laws)), DT))
    return LimbController(tuple(stacks), tuple(terms))


def _pd_params() -> tuple[Param, ...]:
    return (Param("k_pos", (), "joint position gains K_pos, one or one per joint (empty: the "
                  "record's) [N m/rad]", 0.0, 1e6, kind="floats"),
            Param("k_vel", (), "joint velocity gains K_vel, one or one per joint (empty: the "
                  "record's) [N m s/rad]", 0.0, 1e5, kind="floats"))


def _stiff_build(p: dict) -> list[Case]:
    robot = robot_of(p)
    q0 = start_angles(robot, p)
    ref = JointReferences(tuple(Hold(float(q)) for q in q0))
    cases = []
    for axis, f in (("x", (p["force_n"], 0.0, 0.0)), ("z", (0.0, 0.0, p["force_n"]))):
        plant = plant_of(p, robot)
        link, off = _foot(robot, plant)
        x0 = StartState(q0, np.zeros_like(q0), None)  # type: ignore[arg-type]
        cases.append(Case(f"force_{axis}", plant, _pd_stack(robot, p), ref, p["duration_s"],
                          PointForce(link, tuple(off), f, t_on_s=p["force_on_s"]), x0,
                          seed=p["seed"]))
    return cases


def _stiff_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    robot = robot_of(p)
    C = np.zeros((2, 2))
    for col, axis in enumerate(("x", "z")):
        lg = logs[f"force_{axis}"]
        t = lg["t"]
        before = (t >= p["force_on_s"] - 0.2) & (t < p["force_on_s"])
        after = t >= t[-1] - 0.2
        pts = np.array([lg["contact_x_m"], lg["contact_z_m"]])
        C[:, col] = (pts[:, after].mean(axis=1) - pts[:, before].mean(axis=1)) / p["force_n"]
    K_meas = np.linalg.inv(C)
    lg = logs["force_x"]
    q = joint_array(lg, robot.joints, "theta_rad")[:, lg["t"] < p["force_on_s"]].mean(axis=1)
    plant = true_plant(p, robot)
    link, off = _foot(robot, plant)
    Jf = robot.model().jacobian(link, off, q)[[0, 2]]
    k_joint = _gains(robot, p, "k_pos") * np.array([servo_dc_gain(a) for a in robot.actuators])
    K_pred = np.linalg.inv(Jf @ np.diag(1.0 / k_joint) @ Jf.T)
    out = {"stiffness_error_rel": float(np.linalg.norm(K_meas - K_pred)
                                        / np.linalg.norm(K_pred))}
    for name, K in (("measured", K_meas), ("predicted", K_pred)):
        for (i, a), (k, b) in ((x, y) for x in enumerate("xz") for y in enumerate("xz")):
            out[f"stiffness_{a}{b}_{name}_n_per_m"] = float(K[i, k])
    out.update(per_joint(robot, "joint_stiffness", "nm_per_rad", k_joint))
    return out


register(Experiment(
    "leg-stiffness", "A force at the foot: Cartesian stiffness against J^-T K J^-1", "000",
    "Sec. IV (multi-joint outlook)",
    (*common_params("sarcos-leg"),
     *_pd_params(),
     Param("force_n", 20.0, "force at the foot, along x then z [N]", 1.0, 2000.0),
     Param("force_on_s", 0.5, "when the force comes on [s]", 0.3, 10.0),
     Param("duration_s", 2.0, "each run [s]", 1.0, 30.0),
     Param("start_rad", (), "start angles [rad] (empty: the record's)", -math.pi, math.pi,
           kind="floats"),
     NOISE_SEED),
    _stiff_build, _stiff_metrics, limb_plot(robot_of),
    (Claim("stiffness_error_rel", "the foot's stiffness is the joints' stiffness through the "
           "Jacobian, (J K^-1 J^T)^-1 (within 10 %)", None, hi=0.1),),
    description="Joint stiffness K = K_pos times the torque servo's DC gain (the paper's P "
                "servo against leakage gives 0.92 of the asked torque). Plane x-z."))


# -- leg-quintic -----------------------------------------------------------------------------------
def _quintic_build(p: dict) -> list[Case]:
    robot = robot_of(p)
    q0 = start_angles(robot, p)
    q1 = start_angles(robot, p, "to_rad")
    ref = JointReferences(tuple(Quintic(float(a), float(b), p["move_s"], 0.3)
                                for a, b in zip(q0, q1, strict=True)))
    x0 = StartState(q0, np.zeros_like(q0), None)  # type: ignore[arg-type]
    dur = 0.3 + p["move_s"] + 0.5
    cases = [Case("limb", plant_of(p, robot), _pd_stack(robot, p, p["feedforward"]), ref, dur,
                  None, x0, seed=p["seed"])]
    if p["compare_single"]:  # the paper's single hip (hyd-quintic's stack) on the hip's move
        # (the limb's sensing: like is compared with like)
        from dataclasses import replace

        from jointlab.experiments import build_cases

        single = build_cases("hyd-quintic", {"k_pos": _gains(robot, p, "k_pos")[0],
                                             "k_vel": _gains(robot, p, "k_vel")[0],
                                             "from_rad": q0[0], "to_rad": q1[0],
                                             "move_s": p["move_s"],
                                             "sensing": p["sensing"]}).cases[0]
        cases.append(replace(single, label="single_hip", reference=single.reference.a,
                             duration=dur, seed=p["seed"]))
    return cases


def _quintic_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    robot = robot_of(p)
    lg = logs["limb"]
    err = np.abs(joint_array(lg, robot.joints, "theta_ref_rad")
                 - joint_array(lg, robot.joints, "theta_rad")).max(axis=1)
    out = {"max_tracking_error_rad": float(err.max())}
    out.update(per_joint(robot, "max_tracking_error", "rad", err))
    if "single_hip" in logs:
        s = logs["single_hip"]
        single = float(np.abs(s["theta_ref"] - s["theta"]).max())
        out["single_joint_max_tracking_error_rad"] = single
        out["hip_to_single_error_ratio"] = float(err[0] / single)
    return out


register(Experiment(
    "leg-quintic", "Hip and knee follow quintic trajectories with g(q) and M(q) q_ddot", "000",
    "Fig. 19 (chain form)",
    (*common_params("sarcos-leg"),
     *_pd_params(),
     Param("move_s", 1.0, "duration of the move [s]", 0.1, 30.0),
     Param("start_rad", (), "start angles [rad] (empty: the record's)", -math.pi, math.pi,
           kind="floats"),
     Param("to_rad", (), "end angles [rad] (empty: the record's)", -math.pi, math.pi,
           kind="floats"),
     Param("feedforward", "inverse-dynamics", "chain feed-forward: g(q) + M(q) q_ddot_ref "
           "(inertia), + C(q, q_dot_ref) q_dot_ref (inertia+coriolis), or all three over the "
           "servo's DC gain (inverse-dynamics)", kind="str", choices=FEEDFORWARDS),
     Param("compare_single", True, "also run the single-joint hip on the hip's move",
           kind="bool"),
     NOISE_SEED),
    _quintic_build, _quintic_metrics, limb_plot(robot_of, ("limb",)),
    (Claim("hip_to_single_error_ratio", "with the chain's g(q) and M(q) q_ddot the hip tracks "
           "as the single joint with I * acc does (within 1.5 x its error)", None, hi=1.5),),
    description="Case limb: every joint's quintic; single_hip: the paper's single joint on the "
                "hip's move with the same gains and its own I * acc."))
