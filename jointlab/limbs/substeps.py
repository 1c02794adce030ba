"""The limb's sub-step rule: how many MuJoCo sub-steps per period an electric joint needs
(``substep_need``, from its fast rates ``substep_rates``), bounded by ``MIN_SUBSTEPS`` and
``MAX_SUBSTEPS`` (``jointlab.limbs.chain.LimbPlant`` applies it; docs/convergence.md).
"""

from __future__ import annotations

import math

import numpy as np

from jointlab.plants import electric as el

#: fewest MuJoCo sub-steps per period (the single electric joint's n_sub), and the most
#: (the rule's times ``substep_scale``)
MIN_SUBSTEPS = 4
MAX_SUBSTEPS = 1000
#: the sub-step rule (``substep_need``): h r <= GEAR_OMEGA_H for the gear modes and the
#: link-side damping rates of ``substep_rates``, h r <= MOTOR_RATE_H for the motor side's
#: (explicit Euler's stability with margin; the motor's friction slope near zero speed is
#: steep but its error there stays below the 1 % of the convergence check: docs/convergence.md)
GEAR_OMEGA_H = 0.1
MOTOR_RATE_H = 1.0


def substep_rates(p: list[float] | np.ndarray, inertia_kgm2: float) -> tuple[float, float, float]:
    """The fast rates of one electric joint (parameter array p, link inertia J [kg m^2]: its
    own, 1 / (M^-1)_ii, the link free to move the rest of the chain) that the sub-step rule
    resolves: the gear mode sqrt(k (1/J_m + 1/J)) [rad/s]; the motor side's damping rate
    (B_M + D) / J_m [1/s] (explicit; with the tanh Coulomb term, + C_M / W_S: the motor
    friction at its steepest; the stick-slip term is implicit and adds none); the
    link side's linear damping rate (B_L + D) / J [1/s] (the link friction's steep part near
    zero speed, C_L / W_S, is implicit where ``_implicit_damping`` says: it is left out)."""
    jm = p[el.P_JM]
    gear = math.sqrt(p[el.P_K] * (1.0 / jm + 1.0 / inertia_kgm2))
    slope = 0.0 if p[el.P_SS] != 0.0 else p[el.P_CM] / p[el.P_WS]
    motor = (p[el.P_BM] + slope + p[el.P_D]) / jm
    link = (p[el.P_BL] + p[el.P_D]) / inertia_kgm2
    return gear, motor, link


def substep_need(p: list[float] | np.ndarray, inertia_kgm2: float, dt: float
                 ) -> tuple[int, str]:
    """The sub-steps per period dt [s] that one electric joint needs (``substep_rates`` at
    link inertia J [kg m^2]: h r <= GEAR_OMEGA_H for the gear mode and the link's damping
    rate, h r <= MOTOR_RATE_H for the motor's) and which rate sets it, in words."""
    gear, motor, link = substep_rates(p, inertia_kgm2)
    cands = ((math.ceil(gear * dt / GEAR_OMEGA_H - 1e-9), f"gear mode {gear:.0f} rad/s "
              f"(omega h <= {GEAR_OMEGA_H:g})"),
             (math.ceil(link * dt / GEAR_OMEGA_H - 1e-9), f"link damping rate {link:.0f} "
              f"1/s (rate h <= {GEAR_OMEGA_H:g})"),
             (math.ceil(motor * dt / MOTOR_RATE_H - 1e-9), f"motor damping rate {motor:.0f} "
              f"1/s (rate h <= {MOTOR_RATE_H:g})"))
    return max(cands, key=lambda c: c[0])
