"""LLTC gains robust by design: the single elbow's (``lltc.ROBUST_*``) and every electric limb
joint's.

The loop model is ``jointlab.design.electric``'s, as the loop runs: one period of the plant
with the current set point held, the strain-gauge filter, the sensors' delay (the joint's
``sensing.delay_periods``), the LLTC's period with its rate filter; the Coulomb terms removed
(at rest the motor's stiction holds the gear mode still and the link's tanh smoothing damps
it: the loop must be stable without either), the viscous terms in. A limb joint is the single
electric joint (its actuator parameters) with the link inertia it sees in the chain, M_ii(q),
the other joints locked, no gravity spring; its conditions are both ends of M_ii over random
configurations inside the limits, with and without the payload (``inertia_range``). The
elbow's conditions (``elbow_conditions``) are the forearm alone, with the 10 kg payload at
the wrist, and at rest on the blocking hand of the TBVC experiments.

The criterion (well conditioned: every quantity is a maximum over a frequency grid of a
continuous function of the gains and the plant, so the design moves continuously with the
plant's last bits): the largest integral gain ki (the loop's gain at low frequency, where
torque tracking and the rejection of friction live) such that, over every condition and
every k_d of ``k_ds``,

* max |S| <= ``MS_MAX`` (modulus margin >= 1 / MS_MAX; gain margin >= -20 log10(1 -
  1 / MS_MAX) = 7.0 dB),
* max |T| <= ``MT_MAX`` (at a crossover |T| = 1 / (2 sin(PM / 2)): PM >= 47.2 deg),
* max |T| 2 |sin(w tau / 2)| <= 1 for tau = ``DM_DESIGN_PERIODS`` periods (the small-gain
  condition for an extra delay: the loop stays stable for any extra delay up to tau, so the
  delay margin is >= tau),

with slack over the requirements ``GM_MIN_DB``, ``PM_MIN_DEG``, ``DM_MIN_PERIODS`` (6 dB,
45 deg, 2 periods), which the exact margins (``design.freq``) then verify. The search: for a
shape (the integral time TI = kp / ki and the rate ratio kdt / kp) the loop gain is raised
until the constraint index first reaches 1 (a scan, then Brent's method: a root of a
continuous function); the shape maximising ki is found by Nelder-Mead in log coordinates
from a fixed start, inside ``SHAPE_BOUNDS``. For the proximal joints and the elbow the
optimum is at or near TI's bound (kp ~ 0: an integral controller with rate damping, the
delay leaving room for the integral's lag and a proportional term only lifting the gear
mode): ki is well determined there, kp is not (the maximum is flat in it). So the
derivation is checked by ``check_design`` (the margins, the constraint index at 1, no
neighbouring shape with a higher ki), not by the digits: a plant 1e-9 away gives gains
that pass it (tests/test_electric_margins.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, minimize

from jointlab.contact import (
    DEFAULT_DAMPING_NS_PER_M,
    DEFAULT_LEVER_ARM_M,
    ISO_HAND_STIFFNESS_N_PER_M,
)
from jointlab.control.lltc import (
    DEFAULT_KD_REF_NMS_PER_RAD,
    DEFAULT_KDT_AS_PER_NM,
    DEFAULT_KFF_A_PER_NM,
    DEFAULT_KI_A_PER_NMS,
    DEFAULT_KP_A_PER_NM,
    PITorqueLoop,
)
from jointlab.design import electric as te
from jointlab.design import freq
from jointlab.errors import JointlabError
from jointlab.plants.electric import P_JL, P_MGL, P_NSUB, ElectricJointParams

#: required margins of every torque loop (the others locked), friction removed, delay in
GM_MIN_DB = 6.0
PM_MIN_DEG = 45.0
DM_MIN_PERIODS = 2.0
#: the design's constraints, with slack over the requirements (see the module docstring)
MS_MAX = 1.8
MT_MAX = 1.25
DM_DESIGN_PERIODS = 2.5
#: the payload range of the arm [kg]: ARMAR-6's 10 kg per arm (Asfour et al. 2019, from
#: memory; docs/limbs.md), at the last link's origin as ``LimbPlant``'s payload_kg puts it
PAYLOAD_KG = (0.0, 10.0)
#: the single elbow's wrist, where the payload sits, from the elbow axis [m] (the arm
#: record's ArmL7_Wri1 origin, 0.364 m)
ELBOW_WRIST_M = 0.364
#: the search: shape start (TI [s], kdt / kp [s]), the gain scan (loop gains kp N k_t [-])
SHAPE_START = (0.02, 1e-3)
#: the shape's bounds in log10: TI [s], kdt / kp [s], kd_ref [N m s/rad]
SHAPE_BOUNDS = ((-4.0, 1.0), (-6.0, 0.0))
SCAN = np.geomspace(1e-3, 30.0, 21)
#: Nelder-Mead's tolerances in log10 coordinates and in ki (relative)
XATOL, FATOL = 1e-5, 1e-9


@dataclass(frozen=True)
class LoopDesign:
    """One joint's LLTC gains kp [A/(N m)], ki [A/(N m s)], kdt [A s/(N m)] and the worst
    margins over its conditions: gain [dB], phase [deg], crossover [Hz], delay [s],
    modulus [-]."""

    kp: float
    ki: float
    kdt: float
    gm_db: float
    pm_deg: float
    crossover_hz: float
    dm_s: float = math.nan
    mm: float = math.nan
    kd_ref: float = DEFAULT_KD_REF_NMS_PER_RAD


def joint_array(params: ElectricJointParams, inertia_kgm2: float) -> np.ndarray:
    """The single-joint parameter array with link inertia ``inertia_kgm2`` [kg m^2], no
    gravity, and enough sub-steps for its gear mode (omega h <= 0.5)."""
    p = params.to_array()
    p[P_JL], p[P_MGL] = inertia_kgm2, 0.0
    w = math.sqrt(params.gear_stiffness_nm_per_rad * (1.0 / params.motor_inertia_out_kgm2
                                                      + 1.0 / inertia_kgm2))
    p[P_NSUB] = max(params.n_sub, math.ceil(w * params.dt / 0.5))
    return p


def loop_of(params: ElectricJointParams, kp: float, ki: float, kdt: float,
            kd_ref: float = DEFAULT_KD_REF_NMS_PER_RAD) -> PITorqueLoop:
    """The joint's LLTC with these gains, its feed-forward 1 / (N k_t) and current limit."""
    return PITorqueLoop(kp=kp, ki=ki, i_max=params.current_max_a, dt=params.dt,
                        k_ff=1.0 / params.torque_per_amp_nm_per_a, kdt=kdt, kd_ref=kd_ref)


@dataclass(frozen=True)
class Problem:
    """One joint's design problem: its parameters, the plant arrays of its conditions
    (friction removed), the k_d values and the sensing delay [periods]; ``extra``: further
    conditions as one-period plant matrices (A (n, n), B (n,)) with the joint's states laid
    out as ``plants.electric.X_*`` first and the rest after (e.g. a compliant mounting's
    angle and rate: ``limbs.oscillation.mounted_joint_matrices``)."""

    params: ElectricJointParams
    arrays: tuple[np.ndarray, ...]
    contacts: tuple[tuple[float, float], ...]
    k_ds: tuple[float, ...] = (0.0,)
    kd_ref: float = DEFAULT_KD_REF_NMS_PER_RAD
    extra: tuple[tuple[np.ndarray, np.ndarray], ...] = ()

    @property
    def delay(self) -> int:
        return int(self.params.sensing.delay_periods)

    def responses(self) -> list[te.PlantResponse]:
        return [te.plant_response(A, B, self.params.dt, self.delay)
                for A, B in self.matrices()]

    def matrices(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [te.array_matrices(p, te.THETA_OP_RAD, 0.0, c)
                for p, c in zip(self.arrays, self.contacts, strict=True)] + [
                    (np.asarray(A, float), np.asarray(B, float)) for A, B in self.extra]


def limb_problem(params: ElectricJointParams, inertias: tuple[float, float],
                 extra: tuple[tuple[np.ndarray, np.ndarray], ...] = ()) -> Problem:
    """A limb joint's problem: both ends of its inertia range, no gravity, Coulomb removed;
    ``extra``: further conditions as plant matrices (``Problem``)."""
    arrs = tuple(te.condition_array(joint_array(params, j), te.FRICTION_REMOVED)
                 for j in inertias)
    for A, B in extra:
        n = np.shape(A)[0]
        if np.shape(A) != (n, n) or np.shape(B) != (n,) or n < 6:
            raise JointlabError(f"limb_problem: a condition's matrices have shapes "
                                f"{np.shape(A)} and {np.shape(B)}; need (n, n) and (n,), n >= 6")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            raise JointlabError("limb_problem: a condition's matrices are not finite")
    return Problem(params, arrs, ((0.0, 0.0),) * len(arrs), extra=tuple(extra))


def elbow_conditions(params: ElectricJointParams | None = None
                     ) -> tuple[tuple[str, np.ndarray, tuple[float, float]], ...]:
    """The single elbow's design conditions (Coulomb removed, the forearm floating as under
    exact gravity compensation, ``design.electric.FRICTION_REMOVED_FLOATING``): (label,
    parameter array, contact (k [N m/rad], b [N m s/rad])): the forearm alone, with the
    payload (``PAYLOAD_KG``' top at ``ELBOW_WRIST_M``), at rest on the TBVC experiments'
    hand (ISO/TS 15066 stiffness at the default lever arm)."""
    prm = params or ElectricJointParams()
    j0 = prm.link_inertia_kgm2
    j1 = j0 + PAYLOAD_KG[1] * ELBOW_WRIST_M ** 2
    base = te.condition_array(prm.to_array(), te.FRICTION_REMOVED_FLOATING)
    heavy = base.copy()
    heavy[P_JL] = j1
    hand = (ISO_HAND_STIFFNESS_N_PER_M * DEFAULT_LEVER_ARM_M ** 2,
            DEFAULT_DAMPING_NS_PER_M * DEFAULT_LEVER_ARM_M ** 2)
    return (("forearm", base, (0.0, 0.0)),
            (f"forearm + {PAYLOAD_KG[1]:g} kg payload", heavy, (0.0, 0.0)),
            ("forearm on the hand", base, hand))


def elbow_problem(params: ElectricJointParams | None = None,
                  k_ds: tuple[float, ...] = (0.0,),
                  kd_ref: float = DEFAULT_KD_REF_NMS_PER_RAD) -> Problem:
    """The single elbow's problem (``elbow_conditions``) at the k_d values ``k_ds``."""
    prm = params or ElectricJointParams()
    conds = elbow_conditions(prm)
    return Problem(prm, tuple(c[1] for c in conds), tuple(c[2] for c in conds), k_ds, kd_ref)


def _index(problem: Problem, resps: list[te.PlantResponse], lp: PITorqueLoop) -> float:
    """The constraint index: max over conditions and k_d of max(|S| / MS_MAX, |T| / MT_MAX,
    the delay small-gain index) (<= 1: the design constraints hold)."""
    tau = DM_DESIGN_PERIODS * problem.params.dt
    worst = 0.0
    for r in resps:
        for k_d in problem.k_ds:
            L = te.loop_responses(r.P, te.controller_response(lp, k_d, r.w, r.dt))
            for b in te.BREAKS:
                ms, mt, md = freq.sensitivity_peaks(L[b], r.w, tau)
                worst = max(worst, ms / MS_MAX, mt / MT_MAX, md)
    return worst


def _stable(problem: Problem, mats, lp: PITorqueLoop) -> bool:
    return all(te.stable(te.closed_loop(A, B, lp, k_d, problem.delay))
               for A, B in mats for k_d in problem.k_ds)


def _scaled_gain(problem: Problem, resps, mats, ti: float, ratio: float) -> float:
    """The largest loop gain kp N k_t [-] of the shape (TI [s], kdt / kp [s]) below the
    first point where the constraint index reaches 1, the closed loop stable below it
    (0 if the smallest gain of ``SCAN`` already misses)."""
    s = problem.params.torque_per_amp_nm_per_a

    def lp(g: float) -> PITorqueLoop:
        kp = g / s
        return loop_of(problem.params, kp, kp / ti, kp * ratio, problem.kd_ref)

    def f(x: float) -> float:
        return _index(problem, resps, lp(math.exp(x))) - 1.0

    # the closed loop is stable at the scan's smallest gain (checked); while the index stays
    # below 1, |1 + L| >= 1 / MS_MAX on the whole grid, so no pole crosses |z| = 1 on the way
    if not _stable(problem, mats, lp(float(SCAN[0]))):
        return 0.0
    prev = None
    for g in SCAN:
        x = math.log(g)
        v = f(x)
        if v >= 0.0:
            if prev is None:
                return 0.0
            return math.exp(brentq(f, prev, x, xtol=1e-10, rtol=1e-10))
        prev = x
    return float(SCAN[-1])


def _shape_gain(problem: Problem, resps, mats, y: np.ndarray) -> tuple[float, float, float]:
    """(kp, ki, kdt) of the shape y = (log10 TI [s], log10 kdt / kp [s]) at its largest
    loop gain (``_scaled_gain``; zeros where none)."""
    ti, ratio = 10.0 ** float(y[0]), 10.0 ** float(y[1])
    kp = _scaled_gain(problem, resps, mats, ti, ratio) / problem.params.torque_per_amp_nm_per_a
    return kp, kp / ti, kp * ratio


def design(problem: Problem) -> LoopDesign:
    """The LLTC of ``problem`` by the criterion of the module docstring (the largest ki
    under the constraints), with its exact worst margins."""
    resps = problem.responses()
    mats = problem.matrices()
    y0 = np.log10(np.array(SHAPE_START))
    simplex = np.array([y0, y0 + [0.4, 0.0], y0 + [0.0, 0.4]])
    res = minimize(lambda y: -_shape_gain(problem, resps, mats, y)[1], y0,
                   method="Nelder-Mead", bounds=SHAPE_BOUNDS,
                   options={"xatol": XATOL, "fatol": FATOL, "maxiter": 600,
                            "initial_simplex": simplex})
    kp, ki, kdt = _shape_gain(problem, resps, mats, res.x)
    if kp <= 0.0:
        raise JointlabError("no LLTC gains meet the design constraints for these conditions")
    return verify(problem, kp, ki, kdt)


#: the derivation check's tolerances: the constraint index at the gains within INDEX_TOL of
#: 1 (the loop gain is the largest the constraints allow), and no shape SHAPE_STEP decades
#: away in either coordinate with a ki more than KI_RTOL higher (a local maximum)
INDEX_TOL = 1e-4
SHAPE_STEP = 0.05
KI_RTOL = 1e-3


def check_design(problem: Problem, kp: float, ki: float, kdt: float) -> list[str]:
    """What is wrong with (kp, ki, kdt) as ``design``'s answer for ``problem``, in words
    (empty: the gains are the derivation, to the stated tolerances, on any machine): the
    requirements (``meets``), the constraint index at 1 within ``INDEX_TOL``, and no
    neighbouring shape with a higher ki (``SHAPE_STEP``, ``KI_RTOL``)."""
    out = []
    d = verify(problem, kp, ki, kdt)
    if not meets(d, problem.params.dt):
        out.append(f"misses the margins: GM {d.gm_db:.2f} dB PM {d.pm_deg:.2f} deg DM "
                   f"{d.dm_s * 1e3:.3f} ms")
    resps = problem.responses()
    mats = problem.matrices()
    idx = _index(problem, resps, loop_of(problem.params, kp, ki, kdt, problem.kd_ref))
    if abs(idx - 1.0) > INDEX_TOL:
        out.append(f"constraint index {idx:.6f}, not 1: the loop gain is not the largest "
                   "the constraints allow")
    y = np.array([math.log10(kp / ki), math.log10(kdt / kp) if kdt > 0 else -6.0])
    for i in range(2):
        for sgn in (-1.0, 1.0):
            yy = y.copy()
            yy[i] += sgn * SHAPE_STEP
            lo, hi = SHAPE_BOUNDS[i]
            if not lo <= yy[i] <= hi:
                continue
            k = _shape_gain(problem, resps, mats, yy)[1]
            if k > ki * (1.0 + KI_RTOL):
                out.append(f"the shape {yy.round(3).tolist()} gives ki {k:.6g} > {ki:.6g}")
    return out


def verify(problem: Problem, kp: float, ki: float, kdt: float) -> LoopDesign:
    """The exact worst margins (``design.freq``, both break points) of the gains over the
    problem's conditions and k_d values; -inf margins where a closed loop is unstable."""
    lp = loop_of(problem.params, kp, ki, kdt, problem.kd_ref)
    ms: list[freq.Margins] = []
    for r, (A, B) in zip(problem.responses(), problem.matrices(), strict=True):
        for k_d in problem.k_ds:
            if not te.stable(te.closed_loop(A, B, lp, k_d, problem.delay)):
                return LoopDesign(kp, ki, kdt, -math.inf, -math.inf, math.nan, 0.0, 0.0,
                                  problem.kd_ref)
            ms.extend(te.loop_margins(r, lp, k_d).values())
    w = te._worst(ms)
    return LoopDesign(kp, ki, kdt, w.gain_margin_db, w.phase_margin_deg, w.crossover_hz,
                      w.delay_margin_s, w.modulus_margin, problem.kd_ref)


def meets(d: LoopDesign, dt: float) -> bool:
    """GM >= 6 dB, PM >= 45 deg, delay margin >= 2 periods of dt [s]."""
    return (d.gm_db >= GM_MIN_DB and d.pm_deg >= PM_MIN_DEG
            and d.dm_s >= DM_MIN_PERIODS * dt)


def design_lltc(params: ElectricJointParams, inertias: tuple[float, float],
                extra: tuple[tuple[np.ndarray, np.ndarray], ...] = ()) -> LoopDesign:
    """A limb joint's LLTC over its link inertias [kg m^2] and the ``extra`` conditions'
    plant matrices (``Problem``; see the module docstring)."""
    return design(limb_problem(params, inertias, extra))


def margins(params: ElectricJointParams, inertia_kgm2: float, loop: PITorqueLoop,
            k_d: float = 0.0) -> tuple[float, float, float]:
    """(gain margin [dB], phase margin [deg], crossover [Hz]) of the joint's torque loop with
    link inertia ``inertia_kgm2`` [kg m^2] under ``loop`` at active damping k_d [N m s/rad],
    friction removed, the sensing delay in (-inf where the closed loop is unstable)."""
    d = loop_design_margins(params, (inertia_kgm2,), loop, (k_d,))
    return d.gm_db, d.pm_deg, d.crossover_hz


def loop_design_margins(params: ElectricJointParams, inertias: tuple[float, ...],
                        loop: PITorqueLoop, k_ds: tuple[float, ...] = (0.0,)) -> LoopDesign:
    """The worst exact margins of ``loop`` over the link inertias [kg m^2] and k_d values."""
    arrs = tuple(te.condition_array(joint_array(params, j), te.FRICTION_REMOVED)
                 for j in inertias)
    pr = Problem(params, arrs, ((0.0, 0.0),) * len(arrs), tuple(k_ds), loop.kd_ref)
    return verify(pr, loop.kp, loop.ki, loop.kdt)


def worst_margins(params: ElectricJointParams, inertias: tuple[float, float],
                  loop: PITorqueLoop) -> tuple[float, float, float]:
    """The smallest gain and phase margins over the inertia range and the crossover of the
    smaller phase margin (friction removed, the sensing delay in)."""
    d = loop_design_margins(params, tuple(inertias), loop)
    return d.gm_db, d.pm_deg, d.crossover_hz


def elbow_scaled(params: ElectricJointParams) -> PITorqueLoop:
    """The elbow's default LLTC scaled by (N k_t)_elbow / (N k_t): the same loop gain in N m
    (what every joint had before the per-joint design)."""
    s = DEFAULT_KFF_A_PER_NM * params.torque_per_amp_nm_per_a
    return loop_of(params, DEFAULT_KP_A_PER_NM / s, DEFAULT_KI_A_PER_NMS / s,
                   DEFAULT_KDT_AS_PER_NM / s)


def configurations(urdf_text: str, n: int, seed: int = 0, margin: float = 0.15
                   ) -> np.ndarray:
    """n random configurations [rad] (n, nq), uniform inside the URDF's limits less
    ``margin`` of each joint's range at each end (Pinocchio's limits of the text)."""
    import pinocchio as pin
    model = pin.buildModelFromXML(urdf_text)
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    m = margin * (hi - lo)
    return np.random.default_rng(seed).uniform(lo + m, hi - m, size=(n, model.nq))


def constraint_index(problem: Problem, kp: float, ki: float, kdt: float) -> float:
    """The design's constraint index of the gains over the problem's conditions (<= 1: max
    |S| <= ``MS_MAX``, max |T| <= ``MT_MAX`` and the delay small-gain index <= 1 on all of
    them; ``design`` puts it at 1 on its conditions); inf where a closed loop is unstable."""
    lp = loop_of(problem.params, kp, ki, kdt, problem.kd_ref)
    if not _stable(problem, problem.matrices(), lp):
        return math.inf
    return _index(problem, problem.responses(), lp)


def inertia_range(urdf_text: str, n: int = 200, seed: int = 0, margin: float = 0.15,
                  payload_kg: tuple[float, float] = PAYLOAD_KG) -> list[tuple[float, float]]:
    """Per joint (URDF order of the movable joints): (min, max) of M_ii(q) [kg m^2] over n
    random configurations uniform inside the limits less ``margin`` of the range at each
    end, with each payload of ``payload_kg`` [kg] (a point mass at the last link's origin,
    as ``LimbPlant`` puts it; Pinocchio on the URDF text)."""
    import pinocchio as pin
    lo_m = pin.buildModelFromXML(urdf_text)
    qs = configurations(urdf_text, n, seed, margin)
    diag = []
    for mass in payload_kg:
        model = pin.buildModelFromXML(urdf_text)
        if mass > 0.0:
            last = model.njoints - 1
            model.inertias[last] = model.inertias[last] + pin.Inertia(
                float(mass), np.zeros(3), np.zeros((3, 3)))
        data = model.createData()
        diag.append(np.array([np.diag(pin.crba(model, data, q)) for q in qs]))
    d = np.vstack(diag)
    return [(float(d[:, i].min()), float(d[:, i].max())) for i in range(lo_m.nv)]


__all__ = ["DM_MIN_PERIODS", "GM_MIN_DB", "LoopDesign", "MS_MAX", "MT_MAX", "PAYLOAD_KG",
           "PM_MIN_DEG", "Problem", "configurations", "constraint_index", "design",
           "design_lltc", "elbow_conditions", "elbow_problem", "elbow_scaled", "inertia_range",
           "limb_problem", "loop_design_margins", "margins", "meets", "verify",
           "worst_margins"]
