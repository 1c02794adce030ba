"""Compiled limb loop: ``jointlab.limbs.loop.simulate_limb`` as one numba kernel per run.

The plant is ``LimbPlant``'s: each electric joint's actuator sub-steps
(``jointlab.dynamics.joints.electric_substep``, the single joint's cores), each hydraulic
joint's torque state once a period (the paper plant's ``free_step``, compiled from
``jointlab.fast.hydraulic``, its link terms zeroed: the links are the chain's), held over the
period less its viscous friction, and, in place of MuJoCo's ``mj_step``, the serial chain's
Euler step of ``jointlab.dynamics.rbd`` (checked against MuJoCo and Pinocchio);
``sensor_updates`` once a period with the torque-sensor noise drawn beforehand from the
plant's own generator in the order the plant draws it. The controller is
``jointlab.fast.limb_control``'s: the joint-array TBVC or LLTC (``jointlab.limbs.vector``)
or each joint's hydraulic torque servo with K_od, their chain terms from ``rbd`` on the
nominal description where the Python loop asks Pinocchio. With the joints' sensors on
(``LimbPlant.joint_sensing``) each period's measurement goes through
``jointlab.sensing.sample`` per joint (``dynamics.joints.sense_joints``, the draws of
``LimbSensors``) and the controller, its chain terms included, sees only that. The contacts
(``PointForce``, ``GraspingHand``, ``PushingHand``) are ``jointlab.fast.limb_contact``'s.
Events keep ``simulate_limb``'s order, so a run gives its Log; the numbers differ from
MuJoCo's and Pinocchio's in the last bits of each rigid-body sum (tests: within 1e-12 rad
over the run; docs/speed.md).

Supported: a ``LimbPlant`` of electric and hydraulic joints (no ideal or passive ones); the
controllers of ``limb_control``; no disturbance or one of the three contacts. Anything else
raises ``Unsupported`` (the caller runs ``simulate_limb``). A run in which a joint passes a
limit of its URDF (where MuJoCo's limit constraint acts, which the kernel does not model) is
rerun in Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numba
import numpy as np

from jointlab.dynamics import joints as fl
from jointlab.dynamics import rbd
from jointlab.dynamics.limb_chain import chain_of, same_kinematics
from jointlab.fast.hydraulic import free_step
from jointlab.fast.jobs import Unsupported
from jointlab.fast.limb_contact import (
    N_CONTACT,
    P_OFF,
    disturbance,
    disturbance_arrays,
)
from jointlab.fast.limb_control import control, controller_arrays
from jointlab.jit.cache import njit_nonrt
from jointlab.log import Log
from jointlab.plants import electric as el
from jointlab.plants import hydraulic_paper as hp
from jointlab.simulate import TAU_LIMIT, THETA_LIMIT, Diverged

#: log rows per period (``jointlab.limbs.loop.JOINT_QUANTITIES``)
Q_TH, Q_OM, Q_TAU, Q_DES, Q_U, Q_EXT, Q_CUR = range(7)
#: the kernel's outcome: ran through, or a joint passed its limit at a period (rerun in
#: Python); a period >= 0 is where it diverged
OK, STOP_ENGAGED = -1, -2
#: the batch's fallback reason for a run that met a limit (``run_job``)
RERAN = "a joint limit of the URDF met in the run (MuJoCo's limit constraint)"


@numba.njit(cache=True, nogil=True)
def run_limb(ch, w, nom, wn, same_kin, pe, eidx, xe, h, n_sub, sd, noise, ckind, lp, cp, st,
             kd_lltc, parts, kd_law, has_grav, ref, nsc, dt, t, dk, dp, body, q, qd, sensed,
             sv, snoise, held, hyd, servo, out, crow_out, xdiv):
    """One limb run in ``simulate_limb``'s order of events; returns OK, STOP_ENGAGED or the
    period at which it diverged (the joint's theta [rad], tau [N m] in xdiv).

    ch / nom: the true robot's and the controller's chains (``rbd.Chain``, their work
    arrays w / wn; same_kin: the two have the same kinematics, so the controller's g(q)
    is computed on the plant's frames of the period, ``rbd.gravity_at_frames``); pe, eidx, xe, h,
    n_sub, sd: the electric joints as ``LimbPlant`` holds them (xe advanced in place);
    noise (n * nsc, ne) [N m]; hyd: the hydraulic joints (hidx, their parameter vectors
    ``HydraulicPaperParams.vector`` (nh, 13), viscous friction bh (nh,) [N m s/rad], torque
    states (nh,) [N m], advanced in place); ckind, lp, cp, st, kd_lltc, parts, kd_law,
    has_grav, servo: the controller (``limb_control.controller_arrays``; st (nj, 3) the
    loops' state); ref (4, n, nj); t (n,) [s];
    dk, dp, body the disturbance; q, qd (nj,) the true state; sensed: whether the joints'
    sensors are on (``jointlab.sensing.sample`` of each joint, its vector sv[j] (nj, N_SENSE)
    and draws snoise (n, nj, N_NOISE), held (nj, 3) the held samples, advanced in place:
    the controller and its chain terms see only those; else the true angles and velocities);
    out (n, 7, nj); crow_out (n, N_CONTACT) the contact columns.
    """
    nj = q.shape[0]
    ne = eidx.shape[0]
    hidx, ph, bh, th_h = hyd
    qa = np.arange(nj)
    qfrc = np.zeros(nj)
    base = np.zeros(nj)
    te = np.zeros(nj)
    te_sum = np.zeros(nj)
    u = np.zeros(nj)
    tau_des = np.zeros(nj)
    tau = np.empty(nj)
    crow = np.zeros(N_CONTACT)
    anchor, anchor_q = np.zeros(4), np.zeros(4)
    nrow, th_next = np.zeros(ne), np.zeros(hidx.shape[0])
    off = np.empty(3)
    for i in range(3):
        off[i] = dp[P_OFF + i]
    wk = (np.zeros(3), np.zeros(3), np.zeros((3, nj)), np.zeros((3, nj)), np.zeros(4),
          np.zeros((3, 3)), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    cw = (np.zeros(nj), np.zeros(nj), np.zeros(nj), np.empty(nj), np.zeros(nj),
          np.zeros((servo[3].shape[0], nj)), np.zeros((nj, nj)), np.zeros(nj))
    for i in range(nj):
        tau[i] = 0.0
    for e in range(ne):
        tau[eidx[e]] = xe[e, el.X_TAUF]
    for k in range(hidx.shape[0]):
        tau[hidx[k]] = th_h[k]
    sth, som, stau = np.empty(nj), np.empty(nj), np.empty(nj)
    sw = (qa, qfrc, base, te, te_sum, u, tau_des, tau, crow, anchor, anchor_q, nrow, th_next,
          off, sth, som, stau)
    return _periods(ch, w, nom, wn, same_kin, pe, eidx, xe, h, n_sub, sd, noise, ckind, lp,
                    cp, st, kd_lltc, parts, kd_law, has_grav, ref, nsc, dt, t, dk, dp, body,
                    q, qd, sensed, sv, snoise, held, hyd, servo, out, crow_out, xdiv, sw, wk,
                    cw)


@njit_nonrt(nogil=True)
def _periods(ch, w, nom, wn, same_kin, pe, eidx, xe, h, n_sub, sd, noise, ckind, lp, cp, st,
             kd_lltc, parts, kd_law, has_grav, ref, nsc, dt, t, dk, dp, body, q, qd, sensed,
             sv, snoise, held, hyd, servo, out, crow_out, xdiv, sw, wk, cw):
    """``run_limb``'s periods on its work arrays sw, wk and cw (they allocate nothing, so
    compiled without numba's runtime: no reference counts on the arrays in the loop)."""
    (qa, qfrc, base, te, te_sum, u, tau_des, tau, crow, anchor, anchor_q, nrow, th_next, off,
     sth, som, stau) = sw
    hidx, ph, bh, th_h = hyd
    n = t.shape[0]
    nj = q.shape[0]
    ne = eidx.shape[0]
    nh = hidx.shape[0]
    for k in range(n):
        # the frames of the state at the period's start: the contact and the first sub-step
        # read them, and the controller's g(q) without sensors
        rbd._frames(ch, q, w, True, False)
        fresh = True
        # the controller on the last measurement: through the sensors when on (mq, mqd,
        # mtau), else the true angles and velocities and the sensed torques
        if sensed:
            fl.sense_joints(sv, held, snoise, k, q, qd, tau, sth, som, stau)
            mq, mqd, mtau = sth, som, stau
        else:
            mq, mqd, mtau = q, qd, tau
        control(ckind, k, nom, wn, same_kin, sensed, q, w, mq, mqd, mtau, lp, cp, st,
                kd_lltc, parts, kd_law, has_grav, ref, servo, cw, u, tau_des)
        for j in range(nj):  # (no row views: each costs the period ~0.1 us)
            out[k, Q_TH, j], out[k, Q_OM, j], out[k, Q_TAU, j] = mq[j], mqd[j], mtau[j]
            out[k, Q_DES, j], out[k, Q_U, j] = tau_des[j], u[j]
            out[k, Q_CUR, j] = math.nan
        for e in range(ne):
            out[k, Q_CUR, eidx[e]] = xe[e, el.X_I]
        for j in range(nj):
            te_sum[j] = 0.0
        for s in range(nsc):
            if not fresh:
                rbd._frames(ch, q, w, True, False)
            disturbance(dk, dp, off, body, t[k] + s * dt, ch, w, q, qd, wk, anchor, anchor_q,
                        te, crow)
            for j in range(nj):
                te_sum[j] += te[j]
                base[j] = 0.0 + te[j]
            for m in range(nh):  # the torque state over the period, held (LimbPlant.step)
                i = hidx[m]
                th_next[m] = free_step(ph[m, hp.P_T], 0.0, 0.0, ph[m, hp.P_A2D3],
                                       ph[m, hp.P_D2], ph[m, hp.P_AK], 0.0, 0.0, qd[i],
                                       th_h[m], u[i], 0.0)[2]
                base[i] = th_h[m] + te[i]
            for _ in range(n_sub):
                fl.electric_substep(u, pe, eidx, xe, h, hidx, bh, base, q, qd, qa, qa, qfrc,
                                    sd, ch.damping, ch.implicit)
                if not fresh:  # else the frames are those of q
                    rbd._frames(ch, q, w, True, False)
                fresh = False
                stop = rbd._step(ch, q, qd, qfrc, h, w)
                if stop:
                    return STOP_ENGAGED
            for e in range(ne):
                nrow[e] = noise[k * nsc + s, e]
            fl.sensor_updates(pe, eidx, xe, q, qd, qa, qa, nrow)
            for e in range(ne):
                tau[eidx[e]] = xe[e, el.X_TAUF]
            for m in range(nh):
                th_h[m] = th_next[m]
                tau[hidx[m]] = th_next[m]
        for j in range(nj):
            out[k, Q_EXT, j] = te_sum[j] / nsc
        for j in range(N_CONTACT):
            crow_out[k, j] = crow[j]
        if not (fl.all_below(q, THETA_LIMIT) and fl.all_below(tau, TAU_LIMIT)
                and fl.all_below(u, math.inf)):
            i = 0
            for j in range(nj):
                if abs(q[j]) > abs(q[i]):
                    i = j
            xdiv[0], xdiv[1] = q[i], tau[i]
            return k
    return OK


def _guard_cache() -> None:
    from jointlab import contact as contact_mod
    from jointlab import simulate as sim_mod
    from jointlab.control import laws
    from jointlab.dynamics import rbd_terms
    from jointlab.fast import hydraulic, limb_contact, limb_control
    from jointlab.jit.cache import guard

    guard("limb_loop", [run_limb, _periods], [el, fl, rbd, rbd_terms, sim_mod, contact_mod, hp,
                                              laws, hydraulic, limb_contact, limb_control])


_guard_cache()


#: where the true angles and velocities (q, qd) are in ``LimbJob.args``
A_Q, A_QD = 27, 28


@dataclass
class LimbJob:
    """One limb run turned into the kernel's arguments (``args``) and what its Log needs."""

    args: tuple
    plant: Any
    t: np.ndarray
    period: float
    ref: list[np.ndarray]  # theta, theta_dot references (nj, n)
    meta: dict | None
    python: tuple  # simulate_limb's arguments, for a run that meets a stop
    #: set by run_job when the run ran in Python after all: why (a batch row then says
    #: fast = False and the reason, ``jointlab.batch``); "" while compiled
    reran: str = ""
    #: a limb run gains nothing from running beside others (one kernel call each): a batch
    #: runs it as soon as it is prepared, and reads its metrics while its Log is in cache
    run_alone: ClassVar[bool] = True


_NOMINAL: dict[str, Any] = {}


def _nominal_chain(description) -> Any:
    """The controller's chain: ``rbd`` on MuJoCo's compile of the nominal description (the
    model the Python loop gives to Pinocchio), cached per description text."""
    from jointlab.limbs.chain import compile_mujoco

    ch = _NOMINAL.get(description.text)
    if ch is None:
        if len(_NOMINAL) > 32:
            _NOMINAL.clear()
        ch = _NOMINAL[description.text] = rbd.chain_from_mujoco(compile_mujoco(description))
    return ch


def _noise(plant, rows: int) -> np.ndarray:
    """(rows, electric joints) torque-sensor noise [N m]: the draws the plant would make, in
    its order, from a copy of its generator."""
    ne = len(plant._elec)
    if not plant._noisy:
        return np.zeros((rows, ne))
    bits = plant._rng.bit_generator  # a copy of the generator (its state; deepcopy: 3x)
    rng = np.random.Generator(type(bits)(0))
    rng.bit_generator.state = bits.state
    z = rng.standard_normal((rows, len(plant._noisy)))
    sdv = np.array([plant._noise[k] for k in plant._noisy])
    if plant._noisy == list(range(ne)):  # every joint noisy: the product is the array
        return sdv * z
    noise = np.zeros((rows, ne))
    noise[:, plant._noisy] = sdv * z
    return noise


def _sensing(plant, n: int, seed: int | None) -> tuple[bool, np.ndarray, np.ndarray,
                                                     np.ndarray]:
    """(on, vectors (nj, N_SENSE), draws (n, nj, N_NOISE), held samples (nj, 3)) of the
    plant's joint sensors for a run of n periods, as ``simulate_limb``'s ``LimbSensors``
    has them after ``start`` (the plant just reset; none: an empty draw array)."""
    from jointlab.sensing import limb_sensors_for, limb_vectors

    sensors = limb_sensors_for(plant, n, seed)
    if sensors is None:
        return False, limb_vectors(plant.joint_sensing), np.zeros((0, plant.n, 3)), \
            np.zeros((plant.n, 3))
    sensors.start(plant.measure())
    return True, limb_vectors(plant.joint_sensing), sensors._noise, sensors.held


def prepare(plant, controller, reference, duration: float, disturbance=None, x0=None,
            control_period: float | None = None, seed: int | None = None,
            meta: dict | None = None) -> LimbJob:
    """Check and convert one limb run as ``simulate_limb`` would run it (its arguments);
    raises Unsupported for what the kernel does not know (see the module docstring)."""
    from jointlab.limbs.chain import LimbPlant

    if type(plant) is not LimbPlant:
        raise Unsupported(f"plant {getattr(plant, 'name', plant)!r}")
    if plant._ideal:
        raise Unsupported("ideal limb joints")
    if plant.description.springs:
        raise Unsupported("passive (spring) joints")
    nj = plant.n
    if not (np.array_equal(plant._qa, np.arange(nj)) and np.array_equal(plant._va,
                                                                         np.arange(nj))):
        raise Unsupported("a joint order other than MuJoCo's")
    kind, lp, cp, st, kd_lltc, parts, kd_law, has_grav, servo, desc = controller_arrays(
        controller, nj)
    dk, dp, body = disturbance_arrays(disturbance, plant)
    from jointlab.limbs.loop import sensing_meta, start_limb

    period, nsc, t, ra, _ = start_limb(plant, controller, reference, duration, disturbance,
                                       x0, control_period, seed)
    n = t.size
    ref = np.ascontiguousarray(np.stack(ra).transpose(0, 2, 1))
    if controller._vec is not None:  # (the servos are stateless)
        st = controller._vec.st.copy()
    # the structure cached per model structure; the masses from the plant's query model
    # (its own MjModel is not made for a compiled run)
    ch, key = chain_of(plant._query_model())
    nom = ch if desc is None else _nominal_chain(desc)
    same_kin = same_kinematics(ch, key, nom, None if desc is None else desc.text)
    noise = _noise(plant, n * nsc)
    q, qd = plant.state_vectors()
    sensed, sv, snoise, held = _sensing(plant, n, seed)
    if sensed:
        meta = {**(meta or {}), "sensing": sensing_meta(plant)}
    args = (ch, rbd.make_work(ch), nom, rbd.make_work(nom), same_kin,
            plant._pe_arr, plant._eidx,
            plant._xe.copy(), plant.h, plant.n_sub, plant._sd, noise, kind, lp, cp, st,
            kd_lltc, parts, kd_law, has_grav, ref, nsc, plant.dt, t, dk, dp, body, q, qd,
            sensed, sv, snoise, held,
            (plant._hidx, np.array(plant._ph, float).reshape(len(plant._hyd), hp.N_PLANT),
             plant._bh_arr.copy(), np.array(plant._th, float)), servo)
    assert args[A_Q] is q and args[A_QD] is qd
    return LimbJob(args, plant, t, period, [ra[0], ra[1]], meta,
                   (plant, controller, reference, duration, disturbance, x0, control_period,
                    seed, meta))


def run_job(job: LimbJob) -> Log | Diverged:
    """One prepared limb run: its Log, or the Diverged ``simulate_limb`` raises. A run that
    meets a joint limit is run by ``simulate_limb`` (MuJoCo's limit constraint)."""
    from jointlab.limbs.loop import block_log, log_block, simulate_limb

    # the kernel writes the run into the Log's own rows (views in its layout: no copy)
    block, out, crow = log_block(job.plant.n, job.t.size)
    xdiv = np.zeros(2)
    status = run_limb(*job.args, out, crow, xdiv)  # type: ignore[call-arg]
    if status == STOP_ENGAGED:
        job.reran = RERAN
        p, c, ref, dur, dist, x0, cp, seed, meta = job.python
        try:
            return simulate_limb(p, c, ref, dur, disturbance=dist, x0=x0, control_period=cp,
                                 seed=seed, meta=meta)
        except Diverged as e:
            return e
    if status >= 0:
        return Diverged.at(float(job.t[status]), float(xdiv[0]), float(xdiv[1]))
    return block_log(job.plant, job.t, job.period, job.ref, block, job.meta)


def run_jobs(jobs: list[LimbJob]) -> list[Log | Diverged]:
    """Run prepared limb jobs (one after the other; a sweep's workers run in parallel)."""
    return [run_job(j) for j in jobs]
