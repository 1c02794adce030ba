"""Active damping and Torque-Based Velocity Control (paper 001, Secs. 2.1-3, Fig. 2).

* ``ActiveDamping(k_d)``: torque law -k_d omega_act [N m] (sum it with gravity and tau_des).
* ``TBVC(gravity, loop, mode, kd_max, omega_eps)``: a Controller. Inputs per period: the
  desired velocity omega_des = ref.theta_dot [rad/s] and desired torque tau_des = ref.tau_ff
  [N m] (its magnitude; the sign follows omega_des). tau_set = tau_gm + tau_des;
  k_d = |tau_set - tau_act| / |omega_des| (mode 'proposed', Eq. 3) or |tau_des| / |omega_des|
  ('naive', Eq. 2), capped at kd_max; tau_ref = tau_set - k_d omega_act; the k_d-adaptive PI
  loop turns tau_ref - tau_act into the current set point. omega_des = 0 gives k_d = kd_max
  and tau_des 0: gravity compensation with the strongest damping.

The arithmetic is ``laws.tbvc_step`` (one pure function; the batch simulator calls it too).
A model error of the gravity compensation is ``GravityCompensation(model.scaled(1 + e))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from jointlab.control import laws
from jointlab.control.base import TorqueLaw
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


@dataclass
class TBVC:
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
    last_kd: float = field(default=0.0, init=False)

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

    def reset(self) -> None:
        self.loop.reset()
        self.last_kd = 0.0

    def step(self, meas: JointState, ref: Reference) -> Command:
        vals = (meas.theta, meas.theta_dot, meas.tau, ref.theta_dot, ref.tau_ff)
        if not all(math.isfinite(v) for v in vals):
            self.reset()
            return Command(u=0.0, tau_des=0.0)  # zero current: the safe command
        tau_gm = 0.0 if self.gravity is None else float(self.gravity.torque(meas, ref))
        lp = self.loop
        rate = lp.observe(meas.tau)
        i_set, integ, tau_ref, k_d = laws.tbvc_step(
            self.proposed, tau_gm, ref.tau_ff, ref.theta_dot, meas.tau, meas.theta_dot,
            self.kd_max, self.omega_eps, lp.kp, lp.ki, lp.kd_ref, lp.k_ff, lp.i_max, lp.dt,
            lp.integral, lp.kdt, rate)
        lp.integral = float(integ)
        self.last_kd = float(k_d)
        return Command(u=float(i_set), tau_des=float(tau_ref))
