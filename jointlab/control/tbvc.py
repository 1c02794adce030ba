"""Active damping and Torque-Based Velocity Control (paper 001, Secs. 2.1-3, Fig. 2).

* ``ActiveDamping(k_d)``: torque law -k_d omega_act [N m] (sum it with gravity and tau_des).
* ``TBVC(gravity, loop, mode, kd_max, omega_eps)``: a Controller. Inputs per period: the
  desired velocity omega_des = ref.theta_dot [rad/s] and desired torque tau_des = ref.tau_ff
  [N m] (its magnitude; the sign follows omega_des). tau_set = tau_gm + tau_des;
  k_d = |tau_set - tau_act| / |omega_des| (mode 'proposed', Eq. 3) or |tau_des| / |omega_des|
  ('naive', Eq. 2), capped at kd_max; tau_ref = tau_set - k_d omega_act; the k_d-adaptive PI
  loop turns tau_ref - tau_act into the current set point. omega_des = 0 gives k_d = kd_max
  and tau_des 0: gravity compensation with the strongest damping.

The arithmetic is ``tbvc_update`` over an explicit state (``TBVCState``) and a parameter
vector (``TBVC.vector``): ``TBVC.update(state, meas, ref) -> (state, command)`` is the pure
form, ``reset`` / ``step`` the object-owned one, and the compiled loop calls ``tbvc_update``.
A model error of the gravity compensation is ``GravityCompensation(model.scaled(1 + e))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from jointlab.control import laws
from jointlab.control.base import HoldsState, TorqueLaw
from jointlab.control.laws import tbvc_step, torque_rate_step
from jointlab.control.lltc import PITorqueLoop
from jointlab.errors import JointlabError, check_range
from jointlab.signals import Command, JointState, Reference

MODES = ("proposed", "naive")
#: default k_d cap [N m s/rad] and sign smoothing [rad/s]
DEFAULT_KD_MAX = 150.0
DEFAULT_OMEGA_EPS = 1e-3
#: allowed k_d cap [N m s/rad] (the block and the --set key)
KD_MAX_RANGE = (1e-3, 1e5)


@dataclass(frozen=True)
class ActiveDamping:
    """Torque law -k_d theta_dot [N m]; k_d [N m s/rad] >= 0."""

    k_d: float

    def __post_init__(self) -> None:
        check_range("k_d", self.k_d, 0.0, 1e5)

    def torque(self, meas: JointState, ref: Reference) -> float:
        return float(laws.active_damping(0.0, self.k_d, meas.theta_dot))


class TBVCState(NamedTuple):
    """TBVC's state, apart from its parameters: the PI integral [A], the last measured torque
    [N m] (NaN: none since the reset), the filtered torque rate [N m/s] and the k_d of the
    last period [N m s/rad]."""

    integral_a: float = 0.0
    tau_prev_nm: float = math.nan
    rate_nm_s: float = 0.0
    k_d_nms_per_rad: float = 0.0


#: TBVC's parameter vector (``TBVC.vector``): mode flag (1 proposed, 0 naive), kd_max,
#: omega_eps, the LLTC's kp, ki, kd_ref, k_ff, i_max, dt, kdt and rate-filter alpha
(C_PROPOSED, C_KD_MAX, C_OMEGA_EPS, C_KP, C_KI, C_KD_REF, C_KFF, C_IMAX, C_DT, C_KDT,
 C_ALPHA) = range(11)
N_CTRL = 11


def tbvc_update(cp, integ, tau_prev, rate, tau_gm, theta, theta_dot, tau, omega_des, tau_des):
    """One period of TBVC with explicit state (the numeric core of ``TBVC.update``; the
    compiled loop calls it too). cp: the parameter vector (layout C_*); integ [A], tau_prev
    [N m], rate [N m/s]: the state; tau_gm [N m] the gravity torque; the measurement theta
    [rad], theta_dot [rad/s], tau [N m]; the reference omega_des [rad/s], tau_des [N m].

    A non-finite measurement or reference resets the state and gives zero current (the safe
    command); the first torque after a reset gives no rate. Returns (integ, tau_prev, rate,
    i_set [A], tau_ref [N m], k_d [N m s/rad]).
    """
    if not (math.isfinite(theta) and math.isfinite(theta_dot) and math.isfinite(tau)
            and math.isfinite(omega_des) and math.isfinite(tau_des)):
        return 0.0, math.nan, 0.0, 0.0, 0.0, 0.0
    if math.isfinite(tau_prev):
        rate = torque_rate_step(rate, tau_prev, tau, cp[C_ALPHA], cp[C_DT])
    u, integ, tau_ref, k_d = tbvc_step(cp[C_PROPOSED], tau_gm, tau_des, omega_des, tau,
                                       theta_dot, cp[C_KD_MAX], cp[C_OMEGA_EPS], cp[C_KP],
                                       cp[C_KI], cp[C_KD_REF], cp[C_KFF], cp[C_IMAX], cp[C_DT],
                                       integ, cp[C_KDT], rate)
    return integ, tau, rate, u, tau_ref, k_d


@dataclass
class TBVC(HoldsState):
    """Torque-Based Velocity Control, one block for both modes (see the module docstring).

    gravity: torque law giving tau_gm [N m] (None: no gravity compensation);
    loop: the PI LLTC; kd_max [N m s/rad] > 0; omega_eps [rad/s] > 0: below it the sign of
    tau_des fades linearly to 0. ``last_kd`` holds the k_d of the last step.
    """

    gravity: TorqueLaw | None = None
    loop: PITorqueLoop = field(default_factory=PITorqueLoop)
    mode: str = "proposed"
    kd_max: float = DEFAULT_KD_MAX
    omega_eps: float = DEFAULT_OMEGA_EPS
    _state: TBVCState = field(default_factory=TBVCState, init=False, repr=False,
                              compare=False)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise JointlabError(f"mode={self.mode!r} is not valid; expected one of "
                                f"{', '.join(MODES)}")
        check_range("kd_max", self.kd_max, *KD_MAX_RANGE)
        check_range("omega_eps", self.omega_eps, 0.0, 10.0, lo_open=True)

    @property
    def proposed(self) -> float:
        """1.0 for the proposed mode, 0.0 for the naive one (the flag ``laws.tbvc_step`` takes)."""
        return 1.0 if self.mode == "proposed" else 0.0

    def vector(self) -> np.ndarray:
        """The parameter vector ``tbvc_update`` reads (layout C_*)."""
        return np.array(self._cp())

    def _cp(self) -> tuple[float, ...]:
        """The parameters in the layout C_* (what ``update`` hands ``tbvc_update``)."""
        lp = self.loop
        return (self.proposed, self.kd_max, self.omega_eps, lp.kp, lp.ki, lp.kd_ref, lp.k_ff,
                lp.i_max, lp.dt, lp.kdt, lp.rate_alpha)

    @property
    def last_kd(self) -> float:
        """The k_d of the last step [N m s/rad] (0 after a reset)."""
        return self._state.k_d_nms_per_rad

    # -- explicit state ------------------------------------------------------------------
    def initial_state(self) -> TBVCState:
        """The state after a reset: no integral, no torque seen yet."""
        return TBVCState()

    def update(self, state: TBVCState, meas: JointState, ref: Reference
               ) -> tuple[TBVCState, Command]:
        """One period from ``state``: (next state, command); ``self`` is not changed."""
        tau_gm = 0.0
        if self.gravity is not None and math.isfinite(meas.theta):
            tau_gm = float(self.gravity.torque(meas, ref))
        integ, tau_prev, rate, u, tau_ref, k_d = tbvc_update(
            self._cp(), state.integral_a, state.tau_prev_nm, state.rate_nm_s, tau_gm,
            meas.theta, meas.theta_dot, meas.tau, ref.theta_dot, ref.tau_ff)
        return (TBVCState(float(integ), float(tau_prev), float(rate), float(k_d)),
                Command(u=float(u), tau_des=float(tau_ref)))
