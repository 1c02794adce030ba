"""A physical model of the Sarcos hip pitch joint (paper 000): plant ``hydraulic-physical``.

Valve current -> spool (second order, rated-current saturation) -> four metering edges
(turbulent orifice Q = K_v x sqrt(dp), laminar near dp = 0, small null underlap) -> two
chambers (effective bulk modulus, volumes with dead/hose volume, cross-piston leakage,
pressures kept positive) -> cylinder force p_a A_a - p_b A_b -> two-radius linkage (stroke
L(theta), moment arm a(theta) = dL/dtheta) -> load cell (rigid, measures a F) -> limb
(inertia, gravity -M g l sin theta, viscous friction, stiff lightly damped hard stops).

State x = [theta, theta_dot, p_a, p_b, s, s_dot, v_a, v_b]: rad, rad/s, absolute Pa, spool
position as a fraction of rated opening [-] and its rate [1/s], and the oil volume delivered
into each side since reset, counted at the reference density [m^3] (for the mass checks).

Integration: classical RK4, ``N_SUB`` = 10 fixed sub-steps of 100 us in each 1 ms period
(the plant option ``substep_scale`` multiplies them: every experiment's metrics agree within
1 % at 4x, docs/convergence.md),
compiled with numba. The stiffest eigenvalues over the working envelope (valve 250 Hz:
|lambda| = 1.6e3 1/s; a chamber near return pressure with the spool wide open: up to 6e3 1/s;
the hard stop: 485 rad/s) give h |lambda| < 0.6, well inside RK4's stability region (2.78 on
the real axis, 2.83 on the imaginary), and 4th order keeps the error at ~1e-10 rad against
``solve_ivp`` (Radau, rtol 1e-10) away from contact, ~1e-6 rad through a stop impact (the
contact force is only C0 at first touch). An implicit scheme would need a Newton solve per
sub-step and pays only when h |lambda| >> 1, which the oil column here never reaches.
Why each parameter has its value: docs/hydraulic_physical.md.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from jointlab.convergence import SUBSTEP_OPTION
from jointlab.errors import JointlabError
from jointlab.plants import PlantSpec, register_plant
from jointlab.plants.base import HydraulicPlant
from jointlab.plants.hydraulic_paper import (
    PAPER_THETA_OP,
    SCALE_OPTIONS,
)
from jointlab.plants.hydraulic_physical_params import HydraulicPhysicalParams
from jointlab.sensing import SENSING_OPTION, choose
from jointlab.signals import JointState

if TYPE_CHECKING:
    import control

from jointlab.plants.hydraulic_physical_kernel import (
    _PAPER,
    N_AUX,
    N_STATE,
    N_SUB,
    STATE_NAMES,
    _physical_step,
    _rhs,
    joint_torque,
    rhs,
)
from jointlab.plants.hydraulic_physical_linear import (
    _held,
    _linear_matrices_cached,
    _paper_form_cached,
    _zoh,
    calibrated,
    linear_continuous,
    operating_point,
    paper_form,
    steady_state,
)


# -- the plant --------------------------------------------------------------------------------
class HydraulicPhysical(HydraulicPlant):
    """The hip joint built from physics (registry ``hydraulic-physical``).

    ``u`` is in the paper controller's valve units: the valve current is
    ``u * current_per_unit_a`` (0.918 uA per unit by default), saturating at the rated current
    (15 mA, about 16 300 units). The measured torque is the load cell's a(theta) F.
    """

    name = "hydraulic-physical"
    model_form = "continuous"
    command_name = "valve command [controller units]"

    def __init__(self, params: HydraulicPhysicalParams | None = None, n_sub: int = N_SUB) -> None:
        super().__init__()
        self.params = params if params is not None else HydraulicPhysicalParams()
        if not (isinstance(n_sub, int) and 1 <= n_sub <= 10000):
            raise JointlabError(f"n_sub={n_sub!r} must be an integer in [1, 10000]")
        self.dt = self.params.dt
        self.n_sub = n_sub
        self._packed = self.params.packed()
        self._x = steady_state(self.params, 0.0, 0.0)
        self._aux = np.zeros(N_AUX)
        self._k = np.empty((5, N_STATE))  # the RK4 stages' scratch
        self._current = 0.0

    # -- state --------------------------------------------------------------------------
    def reset(self, theta: float = 0.0, theta_dot: float = 0.0, tau: float | None = None,
              seed: int | None = None) -> JointState:
        """At theta [rad] moving at theta_dot [rad/s] with load-cell torque tau [N m]
        (None: the holding torque M g l sin theta); chamber pressures and spool are those that
        hold tau at rest (valve flow = leakage)."""
        theta, theta_dot, tau = self._initial(theta, theta_dot, tau, seed)
        p = self.params
        lo, hi = p.stop_lower_rad - p.stroke_margin_rad, p.stop_upper_rad + p.stroke_margin_rad
        if not lo < theta < hi:
            raise JointlabError(f"initial theta={theta!r} is outside the cylinder's stroke; "
                                f"allowed ({lo:g}, {hi:g}) rad")
        self._x = steady_state(p, float(theta), float(tau))
        self._x[1] = float(theta_dot)
        self._current = float(self._x[4] * p.rated_current_a)
        _rhs(self._x, self._current, 0.0, self._packed, np.zeros(N_STATE), self._aux)
        return self.measure()

    def step(self, u: float, tau_ext: float = 0.0) -> JointState:
        """One period dt with valve command u [controller units] held and tau_ext [N m]."""
        if not (math.isfinite(u) and math.isfinite(tau_ext)):
            raise JointlabError(f"valve command u={u!r} and tau_ext={tau_ext!r} must be finite")
        self._current = _physical_step(self._x, float(u), float(tau_ext), self._packed,
                                       self.params.current_per_unit_a, self.n_sub,
                                       self.dt / self.n_sub, self._aux, self._k)
        return self.measure()

    def true_state(self) -> JointState:
        x = self._x
        return JointState(float(x[0]), float(x[1]), float(self._aux[4]))

    def state_vector(self) -> np.ndarray:
        """A copy of the full state (see module doc for its entries and units)."""
        return self._x.copy()

    def gravity_torque(self, theta: float) -> float:
        """-M g l sin(theta) [N m]."""
        return -self.params.mgl_nm * math.sin(theta)

    def safe_command(self) -> float:
        """u = 0: zero current, the spool spring-centred. Only the null (underlap) leakage and
        the piston leakage flow: the trapped oil holds the limb as a stiff spring while the
        torque leaks away (about 18 1/s), so the limb then sinks slowly under its weight."""
        return 0.0

    def command_limits(self) -> tuple[float, float]:
        """The valve current saturates at the rated current: u in +-rated_current_a /
        current_per_unit_a [controller units]."""
        u = self.params.rated_current_a / self.params.current_per_unit_a
        return (-u, u)

    def signals(self) -> dict[str, float]:
        """Chamber pressures [Pa], spool opening [fraction of rated], valve current [A],
        flows into each side and the cross-piston leakage [m^3/s], cylinder force [N],
        moment arm [m], mean hard-stop torque over the last period [N m]."""
        x, (ts, qa, qb, ql, _tau, arm, force) = self._x, self._aux.tolist()
        return {"p_a_pa": max(float(x[2]), 0.0), "p_b_pa": max(float(x[3]), 0.0),
                "spool_frac": float(x[4]), "valve_current_a": self._current,
                "q_a_m3_per_s": qa, "q_b_m3_per_s": qb, "leak_m3_per_s": ql,
                "cylinder_force_n": force, "moment_arm_m": arm, "tau_stop_nm": ts}

    # -- models the controllers and experiments ask for -----------------------------------
    def paper_form(self, theta_op: float | None = None, continuous: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
        """This plant reduced to the paper's A, B (B in model valve units); see ``paper_form``."""
        th = PAPER_THETA_OP if theta_op is None else float(theta_op)
        if continuous:
            return _paper_form_cached(self.params, th)
        return paper_form(self.params, th)

    def torque_servo_dc_gain(self, k_torque: float, theta: float | None = None) -> float:
        """Steady-state tau / tau_des of the P torque servo u = k_torque (tau_des - tau) with the
        limb held still at theta (default 0.5 rad) holding its weight [-]: the valve command
        that holds tau against leakage is u_hold, so tau_des = tau + u_hold / k_torque. It
        varies with theta as the moment arm does (0.93 at 0.5 rad, 0.85 at 1.2 rad)."""
        from jointlab.errors import check_range

        k = check_range("k_torque", k_torque, 0.0, 1e5, lo_open=True)
        th = PAPER_THETA_OP if theta is None else float(theta)
        x, i_hold = operating_point(self.params, th)
        tau = joint_torque(self.params, x)
        if abs(tau) < 1e-9:
            x, i_hold = _held(self.params, th, 1.0)
            tau = 1.0
        return float(tau / (tau + i_hold / self.params.current_per_unit_a / k))

    @property
    def valve_ratio(self) -> float:
        """Model valve units per controller unit [-]: the paper's, with which this plant
        reduces itself to the paper's form (``paper_form``)."""
        return _PAPER.valve_ratio

    def stops(self) -> tuple[float, float]:
        """The hard stops [rad]."""
        return self.params.stop_lower_rad, self.params.stop_upper_rad

    @property
    def inertia_kgm2(self) -> float:
        """The limb's inertia [kg m^2] (the params')."""
        return self.params.inertia_kgm2

    def k_od_cancel(self) -> float:
        """K_od that cancels the velocity term of the torque dynamics at 0.5 rad
        [controller units per rad/s]: a^2 d3 / (a k per controller unit)."""
        a, b = self.paper_form(continuous=True)
        return float(-a[2, 1] / (b[2] * _PAPER.valve_ratio))

    def linear_matrices(self, theta_op: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of ``linearize``: the paper-form reduction at theta_op [rad] (default 0.5),
        ZOH at dt, B (3, 1) in controller valve units."""
        th = PAPER_THETA_OP if theta_op is None else float(theta_op)
        ad, bd = _linear_matrices_cached(self.params, th, math.copysign(1.0, th), self.dt)
        return ad.copy(), bd.copy()

    def linearize(self, theta_op: float | None = None, full: bool = False
                  ) -> control.StateSpace:
        """Discrete linear model at rest at theta_op [rad] (default 0.5) holding the limb's
        weight, ZOH at dt, input u [controller units], outputs [theta, theta_dot, tau].

        Default: the paper-form reduction (states = outputs, as the paper plants give, so
        code that takes C = I works). ``full=True``: all six states [theta, theta_dot,
        p_a MPa, p_b MPa, spool, spool rate], with the valve and chamber dynamics."""
        import control

        th = PAPER_THETA_OP if theta_op is None else float(theta_op)
        names = {"outputs": ["theta", "theta_dot", "tau"], "inputs": ["u"]}
        if not full:
            ad, bd = self.linear_matrices(th)
            return control.ss(ad, bd, np.eye(3), np.zeros((3, 1)), self.dt,
                              states=["theta", "theta_dot", "tau"], **names)
        a, b, c = linear_continuous(self.params, th)
        ad, bd = _zoh(a, b, self.dt)
        return control.ss(ad, bd, c, np.zeros((3, 1)), self.dt, states=list(STATE_NAMES),
                          **names)


def _factory(mass_scale: float = 1.0, leakage_scale: float = 1.0,
             valve_gain_scale: float = 1.0, sensing: str = "realistic",
             substep_scale: int = 1) -> HydraulicPhysical:
    p = HydraulicPhysicalParams().scaled(mass_scale=mass_scale, leakage_scale=leakage_scale,
                                         valve_gain_scale=valve_gain_scale)
    if sensing != "realistic":
        p = replace(p, sensing=choose(sensing, p.sensing))
    return HydraulicPhysical(p, n_sub=N_SUB * int(SUBSTEP_OPTION.parse(substep_scale)))


register_plant(PlantSpec(
    "hydraulic-physical", "hydraulic", _factory, (*SCALE_OPTIONS, SENSING_OPTION,
                                                 SUBSTEP_OPTION),
    "physical model: Moog valve, chambers, leakage, linkage a(theta), load cell, hard stop"))

__all__ = ["HydraulicPhysical", "calibrated", "linear_continuous", "paper_form", "rhs",
           "steady_state"]
