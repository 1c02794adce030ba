"""Compiled per-joint cores of the limb: actuator sub-steps, torque loops, sensors.

The limb plant (``jointlab.limbs.chain``), its vector controllers (``jointlab.limbs.vector``)
and the compiled limb loop (``jointlab.fast.limb_loop``) call these over (n,) joint arrays.

``electric_substep`` runs one MuJoCo sub-step's actuator work for every joint at once:
``plants.electric.actuator_substep`` and ``link_friction`` of each electric joint (compiled
as written, the same functions the single joint calls) against the joint angles and
velocities read from MuJoCo's state, the hydraulic joints' viscous friction, and the joint
torques written into MuJoCo's ``qfrc_applied``. ``sensor_updates`` is the once-a-period
``sensor_update`` of each electric joint. One call per sub-step instead of a Python loop over
the joints; the arithmetic, and its order, are those of the Python loop it replaced.

``lltc_joints`` and ``tbvc_joints`` are one period of every joint's torque loop: the single
joint's ``control.lltc.lltc_update`` and ``control.tbvc.tbvc_update`` compiled as written
(the laws they call compiled too, ``jointlab.dynamics.laws``'), over (n,) arrays.
"""

from __future__ import annotations

import math

import numba

from jointlab.control import laws
from jointlab.control import lltc as lltc_mod
from jointlab.control import tbvc as tb
from jointlab.dynamics import laws as cl
from jointlab.jit.cache import njit_nonrt, rebind
from jointlab.plants import electric as el

#: the single joint's plant parts, compiled as written (inlined into the kernels)
actuator_substep = numba.njit(inline="always")(el.actuator_substep)
link_friction = numba.njit(inline="always")(el.link_friction)
sensor_update = numba.njit(inline="always")(el.sensor_update)
spring_torque = numba.njit(inline="always")(el.spring_torque)
link_damping_slope = numba.njit(inline="always")(el.link_damping_slope)
#: the joint's LLTC period, compiled as written over the compiled laws
lltc_update = numba.njit(inline="always")(rebind(lltc_mod.lltc_update, {
    "torque_rate_step": cl.torque_rate_step, "lltc_gain_scale": cl.LAW_PARTS["lltc_gain_scale"],
    "pi_step": cl.LAW_PARTS["pi_step"]}))
tbvc_update = cl.tbvc_update


@njit_nonrt()
def electric_substep(u, pe, eidx, xe, h, hidx, bh, base, qpos, qvel, qa, va, qfrc, sd,
                     damping, implicit):
    """One sub-step h [s] of the actuators: the joint torques f = base [N m] (held actuator
    torques + external torques, joint order), less b theta_dot for the hydraulic joints
    ``hidx`` (viscous friction ``bh`` [N m s/rad]), plus tau_s - link friction of each
    electric joint ``eidx`` (parameters ``pe`` (ne, P), state ``xe`` (ne, 6), advanced in
    place; commands u [A], joint order); written to qfrc (MuJoCo's dof order: qfrc[va[i]]).
    An electric joint with sd[k] > 0 has its link-side damping integrated implicitly: its
    slope at this sub-step's velocity, s = B_L + D + C_L / W_S (1 - tanh^2(omega / W_S))
    [N m s/rad] (``link_damping_slope``), goes into ``damping`` and ``implicit`` (the
    integrator's dof damping, passive and implicit parts: MuJoCo's dof_damping or the
    compiled chain's), and s theta_dot is added back to the torque, so the net torque is the
    actuator's and the implicit part is linearly implicit Euler on the friction's local
    slope (no damping beyond the physical one; docs/convergence.md)."""
    for i in range(base.shape[0]):  # (va is a permutation: no copy of base needed)
        qfrc[va[i]] = base[i]
    for k in range(hidx.shape[0]):
        i = hidx[k]
        qfrc[va[i]] -= bh[k] * qvel[va[i]]
    for k in range(eidx.shape[0]):
        i = eidx[k]
        p = pe[k]
        th, om = qpos[qa[i]], qvel[va[i]]
        cur, thm, omm, tau_s = actuator_substep(p, h, u[i], xe[k, el.X_I], xe[k, el.X_THM],
                                                xe[k, el.X_OMM], th, om)
        xe[k, el.X_I], xe[k, el.X_THM], xe[k, el.X_OMM] = cur, thm, omm
        s = 0.0
        if sd[k] > 0.0:
            s = link_damping_slope(p, om)
            damping[va[i]] = s
            implicit[va[i]] = s
        qfrc[va[i]] += tau_s - link_friction(p, om) + s * om


@njit_nonrt()
def sensor_updates(pe, eidx, xe, qpos, qvel, qa, va, noise):
    """The end of a period for each electric joint: the link's angle and velocity from MuJoCo
    into its state, the strain gauge's reading through ``sensor_update`` (noise [N m], one
    sample per electric joint)."""
    for k in range(eidx.shape[0]):
        i = eidx[k]
        p = pe[k]
        xe[k, el.X_TH], xe[k, el.X_OM] = qpos[qa[i]], qvel[va[i]]
        xe[k, el.X_TAUF] = sensor_update(p, xe[k, el.X_TAUF], spring_torque(p, xe[k]),
                                         noise[k])


# (not njit_nonrt: so compiled, its currents differed in the last bits from the per-joint
# blocks' in tests/test_limb_speed.py's bit-for-bit test; not understood)
@numba.njit(cache=True)
def lltc_joints(lp, st, err, k_d, tau_des, tau, u):
    """One LLTC period of each joint: lp (n, 8) the loops' kp, ki, i_max, dt, kd_ref, k_ff,
    kdt, alpha; st (n, 3) their state (integral [A], last torque [N m], rate [N m/s]),
    advanced in place; err, k_d, tau_des, tau (n,) as ``lltc_update`` takes them; the
    current set points [A] into u."""
    for j in range(lp.shape[0]):
        q = lp[j]
        st[j, 0], st[j, 1], st[j, 2], u[j] = lltc_update(
            q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], st[j, 0], st[j, 1], st[j, 2],
            err[j], k_d[j], tau_des[j], tau[j], True)


@njit_nonrt()
def tbvc_joints(cp, st, tau_gm, theta, theta_dot, tau, omega_des, tau_des, u, tau_ref, k_d):
    """One TBVC period of each joint: cp (n, 11) the parameter vectors (``TBVC.vector``); st
    (n, 3) the state (integral [A], last torque [N m], rate [N m/s]) advanced in place; the
    rest (n,) as ``tbvc_update`` takes them; i_set [A], tau_ref [N m], k_d [N m s/rad] out."""
    for j in range(cp.shape[0]):
        st[j, 0], st[j, 1], st[j, 2], u[j], tau_ref[j], k_d[j] = tbvc_update(
            cp[j], st[j, 0], st[j, 1], st[j, 2], tau_gm[j], theta[j], theta_dot[j], tau[j],
            omega_des[j], tau_des[j])


@njit_nonrt()
def sense_joints(sv, held, noise, k, th, om, tau, s_th, s_om, s_tau):
    """Period k of every joint's sensors (``jointlab.sensing.sample``, compiled as written):
    sv (n, N_SENSE) the vectors, held (n, 3) the held samples (advanced in place), noise
    (periods, n, 3) the draws; th, om, tau (n,) the plant's measurement [rad, rad/s, N m];
    what the controller gets into s_th, s_om, s_tau."""
    for j in range(sv.shape[0]):
        s_th[j], s_om[j], s_tau[j], held[j, 0], held[j, 1], held[j, 2] = cl.sample(
            sv[j], held[j, 0], held[j, 1], held[j, 2], th[j], om[j], tau[j], noise[k, j, 0],
            noise[k, j, 1], noise[k, j, 2])


@njit_nonrt()
def all_below(x, limit):
    """Whether every |x| < limit (False at a NaN, as ``np.all(np.abs(x) < limit)``); the
    limb loop's divergence check without numpy's per-call overhead."""
    for v in x:
        if not abs(v) < limit:
            return False
    return True


@numba.njit(cache=True)
def all_finite(a, b, c):
    """Whether every element of a, b and c is finite."""
    for v in a:
        if not math.isfinite(v):
            return False
    for v in b:
        if not math.isfinite(v):
            return False
    for v in c:
        if not math.isfinite(v):
            return False
    return True


def _guard_cache() -> None:
    from jointlab import sensing as sensing_mod
    from jointlab.jit.cache import guard

    guard("limb", [electric_substep, sensor_updates, lltc_joints, tbvc_joints, sense_joints],
          [el, laws, lltc_mod, tb, sensing_mod, cl])


_guard_cache()
