"""Low-level torque control (LLTC) of the electric joint (paper 001, Sec. 2.1).

A PI controller from torque error to the motor current set point [A], plus the static
feed-forward k_ff tau_des (k_ff = 1 / (N k_t) [A/(N m)]: the current that makes that torque
at the motor, so the PI only corrects friction and dynamics), with output limits
(+-i_max), anti-windup (conditional integration, integral clamped to the limits) and k_d-
adaptive gains (Sec. 3): the gains times 1 / (1 + k_d / kd_ref). Beyond the paper's PI, a
torque-rate damping term -kdt d(tau)/dt (derivative of the measured torque, low-passed at
rate_filter_hz) damps the 45 Hz gear / sensor mode of ``electric-armar6``; it lets kp be
10x higher than a plain PI allows (docs/electric.md); kdt = 0 gives the plain PI. The
arithmetic is ``laws.pi_step``, ``laws.torque_rate_step`` and ``laws.lltc_gain_scale``; this
file only owns the state (integral, last torque, torque rate).

* ``PITorqueLoop(kp, ki, i_max, dt, kd_ref, k_ff, kdt, rate_filter_hz)``:
  ``observe(tau) -> rate``, ``update(err, k_d, tau_des, tau) -> i_set``, ``reset()``.
* ``LowLevelTorqueControl(loop, torque)``: a Controller: tau_des from any torque law (e.g.
  gravity + desired torque + active damping, summed), i_set from the PI loop; its state is
  an ``LLTCState`` apart from the parameters (``update(state, meas, ref)``), the loop's
  period one function, ``pi_loop_update``, that ``PITorqueLoop.update`` calls too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from jointlab.control import laws
from jointlab.control.base import FeedForwardTorque, HoldsState, TorqueLaw
from jointlab.control.laws import lltc_gain_scale, pi_step, torque_rate_step
from jointlab.errors import check_range
from jointlab.signals import Command, JointState, Reference

#: Default LLTC gains, tuned on ``electric-armar6`` (docs/electric.md).
DEFAULT_KP_A_PER_NM = 0.8
DEFAULT_KI_A_PER_NMS = 16.0
DEFAULT_KD_REF_NMS_PER_RAD = 1.5
DEFAULT_KDT_AS_PER_NM = 1e-3
DEFAULT_RATE_FILTER_HZ = 100.0
#: The elbow's LLTC robust by design (``design.lltc.elbow_problem``, checked by
#: tests/test_electric_margins.py): GM >= 6 dB, PM >= 45 deg and a delay margin >= 2 periods
#: with the one-period sensing delay, the Coulomb terms removed, the forearm with and
#: without the 10 kg payload and on the hand. Not the default: the gear mode and the delay
#: hold kp near 0 and ki at 4.7, and TBVC's velocity claims fail with it (docs/electric.md)
ROBUST_KP_A_PER_NM = 0.0009229770540917073
ROBUST_KI_A_PER_NMS = 4.696965373533676
ROBUST_KDT_AS_PER_NM = 0.0004048543643956286
#: 1 / (N k_t) of electric-armar6 [A/(N m)]
DEFAULT_KFF_A_PER_NM = 1.0 / (160.0 * 0.07)
#: allowed kp [A/(N m)], ki [A/(N m s)], kd_ref [N m s/rad], kdt [A s/(N m)] (the block and
#: the --set keys)
KP_RANGE = (0.0, 10.0)
KI_RANGE = (0.0, 1e4)
KD_REF_RANGE = (1e-3, 1e6)
KDT_RANGE = (0.0, 1.0)


@dataclass
class PITorqueLoop:
    """Torque loop: i_set = k_ff tau_des + s (kp e - kdt tau_rate) + integral, integral +=
    s ki e dt, s = 1 / (1 + k_d / kd_ref), tau_rate the low-passed rate of the measured
    torque.

    kp [A/(N m)], ki [A/(N m s)], k_ff [A/(N m)], i_max: current limit [A], dt: period [s],
    kd_ref [N m s/rad], kdt [A s/(N m)], rate_filter_hz: corner of the rate filter [Hz].
    """

    kp: float = DEFAULT_KP_A_PER_NM
    ki: float = DEFAULT_KI_A_PER_NMS
    i_max: float = 6.0
    dt: float = 1e-3
    kd_ref: float = DEFAULT_KD_REF_NMS_PER_RAD
    k_ff: float = DEFAULT_KFF_A_PER_NM
    kdt: float = DEFAULT_KDT_AS_PER_NM
    rate_filter_hz: float = DEFAULT_RATE_FILTER_HZ
    integral: float = field(default=0.0, init=False)
    tau_prev: float = field(default=math.nan, init=False)
    rate: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        check_range("kp", self.kp, *KP_RANGE)
        check_range("ki", self.ki, *KI_RANGE)
        check_range("i_max", self.i_max, 0.0, 1e3, lo_open=True)
        check_range("dt", self.dt, 0.0, 1.0, lo_open=True)
        check_range("kd_ref", self.kd_ref, *KD_REF_RANGE)
        check_range("k_ff", self.k_ff, 0.0, 100.0)
        check_range("kdt", self.kdt, *KDT_RANGE)
        check_range("rate_filter_hz", self.rate_filter_hz, 0.0, 0.5 / self.dt, lo_open=True)

    @property
    def rate_alpha(self) -> float:
        """Weight of the new difference in the rate filter, 1 - exp(-2 pi f_c dt) [-]."""
        return 1.0 - math.exp(-2.0 * math.pi * self.rate_filter_hz * self.dt)

    def reset(self) -> None:
        """Clear the integral and the torque-rate state."""
        self.integral = 0.0
        self.tau_prev = math.nan
        self.rate = 0.0

    def observe(self, tau: float) -> float:
        """Take the measured torque ``tau`` [N m]; returns the filtered rate [N m/s] (0 on
        the first sample after a reset)."""
        if math.isfinite(self.tau_prev):
            self.rate = float(laws.torque_rate_step(self.rate, self.tau_prev, tau,
                                                    self.rate_alpha, self.dt))
        self.tau_prev = float(tau)
        return self.rate

    def update(self, err: float, k_d: float = 0.0, tau_des: float = 0.0,
               tau: float | None = None) -> float:
        """Current set point [A] for torque error ``err`` [N m] at damping ``k_d`` [N m s/rad],
        desired torque ``tau_des`` [N m] (for the feed-forward) and measured torque ``tau``
        [N m] (for the rate damping; None: the rate is held)."""
        s, u = pi_loop_update(self, LLTCState(self.integral, self.tau_prev, self.rate), err,
                              k_d, tau_des, tau)
        self.integral, self.tau_prev, self.rate = s
        return u


class LLTCState(NamedTuple):
    """The torque loop's state, apart from its parameters: the PI integral [A], the last
    measured torque [N m] (NaN: none since the reset), the filtered torque rate [N m/s]."""

    integral_a: float = 0.0
    tau_prev_nm: float = math.nan
    rate_nm_s: float = 0.0


def pi_loop_update(loop: PITorqueLoop, state: LLTCState, err: float, k_d: float,
                   tau_des: float, tau: float | None) -> tuple[LLTCState, float]:
    """One period of ``loop`` from ``state`` (its parameters only are read): the torque
    ``tau`` [N m] observed (None: the rate is held), then the k_d-adaptive PI with the
    feed-forward k_ff tau_des less the rate damping. Returns (state, i_set [A]).
    The arithmetic is ``lltc_update``'s."""
    integ, tau_prev, rate, u = lltc_update(
        loop.kp, loop.ki, loop.i_max, loop.dt, loop.kd_ref, loop.k_ff, loop.kdt,
        loop.rate_alpha, state.integral_a, state.tau_prev_nm, state.rate_nm_s, err, k_d,
        tau_des, 0.0 if tau is None else float(tau), tau is not None)
    return LLTCState(float(integ), float(tau_prev), float(rate)), float(u)


def lltc_update(kp, ki, i_max, dt, kd_ref, k_ff, kdt, alpha, integ, tau_prev, rate, err, k_d,
                tau_des, tau, observe):
    """The numeric core of one LLTC period, with explicit parameters (``PITorqueLoop``'s;
    alpha its ``rate_alpha``) and state (integral [A], last torque [N m], rate [N m/s]):
    if ``observe``, the torque ``tau`` [N m] updates the rate (none on the first after a
    reset, tau_prev NaN); then the k_d-adaptive PI on ``err`` [N m] with the feed-forward
    k_ff tau_des [N m] less the rate damping. ``pi_loop_update`` and the compiled limb
    loop (``jointlab.dynamics.joints``) call it. Returns (integ, tau_prev, rate, i_set [A])."""
    if observe:
        if math.isfinite(tau_prev):
            rate = torque_rate_step(rate, tau_prev, tau, alpha, dt)
        tau_prev = tau
    g = lltc_gain_scale(k_d, kd_ref)
    u, integ = pi_step(kp * g, ki * g, err, integ, dt, i_max,
                            k_ff * tau_des - kdt * g * rate)
    return integ, tau_prev, rate, u


@dataclass
class LowLevelTorqueControl(HoldsState):
    """Controller: tau_des = torque.torque(meas, ref); i_set = k_ff tau_des + PI(tau_des - tau)
    [A].

    ``k_d`` [N m s/rad] is the active damping inside ``torque`` (if any), for the adaptive gains.
    A non-finite measurement gives zero current (the safe command) and clears the integral.
    """

    loop: PITorqueLoop = field(default_factory=PITorqueLoop)
    torque: TorqueLaw = field(default_factory=FeedForwardTorque)
    k_d: float = 0.0

    _state: LLTCState = field(default_factory=LLTCState, init=False, repr=False,
                              compare=False)

    def initial_state(self) -> LLTCState:
        """The state after a reset: no integral, no torque seen yet."""
        return LLTCState()

    def update(self, state: LLTCState, meas: JointState, ref: Reference
               ) -> tuple[LLTCState, Command]:
        """One period from ``state``: (next state, command); ``self`` is not changed. A
        non-finite measurement gives zero current (the safe command) and the reset state."""
        if not (math.isfinite(meas.theta) and math.isfinite(meas.theta_dot)
                and math.isfinite(meas.tau)):
            return self.initial_state(), Command(u=0.0, tau_des=0.0)
        tau_des = float(self.torque.torque(meas, ref))
        s, u = pi_loop_update(self.loop, state, tau_des - meas.tau, self.k_d, tau_des,
                              meas.tau)
        return s, Command(u=u, tau_des=tau_des)

