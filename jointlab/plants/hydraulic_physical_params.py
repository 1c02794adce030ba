"""Parameters of the physical Sarcos hip model (paper 000): valve, chambers, linkage, limb.

Every field is SI and documented with its source in ``docs/hydraulic_physical.md``. Three
parameters are not in the paper and are *calibrated* so that the plant's linearization at
theta = 0.5 rad reproduces the paper's identified A and B (``calibrated``):

* ``bulk_modulus_pa``: the effective bulk modulus, from a^2 d3 (the oil-column stiffness);
* ``piston_leakage_m3_per_s_pa``: the laminar leakage across the piston, from d2;
* ``current_per_unit_a``: valve current per controller valve unit, from a k and the
  controller/model valve ratio (so the paper's gains K_torque = 90, K_od = 1700 apply).

The limb (inertia, M g l, viscous friction) is read off A exactly as for the paper plants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from jointlab.errors import JointlabError, check_range
from jointlab.plants.hydraulic_paper import (
    PAPER_STOP_RAD,
    SARCOS_SENSING,
    SCALE_RANGES,
    HydraulicPaperParams,
)
from jointlab.sensing import SensingParams

PSI_PA = 6894.757293168
#: one US gallon per minute [m^3/s].
GPM_M3_PER_S = 3.785411784e-3 / 60.0
#: supply pressure, 3000 psi gauge (paper Sec. II) [Pa].
SUPPLY_GAUGE_PA = 3000.0 * PSI_PA
#: atmospheric pressure [Pa]; the state holds absolute pressures.
ATM_PA = 101325.0
#: the paper's printed piston and rod diameters [m] (read by us as a factor-of-ten slip).
PAPER_PISTON_DIAMETER_M = 158.75e-3
PAPER_ROD_DIAMETER_M = 95.25e-3

_LIMB = HydraulicPaperParams.from_paper()
#: the three parameters ``hydraulic_physical_linear.calibrated()`` solves for with the defaults
#: below (a test re-derives them): effective bulk modulus [Pa], piston leakage
#: [m^3/(s Pa)], valve current per controller unit [A].
CALIBRATED_BULK_MODULUS_PA = 2.59726e8
CALIBRATED_PISTON_LEAKAGE = 4.17099e-13
CALIBRATED_CURRENT_PER_UNIT_A = 8.80599e-7

# indices of the packed parameter vector the numba kernel reads
(K_R1, K_R2, K_GAMMA0, K_AA, K_AB, K_LLO, K_LHI, K_VA0, K_VB0, K_BETA, K_PC, K_PS, K_PR,
 K_KV, K_SU, K_DPL, K_CL, K_WV, K_ZV, K_IRATED, K_INERTIA, K_MGL, K_B, K_STOPLO, K_STOPHI,
 K_KSTOP, K_CSTOP, K_PREF, K_COULOMB, N_PACKED) = range(30)


@dataclass(frozen=True)
class HydraulicPhysicalParams:
    """Physical parameters of the hip pitch joint (SI units).

    Actuator: piston_diameter_m, rod_diameter_m [m]; through_rod: rod on both sides (equal
    areas) if True, else a single rod on the b side.
    Linkage: base_radius_m (cylinder base pin to joint axis, on the pelvis), arm_radius_m (rod
    end pin to joint axis, on the thigh) [m]; gamma0_rad: angle between the two radii at
    theta = 0 [rad], gamma = gamma0 + theta; stroke_margin_rad: cylinder end clearance beyond
    each joint stop [rad of joint travel].
    Oil: dead_volume_a_m3 / dead_volume_b_m3: hose, manifold and port volume of each side at
    the cylinder's end of stroke [m^3]; bulk_modulus_pa: effective bulk modulus [Pa];
    cavitation_pressure_pa: absolute pressure below which entrained air makes the oil soft
    (beta -> 0 as p -> 0) [Pa]; reference_pressure_pa: density reference for oil volume [Pa].
    Supply: supply_pressure_pa, return_pressure_pa (absolute) [Pa].
    Valve (Moog 30 series): rated_flow_m3_per_s at rated_drop_pa total valve drop and rated
    current; rated_current_a [A]; current_per_unit_a [A per controller valve unit];
    valve_bandwidth_hz, valve_damping [-]: second-order spool dynamics; null_underlap [-]:
    spool underlap as a fraction of rated opening (null leakage); laminar_dp_pa: below this
    drop a metering edge is laminar [Pa].
    Leakage: piston_leakage_m3_per_s_pa: laminar cross-piston leakage [m^3/(s Pa)].
    Limb: inertia_kgm2, mgl_nm, viscous_nms_per_rad (defaults read off the paper's A as for
    the paper plants), coulomb_nm (joint friction), stops.
    Sensors: sensing, the Sarcos joint's (``hydraulic_paper.SARCOS_SENSING``: angle counts,
    load-cell noise and resolution, one-period delay; values and sources there).
    """

    piston_diameter_m: float = PAPER_PISTON_DIAMETER_M / 10.0
    rod_diameter_m: float = PAPER_ROD_DIAMETER_M / 10.0
    through_rod: bool = True
    base_radius_m: float = 0.30
    arm_radius_m: float = 0.09
    gamma0_rad: float = 1.10
    stroke_margin_rad: float = 0.03
    dead_volume_a_m3: float = 5.0e-6
    dead_volume_b_m3: float = 5.0e-6
    bulk_modulus_pa: float = CALIBRATED_BULK_MODULUS_PA
    cavitation_pressure_pa: float = 2.0e5
    reference_pressure_pa: float = 1.0e7
    supply_pressure_pa: float = SUPPLY_GAUGE_PA + ATM_PA
    return_pressure_pa: float = 3.0e5 + ATM_PA
    rated_flow_m3_per_s: float = GPM_M3_PER_S
    rated_drop_pa: float = 1000.0 * PSI_PA
    rated_current_a: float = 0.015
    current_per_unit_a: float = CALIBRATED_CURRENT_PER_UNIT_A
    valve_bandwidth_hz: float = 250.0
    valve_damping: float = 0.7
    null_underlap: float = 0.03
    laminar_dp_pa: float = 2.0e5
    piston_leakage_m3_per_s_pa: float = CALIBRATED_PISTON_LEAKAGE
    inertia_kgm2: float = _LIMB.inertia_kgm2
    mgl_nm: float = _LIMB.mgl_nm
    viscous_nms_per_rad: float = _LIMB.viscous_nms_per_rad
    coulomb_nm: float = 0.0
    stop_lower_rad: float = PAPER_STOP_RAD
    stop_upper_rad: float = 1.8
    stop_stiffness_nm_per_rad: float = 1.0e6
    stop_damping_nms_per_rad: float = 400.0
    dt: float = 1e-3
    sensing: SensingParams = SARCOS_SENSING

    def __post_init__(self) -> None:
        c = check_range
        c("piston_diameter_m", self.piston_diameter_m, 1e-3, 0.5)
        c("rod_diameter_m", self.rod_diameter_m, 0.0, self.piston_diameter_m, hi_open=True)
        c("base_radius_m", self.base_radius_m, 1e-3, 2.0)
        c("arm_radius_m", self.arm_radius_m, 1e-3, self.base_radius_m, hi_open=True)
        c("gamma0_rad", self.gamma0_rad, 0.0, math.pi)
        c("stroke_margin_rad", self.stroke_margin_rad, 0.0, 0.5)
        c("dead_volume_a_m3", self.dead_volume_a_m3, 1e-8, 1e-2)
        c("dead_volume_b_m3", self.dead_volume_b_m3, 1e-8, 1e-2)
        c("bulk_modulus_pa", self.bulk_modulus_pa, 1e6, 1e10)
        c("cavitation_pressure_pa", self.cavitation_pressure_pa, 0.0, 1e6)
        c("supply_pressure_pa", self.supply_pressure_pa, 1e5, 1e8)
        c("return_pressure_pa", self.return_pressure_pa, 0.0, self.supply_pressure_pa,
          hi_open=True)
        c("rated_flow_m3_per_s", self.rated_flow_m3_per_s, 0.0, 1.0, lo_open=True)
        c("rated_drop_pa", self.rated_drop_pa, 1e4, 1e8)
        c("rated_current_a", self.rated_current_a, 0.0, 10.0, lo_open=True)
        c("current_per_unit_a", self.current_per_unit_a, 0.0, 1.0, lo_open=True)
        c("valve_bandwidth_hz", self.valve_bandwidth_hz, 10.0, 2000.0)
        c("valve_damping", self.valve_damping, 0.05, 5.0)
        c("null_underlap", self.null_underlap, 0.0, 0.5)
        c("laminar_dp_pa", self.laminar_dp_pa, 1.0, 1e7)
        c("piston_leakage_m3_per_s_pa", self.piston_leakage_m3_per_s_pa, 0.0, 1e-8)
        c("inertia_kgm2", self.inertia_kgm2, 0.0, 1e4, lo_open=True)
        c("mgl_nm", self.mgl_nm, 0.0, 1e5)
        c("viscous_nms_per_rad", self.viscous_nms_per_rad, 0.0, 1e5)
        c("coulomb_nm", self.coulomb_nm, 0.0, 1e4)
        c("stop_stiffness_nm_per_rad", self.stop_stiffness_nm_per_rad, 0.0, 1e9)
        c("stop_damping_nms_per_rad", self.stop_damping_nms_per_rad, 0.0, 1e7)
        c("dt", self.dt, 0.0, 0.1, lo_open=True)
        if not self.stop_lower_rad < self.stop_upper_rad:
            raise JointlabError("stop_lower_rad must be below stop_upper_rad")
        lo = self.gamma0_rad + self.stop_lower_rad - self.stroke_margin_rad
        hi = self.gamma0_rad + self.stop_upper_rad + self.stroke_margin_rad
        if not (0.0 < lo and hi < math.pi):
            raise JointlabError(
                f"gamma0_rad={self.gamma0_rad!r}: the linkage angle gamma0 + theta must stay "
                f"in (0, pi) over the stops; allowed ({-self.stop_lower_rad:.3f}, "
                f"{math.pi - self.stop_upper_rad:.3f}) less the stroke margin")

    # -- geometry ------------------------------------------------------------------------
    @property
    def area_a_m2(self) -> float:
        """Piston area on side a (extends the cylinder) [m^2]."""
        d = self.rod_diameter_m if self.through_rod else 0.0
        return math.pi / 4.0 * (self.piston_diameter_m ** 2 - d ** 2)

    @property
    def area_b_m2(self) -> float:
        """Annulus area on side b (retracts the cylinder) [m^2]."""
        return math.pi / 4.0 * (self.piston_diameter_m ** 2 - self.rod_diameter_m ** 2)

    def length_m(self, theta: float) -> float:
        """Pin-to-pin cylinder length at joint angle theta [m]."""
        g = self.gamma0_rad + theta
        r1, r2 = self.base_radius_m, self.arm_radius_m
        return math.sqrt(r1 * r1 + r2 * r2 - 2.0 * r1 * r2 * math.cos(g))

    def moment_arm_m(self, theta: float) -> float:
        """a(theta) = dL/dtheta [m]: joint torque per cylinder force."""
        g = self.gamma0_rad + theta
        return self.base_radius_m * self.arm_radius_m * math.sin(g) / self.length_m(theta)

    @property
    def stroke_limits_m(self) -> tuple[float, float]:
        """Cylinder lengths at the two ends of stroke [m]."""
        m = self.stroke_margin_rad
        return (self.length_m(self.stop_lower_rad - m), self.length_m(self.stop_upper_rad + m))

    def volumes_m3(self, theta: float) -> tuple[float, float]:
        """Oil volumes of sides a and b at theta [m^3] (dead volume included)."""
        lo, hi = self.stroke_limits_m  # side a grows as the cylinder extends
        ln = self.length_m(theta)
        return (self.dead_volume_a_m3 + self.area_a_m2 * (ln - lo),
                self.dead_volume_b_m3 + self.area_b_m2 * (hi - ln))

    @property
    def valve_coefficient(self) -> float:
        """K_v [m^3/(s sqrt(Pa))]: flow of one fully open (rated) metering edge per sqrt(drop);
        rated flow is through two edges in series, half the rated drop each."""
        return self.rated_flow_m3_per_s / math.sqrt(self.rated_drop_pa / 2.0)

    @property
    def units_at_rated_current(self) -> float:
        """Controller valve units that reach the rated current (the saturation) [-]."""
        return self.rated_current_a / self.current_per_unit_a

    # -- variants ------------------------------------------------------------------------
    def scaled(self, mass_scale: float = 1.0, leakage_scale: float = 1.0,
               valve_gain_scale: float = 1.0) -> HydraulicPhysicalParams:
        """A perturbed joint: mass scales inertia and M g l (friction kept); leakage scales the
        piston leakage and the valve's null underlap; valve gain scales the rated flow."""
        for n, v in (("mass_scale", mass_scale), ("leakage_scale", leakage_scale),
                     ("valve_gain_scale", valve_gain_scale)):
            check_range(n, v, *SCALE_RANGES[n])
        return replace(self, inertia_kgm2=self.inertia_kgm2 * mass_scale,
                       mgl_nm=self.mgl_nm * mass_scale,
                       piston_leakage_m3_per_s_pa=self.piston_leakage_m3_per_s_pa * leakage_scale,
                       null_underlap=self.null_underlap * leakage_scale,
                       rated_flow_m3_per_s=self.rated_flow_m3_per_s * valve_gain_scale)

    def packed(self) -> np.ndarray:
        """The float vector the integration kernel reads (indices K_*)."""
        v = np.zeros(N_PACKED)
        lo, hi = self.stroke_limits_m
        v[K_R1], v[K_R2], v[K_GAMMA0] = self.base_radius_m, self.arm_radius_m, self.gamma0_rad
        v[K_AA], v[K_AB], v[K_LLO], v[K_LHI] = self.area_a_m2, self.area_b_m2, lo, hi
        v[K_VA0], v[K_VB0] = self.dead_volume_a_m3, self.dead_volume_b_m3
        v[K_BETA], v[K_PC] = self.bulk_modulus_pa, self.cavitation_pressure_pa
        v[K_PS], v[K_PR] = self.supply_pressure_pa, self.return_pressure_pa
        v[K_KV], v[K_SU], v[K_DPL] = self.valve_coefficient, self.null_underlap, self.laminar_dp_pa
        v[K_CL] = self.piston_leakage_m3_per_s_pa
        v[K_WV], v[K_ZV] = 2.0 * math.pi * self.valve_bandwidth_hz, self.valve_damping
        v[K_IRATED] = self.rated_current_a
        v[K_INERTIA], v[K_MGL], v[K_B] = self.inertia_kgm2, self.mgl_nm, self.viscous_nms_per_rad
        v[K_COULOMB] = self.coulomb_nm
        v[K_STOPLO], v[K_STOPHI] = self.stop_lower_rad, self.stop_upper_rad
        v[K_KSTOP], v[K_CSTOP] = self.stop_stiffness_nm_per_rad, self.stop_damping_nms_per_rad
        v[K_PREF] = self.reference_pressure_pa
        return v


__all__ = ["ATM_PA", "GPM_M3_PER_S", "PSI_PA", "SUPPLY_GAUGE_PA", "HydraulicPhysicalParams"]
