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
  gravity + desired torque + active damping, summed), i_set from the PI loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from jointlab.control import laws
from jointlab.control.base import FeedForwardTorque, TorqueLaw
from jointlab.errors import check_range
from jointlab.signals import Command, JointState, Reference

#: Default LLTC gains, tuned on ``electric-armar6`` (docs/electric.md).
DEFAULT_KP_A_PER_NM = 0.8
DEFAULT_KI_A_PER_NMS = 16.0
DEFAULT_KD_REF_NMS_PER_RAD = 1.5
DEFAULT_KDT_AS_PER_NM = 1e-3
DEFAULT_RATE_FILTER_HZ = 100.0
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
        if tau is not None:
            self.observe(tau)
        g = laws.lltc_gain_scale(k_d, self.kd_ref)
        u, self.integral = laws.pi_step(self.kp * g, self.ki * g, err, self.integral, self.dt,
                                        self.i_max,
                                        self.k_ff * tau_des - self.kdt * g * self.rate)
        self.integral = float(self.integral)
        return float(u)


@dataclass
class LowLevelTorqueControl:
    """Controller: tau_des = torque.torque(meas, ref); i_set = k_ff tau_des + PI(tau_des - tau)
    [A].

    ``k_d`` [N m s/rad] is the active damping inside ``torque`` (if any), for the adaptive gains.
    A non-finite measurement gives zero current (the safe command) and clears the integral.
    """

    loop: PITorqueLoop = field(default_factory=PITorqueLoop)
    torque: TorqueLaw = field(default_factory=FeedForwardTorque)
    k_d: float = 0.0

    def reset(self) -> None:
        self.loop.reset()

    def step(self, meas: JointState, ref: Reference) -> Command:
        if not (math.isfinite(meas.theta) and math.isfinite(meas.theta_dot)
                and math.isfinite(meas.tau)):
            self.loop.reset()
            return Command(u=0.0, tau_des=0.0)
        tau_des = float(self.torque.torque(meas, ref))
        return Command(u=self.loop.update(tau_des - meas.tau, self.k_d, tau_des, meas.tau),
                       tau_des=tau_des)
