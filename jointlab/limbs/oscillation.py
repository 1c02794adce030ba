"""Chain oscillation under per-joint torque loops: the linearised closed loop, a compliant
mounting, and the amplitude of an oscillation in its frequency band.

* ``closed_loop_matrix(description, actuators, loops, q0, k_d)``: the one-period map of the
  limb plant (``LimbPlant``: MuJoCo's links, the actuator cores) under each joint's LLTC
  on chain gravity - k_d theta_dot, linearised by central differences of the plant's own
  step about rest at q0 (sensor noise off; the Coulomb terms off by default, so that no
  smoothed friction slope damps a mode: the design check of the brief) and closed with the
  LLTC's linear period (``control.lltc.lltc_update`` without saturation, the same algebra as
  ``design.electric.lltc_loop_at``). Its eigenvalues z are the closed-loop poles; |z| > 1 is
  an oscillation that grows.
* ``joint_poles`` / ``chain_poles``: each joint alone (the others welded at q0,
  ``urdf.lock_joints``) and the whole chain.
* ``mounted(description, mount, q0)``: the description on a compliant mounting, a body on a
  passive revolute joint with a spring-damper at the limb's root (``Description.springs``).
* ``band_rms(x, dt, band_hz)``: the rms of a signal's content in a frequency band (FFT of
  the linearly detrended window, Parseval): the oscillation itself, not the broadband floor.
* ``two_link(...)``: a planar two-link arm, the counterexample to "a joint sees between
  1 / (M^-1)_ii and M_ii, so a chain cannot oscillate when each joint alone does not".
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from jointlab.control.lltc import PITorqueLoop
from jointlab.errors import JointlabError, check_range
from jointlab.limbs.actuators import Actuator, ElectricActuator
from jointlab.limbs.urdf import Description, add_point_mass, lock_joints
from jointlab.plants import electric as el

#: a pole this close to |z| = 1 is neutral (the gravity-compensated link's angle) [-]
NEUTRAL = 1e-6
#: central-difference steps per state component: link angle [rad], link velocity [rad/s],
#: motor angle [rad], motor velocity [rad/s], current [A], sensed torque [N m]
_EPS_Q, _EPS_V = 1e-7, 1e-5
_EPS_XE = {el.X_THM: 1e-7, el.X_OMM: 1e-5, el.X_I: 1e-4, el.X_TAUF: 1e-4}
_XE = (el.X_THM, el.X_OMM, el.X_I, el.X_TAUF)


# -- band amplitude ---------------------------------------------------------------------------
def _detrended(x: np.ndarray, degree: int) -> np.ndarray:
    t = np.linspace(-1.0, 1.0, x.size)
    return x - np.polynomial.polynomial.polyval(
        t, np.polynomial.polynomial.polyfit(t, x, degree))


def band_rms(x: np.ndarray, dt: float, band_hz: tuple[float, float], detrend: int = 1
             ) -> float:
    """The rms of ``x``'s content between band_hz = (lo, hi) [Hz] (sampled every dt [s]):
    the window less its polynomial trend of degree ``detrend`` (a drift is not an
    oscillation; 1: a line), its FFT, and Parseval over the bins with lo <= f <= hi. A
    sinusoid of amplitude A in the band, several periods long, reads A / sqrt(2)."""
    x = np.asarray(x, float)
    check_range("dt", dt, 0.0, 1.0, lo_open=True)
    lo, hi = float(band_hz[0]), float(band_hz[1])
    if not (0.0 <= lo < hi):
        raise JointlabError(f"band_hz=({lo:g}, {hi:g}): need 0 <= lo < hi [Hz]")
    if x.ndim != 1 or x.size < 8:
        raise JointlabError(f"band_rms: a window of {x.size} samples; need >= 8")
    if not np.all(np.isfinite(x)):
        raise JointlabError("band_rms: the signal has non-finite samples")
    if not 0 <= detrend <= 5:
        raise JointlabError(f"detrend={detrend}: the trend's degree must be in [0, 5]")
    n = x.size
    x = _detrended(x, detrend)
    X = np.fft.rfft(x)
    f = np.fft.rfftfreq(n, dt)
    w = np.where((f >= lo) & (f <= hi), 2.0, 0.0)
    w[0] = min(w[0], 1.0)
    if n % 2 == 0:
        w[-1] = min(w[-1], 1.0)
    return float(math.sqrt(float(np.sum(w * np.abs(X) ** 2)) / n ** 2))


def peak_hz(x: np.ndarray, dt: float, band_hz: tuple[float, float], detrend: int = 1
            ) -> float:
    """The frequency [Hz] of the largest FFT bin of the detrended ``x`` inside band_hz."""
    x = _detrended(np.asarray(x, float), detrend)
    X = np.abs(np.fft.rfft(x))
    f = np.fft.rfftfreq(x.size, dt)
    m = (f >= band_hz[0]) & (f <= band_hz[1])
    if not m.any():
        raise JointlabError(f"peak_hz: no FFT bin in {band_hz} Hz for {x.size} samples")
    return float(f[m][np.argmax(X[m])])


# -- a compliant mounting ---------------------------------------------------------------------
@dataclass(frozen=True)
class Mount:
    """The limb's base on a compliant mounting: a body of inertia ``inertia_kgm2`` about the
    axis ``axis`` (base frame) on a spring ``stiffness_nm_per_rad`` [N m/rad] with
    ``damping_ratio`` [-] of critical for the mount with the limb at its start pose."""

    stiffness_nm_per_rad: float
    inertia_kgm2: float
    damping_ratio: float
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    source: str = ""

    def __post_init__(self) -> None:
        check_range("mount_stiffness_nm_per_rad", self.stiffness_nm_per_rad, 0.0, 1e9,
                    lo_open=True)
        check_range("mount_inertia_kgm2", self.inertia_kgm2, 0.0, 1e4, lo_open=True)
        check_range("mount_damping_ratio", self.damping_ratio, 0.0, 10.0)
        if float(np.linalg.norm(self.axis)) == 0.0:
            raise JointlabError("mount axis: a zero vector; give a direction (x, y, z)")


#: ARMAR-6's arm on its torso and platform. Labelled estimate: no stiffness of the torso or
#: the mobile platform is published that we know of; 2000 N m/rad is the order of a
#: mobile manipulator's base/torso twist, its inertia the torso's share (0.5 kg m^2), its
#: loss 2 % of critical (a bolted aluminium structure). About the vertical axis: gravity
#: does not load it, so the start pose is its equilibrium.
ARMAR6_MOUNT = Mount(2000.0, 0.5, 0.02, (0.0, 0.0, 1.0),
                     "estimate: torso/platform twist of a mobile manipulator, 2000 N m/rad, "
                     "0.5 kg m^2, 2 % of critical (no published value)")

MOUNT_JOINT = "mount"


def _root_link(root: ET.Element) -> str:
    children = {j.find("child").attrib["link"] for j in root.findall("joint")  # type: ignore
                if j.find("child") is not None}
    roots = [lk.attrib["name"] for lk in root.findall("link") if lk.attrib["name"]
             not in children]
    if len(roots) != 1:
        raise JointlabError(f"mount: the description has {len(roots)} root links; need one")
    return roots[0]


def _with_mount(description: Description, mount: Mount, damping: float) -> Description:
    root = ET.fromstring(description.text)
    base = _root_link(root)
    a = np.asarray(mount.axis, float) / float(np.linalg.norm(mount.axis))
    ground = ET.Element("link", name="mount_ground")
    body = ET.Element("link", name="mount_body")
    inertial = ET.SubElement(body, "inertial")
    ET.SubElement(inertial, "origin", xyz="0 0 0", rpy="0 0 0")
    ET.SubElement(inertial, "mass", value="1.0")
    J = repr(float(mount.inertia_kgm2))
    ET.SubElement(inertial, "inertia", ixx=J, iyy=J, izz=J, ixy="0", ixz="0", iyz="0")
    joint = ET.Element("joint", name=MOUNT_JOINT, type="revolute")
    ET.SubElement(joint, "parent", link="mount_ground")
    ET.SubElement(joint, "child", link="mount_body")
    ET.SubElement(joint, "origin", xyz="0 0 0", rpy="0 0 0")
    ET.SubElement(joint, "axis", xyz=" ".join(repr(float(v)) for v in a))
    ET.SubElement(joint, "limit", lower="-1.0", upper="1.0", effort="0", velocity="100")
    ET.SubElement(joint, "dynamics", damping=repr(float(damping)), friction="0")
    fix = ET.Element("joint", name="mount_fix", type="fixed")
    ET.SubElement(fix, "parent", link="mount_body")
    ET.SubElement(fix, "child", link=base)
    ET.SubElement(fix, "origin", xyz="0 0 0", rpy="0 0 0")
    # the new links and joints first: MuJoCo's URDF importer roots the tree at mount_ground
    for i, e in enumerate((ground, body, joint, fix)):
        root.insert(i, e)
    text = ET.tostring(root, encoding="unicode")
    return Description(description.path, description.robot, description.joints, text,
                       (*description.springs, (MOUNT_JOINT, mount.stiffness_nm_per_rad)))


def mount_damping(description: Description, mount: Mount, q0: np.ndarray) -> float:
    """The mount's damping [N m s/rad]: damping_ratio of critical for its inertia about its
    axis with the limb at q0 [rad] (MuJoCo's M)."""
    from jointlab.limbs.chain import compile_mujoco

    m = compile_mujoco(_with_mount(description, mount, 0.0))
    d = mujoco.MjData(m)
    qa = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
          for j in description.joint_names]
    d.qpos[qa] = np.asarray(q0, float)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    jm = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, MOUNT_JOINT)]
    return 2.0 * mount.damping_ratio * math.sqrt(mount.stiffness_nm_per_rad * M[jm, jm])


def mounted(description: Description, mount: Mount, q0: np.ndarray) -> Description:
    """``description`` on the compliant ``mount`` (a passive revolute joint ``mount`` at its
    root link; its spring about 0 rad; damping ``mount_damping`` at q0 [rad])."""
    return _with_mount(description, mount, mount_damping(description, mount, q0))


# -- the linearised closed loop ---------------------------------------------------------------
def quiet(actuators: tuple[Actuator, ...], coulomb: bool = False) -> tuple[Actuator, ...]:
    """The actuators without sensor noise and (unless ``coulomb``) without the Coulomb
    terms of motor and link (at rest the motor's stiction would hold a mode still and the
    link's tanh slope damp it, and hide it)."""
    out = []
    for a in actuators:
        if not isinstance(a, ElectricActuator):
            raise JointlabError(f"closed-loop poles: a {a.family} joint; electric joints only")
        p = replace(a.params, torque_noise_nm=0.0)
        if not coulomb:
            p = replace(p, motor_coulomb_nm=0.0, link_coulomb_nm=0.0)
        out.append(replace(a, params=p))
    return tuple(out)


def _plant_jacobian(plant, q0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                     np.ndarray]:
    """(A, B, C, u0): the plant's one period about rest at q0 (held at its gravity
    torques): x' = A x + B u, y = C x with x = [qpos, qvel, per electric joint X_THM, X_OMM,
    X_I, X_TAUF] and y = [theta, theta_dot, tau_measured] (3n)."""
    plant.reset(theta=q0)
    d = plant.data
    nq, nv, ne = plant.model.nq, plant.model.nv, len(plant._elec)
    q_0, v_0 = d.qpos.copy(), d.qvel.copy()
    xe0 = plant._xe.copy()
    u0 = np.zeros(plant.n)
    u0[plant._eidx] = xe0[:, el.X_I]

    def pack() -> np.ndarray:
        return np.concatenate([d.qpos, d.qvel, plant._xe[:, _XE].ravel()])

    def step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        mujoco.mj_resetData(plant.model, d)
        d.qpos[:], d.qvel[:] = x[:nq], x[nq:nq + nv]
        plant._xe[:] = xe0
        plant._xe[:, _XE] = x[nq + nv:].reshape(ne, len(_XE))
        plant.step(u)
        return pack()

    d.qpos[:], d.qvel[:] = q_0, v_0
    x0 = pack()
    eps = np.concatenate([np.full(nq, _EPS_Q), np.full(nv, _EPS_V),
                          np.tile([_EPS_XE[k] for k in _XE], ne)])
    nx = x0.size
    A = np.empty((nx, nx))
    for j in range(nx):
        dx = np.zeros(nx)
        dx[j] = eps[j]
        A[:, j] = (step(x0 + dx, u0) - step(x0 - dx, u0)) / (2.0 * eps[j])
    B = np.empty((nx, plant.n))
    for j in range(plant.n):
        du = np.zeros(plant.n)
        du[j] = 1e-4
        B[:, j] = (step(x0, u0 + du) - step(x0, u0 - du)) / 2e-4
    C = np.zeros((3 * plant.n, nx))
    for i in range(plant.n):
        C[i, plant._qa[i]] = 1.0
        C[plant.n + i, nq + plant._va[i]] = 1.0
    for k, i in enumerate(plant._elec):
        C[2 * plant.n + i, nq + nv + k * len(_XE) + _XE.index(el.X_TAUF)] = 1.0
    plant.reset(theta=q0)
    return A, B, C, u0


def _gravity_slope(model_description: Description, q0: np.ndarray) -> np.ndarray:
    """d g / d q [N m/rad] of the controller's model (Pinocchio) at q0."""
    from jointlab.limbs.model import ChainModel

    cm = ChainModel(model_description)
    n = q0.size
    G = np.empty((n, n))
    for j in range(n):
        dq = np.zeros(n)
        dq[j] = 1e-6
        G[:, j] = (cm.gravity(q0 + dq) - cm.gravity(q0 - dq)) / 2e-6
    return G


def closed_loop_matrix(description: Description, actuators: tuple[Actuator, ...],
                       loops: tuple[PITorqueLoop, ...], q0: np.ndarray, k_d: float = 0.0,
                       adaptive_kd: float = 0.0, coulomb: bool = False,
                       model_description: Description | None = None,
                       n_sub: int | None = None) -> np.ndarray:
    """The closed loop's one-period matrix about rest at q0 [rad]: the limb plant (noise
    off; Coulomb terms off unless ``coulomb``) under each joint's LLTC ``loops`` on the
    torque law g_model(q) - k_d theta_dot (k_d [N m s/rad]; the loops' gain scale uses
    ``adaptive_kd`` [N m s/rad], 0: the gains as given); g_model from
    ``model_description``, the limb as the controller knows it (default: ``description``;
    required when ``description`` has passive joints, e.g. a mounting: the rigid limb).
    State: the plant's (``_plant_jacobian``), then per joint the loop's integral, last
    torque and torque rate."""
    from jointlab.limbs.chain import LimbPlant

    q0 = np.asarray(q0, float)
    n = len(description.joints)
    if len(actuators) != n or len(loops) != n or q0.shape != (n,):
        raise JointlabError(f"closed-loop poles: {len(actuators)} actuators, {len(loops)} "
                            f"loops and {q0.size} angles for {n} joints")
    check_range("k_d", k_d, 0.0, 1e5)
    plant = LimbPlant(description, quiet(actuators, coulomb), dt=loops[0].dt, n_sub=n_sub)
    A, B, C, _ = _plant_jacobian(plant, q0)
    if model_description is None:
        if description.springs:
            raise JointlabError("closed-loop poles: a description with passive joints needs "
                                "the controller's model_description (the rigid limb)")
        model_description = description
    G = _gravity_slope(model_description, q0)
    dt = loops[0].dt
    g = np.array([1.0 / (1.0 + adaptive_kd / lp.kd_ref) for lp in loops])
    kp, ki = np.array([lp.kp for lp in loops]) * g, np.array([lp.ki for lp in loops]) * g
    kdt = np.array([lp.kdt for lp in loops]) * g
    kff = np.array([lp.k_ff for lp in loops])
    a = np.array([lp.rate_alpha for lp in loops])
    eye, zero = np.eye(n), np.zeros((n, n))
    Td = np.hstack([G, -k_d * eye, zero])          # tau_des = G dq - k_d dq_dot
    Ts = np.hstack([zero, zero, eye])              # the measured torque
    E = Td - Ts                                    # the torque error
    # controller state z = [integral, tau_prev, rate]; next state z' = Az z + Bz y
    Az = np.block([[eye, zero, zero], [zero, zero, zero], [zero, -np.diag(a / dt),
                                                           np.diag(1.0 - a)]])
    Bz = np.vstack([np.diag(ki * dt) @ E, Ts, np.diag(a / dt) @ Ts])
    # u = integral' + kp e + k_ff tau_des - kdt rate'
    Cu = Az[:n] - np.diag(kdt) @ Az[2 * n:]
    Du = Bz[:n] + np.diag(kp) @ E + np.diag(kff) @ Td - np.diag(kdt) @ Bz[2 * n:]
    top = np.hstack([A + B @ Du @ C, B @ Cu])
    bottom = np.hstack([Bz @ C, Az])
    return np.vstack([top, bottom])


@dataclass(frozen=True)
class Poles:
    """A closed loop's poles: the largest |z| [-] and, of the oscillatory ones (frequency
    >= f_min_hz), the largest |z| and its frequency [Hz] and damping ratio [-]."""

    max_abs: float
    osc_abs: float
    osc_hz: float
    osc_zeta: float

    @property
    def stable(self) -> bool:
        """No pole outside |z| = 1 + NEUTRAL."""
        return self.max_abs < 1.0 + NEUTRAL


def poles_of(A: np.ndarray, dt: float, f_min_hz: float = 1.0) -> Poles:
    """``Poles`` of the one-period matrix A (period dt [s])."""
    z = np.linalg.eigvals(A)
    z = z[np.abs(z) > 1e-12]
    s = np.log(z.astype(complex)) / dt
    f = np.abs(s.imag) / (2.0 * math.pi)
    osc = f >= f_min_hz
    mx = float(np.abs(z).max()) if z.size else 0.0
    if not osc.any():
        return Poles(mx, 0.0, math.nan, math.nan)
    i = np.flatnonzero(osc)[np.argmax(np.abs(z[osc]))]
    return Poles(mx, float(abs(z[i])), float(f[i]), float(-s[i].real / abs(s[i])))


def chain_poles(description: Description, actuators: tuple[Actuator, ...],
                loops: tuple[PITorqueLoop, ...], q0: np.ndarray, k_d: float = 0.0,
                model_description: Description | None = None, **kw) -> Poles:
    """The poles of the whole chain's closed loop (``closed_loop_matrix``)."""
    A = closed_loop_matrix(description, actuators, loops, q0, k_d,
                           model_description=model_description, **kw)
    return poles_of(A, loops[0].dt)


def joint_poles(description: Description, actuators: tuple[Actuator, ...],
                loops: tuple[PITorqueLoop, ...], q0: np.ndarray, k_d: float = 0.0,
                model_description: Description | None = None, **kw) -> list[Poles]:
    """Per joint: the poles of its loop alone, the other joints welded at q0 (and a
    compliant mounting, if the description has one, kept), each at the whole chain's
    sub-steps (``n_sub``; None: the chain's rule, which a welded joint's own rule may
    undercut: the delayed loops' poles converge at first order in the sub-step)."""
    from jointlab.limbs.chain import LimbPlant

    q0 = np.asarray(q0, float)
    names = description.joint_names
    mdesc = description if model_description is None else model_description
    if kw.get("n_sub") is None:
        kw["n_sub"] = LimbPlant(description, quiet(actuators, kw.get("coulomb", False)),
                                dt=loops[0].dt).n_sub
    out = []
    for i in range(len(names)):
        weld = {j: float(q0[k]) for k, j in enumerate(names) if k != i}
        out.append(chain_poles(lock_joints(description, weld), (actuators[i],),
                               (loops[i],), q0[i:i + 1], k_d,
                               model_description=lock_joints(mdesc, weld), **kw))
    return out


def mounted_joint_matrices(description: Description, actuators: tuple[Actuator, ...],
                           joint: int, q0: np.ndarray, mount: Mount, payload_kg: float = 0.0,
                           dt: float = 1e-3, damping_nms_per_rad: float | None = None
                           ) -> tuple[np.ndarray, np.ndarray]:
    """The one-period plant (A (8, 8), B (8,)) of joint ``joint`` alone on the compliant
    ``mount`` (the other joints welded at q0 [rad], a payload of ``payload_kg`` [kg] on the
    last link), as an LLTC design condition (``design.lltc.Problem``'s ``extra``): the limb
    plant's own step (MuJoCo's links and mount, the joint's actuator core, its sub-step
    rule) by central differences about rest, sensor noise and the Coulomb terms off, no
    gravity (the compensation cancels its spring, as in the single-joint conditions); the
    mount's damping ``damping_nms_per_rad`` [N m s/rad] (None: ``mount_damping`` of the limb
    without payload at q0; a physical mount's damping does not move with the pose, so a
    design over poses gives one value). State:
    the electric joint's ``X_TH, X_OM, X_THM, X_OMM, X_I, X_TAUF``, then the mount's angle
    [rad] and rate [rad/s]; input: the current set point [A]."""
    from jointlab.limbs.chain import LimbPlant

    q0 = np.asarray(q0, float)
    names = description.joint_names
    if q0.shape != (len(names),) or not 0 <= joint < len(names):
        raise JointlabError(f"mounted_joint_matrices: joint {joint} and {q0.size} angles for "
                            f"the {len(names)} joints")
    # the payload in the description before welding: LimbPlant's payload_kg goes to the last
    # driven joint's link, which welding would make this joint's
    full = add_point_mass(description, payload_kg) if payload_kg > 0.0 else description
    b = mount_damping(description, mount, q0) if damping_nms_per_rad is None \
        else float(damping_nms_per_rad)
    desc = lock_joints(_with_mount(full, mount, b),
                       {j: float(q0[k]) for k, j in enumerate(names) if k != joint})
    plant = LimbPlant(desc, quiet((actuators[joint],)), dt=dt)
    plant.model.opt.gravity[:] = 0.0    # the plant's own MjModel (made here), not the cache's
    A, B, _, _ = _plant_jacobian(plant, q0[joint:joint + 1])
    m = plant.model
    qa, va = int(plant._qa[0]), int(plant._va[0])
    mid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, MOUNT_JOINT)
    mq, mv = int(m.jnt_qposadr[mid]), int(m.jnt_dofadr[mid])
    core = m.nq + m.nv + np.arange(len(_XE))
    layout = {el.X_TH: qa, el.X_OM: m.nq + va}
    layout.update({x: int(core[k]) for k, x in enumerate(_XE)})
    perm = [layout[x] for x in range(len(layout))] + [mq, m.nq + mv]
    if sorted(perm) != list(range(A.shape[0])):
        raise JointlabError("mounted_joint_matrices: the welded limb on its mount has "
                            f"{m.nq} positions; expected the joint and the mount alone")
    return A[np.ix_(perm, perm)], B[perm, 0].copy()


# -- the two-link counterexample --------------------------------------------------------------
def two_link(l1_m: float = 0.4, m1_kg: float = 3.0, l2_m: float = 0.4, m2_kg: float = 3.0,
             name: str = "two_link") -> Description:
    """A planar two-link arm in the horizontal plane (both axes vertical: no gravity on the
    joints), each link a rod of length l [m] and mass m [kg] (centre of mass at l / 2, I =
    m l^2 / 12 about it); joints ``j1`` (shoulder) and ``j2`` (elbow at l1)."""
    from pathlib import Path

    for k, v in (("l1_m", l1_m), ("l2_m", l2_m)):
        check_range(k, v, 0.0, 10.0, lo_open=True)
    for k, v in (("m1_kg", m1_kg), ("m2_kg", m2_kg)):
        check_range(k, v, 0.0, 1e3, lo_open=True)

    def link(nm: str, m: float, ln: float) -> str:
        i = m * ln * ln / 12.0
        return (f'<link name="{nm}"><inertial><origin xyz="{ln / 2!r} 0 0" rpy="0 0 0"/>'
                f'<mass value="{m!r}"/><inertia ixx="{1e-4 * m!r}" iyy="{i!r}" izz="{i!r}" '
                'ixy="0" ixz="0" iyz="0"/></inertial></link>')

    text = (f'<robot name="{name}"><link name="base"/>{link("link1", m1_kg, l1_m)}'
            f'{link("link2", m2_kg, l2_m)}'
            '<joint name="j1" type="revolute"><parent link="base"/><child link="link1"/>'
            '<origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>'
            '<limit lower="-3" upper="3" effort="67.2" velocity="4.29"/></joint>'
            '<joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/>'
            f'<origin xyz="{l1_m!r} 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>'
            '<limit lower="-3" upper="3" effort="67.2" velocity="4.29"/></joint></robot>')
    from jointlab.limbs.urdf import JointInfo

    joints = (JointInfo("j1", "link1", -3.0, 3.0, 67.2), JointInfo("j2", "link2", -3.0, 3.0,
                                                                  67.2))
    return Description(Path(f"{name}.urdf"), name, joints, text)


__all__ = ["ARMAR6_MOUNT", "MOUNT_JOINT", "Mount", "Poles", "band_rms", "chain_poles",
           "closed_loop_matrix", "joint_poles", "mount_damping", "mounted",
           "mounted_joint_matrices", "peak_hz", "poles_of", "quiet", "two_link"]
