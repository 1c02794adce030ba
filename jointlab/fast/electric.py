"""Compiled closed loop of the ARMAR-6 elbow (``electric-armar6``) under TBVC (paper 001).

The plant is ``jointlab.plants.electric.electric_step`` and the controller is
``jointlab.control.laws.tbvc_step`` (with ``gravity_support`` for the gravity compensation),
both compiled with ``numba.njit`` as they are written; the contact torques of the hand and of
the pushing person are ``jointlab.contact.contact_torque``, compiled too. The torque-sensor
noise is drawn beforehand from the plant's own generator in the order the Python plant draws
it, so a compiled run gives the log of ``jointlab.simulate.simulate`` (tests check 1e-12).

The sensors (``jointlab.sensing.sample``, the plant's ``sensing`` record, noise drawn
beforehand as ``simulate`` draws it) sit between the plant's measurement and TBVC, compiled.

Supported: ``ElectricArmar6`` (torque noise yes, ``set_sensor_noise`` encoder noise no);
``TBVC`` with ``GravityCompensation`` or no gravity law; disturbances ``NoDisturbance``,
``TorqueSteps``, ``HandBlock``, ``PersonPush`` and a ``Sum`` of them. Otherwise ``Unsupported``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from jointlab import contact
from jointlab import sensing as sensing_mod
from jointlab.control import laws
from jointlab.control import tbvc as tb
from jointlab.control.gravity import GravityCompensation
from jointlab.control.tbvc import TBVC
from jointlab.disturbances import NoDisturbance, Sum, TorqueSteps
from jointlab.dynamics import laws as dyn_laws
from jointlab.dynamics.laws import (
    sample,
    sense,
    tbvc_update,
)
from jointlab.fast.jobs import (
    Unsupported,
    group_jobs,
    job_log,
    job_meta,
    kernel_input,
    plant_times,
    sensing_arrays,
    shared_rows,
    start_job,
    time_only,
)
from jointlab.jit.cache import rebind
from jointlab.log import Log
from jointlab.plants import electric as el
from jointlab.signals import Start
from jointlab.simulate import TAU_LIMIT, THETA_LIMIT, Diverged

#: the plant map and the contact model, compiled as written; the TBVC / LLTC laws and the
#: sensors are ``jointlab.dynamics.laws``' (the controller's period inlined into the loop:
#: called, it costs the loop ~15 %)
_PLANT_PARTS = {n: numba.njit(inline="always")(getattr(el, n)) for n in (
    "actuator_substep", "link_friction", "sensor_update")}
electric_step = numba.njit(rebind(el.electric_step, _PLANT_PARTS))
gravity_support = numba.njit(laws.gravity_support)
contact_torque = numba.njit(contact.contact_torque)

#: controller vector: TBVC's own (``jointlab.control.tbvc.TBVC.vector``, layout C_*), then
#: whether there is a gravity law and its c_sin, c_cos, c0, c_lin
G_HAS, G_SIN, G_COS, G_0, G_LIN = range(tb.N_CTRL, tb.N_CTRL + 5)
N_CTRL = tb.N_CTRL + 5
#: log columns the kernel fills, per control period
OUT_COLS = ("theta", "theta_dot", "tau", "tau_des", "u", "tau_ext", "current_a",
            "gear_deflection_rad", "motor_velocity_rad_s")
TERM_TIME, TERM_CONTACT = 0, 1
#: columns of a term's parameters (tpar): direction s, k_rot, b_rot; and of its arrays
#: (tarr): a time-only term's torque [N m] is column 0, a contact's angle [rad], velocity
#: [rad/s] and on/off are A_TH, A_OM, A_ON
T_S, T_K, T_B = 0, 1, 2
A_TORQUE, A_TH, A_OM, A_ON = 0, 0, 1, 2


@numba.njit(cache=True)
def run_loop(pp, cp, sv, x0, c0, ref, n_sub, noise, snoise, tkind, tpar, tarr, out, xdiv):
    """One TBVC loop in ``simulate``'s order of events; fills out (9, n), returns the control
    period at which it diverged (state left in xdiv) or -1.

    x0: the plant's state (``electric_step``'s layout); c0: the controller's initial state
    (``TBVCState``'s integral, previous torque, torque rate); ref (4, n); noise (n * n_sub):
    torque-sensor noise per plant period [N m]; sv the sensing vector
    (``jointlab.sensing.S_*``) and snoise (n, 3) its standard normal draws; disturbance
    terms, summed in order: tkind (m,), tpar (m, 3) = (s, k_rot, b_rot), tarr (m, n * n_sub, 3)
    = (torque, -, -) for time-only terms, (angle_h, omega_h, active) for contacts.
    """
    x = x0.copy()
    s0, s1, s2 = c0[0], c0[1], c0[2]
    n = ref.shape[1]
    m = tkind.shape[0]
    h_th, h_om, h_tau = sense(sv, x[el.X_TH], x[el.X_OM], x[el.X_TAUF], snoise[0, 0],
                              snoise[0, 1], snoise[0, 2])
    for k in range(n):
        th, om, tau, h_th, h_om, h_tau = sample(sv, h_th, h_om, h_tau, x[el.X_TH], x[el.X_OM],
                                                x[el.X_TAUF], snoise[k, 0], snoise[k, 1],
                                                snoise[k, 2])
        tau_gm = 0.0
        if cp[G_HAS] > 0.0 and math.isfinite(th):
            tau_gm = gravity_support(cp[G_SIN], cp[G_COS], cp[G_0], cp[G_LIN], th)
        s0, s1, s2, u, tau_des, _kd = tbvc_update(cp, s0, s1, s2, tau_gm, th, om, tau,
                                                  ref[1, k], ref[3, k])
        out[0, k] = th
        out[1, k] = om
        out[2, k] = tau
        out[3, k] = tau_des
        out[4, k] = u
        out[6, k] = x[el.X_I]
        out[7, k] = x[el.X_THM] - x[el.X_TH]
        out[8, k] = x[el.X_OMM]
        te_sum = 0.0
        for j in range(n_sub):
            i = k * n_sub + j
            e = 0.0
            for q in range(m):
                if tkind[q] == TERM_TIME:
                    e = e + tarr[q, i, A_TORQUE]
                elif tarr[q, i, A_ON] != 0.0:
                    s = tpar[q, T_S]
                    pen = s * (x[el.X_TH] - tarr[q, i, A_TH])
                    rate = s * (x[el.X_OM] - tarr[q, i, A_OM])
                    e = e + -s * contact_torque(pen, rate, tpar[q, T_K], tpar[q, T_B])
            te_sum += e
            x = electric_step(pp, x, u, e, noise[i])
        out[5, k] = te_sum / n_sub
        if not (abs(x[el.X_TH]) < THETA_LIMIT and abs(x[el.X_TAUF]) < TAU_LIMIT
                and math.isfinite(u)):
            xdiv[0] = x[el.X_TH]
            xdiv[1] = x[el.X_TAUF]
            return k
    return -1


@numba.njit(cache=True, parallel=True)
def run_loops(pps, cps, svs, x0s, c0s, refs, ref_idx, n_sub, noises, snoises, snoise_idx,
              tkinds, tpars, tarrs, out, status, xdiv):
    """Many TBVC loops of equal length in parallel (prange over loops)."""
    for j in numba.prange(pps.shape[0]):
        status[j] = run_loop(pps[j], cps[j], svs[j], x0s[j], c0s[j], refs[ref_idx[j]], n_sub,
                             noises[j], snoises[snoise_idx[j]], tkinds[j], tpars[j], tarrs[j],
                             out[j], xdiv[j])


def _guard_cache() -> None:
    from jointlab import simulate as sim_mod
    from jointlab.fast import jobs as jobs_mod
    from jointlab.jit.cache import guard

    guard("electric", [run_loop, run_loops], [laws, tb, el, contact, sim_mod, jobs_mod,
                                              sensing_mod, dyn_laws])


_guard_cache()


def controller_vector(ctrl) -> np.ndarray:
    """Parameter vector of a TBVC controller (layout: ``TBVC.vector``, then G_*); raises
    Unsupported otherwise."""
    if type(ctrl) is not TBVC:
        raise Unsupported(f"controller {type(ctrl).__name__}")
    v = np.zeros(N_CTRL)
    v[:tb.N_CTRL] = ctrl.vector()
    if ctrl.gravity is not None:
        if type(ctrl.gravity) is not GravityCompensation:
            raise Unsupported(f"gravity law {type(ctrl.gravity).__name__}")
        g = ctrl.gravity.model
        v[[G_HAS, G_SIN, G_COS, G_0, G_LIN]] = (1.0, g.c_sin, g.c_cos, g.c0, g.c_lin)
    return v


def _terms(dist, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Disturbance terms (see ``run_loop``) on the plant times t."""
    if dist is not None:
        dist.reset()
    parts = () if dist is None or type(dist) is NoDisturbance else (
        dist.parts if type(dist) is Sum else (dist,))
    kinds, pars, arrs = [], [], []
    for q in parts:
        a = np.zeros((t.size, 3))
        if type(q) in (NoDisturbance, TorqueSteps):
            kinds.append(TERM_TIME)
            pars.append((0.0, 0.0, 0.0))
            a[:, A_TORQUE] = time_only(q, t)
        elif type(q) is contact.HandBlock:
            kinds.append(TERM_CONTACT)
            pars.append((q.direction, q.k_rot, q.b_rot))
            a[:, A_TH] = q.angle_rad
            a[:, A_ON] = t >= q.t_on_s
        elif type(q) is contact.PersonPush:
            kinds.append(TERM_CONTACT)
            pars.append((q.direction, q.k_rot, q.b_rot))
            path = np.array([q.path(float(x)) for x in t], dtype=float).reshape(t.size, 2)
            a[:, A_TH], a[:, A_OM] = path[:, 0], path[:, 1]
            a[:, A_ON] = t < q.release_s
        else:
            raise Unsupported(f"disturbance {type(q).__name__}")
        arrs.append(a)
    if not kinds:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, t.size, 3))
    return np.array(kinds, np.int64), np.array(pars, float), np.stack(arrs)


@dataclass
class ElectricJob:
    """One electric case turned into arrays."""

    plant_vec: np.ndarray
    ctrl_vec: np.ndarray
    sense_vec: np.ndarray  # the sensors (``jointlab.sensing.S_*``)
    sense_noise: np.ndarray  # (n, 3) the sensors' standard normal draws
    x0: np.ndarray
    c0: np.ndarray  # the controller's initial state (integral, previous torque, rate)
    t: np.ndarray
    ref: np.ndarray
    n_sub: int
    noise: np.ndarray
    terms: tuple[np.ndarray, np.ndarray, np.ndarray]
    meta: dict


def torque_noise(plant, steps: int) -> np.ndarray:
    """The torque-sensor noise [N m] the plant's next ``steps`` periods draw (one standard
    normal a period from its generator, times its std), from a copy of the generator's state
    (the plant's own is not advanced). One array draw: the same numbers as ``steps`` scalar
    draws, in their order (a test checks it bit for bit), ~200x faster than drawing them one
    by one in Python (which was ~60 % of a 5.5 s TBVC run's whole call)."""
    if not plant._tau_noise > 0:
        return np.zeros(steps)
    bits = plant._rng.bit_generator
    rng = np.random.Generator(type(bits)(0))
    rng.bit_generator.state = bits.state
    return plant._tau_noise * rng.standard_normal(steps)


def prepare(plant, controller, reference, duration: float, disturbance=None,
            x0: Start | None = None, control_period: float | None = None,
            seed: int | None = None, meta: dict | None = None) -> ElectricJob:
    """Check and convert one electric loop as ``simulate`` would run it."""
    if type(plant) is not el.ElectricArmar6:
        raise Unsupported(f"plant {getattr(plant, 'name', plant)!r}")
    if plant._theta_noise or plant._theta_dot_noise:
        raise Unsupported("encoder noise")
    cv = controller_vector(controller)
    period, n_sub, t, ref = start_job(plant, reference, duration, control_period, x0, seed)
    steps = t.size * n_sub
    noise = torque_noise(plant, steps)
    c0 = np.array(controller.initial_state()[:3], dtype=float)
    sv, snoise = sensing_arrays(plant, t.size, seed)
    return ElectricJob(plant._p.copy(), cv, sv, snoise, plant.state, c0, t, ref, n_sub, noise,
                       _terms(disturbance, plant_times(t, n_sub, plant.dt)),
                       job_meta(plant, period, meta))


def _log(job: ElectricJob, out: np.ndarray) -> Log:
    return job_log(job.t, job.ref, dict(zip(OUT_COLS[:6], out[:6], strict=True)),
                   dict(zip(OUT_COLS[6:], out[6:], strict=True)), job.meta)


def run_jobs(jobs: list[ElectricJob]) -> list[Log | Diverged]:
    """Run prepared electric jobs in parallel; a Log each, or the Diverged ``simulate`` raises."""
    results: list[Log | Diverged | None] = [None] * len(jobs)
    for (n, n_sub), idx in group_jobs(jobs).items():
        sel = [jobs[i] for i in idx]
        out = np.empty((len(sel), len(OUT_COLS), n))
        status = np.empty(len(sel), np.int64)
        xdiv = np.zeros((len(sel), 2))
        if len(sel) == 1:  # one loop: no thread pool (it only costs when cores are busy)
            j = sel[0]  # and no stacking: the kernel reads its arrays in place
            tk1, tp1, ta1 = (kernel_input(a) for a in j.terms)
            status[0] = run_loop(j.plant_vec, j.ctrl_vec, j.sense_vec, j.x0, j.c0,
                                 kernel_input(j.ref), n_sub, kernel_input(j.noise),
                                 kernel_input(j.sense_noise), tk1, tp1, ta1, out[0], xdiv[0])
        else:
            m = max(j.terms[0].size for j in sel)
            steps = n * n_sub
            tk = np.full((len(sel), m), -1, np.int64)
            tp = np.zeros((len(sel), m, 3))
            ta = np.zeros((len(sel), m, steps, 3))
            for q, j in enumerate(sel):
                c = j.terms[0].size
                tk[q, :c], tp[q, :c], ta[q, :c] = j.terms
            refs, ref_idx = shared_rows([j.ref for j in sel])
            snoises, snoise_idx = shared_rows([j.sense_noise for j in sel])
            run_loops(np.stack([j.plant_vec for j in sel]), np.stack([j.ctrl_vec for j in sel]),
                      np.stack([j.sense_vec for j in sel]), np.stack([j.x0 for j in sel]),
                      np.stack([j.c0 for j in sel]), refs, ref_idx, n_sub,
                      np.stack([j.noise for j in sel]), snoises, snoise_idx, tk, tp, ta, out,
                      status, xdiv)
        for q, i in enumerate(idx):
            k = int(status[q])
            if k < 0:
                results[i] = _log(sel[q], out[q])
            else:
                results[i] = Diverged.at(sel[q].t[k], xdiv[q, 0], xdiv[q, 1])
    return results  # type: ignore[return-value]
