"""The limb plant: rigid-body dynamics from MuJoCo, one actuator of the project per joint.

MuJoCo compiles the URDF (its own URDF importer) and integrates the links (semi-implicit
Euler, sub-step h = dt / n_sub, n_sub from the sub-step rule ``substep_need``); the joint
limits of the URDF are MuJoCo's limit constraints,
the limb's stops. Each joint is driven by the core of a single-joint plant:

* ``electric``: ``plants.electric.actuator_substep`` each sub-step (current loop, motor,
  strain-wave gear) against the link's angle and velocity from MuJoCo; the gear torque minus
  ``link_friction`` acts on the joint; ``sensor_update`` once per period gives the measured
  torque. With one link of inertia J_l this is ``electric_step`` itself.
* ``hydraulic``: ``plants.hydraulic_paper.free_step`` gives the paper's torque state once per
  period (its link terms zeroed: the links are MuJoCo's); tau, held over the period as in
  ``free_step``, minus the viscous friction b theta_dot acts on the joint.
* ``ideal``: a torque source with a first-order lag.

Joint signals have a leading joint axis: ``step(u, tau_ext)`` takes (n,) commands and (n,)
external joint torques and returns a ``JointState`` of (n,) arrays. The true robot may differ
from its description (``mass_scale``, ``payload_kg``): the controller's model does not know.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from jointlab.convergence import SUBSTEP_OPTION
from jointlab.dynamics import joints as fl
from jointlab.errors import JointlabError, check_range
from jointlab.limbs.actuators import (
    Actuator,
    ElectricActuator,
    HydraulicActuator,
    IdealActuator,
    limb_sensing,
)
from jointlab.limbs.mujoco_model import QUERY, cached_compile, compile_mujoco, scratch_data
from jointlab.limbs.substeps import MAX_SUBSTEPS, MIN_SUBSTEPS, substep_need
from jointlab.limbs.urdf import Description
from jointlab.plants import electric as el
from jointlab.plants import hydraulic_paper as hp
from jointlab.signals import JointState

#: true link masses / nominal [-] and a payload on the last link [kg] (plant options)
MASS_SCALE_RANGE = (0.1, 10.0)
PAYLOAD_RANGE = (0.0, 50.0)
#: h s / J above which a joint's link damping s is integrated implicitly (``_implicit_damping``)
IMPLICIT_DAMPING_AT = 1.0


def with_point_mass(mass: float, com: np.ndarray, inertia: np.ndarray, iquat: np.ndarray,
                    point_kg: float) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """A MuJoCo body's (mass [kg], centre of mass [m], principal inertia [kg m^2], inertia
    frame quaternion) with a point mass of ``point_kg`` [kg] added at its frame origin: the
    exact parallel-axis sum about the new centre of mass, re-diagonalised (the frame kept
    where the sum stays diagonal in it, as when the centre of mass lies on a principal
    axis)."""
    c = np.asarray(com, float)
    tot = float(mass) + point_kg
    flat = np.zeros(9)
    mujoco.mju_quat2Mat(flat, np.asarray(iquat, float))
    R = flat.reshape(3, 3)
    added = float(mass) * point_kg / tot * (float(c @ c) * np.eye(3) - np.outer(c, c))
    local = np.diag(np.asarray(inertia, float)) + R.T @ added @ R  # in the inertia frame
    off = local - np.diag(np.diag(local))
    if np.abs(off).max() <= 1e-12 * max(float(np.trace(local)), 1e-300):
        return tot, c * float(mass) / tot, np.diag(local).copy(), np.asarray(iquat, float)
    vals, vecs = np.linalg.eigh(R @ local @ R.T)
    if np.linalg.det(vecs) < 0.0:
        vecs[:, 0] = -vecs[:, 0]
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, vecs.ravel())
    return tot, c * float(mass) / tot, vals, q


class LimbPlant:
    """N joints of a MuJoCo model, each driven by its actuator (see the module docstring).

    dt: the period [s] (that of the actuators' cores, 1 ms); n_sub: MuJoCo sub-steps per
    period (None: the fewest, at least ``MIN_SUBSTEPS``, that the sub-step rule allows,
    ``substep_need``: every electric joint's gear mode and link damping rate with r h <=
    0.1, its motor's damping rate with r h <= 1; fewer are refused); substep_scale: a
    factor [-] on that (the convergence check's 4x finer step; docs/convergence.md).
    sensing: ``realistic`` (each joint's record, ``limbs.actuators.sensing_of``: encoder
    counts, velocity noise, torque ADC count, the one-period delay, applied by the loops
    between ``measure`` and the controller) or ``ideal`` (the default: ``measure`` as it is);
    ``joint_sensing`` holds the per-joint ``SensingParams`` (not ``sensing``: the robot path
    reads that as one joint's record; its simulated limb applies these,
    ``jointlab.hw.limb``).
    ``u``: per joint the family's command (electric: current set point [A]; hydraulic:
    valve command [controller units]; ideal: torque [N m]).
    """

    family = "limb"

    def __init__(self, description: Description, actuators: tuple[Actuator, ...],
                 dt: float = 1e-3, n_sub: int | None = None, mass_scale: float = 1.0,
                 payload_kg: float = 0.0, name: str = "limb", substep_scale: int = 1,
                 sensing: str = "ideal") -> None:
        check_range("mass_scale", mass_scale, *MASS_SCALE_RANGE)
        check_range("payload_kg", payload_kg, *PAYLOAD_RANGE)
        substep_scale = int(SUBSTEP_OPTION.parse(substep_scale))
        if n_sub is not None:
            check_range("n_sub", n_sub, 1, 1000)
        if len(actuators) != len(description.joints):
            raise JointlabError(f"{len(actuators)} actuators for {len(description.joints)} "
                                "joints")
        self.name, self.description, self.actuators = name, description, actuators
        self.joint_sensing = limb_sensing(actuators, sensing)
        self.joints = description.joint_names
        self.n = len(self.joints)
        self.dt = float(dt)
        # the plant's own MjModel and MjData are made on first use (``model``, ``data``):
        # until then its masses, inertias and damping are arrays that the rigid-body queries
        # load into this thread's copy of the compile (``_query_model``); a compiled run needs
        # no more (making the two cost a sweep ~0.6 ms a plant)
        m = self._compiled = cached_compile(description.robot, description.text,
                                       description.springs)  # never written
        self._model: mujoco.MjModel | None = None
        self._data: mujoco.MjData | None = None
        self.body_mass_nominal = m.body_mass.copy()
        mass, inertia, ipos = m.body_mass * mass_scale, m.body_inertia * mass_scale, \
            m.body_ipos.copy()
        iquat = m.body_iquat.copy()
        if payload_kg > 0.0:  # a point mass at the last link's frame origin
            b = m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, self.joints[-1])]
            mass[b], ipos[b], inertia[b], iquat[b] = with_point_mass(
                mass[b], ipos[b], inertia[b], iquat[b], payload_kg)
        self._masses = (mass, inertia, ipos, iquat)
        self._damping, self._timestep = m.dof_damping.copy(), float(m.opt.timestep)
        self._token = object()  # which plant's masses a thread's query model holds
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in self.joints]
        # the passive joints (``Description.springs``): MuJoCo's own, no actuator
        n_passive = len(description.springs)
        if min(jid) < 0 or m.nv != self.n + n_passive:
            raise JointlabError(f"MuJoCo's model of {description.robot} has {m.nv} degrees "
                                f"of freedom for {self.n} driven joints and {n_passive} "
                                "passive ones")
        self._qa = np.array([m.jnt_qposadr[i] for i in jid])
        self._va = np.array([m.jnt_dofadr[i] for i in jid])
        if m.nq != m.nv:
            raise JointlabError(f"MuJoCo's model of {description.robot} has {m.nq} position "
                                f"coordinates for {m.nv} hinge joints")
        self._elec = [i for i, a in enumerate(actuators) if isinstance(a, ElectricActuator)]
        self._hyd = [i for i, a in enumerate(actuators) if isinstance(a, HydraulicActuator)]
        self._ideal = [i for i in range(self.n) if i not in self._elec and i not in self._hyd]
        # parameter vectors as lists: the cores read them element-wise, and a list's elements
        # are Python floats (numpy scalars make each core ~5x slower; same arithmetic)
        self._pe = [a.params.to_array().tolist() for a in actuators
                    if isinstance(a, ElectricActuator)]
        # the same as arrays for the compiled sub-steps (jointlab.dynamics.joints)
        self._pe_arr = np.array(self._pe, float).reshape(len(self._elec), el.N_PARAMS)
        self._eidx = np.array(self._elec, dtype=np.int64)
        self._hidx = np.array(self._hyd, dtype=np.int64)
        self._ph = [a.params.vector().tolist() for a in actuators
                    if isinstance(a, HydraulicActuator)]
        self._bh = [a.viscous_nms_per_rad for a in actuators
                    if isinstance(a, HydraulicActuator)]
        ideal = {i: a for i, a in enumerate(actuators) if isinstance(a, IdealActuator)}
        self._lag = {i: (1.0 - math.exp(-self.dt / a.time_constant_s), a.torque_limit_nm)
                     for i, a in ideal.items()}
        M0 = self._mass_matrix_at_zero(self._query_model())
        need, why = self._substep_need(M0)
        if n_sub is not None and n_sub < need:
            raise JointlabError(f"n_sub={n_sub}: the sub-step {self.dt / n_sub:g} s is too long "
                                f"for {why}: n_sub >= {need}")
        self.n_sub = (need if n_sub is None else int(n_sub)) * substep_scale
        if self.n_sub > MAX_SUBSTEPS:
            raise JointlabError(f"n_sub={self.n_sub} (substep_scale={substep_scale}) is out of "
                                f"range; allowed [1, {MAX_SUBSTEPS}]")
        self.h = self.dt / self.n_sub
        # the current loop's lag towards its set point, exact for this sub-step (the
        # actuator's own array has it for the single joint's sub-step): the bandwidth is
        # the actuator's whatever n_sub is
        for k, i in enumerate(self._elec):
            a = actuators[i]
            assert isinstance(a, ElectricActuator)
            ai = 1.0 - math.exp(-self.h * 2.0 * math.pi * a.params.current_bandwidth_hz)
            self._pe[k][el.P_AI] = ai
            self._pe_arr[k, el.P_AI] = ai
        self._sd = self._implicit_damping(m, M0)
        self._timestep = self.h
        self._token = object()  # the final damping and time step: loaded on the next query
        self._rng = np.random.default_rng()
        self._noise = [float(actuators[i].params.torque_noise_nm)  # type: ignore[union-attr]
                       for i in self._elec]
        self._noisy = [k for k, sd in enumerate(self._noise) if sd > 0.0]
        self._bh_arr = np.array(self._bh, float)
        self._base = np.zeros(self.n)
        self._noise_buf = np.zeros(len(self._elec))
        self.reset()

    def _key(self) -> tuple[str, str]:
        return (self.description.robot, self.description.text)

    def _load_masses(self, m: mujoco.MjModel) -> None:
        """Put this plant's masses, inertias and damping into m, a copy of the compile, with
        MuJoCo's derived constants of them (``mj_setConst`` before the damping and the time
        step are set, as they were set on the plant's own model)."""
        mass, inertia, ipos, iquat = self._masses
        m.body_mass[:], m.body_inertia[:], m.body_ipos[:] = mass, inertia, ipos
        m.body_iquat[:] = iquat
        m.dof_damping[:], m.opt.timestep = self._compiled.dof_damping, self._compiled.opt.timestep
        mujoco.mj_resetData(m, self._scratch)  # the scratch as a fresh MjData
        mujoco.mj_setConst(m, self._scratch)
        m.dof_damping[:], m.opt.timestep = self._damping, self._timestep

    @property
    def model(self) -> mujoco.MjModel:
        """The true robot's MjModel (the description's compile with this plant's masses and
        damping; made on first use, then the plant's own: the queries read it from then on)."""
        if self._model is None:
            m = compile_mujoco(self.description)
            self._load_masses(m)
            self._model = m
        return self._model

    def _query_model(self) -> mujoco.MjModel:
        """The MjModel of this plant's rigid-body queries: its own once made, else this
        thread's copy of the compile with this plant's masses loaded (``_load_masses``,
        again only when another plant's were loaded since)."""
        if self._model is not None:
            return self._model
        models = QUERY.__dict__.setdefault("models", {})
        entry = models.get(self._key())
        if entry is None:
            if len(models) >= 16:
                models.clear()
            entry = models[self._key()] = [compile_mujoco(self.description), None]
        if entry[1] is not self._token:
            self._load_masses(entry[0])
            entry[1] = self._token
        return entry[0]

    @property
    def data(self) -> mujoco.MjData:
        """MuJoCo's state of the plant (the MjData that ``step`` advances), made on first use
        and put in the last reset's state."""
        d = self._data
        if d is None:
            d = self._data = mujoco.MjData(self.model)
            self._load(d)
        return d

    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's qpos [rad] and qvel [rad/s] now: the MjData's, or the reset state's
        before there is one (no copies)."""
        return self._start if self._data is None else (self._data.qpos, self._data.qvel)

    def state_vectors(self) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's qpos [rad] and qvel [rad/s] now (copies; no MjData made before a step)."""
        q, v = self._state()
        return q.copy(), v.copy()

    def _load(self, d: mujoco.MjData) -> None:
        """Put d in the last reset's state (``mj_resetData``, then the joints' angles and
        velocities) and bind the compiled sub-step's arguments to its arrays."""
        mujoco.mj_resetData(self.model, d)
        d.qpos[:], d.qvel[:] = self._start
        # the compiled sub-step's arguments but the commands, bound once (views of MuJoCo's
        # state arrays, which mj_step updates in place)
        self._sub_args = (self._pe_arr, self._eidx, self._xe, self.h, self._hidx,
                          self._bh_arr, self._base, d.qpos, d.qvel, self._qa, self._va,
                          d.qfrc_applied, self._sd, self.model.dof_damping,
                          self.model.dof_damping)

    @property
    def _scratch(self) -> mujoco.MjData:
        """A second MjData for the rigid-body queries (g(q), points): never the state's
        (``scratch_data``: shared by this thread's plants of the description)."""
        return scratch_data(self.description, self._compiled)

    # -- set-up ---------------------------------------------------------------------------
    def _mass_matrix_at_zero(self, m: mujoco.MjModel) -> np.ndarray:
        """M at the joints' zero (qpos0) [kg m^2], MuJoCo's dof order (passive joints
        included)."""
        M = np.zeros((m.nv, m.nv))
        self._scratch.qpos[:] = m.qpos0
        mujoco.mj_forward(m, self._scratch)
        mujoco.mj_fullM(m, self._scratch, M)
        return M

    def _implicit_damping(self, m: mujoco.MjModel, M: np.ndarray) -> np.ndarray:
        """Which electric joints' link damping the integrator takes implicitly: per joint
        its steepest link-side damping s = B_L + C_L / W_S (output-bearing friction near
        zero speed) + D (the gear damping's share) [N m s/rad] where implicit, else 0. It is
        explicit Euler's to integrate while h s / J <= ``IMPLICIT_DAMPING_AT``, with J the
        link's own inertia 1 / (M^-1)_ii at the joints' zero; above it (the forearm
        rotation's light link: h s / J ~ 1.2 at 31 sub-steps, explicit Euler's limit is 2)
        each sub-step sets the joint's damping to the friction's slope at its velocity
        (``dynamics.joints.electric_substep``): MuJoCo's Euler integrator is implicit in joint
        damping, so the step is linearly implicit Euler on the friction, stable at any h.
        (Until issue 21 the steepest s was set once: away from zero speed, where the slope
        is B_L + D, that added an inertia h s to the link, 7.5x the forearm rotation's own
        at 5 sub-steps, and made it ring with a delayed loop.)"""
        if m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 or \
                m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP:
            raise JointlabError(f"{self.description.robot}: the limb plant needs a MuJoCo "
                                "integrator implicit in joint damping (Euler with eulerdamp, "
                                "implicit, implicitfast), not RK4")
        sd = np.zeros(len(self._elec))
        if not self._elec:
            return sd
        Minv = np.linalg.inv(M)
        for k, (p, i) in enumerate(zip(self._pe, self._elec, strict=True)):
            rate = (p[el.P_BL] + p[el.P_CL] / p[el.P_WS] + p[el.P_D]) \
                * Minv[self._va[i], self._va[i]]
            if self.h * rate > IMPLICIT_DAMPING_AT:
                sd[k] = p[el.P_BL] + p[el.P_CL] / p[el.P_WS] + p[el.P_D]
                self._damping[self._va[i]] = sd[k]
        return sd

    def _substep_need(self, M: np.ndarray) -> tuple[int, str]:
        """The fewest sub-steps the rule allows (``substep_need`` of each electric joint at
        its own inertia 1 / (M^-1)_ii, M at the joints' zero; at least ``MIN_SUBSTEPS``)
        and the rate that sets it, in words."""
        need, why = MIN_SUBSTEPS, f"the fewest sub-steps, {MIN_SUBSTEPS}"
        if not self._elec:
            return need, why
        Minv = np.linalg.inv(M)
        for p, i in zip(self._pe, self._elec, strict=True):
            n, w = substep_need(p, 1.0 / Minv[self._va[i], self._va[i]], self.dt)
            if n > need:
                need, why = n, f"{self.joints[i]}'s {w}"
        return need, why

    # -- the plant interface --------------------------------------------------------------
    def reset(self, theta: np.ndarray | None = None, theta_dot: np.ndarray | None = None,
              tau: np.ndarray | None = None, seed: int | None = None) -> JointState:
        """At theta [rad], theta_dot [rad/s] (zeros by default) with actuator torques tau
        [N m] (None: the true gravity torques, the limb held)."""
        self._rng = np.random.default_rng(seed)
        th = np.zeros(self.n) if theta is None else np.asarray(theta, float).copy()
        om = np.zeros(self.n) if theta_dot is None else np.asarray(theta_dot, float).copy()
        qpos, qvel = self._compiled.qpos0.copy(), np.zeros(self._compiled.nv)  # mj_resetData's
        qpos[self._qa] = th
        qvel[self._va] = om
        self._start = (qpos, qvel)
        tq = self.gravity_torque(th) if tau is None else np.asarray(tau, float)
        self._xe = np.array([el.initial_state(np.asarray(p), th[i], om[i], tq[i])
                             for p, i in zip(self._pe, self._elec, strict=True)],
                            float).reshape(len(self._elec), el.N_STATE)
        if self._data is not None:
            self._load(self._data)
        self._th = [float(tq[i]) for i in self._hyd]
        self._ti = {i: float(tq[i]) for i in self._ideal}
        return self.measure()

    def step(self, u: np.ndarray, tau_ext: np.ndarray | None = None) -> JointState:
        """One period dt under the commands u and external joint torques tau_ext [N m]."""
        m, d = self.model, self.data
        va = self._va
        base = self._base
        base[:] = 0.0
        th_next = []
        for k, i in enumerate(self._hyd):  # the torque state over the period
            p = self._ph[k]
            th_next.append(hp.free_step(p[hp.P_T], 0.0, 0.0, p[hp.P_A2D3], p[hp.P_D2],
                                        p[hp.P_AK], 0.0, 0.0, float(d.qvel[va[i]]),
                                        self._th[k], float(u[i]), 0.0)[2])
            base[i] = self._th[k]
        for i in self._ideal:
            base[i] = self._ti[i]
        if tau_ext is not None:
            base += tau_ext
        uu = np.asarray(u, float)
        args = self._sub_args
        for _ in range(self.n_sub):
            fl.electric_substep(uu, *args)
            mujoco.mj_step(m, d)
        noise = self._noise_buf
        for k in self._noisy:
            noise[k] = self._noise[k] * self._rng.standard_normal()
        fl.sensor_updates(self._pe_arr, self._eidx, self._xe, d.qpos, d.qvel, self._qa, va,
                          noise)
        self._th = th_next
        for i in self._ideal:
            a, tmax = self._lag[i]
            self._ti[i] += a * (min(max(float(u[i]), -tmax), tmax) - self._ti[i])
        return self.measure()

    def _actuator_torques(self, sensed: bool) -> np.ndarray:
        tau = np.empty(self.n)
        # spring_torque on the (P, ne) and (6, ne) transposes: every electric joint at once
        tau[self._eidx] = (self._xe[:, el.X_TAUF] if sensed
                           else el.spring_torque(self._pe_arr.T, self._xe.T))
        for k, i in enumerate(self._hyd):
            tau[i] = self._th[k]
        for i in self._ideal:
            tau[i] = self._ti[i]
        return tau

    def measure(self) -> JointState:
        """Encoders and the torque sensing of each actuator (electric: the filtered strain
        gauge; hydraulic and ideal: the torque state) as (n,) arrays."""
        # (indexing with the address arrays copies)
        q, v = self._state()
        return JointState(q[self._qa], v[self._va],
                          self._actuator_torques(True))  # type: ignore[arg-type]

    def true_state(self) -> JointState:
        """The true angles [rad], velocities [rad/s] and actuator torques [N m]."""
        q, v = self._state()
        return JointState(q[self._qa].copy(), v[self._va].copy(),
                          self._actuator_torques(False))  # type: ignore[arg-type]

    def safe_command(self) -> np.ndarray:
        """Zero commands (no current, closed valve, no torque)."""
        return np.zeros(self.n)

    def signals(self) -> dict[str, np.ndarray]:
        """Per-joint extra signals: electric motor currents [A] (NaN for other joints)."""
        cur = np.full(self.n, math.nan)
        cur[self._eidx] = self._xe[:, el.X_I]
        return {"current_a": cur}

    # -- the true robot's rigid-body quantities (for disturbances and checks) ----------------
    def gravity_torque(self, theta: np.ndarray) -> np.ndarray:
        """The true robot's g(q) [N m] (MuJoCo's bias force at rest)."""
        m = self._query_model()  # (first: loading masses resets the scratch)
        d = self._scratch
        d.qpos[self._qa] = theta
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        return d.qfrc_bias[self._va].copy()

    def body_id(self, link: str) -> int:
        """MuJoCo's id of the body ``link`` (a JointlabError listing the bodies if none)."""
        m = self._compiled  # (names and ids: the compile's)
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, link)
        if b < 0:
            names = [m.body(i).name for i in range(1, m.nbody)]
            raise JointlabError(f"{self.description.robot} has no link {link!r}; links: "
                                f"{', '.join(names)}")
        return b

    def point_state(self, body: int, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray]:
        """The world position [m] and velocity [m/s] of the point ``offset`` [m] of ``body``
        in the current state, and its 3 x n linear Jacobian [m/rad] (joint order)."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        x = d.xpos[body] + d.xmat[body].reshape(3, 3) @ offset
        jp = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jp, None, x, body)
        J = jp[:, self._va]
        return x, J @ d.qvel[self._va], J

    def point(self, body: int, offset: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """World position [m] of that point at theta [rad] (the current state is kept)."""
        m = self._query_model()  # (first: loading masses resets the scratch)
        d = self._scratch
        d.qpos[self._qa] = theta
        mujoco.mj_kinematics(m, d)
        return d.xpos[body] + d.xmat[body].reshape(3, 3) @ offset

    def upstream(self, link: str) -> np.ndarray:
        """(n,) bools: the joints that move ``link`` (on its path to the world)."""
        b = self.body_id(link)
        m = self._compiled
        path = set()
        while b > 0:
            path.add(b)
            b = int(m.body_parentid[b])
        jb = [int(m.jnt_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)])
              for j in self.joints]
        return np.array([x in path for x in jb])

    def link_com(self, link: str) -> np.ndarray:
        """The centre of mass of ``link`` in its own frame [m] (the description's)."""
        return self._query_model().body_ipos[self.body_id(link)].copy()
