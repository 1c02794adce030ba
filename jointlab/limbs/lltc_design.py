"""Per-joint LLTC gains of an electric limb, designed by the loop margins of ``jointlab tune``.

Each joint's torque loop is designed for its own actuator and link, the other joints locked:
the joint is the single electric joint (``plants.electric``, its actuator parameters) with the
link inertia it sees in the chain, M_ii(q) [kg m^2], and no gravity spring (the margins method
leaves the gravity compensation out of the loop, ``jointlab.tune.electric``). The loop is
linearised in motion (``tune.electric.array_matrices``) and broken at the current set point
(``tune.electric.lltc_loop_at``, k_d = 0: the LLTC alone, as in gravity hold). M_ii varies
with the configuration; the gains must meet the margins at both ends of its range over random
configurations inside the limits (``inertia_range``).

The search: kp on a geometric grid, ki = kp / TI_S (the elbow's tuned ratio 20 1/s), kdt on
a grid; of the gains that meet GM >= ``GM_MIN_DB`` and PM >= ``PM_MIN_DEG`` at both inertias,
the one with the highest kp (the most loop gain at low frequency, where torque tracking and
the hold against disturbances live), then the largest phase margin, is taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jointlab.control.lltc import (
    DEFAULT_KDT_AS_PER_NM,
    DEFAULT_KFF_A_PER_NM,
    DEFAULT_KI_A_PER_NMS,
    DEFAULT_KP_A_PER_NM,
    PITorqueLoop,
)
from jointlab.errors import JointlabError
from jointlab.margins import siso_margins
from jointlab.plants.electric import P_JL, P_MGL, P_NSUB, ElectricJointParams

#: required margins of every joint's torque loop (the others locked)
GM_MIN_DB = 6.0
PM_MIN_DEG = 45.0
#: the elbow's tuned integral time kp / ki [s]
TI_S = DEFAULT_KP_A_PER_NM / DEFAULT_KI_A_PER_NMS
#: search grids in the joint's own torque units: kp (N k_t) [-] and kdt (N k_t) [s]; kp up
#: to the tuned elbow's loop gain (the light distal links' margins do not bound kp: their
#: sensed torque is J_l / (J_m + J_l) of the motor's below the gear mode, so the loop gain is
#: small there; what bounds it is the sensor noise through kp, as for the elbow)
KP_MAX = DEFAULT_KP_A_PER_NM / DEFAULT_KFF_A_PER_NM
KP_GRID = np.geomspace(0.01, KP_MAX, 45)
#: a closed-loop pole within this of |z| = 1 is neutral (the link angle: no gravity spring in
#: the loop, so a pole at z = 1 that central differences put within ~1e-9 of it)
NEUTRAL = 1e-6
KDT_GRID = np.concatenate([[0.0], np.geomspace(1e-4, 5e-2, 19)])


@dataclass(frozen=True)
class LoopDesign:
    """One joint's LLTC gains kp [A/(N m)], ki [A/(N m s)], kdt [A s/(N m)] and the worst
    margins over its inertia range: gain [dB], phase [deg], crossover [Hz]."""

    kp: float
    ki: float
    kdt: float
    gm_db: float
    pm_deg: float
    crossover_hz: float


def joint_array(params: ElectricJointParams, inertia_kgm2: float) -> np.ndarray:
    """The single-joint parameter array with link inertia ``inertia_kgm2`` [kg m^2], no
    gravity, and enough sub-steps for its gear mode (omega h <= 0.5)."""
    p = params.to_array()
    p[P_JL], p[P_MGL] = inertia_kgm2, 0.0
    w = math.sqrt(params.gear_stiffness_nm_per_rad * (1.0 / params.motor_inertia_out_kgm2
                                                      + 1.0 / inertia_kgm2))
    p[P_NSUB] = max(params.n_sub, math.ceil(w * params.dt / 0.5))
    return p


def margins(params: ElectricJointParams, inertia_kgm2: float, loop: PITorqueLoop,
            k_d: float = 0.0) -> tuple[float, float, float]:
    """(gain margin [dB], phase margin [deg], crossover [Hz]) of the joint's torque loop with
    link inertia ``inertia_kgm2`` [kg m^2] under ``loop`` at active damping k_d [N m s/rad]."""
    from jointlab.tune.electric import array_matrices, lltc_loop_at
    A, B = array_matrices(joint_array(params, inertia_kgm2))
    AL, bL, cL = lltc_loop_at(A, B, loop, k_d, 0.0, params.dt)
    if not np.all(np.abs(np.linalg.eigvals(AL - np.outer(bL, cL))) < 1.0 + NEUTRAL):
        return -math.inf, -math.inf, math.nan
    return siso_margins(AL, bL, cL, params.dt)


def loop_of(params: ElectricJointParams, kp: float, ki: float, kdt: float) -> PITorqueLoop:
    """The joint's LLTC with these gains, its feed-forward 1 / (N k_t) and current limit."""
    return PITorqueLoop(kp=kp, ki=ki, i_max=params.current_max_a, dt=params.dt,
                        k_ff=1.0 / params.torque_per_amp_nm_per_a, kdt=kdt)


def worst_margins(params: ElectricJointParams, inertias: tuple[float, float],
                  loop: PITorqueLoop) -> tuple[float, float, float]:
    """The smallest gain and phase margins over the inertia range and the crossover of the
    smaller phase margin."""
    ms = [margins(params, j, loop) for j in inertias]
    worst = min(ms, key=lambda m: m[1])
    return min(m[0] for m in ms), worst[1], worst[2]


def design_lltc(params: ElectricJointParams, inertias: tuple[float, float]) -> LoopDesign:
    """The LLTC gains with the highest kp that meet GM >= 6 dB and PM >= 45 deg at both
    link inertias [kg m^2] (see the module docstring)."""
    s = params.torque_per_amp_nm_per_a  # N k_t [N m/A]: grids are in the joint's torque units
    best: LoopDesign | None = None
    for kp_t in KP_GRID:
        for kdt_t in KDT_GRID:
            kp, kdt = kp_t / s, kdt_t / s
            gm, pm, hz = worst_margins(params, inertias, loop_of(params, kp, kp / TI_S, kdt))
            if gm >= GM_MIN_DB and pm >= PM_MIN_DEG and (
                    best is None or (kp, pm) > (best.kp, best.pm_deg)):
                best = LoopDesign(kp, kp / TI_S, kdt, gm, pm, hz)
    if best is None:
        raise JointlabError(f"no LLTC gains on the grid give GM >= {GM_MIN_DB:g} dB and PM >= "
                            f"{PM_MIN_DEG:g} deg for link inertias {inertias} kg m^2")
    return best


def elbow_scaled(params: ElectricJointParams) -> PITorqueLoop:
    """The elbow's tuned LLTC scaled by (N k_t)_elbow / (N k_t): the same loop gain in N m
    (what every joint had before the per-joint design)."""
    s = DEFAULT_KFF_A_PER_NM * params.torque_per_amp_nm_per_a
    return loop_of(params, DEFAULT_KP_A_PER_NM / s, DEFAULT_KI_A_PER_NMS / s,
                   DEFAULT_KDT_AS_PER_NM / s)


def inertia_range(urdf_text: str, n: int = 200, seed: int = 0, margin: float = 0.15
                  ) -> list[tuple[float, float]]:
    """Per joint (URDF order of the movable joints): (min, max) of M_ii(q) [kg m^2] over n
    random configurations uniform inside the limits less ``margin`` of the range at each
    end (Pinocchio on the URDF text)."""
    import pinocchio as pin
    model = pin.buildModelFromXML(urdf_text)
    data = model.createData()
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    m = margin * (hi - lo)
    qs = np.random.default_rng(seed).uniform(lo + m, hi - m, size=(n, model.nq))
    d = np.array([np.diag(pin.crba(model, data, q)) for q in qs])
    return [(float(d[:, i].min()), float(d[:, i].max())) for i in range(model.nv)]


__all__ = ["GM_MIN_DB", "PM_MIN_DEG", "LoopDesign", "design_lltc", "elbow_scaled",
           "inertia_range", "margins", "worst_margins"]
