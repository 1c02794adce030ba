"""The ARMAR-6 elbow: BLDC motor with a current loop, strain-wave gear 1:160, torque sensor,
forearm under gravity (paper 001, Sec. 2.1). Registry name ``electric-armar6``.

Angle convention: theta [rad] is elbow flexion, 0 = extended (the forearm hangs down when the
upper arm does), positive = bending. Gravity exerts -m g l sin(theta) on the forearm; the
measured joint torque tau [N m] is what the gear output gives the forearm, positive in +theta.

Model (all motor-side quantities reflected to the output through the gear ratio N):

* current loop of the commercial motor controller: first-order lag of time constant
  1 / (2 pi f_i) towards the set point, clipped to +-i_max and by the bus voltage,
  |R i + k_t N omega_m| <= V (back-EMF);
* motor + wave generator inertia J_m = J_rotor N^2, driven by N k_t i, with viscous and
  Coulomb friction in front of the sensor; the Coulomb term is stick-slip (exact Coulomb
  with stiction, implicit in each sub-step: a velocity that one sub-step's friction impulse
  h C_M can stop, stops; the motor sticks while |N k_t i - tau_s| stays below C_M), or with
  ``motor_stick_slip=False`` tanh(omega / omega_s) (a viscous band C_M / omega_s = 400 N m
  s/rad below omega_s, which damps the gear mode at rest as no gear does: the model before
  issue 21, kept to compare);
* gear + sensor compliance: tau_s = k (theta_m - theta) + d (omega_m - omega);
* forearm: J_l omega' = tau_s - m g l sin(theta) - link friction + tau_ext (link friction is
  behind the sensor: the torque loop does not see it);
* strain-gauge sensor: tau_s plus white noise, first-order low-pass of cut-off f_s, sampled
  once per period.

Pure dynamics for batch / compiled use (numba-friendly: floats and float arrays only)::

    params = ElectricJointParams(...).to_array()        # layout P_* below
    x = initial_state(params, theta, theta_dot, tau)    # layout X_* below
    x_next = electric_step(params, x, i_set, tau_ext, tau_noise)

``electric_step`` advances one period dt (n_sub symplectic-Euler sub-steps) with the current
set point i_set [A], the external torque tau_ext [N m] and one sensor-noise sample
tau_noise [N m] held over the period; it returns a new state array.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from jointlab.convergence import SUBSTEP_OPTION
from jointlab.errors import JointlabError, check_range
from jointlab.params import Param
from jointlab.plants import PlantSpec, register_plant
from jointlab.plants.base import Plant
from jointlab.sensing import SENSING_OPTION, SensingParams, choose
from jointlab.signals import JointState

# params array layout (P_SS: 1.0 = the motor's Coulomb term as stick-slip, 0.0 = tanh)
(P_DT, P_NSUB, P_JM, P_JL, P_K, P_D, P_BM, P_CM, P_BL, P_CL, P_WS, P_MGL, P_KTAU, P_AI,
 P_IMAX, P_V, P_R, P_KE, P_AS, P_SS) = range(20)
N_PARAMS = 20
# state array layout: link angle, link velocity, motor angle (output side), motor velocity,
# motor current [A], filtered torque-sensor reading [N m]
X_TH, X_OM, X_THM, X_OMM, X_I, X_TAUF = range(6)
N_STATE = 6
GRAVITY = 9.81
#: allowed option values [-] or [N m] (one definition: the records' checks and the options)
OPTION_RANGES = {"mass_scale": (0.1, 10.0), "friction_scale": (0.0, 10.0),
                 "stiffness_scale": (0.1, 10.0), "torque_noise_nm": (0.0, 100.0)}

#: The ARMAR-6 elbow's sensors beyond the torque sensor model in the plant (``sensing=
#: realistic``; ideal: the plant's measurement as it is, the strain gauge's noise and filter
#: included). Paper 001 names the strain-gauge torque sensor only; the rest are estimates.
ARMAR6_SENSING = SensingParams(
    theta_quantum_rad=2.0 * math.pi / 2 ** 19,
    theta_dot_noise_rad_s=0.002,
    tau_quantum_nm=200.0 / 2 ** 16,
    delay_periods=1,
    sources=(
        ("theta_quantum_rad", "estimate: paper 001 names no position sensor; its SAC units "
         "(ref. [11]) carry an absolute encoder at the joint output, taken as 19 bits a turn, "
         "2 pi / 2^19 = 1.2e-5 rad"),
        ("theta_dot_noise_rad_s", "estimate: the velocity from the motor's incremental "
         "encoder through the 1:160 gear; one count of a 16384-count encoder per 1 ms is "
         "0.0024 rad/s at the output, ~0.002 rad/s rms"),
        ("tau_noise_nm", "0 here: the strain-gauge noise (torque_noise_nm, 0.05 N m) and its "
         "200 Hz filter are the plant's own torque-sensor model, kept as they are"),
        ("tau_quantum_nm", "paper 001 Sec. 2.1: 'a custom, strain gauge based output torque "
         "sensor'; its resolution an estimate: a 16-bit ADC over +-100 N m, 0.003 N m"),
        ("delay_periods", "estimate: the sensor values reach the joint controller over the "
         "robot's bus one 1 ms cycle later"),
    ))


@dataclass(frozen=True)
class ElectricJointParams:
    """Parameters of the ARMAR-6 elbow joint (SI units). Sources in brackets.

    gear_ratio [-]: 160 [paper 001, Sec. 2.1: strain-wave gear 1:160].
    torque_constant_nm_per_a: motor k_t [N m/A], 0.07 [our choice: a frameless BLDC of the
      ~50 mm class used in the KIT SAC units; with i_max = 6 A the output peak is
      N k_t i_max = 67 N m, the order of the medium SAC unit's published ~64 N m peak].
    rotor_inertia_kgm2: rotor + wave generator [kg m^2], 1.3e-5 [our choice, typical for that
      motor and a size-17 wave generator]; reflected J_m = J N^2 = 0.33 kg m^2.
    current_max_a [A]: 6 [our choice, see k_t].
    current_bandwidth_hz: current loop of the commercial motor controller [Hz], 500 [our
      choice; such drives close the current loop at 0.5-2 kHz].
    bus_voltage_v [V]: 48 [ARMAR-6's 48 V supply]; phase_resistance_ohm [ohm]: 0.5 [choice].
    gear_stiffness_nm_per_rad: strain-wave gear and sensor in series [N m/rad], 1.0e4 [order
      of a size-17/20 strain-wave gear's catalogue stiffness].
    gear_damping_nms_per_rad [N m s/rad]: 5 [choice: ~10 % of critical for the gear mode].
    motor_viscous_nms_per_rad, motor_coulomb_nm: friction of motor and gear, at the output
      [N m s/rad, N m], 1.0 and 2.0 [choice: a strain-wave gear's no-load running torque
      times N]; link_viscous_nms_per_rad, link_coulomb_nm: output bearing and cables, behind
      the sensor [N m s/rad, N m], 0.2 and 0.3 [choice].
    motor_stick_slip: the motor's Coulomb term as stick-slip (True, the default: what a gear
      does at rest) or smoothed by tanh (False; the model before issue 21).
    friction_smoothing_rad_s: omega_s of tanh(omega / omega_s) [rad/s], 0.005: the link's
      Coulomb term (behind the sensor; the limb chain integrates its slope implicitly) and
      the motor's with ``motor_stick_slip=False``.
    link_mass_kg: forearm + wrist + hand [kg], 4.0; link_com_m: centre of mass from the elbow
      axis [m], 0.20; link_inertia_com_kgm2: about the centre of mass [kg m^2], 0.04 [our
      estimates for ARMAR-6's forearm; m g l = 7.85 N m, J_l = 0.2 kg m^2].
    torque_filter_hz: sensor low-pass [Hz], 200; torque_noise_nm: sensor noise std [N m],
      0.05 [choices].
    dt: period of the joint controller and of ``electric_step`` [s], 1e-3; n_sub: sub-steps
      per period [-], 4 [choices: the gear mode at ~45 Hz needs h << 1 / omega].
    sensing: encoder counts, velocity noise, torque resolution and a one-period delay on top
      of the torque-sensor model (``ARMAR6_SENSING``, values and sources; ideal: none).
    """

    gear_ratio: float = 160.0
    torque_constant_nm_per_a: float = 0.07
    rotor_inertia_kgm2: float = 1.3e-5
    current_max_a: float = 6.0
    current_bandwidth_hz: float = 500.0
    bus_voltage_v: float = 48.0
    phase_resistance_ohm: float = 0.5
    gear_stiffness_nm_per_rad: float = 1.0e4
    gear_damping_nms_per_rad: float = 5.0
    motor_viscous_nms_per_rad: float = 1.0
    motor_coulomb_nm: float = 2.0
    link_viscous_nms_per_rad: float = 0.2
    link_coulomb_nm: float = 0.3
    friction_smoothing_rad_s: float = 0.005
    motor_stick_slip: bool = True
    link_mass_kg: float = 4.0
    link_com_m: float = 0.20
    link_inertia_com_kgm2: float = 0.04
    torque_filter_hz: float = 200.0
    torque_noise_nm: float = 0.05
    dt: float = 1e-3
    n_sub: int = 4
    sensing: SensingParams = ARMAR6_SENSING

    def __post_init__(self) -> None:
        check_range("gear_ratio", self.gear_ratio, 1.0, 1e4)
        check_range("torque_constant_nm_per_a", self.torque_constant_nm_per_a, 0.0, 10.0,
                    lo_open=True)
        check_range("rotor_inertia_kgm2", self.rotor_inertia_kgm2, 0.0, 1.0, lo_open=True)
        check_range("current_max_a", self.current_max_a, 0.0, 1e3, lo_open=True)
        check_range("current_bandwidth_hz", self.current_bandwidth_hz, 1.0, 1e5)
        check_range("bus_voltage_v", self.bus_voltage_v, 0.0, 1e3, lo_open=True)
        check_range("phase_resistance_ohm", self.phase_resistance_ohm, 0.0, 100.0, lo_open=True)
        check_range("gear_stiffness_nm_per_rad", self.gear_stiffness_nm_per_rad, 10.0, 1e7)
        check_range("gear_damping_nms_per_rad", self.gear_damping_nms_per_rad, 0.0, 1e4)
        for n in ("motor_viscous_nms_per_rad", "motor_coulomb_nm", "link_viscous_nms_per_rad",
                  "link_coulomb_nm"):
            check_range(n, getattr(self, n), 0.0, 1e3)
        check_range("friction_smoothing_rad_s", self.friction_smoothing_rad_s, 1e-5, 1.0)
        if not isinstance(self.motor_stick_slip, bool):
            raise JointlabError(f"motor_stick_slip={self.motor_stick_slip!r} must be true or "
                                "false")
        check_range("link_mass_kg", self.link_mass_kg, 0.0, 100.0)
        check_range("link_com_m", self.link_com_m, 0.0, 2.0)
        check_range("link_inertia_com_kgm2", self.link_inertia_com_kgm2, 0.0, 100.0)
        if self.link_inertia_kgm2 < 1e-3:
            raise JointlabError(f"link inertia {self.link_inertia_kgm2:g} kg m^2 is out of "
                                "range; allowed [0.001, inf): raise link_mass_kg or "
                                "link_inertia_com_kgm2")
        check_range("torque_filter_hz", self.torque_filter_hz, 1.0, 1e5)
        check_range("torque_noise_nm", self.torque_noise_nm, *OPTION_RANGES["torque_noise_nm"])
        check_range("dt", self.dt, 1e-5, 0.01)
        check_range("n_sub", self.n_sub, 1, 1000)
        if int(self.n_sub) != self.n_sub:
            raise JointlabError(f"n_sub={self.n_sub!r} must be a whole number in [1, 1000]")
        h = self.dt / self.n_sub
        w = math.sqrt(self.gear_stiffness_nm_per_rad * (1.0 / self.motor_inertia_out_kgm2
                                                        + 1.0 / self.link_inertia_kgm2))
        if w * h > 0.5:
            raise JointlabError(f"sub-step {h:g} s is too long for the gear mode at {w:.0f} "
                                "rad/s; allowed omega h <= 0.5: raise n_sub")

    # derived -----------------------------------------------------------------------------
    @property
    def motor_inertia_out_kgm2(self) -> float:
        """Rotor inertia reflected to the output, J_rotor N^2 [kg m^2]."""
        return self.rotor_inertia_kgm2 * self.gear_ratio ** 2

    @property
    def link_inertia_kgm2(self) -> float:
        """Forearm inertia about the elbow axis, I_c + m l^2 [kg m^2]."""
        return self.link_inertia_com_kgm2 + self.link_mass_kg * self.link_com_m ** 2

    @property
    def mgl_nm(self) -> float:
        """Peak gravity torque m g l [N m] (forearm horizontal)."""
        return self.link_mass_kg * GRAVITY * self.link_com_m

    @property
    def torque_per_amp_nm_per_a(self) -> float:
        """Output torque per motor ampere, N k_t [N m/A]."""
        return self.gear_ratio * self.torque_constant_nm_per_a

    @property
    def peak_torque_nm(self) -> float:
        """Output torque at the current limit, N k_t i_max [N m]."""
        return self.torque_per_amp_nm_per_a * self.current_max_a

    @property
    def gear_mode_rad_s(self) -> float:
        """Free-link gear resonance sqrt(k (1/J_m + 1/J_l)) [rad/s]."""
        return math.sqrt(self.gear_stiffness_nm_per_rad * (1.0 / self.motor_inertia_out_kgm2
                                                           + 1.0 / self.link_inertia_kgm2))

    def scaled(self, mass_scale: float = 1.0, friction_scale: float = 1.0,
               stiffness_scale: float = 1.0) -> ElectricJointParams:
        """A perturbed joint: mass scales the forearm's mass and inertia, friction all four
        friction terms, stiffness the gear stiffness (factors [-])."""
        for n, v in (("mass_scale", mass_scale), ("friction_scale", friction_scale),
                     ("stiffness_scale", stiffness_scale)):
            check_range(n, v, *OPTION_RANGES[n])
        f = friction_scale
        return replace(self, link_mass_kg=self.link_mass_kg * mass_scale,
                       link_inertia_com_kgm2=self.link_inertia_com_kgm2 * mass_scale,
                       motor_viscous_nms_per_rad=self.motor_viscous_nms_per_rad * f,
                       motor_coulomb_nm=self.motor_coulomb_nm * f,
                       link_viscous_nms_per_rad=self.link_viscous_nms_per_rad * f,
                       link_coulomb_nm=self.link_coulomb_nm * f,
                       gear_stiffness_nm_per_rad=self.gear_stiffness_nm_per_rad * stiffness_scale)

    def to_array(self) -> np.ndarray:
        """The float array ``electric_step`` reads (layout P_*)."""
        h = self.dt / self.n_sub
        p = np.zeros(N_PARAMS)
        p[P_DT], p[P_NSUB] = self.dt, self.n_sub
        p[P_JM], p[P_JL] = self.motor_inertia_out_kgm2, self.link_inertia_kgm2
        p[P_K], p[P_D] = self.gear_stiffness_nm_per_rad, self.gear_damping_nms_per_rad
        p[P_BM], p[P_CM] = self.motor_viscous_nms_per_rad, self.motor_coulomb_nm
        p[P_BL], p[P_CL] = self.link_viscous_nms_per_rad, self.link_coulomb_nm
        p[P_WS], p[P_MGL] = self.friction_smoothing_rad_s, self.mgl_nm
        p[P_KTAU] = self.torque_per_amp_nm_per_a
        p[P_AI] = 1.0 - math.exp(-h * 2.0 * math.pi * self.current_bandwidth_hz)
        p[P_IMAX], p[P_V], p[P_R] = self.current_max_a, self.bus_voltage_v, \
            self.phase_resistance_ohm
        p[P_KE] = self.torque_constant_nm_per_a * self.gear_ratio  # V per output rad/s
        p[P_AS] = 1.0 - math.exp(-self.dt * 2.0 * math.pi * self.torque_filter_hz)
        p[P_SS] = 1.0 if self.motor_stick_slip else 0.0
        return p

    def as_dict(self) -> dict:
        return asdict(self)


def initial_state(p: np.ndarray, theta: float, theta_dot: float, tau: float) -> np.ndarray:
    """State with the link at (theta [rad], theta_dot [rad/s]), the gear wound to transmit tau
    [N m] and the current that gives it (plus the motor friction at that speed)."""
    x = np.zeros(N_STATE)
    x[X_TH], x[X_OM] = theta, theta_dot
    x[X_THM], x[X_OMM] = theta + tau / p[P_K], theta_dot
    x[X_I] = (tau + motor_friction(p, theta_dot)) / p[P_KTAU]
    x[X_TAUF] = tau
    return x


def spring_torque(p: np.ndarray, x: np.ndarray) -> float:
    """The torque the gear output transmits to the forearm, tau_s [N m]."""
    return p[P_K] * (x[X_THM] - x[X_TH]) + p[P_D] * (x[X_OMM] - x[X_OM])


def motor_friction(p, omm):
    """The motor side's friction [N m] at a steady motor velocity [rad/s] (stick-slip: the
    full Coulomb term against the motion, none at rest; else the tanh form)."""
    if p[P_SS] != 0.0:
        return p[P_BM] * omm + (math.copysign(p[P_CM], omm) if omm != 0.0 else 0.0)
    return p[P_BM] * omm + p[P_CM] * math.tanh(omm / p[P_WS])


def actuator_substep(p, h, i_set, cur, thm, omm, th, om):
    """One sub-step h [s] of the actuator alone (current loop, motor + gear, the link held at
    theta [rad], theta_dot [rad/s] over it): the current towards i_set [A] within the limits,
    the gear torque tau_s [N m] of the state at the start, the motor's symplectic-Euler step
    (its stick-slip Coulomb term implicit: the new velocity's magnitude less h C_M / J_m,
    zero where that would reverse it).
    Returns (current [A], motor angle [rad], motor velocity [rad/s], tau_s [N m]). The
    single joint (``electric_step``) and the limb plant (``jointlab.limbs.chain``) call it."""
    i_hi = min(p[P_IMAX], (p[P_V] - p[P_KE] * omm) / p[P_R])
    i_lo = max(-p[P_IMAX], (-p[P_V] - p[P_KE] * omm) / p[P_R])
    cur += p[P_AI] * (min(max(i_set, i_lo), i_hi) - cur)
    tau_s = p[P_K] * (thm - th) + p[P_D] * (omm - om)
    if p[P_SS] != 0.0:
        v = omm + h * (p[P_KTAU] * cur - tau_s - p[P_BM] * omm) / p[P_JM]
        omm = math.copysign(max(abs(v) - h * p[P_CM] / p[P_JM], 0.0), v)
    else:
        f_m = p[P_BM] * omm + p[P_CM] * math.tanh(omm / p[P_WS])
        omm += h * (p[P_KTAU] * cur - tau_s - f_m) / p[P_JM]
    thm += h * omm
    return cur, thm, omm, tau_s


def link_friction(p, om):
    """Friction of the output bearing and cables behind the sensor [N m] at theta_dot [rad/s]."""
    return p[P_BL] * om + p[P_CL] * math.tanh(om / p[P_WS])


def link_damping_slope(p, om):
    """The link side's damping at theta_dot [rad/s] [N m s/rad]: the slope of the link
    friction, B_L + C_L / W_S (1 - tanh^2(omega / W_S)), plus the gear damping D (what the
    link feels of tau_s per rad/s of its own velocity)."""
    t = math.tanh(om / p[P_WS])
    return p[P_BL] + p[P_D] + p[P_CL] / p[P_WS] * (1.0 - t * t)


def sensor_update(p, tau_f, tau_s, tau_noise):
    """The strain-gauge reading after one period [N m]: tau_s [N m] plus the noise sample
    through the first-order low-pass from the last reading tau_f [N m]."""
    return tau_f + p[P_AS] * (tau_s + tau_noise - tau_f)


def electric_step(p: np.ndarray, x: np.ndarray, i_set: float, tau_ext: float,
                  tau_noise: float) -> np.ndarray:
    """One period dt of the joint (see the module docstring); returns the new state."""
    n = int(p[P_NSUB])
    h = p[P_DT] / n
    th, om, thm, omm, cur = x[X_TH], x[X_OM], x[X_THM], x[X_OMM], x[X_I]
    k, d, jl = p[P_K], p[P_D], p[P_JL]
    for _ in range(n):
        cur, thm, omm, tau_s = actuator_substep(p, h, i_set, cur, thm, omm, th, om)
        f_l = link_friction(p, om)
        om += h * (tau_s - p[P_MGL] * math.sin(th) - f_l + tau_ext) / jl
        th += h * om
    y = np.empty(N_STATE)
    y[X_TH], y[X_OM], y[X_THM], y[X_OMM], y[X_I] = th, om, thm, omm, cur
    tau_s = k * (thm - th) + d * (omm - om)
    y[X_TAUF] = sensor_update(p, x[X_TAUF], tau_s, tau_noise)
    return y


def mechanical_energy(p: np.ndarray, x: np.ndarray) -> float:
    """Kinetic + gear-spring + gravity energy [J], zero at rest, extended, unloaded."""
    dl = x[X_THM] - x[X_TH]
    return (0.5 * p[P_JM] * x[X_OMM] ** 2 + 0.5 * p[P_JL] * x[X_OM] ** 2
            + 0.5 * p[P_K] * dl ** 2 + p[P_MGL] * (1.0 - math.cos(x[X_TH])))


class ElectricArmar6(Plant):
    """The ARMAR-6 elbow joint; ``u`` is the motor current set point [A]."""

    name = "electric-armar6"
    family = "electric"
    command_name = "motor current set point [A]"
    #: the joint it is (ROS ``/joint_states`` names it): ARMAR-6's elbow, as the arm's URDF
    joint_names = ("ArmL5_Elb1",)

    def __init__(self, params: ElectricJointParams | None = None) -> None:
        super().__init__()
        self.params = params or ElectricJointParams()
        self.dt = self.params.dt
        self._p = self.params.to_array()
        self.set_sensor_noise(tau_std=self.params.torque_noise_nm)
        self._x = initial_state(self._p, 0.0, 0.0, 0.0)

    def reset(self, theta: float = 0.0, theta_dot: float = 0.0, tau: float | None = None,
              seed: int | None = None) -> JointState:
        theta, theta_dot, tau = self._initial(theta, theta_dot, tau, seed)
        self._x = initial_state(self._p, float(theta), float(theta_dot), float(tau))
        return self.measure()

    def step(self, u: float, tau_ext: float = 0.0) -> JointState:
        noise = self._tau_noise * self._rng.standard_normal() if self._tau_noise > 0 else 0.0
        self._x = electric_step(self._p, self._x, float(u), float(tau_ext), noise)
        return self.measure()

    def measure(self) -> JointState:
        """Encoder angle and velocity (plus any configured noise) and the filtered strain-gauge
        torque (its noise is inside the filter)."""
        x = self._x
        th, om = float(x[X_TH]), float(x[X_OM])
        if self._theta_noise > 0 or self._theta_dot_noise > 0:
            n = self._rng.standard_normal(2)
            th += self._theta_noise * n[0]
            om += self._theta_dot_noise * n[1]
        return JointState(th, om, float(x[X_TAUF]))

    def true_state(self) -> JointState:
        x = self._x
        return JointState(float(x[X_TH]), float(x[X_OM]), float(spring_torque(self._p, x)))

    def gravity_torque(self, theta: float) -> float:
        return -self.params.mgl_nm * math.sin(theta)

    def safe_command(self) -> float:
        """Zero motor current."""
        return 0.0

    def command_limits(self) -> tuple[float, float]:
        """The current set point is clipped to +-current_max_a [A]."""
        return (-self.params.current_max_a, self.params.current_max_a)

    def signals(self) -> dict[str, float]:
        x = self._x
        return {"current_a": float(x[X_I]),
                "gear_deflection_rad": float(x[X_THM] - x[X_TH]),
                "motor_velocity_rad_s": float(x[X_OMM])}

    def energy(self) -> float:
        """Mechanical energy [J] (see ``mechanical_energy``)."""
        return mechanical_energy(self._p, self._x)

    @property
    def state(self) -> np.ndarray:
        """A copy of the full state array (layout X_*)."""
        return self._x.copy()


def _factory(mass_scale: float = 1.0, friction_scale: float = 1.0,
             stiffness_scale: float = 1.0, torque_noise_nm: float | None = None,
             sensing: str = "realistic", substep_scale: int = 1) -> Plant:
    p = ElectricJointParams().scaled(mass_scale, friction_scale, stiffness_scale)
    if substep_scale != 1:
        p = replace(p, n_sub=p.n_sub * int(SUBSTEP_OPTION.parse(substep_scale)))
    if sensing != "realistic":
        p = replace(p, sensing=choose(sensing, p.sensing))
    if torque_noise_nm is not None:
        p = replace(p, torque_noise_nm=float(check_range("torque_noise_nm", torque_noise_nm,
                                                         *OPTION_RANGES["torque_noise_nm"])))
    return ElectricArmar6(p)


#: the plant's options (``PlantSpec.options``), their ranges those of ``OPTION_RANGES``
OPTIONS = (
    Param("mass_scale", 1.0, "true forearm mass / nominal [-]", *OPTION_RANGES["mass_scale"]),
    Param("friction_scale", 1.0, "true friction / nominal [-] (unmodelled by TBVC)",
          *OPTION_RANGES["friction_scale"]),
    Param("stiffness_scale", 1.0, "true gear stiffness / nominal [-]",
          *OPTION_RANGES["stiffness_scale"]),
    Param("torque_noise_nm", ElectricJointParams().torque_noise_nm, "torque sensor noise "
          "std [N m]", *OPTION_RANGES["torque_noise_nm"]),
    SENSING_OPTION,
    SUBSTEP_OPTION,
)

register_plant(PlantSpec("electric-armar6", "electric", _factory, OPTIONS,
                         "ARMAR-6 elbow: BLDC + current loop, strain-wave gear 1:160, "
                         "torque sensor, forearm"))
