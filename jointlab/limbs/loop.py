"""The limb loop, its references and the people who touch the limb.

``simulate_limb`` keeps ``simulate``'s order of events over (n,) joint vectors: sample the
reference, step the controller on the last measurement (through the joints' sensors,
``plant.joint_sensing``: quantised, noisy and one period late unless ideal; the controller and
its chain terms see only that), log it, then for each plant period add
the disturbance's joint torques (from the true state, through the true robot's Jacobian)
and step the plant. Columns are per joint: ``<joint>_theta_rad``, ``<joint>_theta_dot_rad_s``,
``<joint>_tau_nm`` (measured), ``<joint>_tau_des_nm``, ``<joint>_u``, ``<joint>_tau_ext_nm``,
``<joint>_theta_ref_rad``, ``<joint>_theta_dot_ref_rad_s``, ``<joint>_current_a`` (electric);
and the contact's ``CONTACT_COLUMNS`` (|F|, the point, F).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from jointlab.contact import DEFAULT_DAMPING_NS_PER_M, ISO_HAND_STIFFNESS_N_PER_M
from jointlab.dynamics.joints import all_below
from jointlab.errors import JointlabError, check_range
from jointlab.log import Log, unit_of
from jointlab.sensing import limb_sensors_for
from jointlab.signals import Reference
from jointlab.simulate import TAU_LIMIT, THETA_LIMIT, Diverged, time_grid

#: the contact columns of a limb log: |F| [N], the point [m], F [N] and the moment M [N m]
#: about the point (world axes): the contact's whole wrench, tau_ext = J_p^T F + J_w^T M
CONTACT_COLUMNS = ("contact_force_n", "contact_x_m", "contact_y_m", "contact_z_m",
                   "contact_fx_n", "contact_fy_n", "contact_fz_n", "contact_mx_nm",
                   "contact_my_nm", "contact_mz_nm")
#: the per-joint quantities of a limb log, in column order (``simulate_limb``)
JOINT_QUANTITIES = ("theta_rad", "theta_dot_rad_s", "tau_nm", "tau_des_nm", "u", "tau_ext_nm",
                    "current_a")


#: the hand's rotational stiffness [N m/rad] and damping [N m s/rad]: the ISO hand's
#: linear ones times (0.04 m)^2, a grip 4 cm either side of the contact (our choice)
GRIP_ARM_M = 0.04


@dataclass(frozen=True)
class JointReferences:
    """One trajectory per joint (any of ``jointlab.trajectories``): ``sample(t)`` gives a
    ``Reference`` of (n, len(t)) arrays."""

    refs: tuple[Any, ...]

    def sample(self, t: np.ndarray) -> Reference:
        s = [r.sample(t) for r in self.refs]
        z = np.zeros_like(np.asarray(t, float))
        out = []
        for f in ("theta", "theta_dot", "theta_ddot", "tau_ff"):
            a = np.empty((len(s), *z.shape))
            for i, x in enumerate(s):  # x + 0 into its row (a scalar broadcast over t)
                np.add(np.asarray(getattr(x, f), float), z, out=a[i])
            out.append(a)
        return Reference(*out)


@dataclass
class LinkContact:
    """What the limb's contacts share: the point ``offset`` [m] of ``link`` (looked up in the
    plant once per run), and the last period's force magnitude [N], point [m], force [N]
    and moment about the point [N m] (world axes) that the loop logs."""

    link: str
    offset: tuple[float, float, float]
    last_force_n: float = field(default=0.0, init=False)
    last_point: np.ndarray = field(default_factory=lambda: np.zeros(3), init=False)
    last_force: np.ndarray = field(default_factory=lambda: np.zeros(3), init=False)
    last_moment: np.ndarray = field(default_factory=lambda: np.zeros(3), init=False)
    _body: int = field(default=-1, init=False)

    def reset(self) -> None:
        self._body = -1
        self.last_force_n = 0.0

    def _point_state(self, plant: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position [m], velocity [m/s], 3 x n Jacobian) of the contact point now."""
        if self._body < 0:
            self._body = plant.body_id(self.link)
        return plant.point_state(self._body, np.asarray(self.offset, float))


@dataclass
class PointForce(LinkContact):
    """A force ``force_n`` [N] (world axes) on the point ``offset`` [m] of ``link`` from
    ``t_on_s`` to ``t_off_s`` [s]: a weight hung on the foot, a push on the hand."""

    force_n: tuple[float, float, float]
    t_on_s: float = 0.0
    t_off_s: float = math.inf

    def torque(self, t: float, plant: Any) -> np.ndarray:
        x, _, J = self._point_state(plant)
        self.last_point = x
        on = self.t_on_s <= t < self.t_off_s
        f = np.asarray(self.force_n, float) if on else np.zeros(3)
        self.last_force_n = float(np.linalg.norm(f))
        self.last_force = f
        return J.T @ f


@dataclass
class GraspingHand(LinkContact):
    """A hand that blocks a link: once the point ``offset`` of ``link`` crosses the plane
    through ``plane_point`` [m] with unit ``normal`` (pointing to the free side) after
    ``t_on_s`` [s], the hand holds it there: force k (anchor - x) - b v [N] and moment
    -k_r phi - b_r w [N m] (phi the rotation since the grasp). k, b: the ISO/TS 15066 hand
    (75 N/mm) and 300 N s/m; k_r = k r^2, b_r = b r^2 with r = ``grip_arm_m``. It lets go at
    ``release_s`` [s]. Its torques go through the true robot's 6 x n Jacobian of the point."""

    plane_point: tuple[float, float, float]
    normal: tuple[float, float, float]
    t_on_s: float = 0.0
    release_s: float = math.inf
    stiffness_n_per_m: float = ISO_HAND_STIFFNESS_N_PER_M
    damping_ns_per_m: float = DEFAULT_DAMPING_NS_PER_M
    grip_arm_m: float = GRIP_ARM_M
    _anchor: Any = field(default=None, init=False)

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, float)
        if n.shape != (3,) or not np.isclose(np.linalg.norm(n), 1.0, atol=1e-6):
            raise JointlabError(f"normal={self.normal!r} must be a unit 3-vector")
        check_range("stiffness_n_per_m", self.stiffness_n_per_m, 1.0, 1e8)
        check_range("damping_ns_per_m", self.damping_ns_per_m, 0.0, 1e6)
        check_range("grip_arm_m", self.grip_arm_m, 0.0, 0.5)

    def reset(self) -> None:
        super().reset()
        self._anchor = None

    def torque(self, t: float, plant: Any) -> np.ndarray:
        x, v, Jp = self._point_state(plant)
        b = self._body
        m, d = plant.model, plant.data
        self.last_point = x
        self.last_force = np.zeros(3)
        self.last_moment = np.zeros(3)
        if t >= self.release_s or t < self.t_on_s:
            self.last_force_n = 0.0
            return np.zeros(plant.n)
        if self._anchor is None:
            if float(np.dot(x - np.asarray(self.plane_point), self.normal)) > 0.0:
                self.last_force_n = 0.0
                return np.zeros(plant.n)
            self._anchor = (x.copy(), d.xquat[b].copy())
        x0, q0 = self._anchor
        k, c = self.stiffness_n_per_m, self.damping_ns_per_m
        f = k * (x0 - x) - c * v
        jr = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, None, jr, x, b)
        Jr = jr[:, plant._va]
        w = Jr @ d.qvel[plant._va]
        phi = np.zeros(3)
        mujoco.mju_subQuat(phi, d.xquat[b], q0)  # body-frame rotation vector since the grasp
        phi = d.xmat[b].reshape(3, 3) @ phi
        r2 = self.grip_arm_m ** 2
        mom = -k * r2 * phi - c * r2 * w
        self.last_force_n = float(np.linalg.norm(f))
        self.last_force = f
        self.last_moment = mom
        return Jp.T @ f + Jr.T @ mom


def joint_columns(joints: tuple[str, ...], quantity: str) -> list[str]:
    """The log columns of ``quantity`` (e.g. ``theta_rad``) for each joint."""
    return [f"{j}_{quantity}" for j in joints]


def joint_array(log: Log, joints: tuple[str, ...], quantity: str) -> np.ndarray:
    """The (n, T) array of ``quantity`` of each joint from a limb log."""
    return np.array([log[c] for c in joint_columns(joints, quantity)])


def start_limb(plant: Any, controller: Any, reference: Any, duration: float,
               disturbance: Any = None, x0: Any = None, control_period: float | None = None,
               seed: int | None = None) -> tuple[float, int, np.ndarray, list[np.ndarray], Any]:
    """The start of a limb run (``simulate_limb``'s arguments), for every loop that runs
    one: the checked time grid, the reference sampled (refused with NaN or inf), the plant
    reset to x0 with the seed, the controller and the disturbance reset. Returns (control
    period [s], plant periods a control period, t (n,) [s], the reference's theta [rad],
    theta_dot [rad/s], theta_ddot [rad/s^2], tau_ff [N m] as (nj, n) arrays, the plant's
    first measurement)."""
    period, n_sub, n = time_grid(plant, duration, control_period)
    t = np.arange(n) * period
    ref = reference.sample(t)
    nj = plant.n
    r = [np.broadcast_to(np.asarray(a, float), (nj, n)) for a in
         (ref.theta, ref.theta_dot, ref.theta_ddot, ref.tau_ff)]
    if not all(np.all(np.isfinite(a)) for a in r):
        raise JointlabError("reference contains NaN or inf")
    meas = plant.reset(None if x0 is None else x0.theta,
                       None if x0 is None else x0.theta_dot,
                       None if x0 is None else x0.tau, seed=seed)
    controller.reset()
    if disturbance is not None:
        disturbance.reset()
    return period, n_sub, t, r, meas


def simulate_limb(plant: Any, controller: Any, reference: Any, duration: float,
                  disturbance: Any = None, x0: Any = None,
                  control_period: float | None = None, seed: int | None = None,
                  meta: dict | None = None) -> Log:
    """Run ``controller`` (a ``LimbController``) on ``plant`` (a ``LimbPlant``) for
    ``duration`` [s]; x0: a ``JointState`` of (n,) arrays (tau None: held by gravity) or
    None (zeros). Returns the Log (columns in the module docstring)."""
    period, n_sub, t, r, meas = start_limb(plant, controller, reference, duration,
                                            disturbance, x0, control_period, seed)
    n, nj = t.size, plant.n
    sensors = limb_sensors_for(plant, n, seed)
    if sensors is not None:
        sensors.start(meas)
        meta = {**(meta or {}), "sensing": sensing_meta(plant)}
    q = {k: np.empty((n, nj)) for k in JOINT_QUANTITIES}
    contact = np.zeros((n, len(CONTACT_COLUMNS)))
    rk = [a.T.copy() for a in r]
    zero = np.zeros(nj)
    # the log's rows and the per-period buffers bound once (no per-step look-ups)
    l_th, l_om, l_tau, l_des, l_u, l_ext, l_cur = (q[c] for c in q)
    te_sum = np.zeros(nj)
    for k in range(n):
        seen = meas if sensors is None else sensors.read(meas)
        cmd = controller.step(seen, Reference(rk[0][k], rk[1][k], rk[2][k], rk[3][k]))
        l_th[k], l_om[k], l_tau[k] = seen.theta, seen.theta_dot, seen.tau
        l_des[k], l_u[k] = cmd.tau_des, cmd.u
        l_cur[k] = plant.signals()["current_a"]
        te_sum[:] = 0.0
        for j in range(n_sub):
            te = zero if disturbance is None else disturbance.torque(t[k] + j * plant.dt, plant)
            te_sum += te
            meas = plant.step(cmd.u, te)
        l_ext[k] = te_sum / n_sub
        if disturbance is not None:
            contact[k, 0] = disturbance.last_force_n
            contact[k, 1:4] = disturbance.last_point
            contact[k, 4:7] = disturbance.last_force
            contact[k, 7:] = disturbance.last_moment
        # NaN fails each comparison, as in np.all(|x| < limit); |u| < inf: u finite
        if not (all_below(meas.theta, THETA_LIMIT) and all_below(meas.tau, TAU_LIMIT)
                and all_below(np.asarray(cmd.u, float), math.inf)):
            i = int(np.argmax(np.abs(meas.theta)))
            raise Diverged.at(float(t[k]), float(meas.theta[i]), float(meas.tau[i]))
    return limb_log(plant, t, period, r, q, contact, meta)


def sensing_meta(plant: Any) -> dict[str, dict]:
    """A limb log's meta ``sensing``: per joint its sensors' values (units in the names)."""
    return {j: sp.as_meta() for j, sp in zip(plant.joints, plant.joint_sensing, strict=True)}


def limb_log(plant: Any, t: np.ndarray, period: float, r: list[np.ndarray],
             q: dict[str, np.ndarray], contact: np.ndarray, meta: dict | None) -> Log:
    """The Log of a limb run: t [s]; per joint the ``JOINT_QUANTITIES`` of ``q`` ((n, nj)
    arrays) and the references r[0], r[1] ((nj, n): theta [rad], theta_dot [rad/s]); the
    contact's ``CONTACT_COLUMNS`` ((n, 10)); meta (the plant, joints, period, units). The
    columns but t are rows of one contiguous array (one copy of the run's arrays)."""
    block, per_joint, crow = log_block(plant.n, len(t))
    for k, name in enumerate(JOINT_QUANTITIES):
        per_joint[:, k, :] = q[name]
    crow[:] = contact
    return block_log(plant, t, period, r, block, meta)


def log_block(nj: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows of a limb Log's columns but t, (nj * 9 + 10, n) (``limb_log``'s order), and
    two views of it in a loop's layout: the ``JOINT_QUANTITIES`` (n, 7, nj) and the contact
    columns (n, 10), zeros. A loop that writes its run into them gives ``block_log`` its Log
    without a copy."""
    nq = len(JOINT_QUANTITIES) + 2
    block = np.empty((nj * nq + len(CONTACT_COLUMNS), n))
    block[nj * nq:] = 0.0
    joints = block[:nj * nq].reshape(nj, nq, n)[:, :len(JOINT_QUANTITIES), :]
    return block, joints.transpose(2, 1, 0), block[nj * nq:].T


def block_log(plant: Any, t: np.ndarray, period: float, r: list[np.ndarray],
              block: np.ndarray, meta: dict | None) -> Log:
    """The Log of a limb run whose joint quantities and contact columns are in ``block``
    (``log_block``); the references r[0], r[1] ((nj, n): theta [rad], theta_dot [rad/s])
    go into their rows here."""
    names, units = _log_layout(tuple(plant.joints))
    nj, nq = plant.n, len(JOINT_QUANTITIES) + 2
    per_joint = block[:nj * nq].reshape(nj, nq, len(t))
    per_joint[:, nq - 2, :] = r[0]
    per_joint[:, nq - 1, :] = r[1]
    cols: dict[str, np.ndarray] = {"t": t}
    cols.update(zip(names, block, strict=True))
    m = {"plant": plant.name, "joints": list(plant.joints), "command": "per joint",
         "control_period_s": period, "units": dict(units)}
    if meta:
        m.update(meta)
    return Log(cols, m)


@functools.lru_cache(maxsize=32)
def _log_layout(joints: tuple[str, ...]) -> tuple[tuple[str, ...], dict[str, str]]:
    """A limb log's column names after t (``limb_log``'s order) and every column's unit."""
    names = tuple(f"{jn}_{name}" for jn in joints
                  for name in (*JOINT_QUANTITIES, "theta_ref_rad", "theta_dot_ref_rad_s"))
    names += CONTACT_COLUMNS
    return names, {k: unit_of(k) for k in ("t", *names)}


@dataclass
class PushingHand(LinkContact):
    """A person's hand pushing a link back: a one-sided plane contact (ISO hand stiffness
    and 300 N s/m) through ``plane_point`` [m] with unit ``normal`` (to the free side, the
    side the link comes from). From ``push_at_s`` [s] the plane moves along the normal at
    ``speed_m_s`` [m/s] for ``push_s`` [s] (against the motion), stays, and is gone from
    ``release_s`` [s] on. Force on the link: n max(0, k p + b p') for penetration p [m]."""

    plane_point: tuple[float, float, float]
    normal: tuple[float, float, float]
    push_at_s: float = 1.0
    push_s: float = 1.0
    speed_m_s: float = 0.05
    release_s: float = 3.0
    stiffness_n_per_m: float = ISO_HAND_STIFFNESS_N_PER_M
    damping_ns_per_m: float = DEFAULT_DAMPING_NS_PER_M

    def torque(self, t: float, plant: Any) -> np.ndarray:
        from jointlab.contact import contact_torque

        x, v, J = self._point_state(plant)
        self.last_point = x
        self.last_force_n = 0.0
        self.last_force = np.zeros(3)
        if t >= self.release_s:
            return np.zeros(plant.n)
        n = np.asarray(self.normal, float)
        s = min(max(t - self.push_at_s, 0.0), self.push_s)
        moving = 0.0 < t - self.push_at_s < self.push_s
        p = np.asarray(self.plane_point, float) + n * self.speed_m_s * s
        pen = -float(np.dot(x - p, n))
        rate = -float(np.dot(v, n)) + (self.speed_m_s if moving else 0.0)
        f = float(contact_torque(pen, rate, self.stiffness_n_per_m, self.damping_ns_per_m))
        self.last_force_n = f
        self.last_force = f * n
        return J.T @ (f * n)
