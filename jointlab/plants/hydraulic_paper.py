"""The Sarcos hip pitch joint as identified in the paper (000, Sec. II).

The paper prints x_{t+1} = x_t . A + u . B with x = [theta, theta_dot, tau], T = 1 ms,
identified at theta = 0.5 rad. Only the column form x_{t+1} = A x_t + B u is dimensionally
consistent (theta_{t+1} = theta_t + T theta_dot_t), so that is what we use. Reading the
paper's symbols off the printed entries gives the physical parameters below.

Two plants are built on them:

* ``HydraulicPaperLinear`` (registry ``hydraulic-paper-linear``): the printed A, B exactly, as
  deviations about the operating point (theta_op = 0.5 rad, at rest, holding its weight).
* ``HydraulicPaper`` (``hydraulic-paper``): valid over the range of motion. Same actuator
  dynamics, gravity as -M g l sin(theta) (whose tangent at theta_op is the printed A[1,0]),
  viscous friction d1, and metal-to-metal hard stops (stiff, lightly damped). Its one-step
  map is the forward-Euler map that the printed A is the Jacobian of, so at theta = 0.5 it
  *is* the paper's model.

Valve units. The paper's controller gains (K_torque = 90, K_od = 1700, "computed optimum"
K_od = 1760) are in the robot controller's valve units. The identified B is in the model's
valve units. K_od is optimal when it cancels the velocity term of the torque dynamics,
K_od * valve_ratio * a k = a^2 d3, so valve_ratio = (a^2 d3 / a k) / 1760
= (-A[2,1] / B[2]) / 1760 ~= 11.75 model units per controller unit. With valve_ratio = 1 the
paper's gains give half the torque the servo asks for and a step that takes ~230 ms; with it,
the paper's claims hold (see the report). ``u`` of both plants is in controller units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from jointlab.errors import JointlabError, check_range
from jointlab.params import Param
from jointlab.plants.base import HydraulicPlant
from jointlab.sensing import SensingParams
from jointlab.signals import JointState

#: Sampling interval of the identified model [s].
PAPER_T = 1e-3
#: The printed A (column form) and B, model valve units.
PAPER_A = np.array([[1.0, PAPER_T, 0.0],
                    [-0.01348, 0.9993, 0.0002353],
                    [0.0, -4.0985, 0.98229]])
PAPER_B = np.array([0.0, 0.0, 0.000198226])
#: Angle at which the model was identified [rad].
PAPER_THETA_OP = 0.5
#: "computed optimum" K_od in controller valve units per rad/s (Sec. III-B).
PAPER_K_OD_OPTIMUM = 1760.0
#: The metal-to-metal hard stop [rad] (Sec. III-C, Fig. 15).
PAPER_STOP_RAD = -0.464
#: Allowed model valve units per controller valve unit [-] (the record and the option).
VALVE_RATIO_RANGE = (1e-3, 1e4)
#: Allowed perturbation factors of the hydraulic plants [-] (records and options; the paper
#: record also refuses a leakage_scale of exactly 0: d2 must stay positive).
SCALE_RANGES = {"mass_scale": (0.05, 20.0), "leakage_scale": (0.0, 100.0),
                "valve_gain_scale": (0.05, 20.0)}


# -- the numeric core: one period of each plant, pure functions over a parameter vector --------
#: parameter vector of the full plant (``HydraulicPaperParams.vector``): period, 1/I,
#: friction b, a^2 d3, d2, a k valve_ratio, M g l, lower / upper stop, stop stiffness, stop
#: damping, contact sub-step, contact sub-steps
(P_T, P_INV_I, P_B, P_A2D3, P_D2, P_AK, P_MGL, P_LO, P_HI, P_KS, P_DS, P_H, P_NSUB) = range(13)
#: parameter vector of the linear plant: A row-major at 0..8, B (controller units) 9..11,
#: x_op 12..14, u_op 15, T / I 16
P_A, P_BV, P_XOP, P_UOP, P_EXT = 0, 9, 12, 15, 16
N_PLANT = 17
#: sub-steps of a period in hard-stop contact (the stop's contact period is ~13 ms)
CONTACT_SUBSTEPS = 20

#: The Sarcos hip joint's sensors (both hydraulic plants; ``sensing=realistic``). Paper 000
#: names the load cell and the 1 kHz digital servo only; the rest are estimates, reasoned.
SARCOS_SENSING = SensingParams(
    theta_quantum_rad=2.0 * math.pi / 2 ** 16,
    theta_dot_noise_rad_s=0.01,
    tau_noise_nm=0.1,
    tau_quantum_nm=600.0 / 2 ** 16,
    delay_periods=1,
    sources=(
        ("theta_quantum_rad", "estimate: the paper does not name the angle sensor; a "
         "research humanoid's joint angle (potentiometer through a 16-bit ADC, or a 16-bit "
         "absolute encoder) resolves 2 pi / 2^16 = 9.6e-5 rad"),
        ("theta_dot_noise_rad_s", "estimate: the velocity is the angle differentiated and "
         "low-passed; one count per 1 ms period is 0.096 rad/s, a ~50 Hz first-order filter "
         "of that backward difference leaves ~0.01 rad/s rms"),
        ("tau_noise_nm", "paper 000 Sec. II: 'The joints contain load cells, from which a "
         "torque can be computed'; the noise is an estimate: a strain-gauge amplifier's "
         "~0.05 % of a +-200 N m range, 0.1 N m rms"),
        ("tau_quantum_nm", "estimate: a 16-bit ADC over +-300 N m, 600 / 2^16 = 0.0092 N m"),
        ("delay_periods", "paper 000 Sec. II: 'This digital servo runs at 1Khz'; a digital "
         "servo's sample-compute-write cycle acts on the samples one period late "
         "(estimate: one period)"),
    ))


def free_step(T, inv_i, b, a2d3, d2, ak, mgl, th, om, tau, u, tau_ext):
    """One period T [s] of the joint away from the stops (forward Euler, whose Jacobian at
    theta_op is the printed A): returns (theta [rad], theta_dot [rad/s], tau [N m]).

    inv_i = 1/I [1/(kg m^2)], b viscous friction [N m s/rad], a2d3 [N m/s per rad/s], d2
    leakage [1/s], ak torque rate per controller valve unit [N m/s], mgl = M g l [N m], u the
    valve command [controller units], tau_ext [N m]. Scalars only, so the compiled loops and
    the lanes path (with their own ``math.sin``) call it as it is written.
    """
    tau_next = tau + T * (-a2d3 * om - d2 * tau + ak * u)
    th_next = th + T * om
    om_next = om + T * inv_i * (tau - mgl * math.sin(th) + tau_ext - b * om)
    return th_next, om_next, tau_next


def stop_torque(pp, th, om):
    """Hard-stop contact torque [N m] at theta [rad], theta_dot [rad/s] (0 between stops)."""
    if th < pp[P_LO]:
        f = pp[P_KS] * (pp[P_LO] - th) - pp[P_DS] * om
        return max(f, 0.0)
    if th > pp[P_HI]:
        f = pp[P_KS] * (pp[P_HI] - th) - pp[P_DS] * om
        return min(f, 0.0)
    return 0.0


def contact_step(pp, th, om, tau, tau_ext):
    """The limb over one period in (or entering) hard-stop contact: ``P_NSUB`` semi-implicit
    Euler sub-steps with the actuator torque tau [N m] held. Returns (theta [rad],
    theta_dot [rad/s], mean stop torque [N m])."""
    h = pp[P_H]
    n_sub = int(pp[P_NSUB])
    inv_i = pp[P_INV_I]
    b = pp[P_B]
    mgl = pp[P_MGL]
    stop_sum = 0.0
    for _ in range(n_sub):
        ts = stop_torque(pp, th, om)
        stop_sum += ts
        om += h * inv_i * (tau - mgl * math.sin(th) + tau_ext - b * om + ts)
        th += h * om
    return th, om, stop_sum / n_sub


def paper_step(pp, th, om, tau, u, tau_ext):
    """One period of ``HydraulicPaper`` (parameter vector ``pp``, layout P_*): returns
    (theta [rad], theta_dot [rad/s], tau [N m], stop torque [N m])."""
    th_n, om_n, tau_n = free_step(pp[P_T], pp[P_INV_I], pp[P_B], pp[P_A2D3], pp[P_D2],
                                  pp[P_AK], pp[P_MGL], th, om, tau, u, tau_ext)
    lo = pp[P_LO]
    hi = pp[P_HI]
    if lo <= th <= hi and lo <= th_n <= hi:
        return th_n, om_n, tau_n, 0.0
    th_c, om_c, ts = contact_step(pp, th, om, tau, tau_ext)
    return th_c, om_c, tau_n, ts


def linear_step(pp, th, om, tau, u, tau_ext):
    """One period of ``HydraulicPaperLinear``: x' = A (x - x_op) + B (u - u_op) + x_op, plus
    (T / I) tau_ext on theta_dot. Returns (theta, theta_dot, tau, 0.0) like ``paper_step``."""
    d0 = th - pp[P_XOP]
    d1 = om - pp[P_XOP + 1]
    d2 = tau - pp[P_XOP + 2]
    du = u - pp[P_UOP]
    x0 = pp[0] * d0 + pp[1] * d1 + pp[2] * d2 + pp[P_BV] * du + pp[P_XOP]
    x1 = pp[3] * d0 + pp[4] * d1 + pp[5] * d2 + pp[P_BV + 1] * du + pp[P_XOP + 1]
    x2 = pp[6] * d0 + pp[7] * d1 + pp[8] * d2 + pp[P_BV + 2] * du + pp[P_XOP + 2]
    x1 += pp[P_EXT] * tau_ext
    return x0, x1, x2, 0.0


@dataclass(frozen=True)
class HydraulicPaperParams:
    """Physical parameters read off the paper's A and B (SI units).

    inertia_kgm2: I = T / A[1,2] [kg m^2];
    mgl_nm: M g l [N m], from A[1,0] = -M g l cos(theta_op) T / I;
    d1_per_s: viscous friction over inertia [1/s], A[1,1] = 1 - d1 T;
    d2_per_s: actuator leakage [1/s], A[2,2] = 1 - d2 T;
    a2d3_nm_per_rad: a^2 d3, torque rate per joint velocity [N m/s per rad/s],
    A[2,1] = -a^2 d3 T;
    ak_nm_per_s: a k, torque rate per model valve unit [N m/s], B[2] = a k T;
    valve_ratio: model valve units per controller valve unit [-];
    theta_op_rad: operating point of the identification [rad];
    stop_lower_rad / stop_upper_rad: hard stops [rad] (the paper gives only the lower one;
    the upper one at 1.8 rad is our assumption, beyond the paper's 1.1 rad trajectory);
    stop_stiffness_nm_per_rad, stop_damping_nms_per_rad: the stop contact;
    dt: period [s];
    sensing: the joint's sensors (``SARCOS_SENSING``, values and sources; ideal: perfect).
    """

    inertia_kgm2: float
    mgl_nm: float
    d1_per_s: float
    d2_per_s: float
    a2d3_nm_per_rad: float
    ak_nm_per_s: float
    valve_ratio: float
    theta_op_rad: float = PAPER_THETA_OP
    stop_lower_rad: float = PAPER_STOP_RAD
    stop_upper_rad: float = 1.8
    stop_stiffness_nm_per_rad: float = 1.0e6
    stop_damping_nms_per_rad: float = 400.0
    dt: float = PAPER_T
    sensing: SensingParams = SARCOS_SENSING

    def __post_init__(self) -> None:
        check_range("inertia_kgm2", self.inertia_kgm2, 0.0, 1e4, lo_open=True)
        check_range("mgl_nm", self.mgl_nm, 0.0, 1e5)
        check_range("d1_per_s", self.d1_per_s, 0.0, 1e4)
        check_range("d2_per_s", self.d2_per_s, 0.0, 1e4)
        check_range("a2d3_nm_per_rad", self.a2d3_nm_per_rad, 0.0, 1e8)
        check_range("ak_nm_per_s", self.ak_nm_per_s, 0.0, 1e8, lo_open=True)
        check_range("valve_ratio", self.valve_ratio, *VALVE_RATIO_RANGE)
        check_range("theta_op_rad", self.theta_op_rad, -math.pi, math.pi)
        check_range("stop_stiffness_nm_per_rad", self.stop_stiffness_nm_per_rad, 0.0, 1e9)
        check_range("stop_damping_nms_per_rad", self.stop_damping_nms_per_rad, 0.0, 1e7)
        check_range("dt", self.dt, 0.0, 0.1, lo_open=True)
        if not self.stop_lower_rad < self.stop_upper_rad:
            raise JointlabError("stop_lower_rad must be below stop_upper_rad")

    @classmethod
    def from_paper(cls) -> HydraulicPaperParams:
        """The parameters the paper's printed A and B imply (nothing typed in twice)."""
        A, B, T = PAPER_A, PAPER_B, PAPER_T
        inertia = T / A[1, 2]
        mgl = -A[1, 0] * inertia / (T * math.cos(PAPER_THETA_OP))
        a2d3 = -A[2, 1] / T
        ak = B[2] / T
        return cls(inertia_kgm2=float(inertia), mgl_nm=float(mgl),
                   d1_per_s=float((1.0 - A[1, 1]) / T), d2_per_s=float((1.0 - A[2, 2]) / T),
                   a2d3_nm_per_rad=float(a2d3), ak_nm_per_s=float(ak),
                   valve_ratio=float((a2d3 / ak) / PAPER_K_OD_OPTIMUM))

    # derived ---------------------------------------------------------------------------
    @property
    def viscous_nms_per_rad(self) -> float:
        """Viscous friction coefficient b = d1 I [N m s/rad]."""
        return self.d1_per_s * self.inertia_kgm2

    @property
    def ak_ctrl_nm_per_s(self) -> float:
        """Torque rate per controller valve unit, a k valve_ratio [N m/s]."""
        return self.ak_nm_per_s * self.valve_ratio

    def servo_dc_gain(self, k_torque: float) -> float:
        """Steady-state tau/tau_des of the P torque servo against leakage [-]."""
        g = k_torque * self.ak_ctrl_nm_per_s
        return g / (g + self.d2_per_s)

    def scaled(self, mass_scale: float = 1.0, leakage_scale: float = 1.0,
               valve_gain_scale: float = 1.0) -> HydraulicPaperParams:
        """A perturbed joint: mass scales I and M g l, leakage scales d2, valve gain scales a k."""
        for n, v in (("mass_scale", mass_scale), ("leakage_scale", leakage_scale),
                     ("valve_gain_scale", valve_gain_scale)):
            check_range(n, v, *SCALE_RANGES[n], lo_open=n == "leakage_scale")
        return replace(self, inertia_kgm2=self.inertia_kgm2 * mass_scale,
                       mgl_nm=self.mgl_nm * mass_scale,
                       # d1 is friction over inertia: keep the friction b itself fixed
                       d1_per_s=self.d1_per_s / mass_scale,
                       d2_per_s=self.d2_per_s * leakage_scale,
                       ak_nm_per_s=self.ak_nm_per_s * valve_gain_scale)

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """Discrete A (3x3) and B (3,) at theta_op, B in *model* valve units."""
        T, inertia = self.dt, self.inertia_kgm2
        A = np.array([[1.0, T, 0.0],
                      [-self.mgl_nm * math.cos(self.theta_op_rad) * T / inertia,
                       1.0 - self.d1_per_s * T, T / inertia],
                      [0.0, -self.a2d3_nm_per_rad * T, 1.0 - self.d2_per_s * T]])
        B = np.array([0.0, 0.0, self.ak_nm_per_s * T])
        return A, B

    def holding_torque(self, theta: float) -> float:
        """Actuator torque that holds the limb still at theta, M g l sin(theta) [N m]."""
        return self.mgl_nm * math.sin(theta)

    def vector(self, n_sub: int = CONTACT_SUBSTEPS) -> np.ndarray:
        """The parameter vector ``paper_step`` reads (layout P_*), n_sub contact sub-steps."""
        v = np.zeros(N_PLANT)
        v[[P_T, P_INV_I, P_B, P_A2D3, P_D2, P_AK, P_MGL, P_LO, P_HI, P_KS, P_DS, P_H,
           P_NSUB]] = (self.dt, 1.0 / self.inertia_kgm2, self.viscous_nms_per_rad,
                       self.a2d3_nm_per_rad, self.d2_per_s, self.ak_ctrl_nm_per_s, self.mgl_nm,
                       self.stop_lower_rad, self.stop_upper_rad,
                       self.stop_stiffness_nm_per_rad, self.stop_damping_nms_per_rad,
                       self.dt / n_sub, n_sub)
        return v

#: The options the hydraulic plants take (``PlantSpec.options``; hydraulic-physical takes
#: the three scales, the paper plants also valve_ratio).
SCALE_OPTIONS = (
    Param("mass_scale", 1.0, "true limb mass / nominal [-]", *SCALE_RANGES["mass_scale"]),
    Param("leakage_scale", 1.0, "true actuator leakage / nominal [-]",
          *SCALE_RANGES["leakage_scale"]),
    Param("valve_gain_scale", 1.0, "true valve gain / nominal [-]",
          *SCALE_RANGES["valve_gain_scale"]),
)
VALVE_RATIO_OPTION = Param("valve_ratio", HydraulicPaperParams.from_paper().valve_ratio,
                           "model valve units per controller valve unit [-]",
                           *VALVE_RATIO_RANGE)


class _HydraulicPaperBase(HydraulicPlant):
    command_name = "valve command [controller units]"

    def __init__(self, params: HydraulicPaperParams | None = None) -> None:
        super().__init__()
        self.params = params or HydraulicPaperParams.from_paper()
        self.dt = self.params.dt
        self._x = np.zeros(3)
        self._tau_stop = 0.0

    #: one period of this plant: ``core(vector, theta, theta_dot, tau, u, tau_ext) ->
    #: (theta, theta_dot, tau, stop torque)``; the compiled loops call the same function
    core = staticmethod(paper_step)

    def _vector(self) -> np.ndarray:
        raise NotImplementedError

    @cached_property
    def vector(self) -> np.ndarray:
        """The (read-only) parameter vector ``core`` reads (layout P_* or P_A...); made on
        first use (a batch builds two plants a variant and reads it once)."""
        v = self._vector()
        v.flags.writeable = False
        return v

    @cached_property
    def _pt(self) -> tuple[float, ...]:
        """``vector`` as a tuple of floats (the same numbers, read faster from Python)."""
        return tuple(self.vector.tolist())

    def step(self, u: float, tau_ext: float = 0.0) -> JointState:
        x = self._x
        th, om, tau, self._tau_stop = self.core(self._pt, float(x[0]), float(x[1]),
                                                float(x[2]), u, tau_ext)
        self._x = np.array([th, om, tau])
        return self.measure()

    def true_state(self) -> JointState:
        x = self._x
        return JointState(float(x[0]), float(x[1]), float(x[2]))

    def signals(self) -> dict[str, float]:
        return {"tau_stop": self._tau_stop}

    def reset(self, theta: float = 0.0, theta_dot: float = 0.0, tau: float | None = None,
              seed: int | None = None) -> JointState:
        theta, theta_dot, tau = self._initial(theta, theta_dot, tau, seed)
        self._x = np.array([theta, theta_dot, tau], dtype=float)
        self._tau_stop = 0.0
        return self.measure()

    @property
    def valve_ratio(self) -> float:
        """Model valve units per controller valve unit [-] (the params')."""
        return self.params.valve_ratio

    def torque_servo_dc_gain(self, k_torque: float, theta: float | None = None) -> float:
        """Steady-state tau / tau_des of the P torque servo with the limb still [-] (the same
        at every theta: the model's torque dynamics do not depend on the angle)."""
        return self.params.servo_dc_gain(k_torque)

    def stops(self) -> tuple[float, float]:
        """The params' hard stops [rad] (the linear plant has no contact, the same range)."""
        return self.params.stop_lower_rad, self.params.stop_upper_rad

    @property
    def inertia_kgm2(self) -> float:
        """I [kg m^2] (the params')."""
        return self.params.inertia_kgm2

    def paper_form(self, theta_op: float | None = None, continuous: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The model's own A, B at theta_op [rad] (B in model valve units); ``continuous``:
        (A - I) / T and B / T, the rates whose forward-Euler map A, B is."""
        A, B = self._linearization_params(theta_op).matrices()
        if continuous:
            T = self.params.dt
            return (A - np.eye(3)) / T, B / T
        return A, B

    def k_od_cancel(self) -> float:
        """K_od that cancels the velocity term of the torque dynamics [controller units per
        rad/s], from the model: -A[2,1] / B[2] with B in controller units."""
        A, B = self.params.matrices()
        return float(-A[2, 1] / (B[2] * self.params.valve_ratio))

    def linearize(self, theta_op: float | None = None):
        """Discrete linear model at theta_op [rad] (python-control StateSpace, period dt):
        state and outputs [theta, theta_dot, tau], input u in controller valve units."""
        import control

        A, B = self.linear_matrices(theta_op)
        return control.ss(A, B, np.eye(3), np.zeros((3, 1)), self.params.dt)

    def linear_matrices(self, theta_op: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of ``linearize``: the model's matrices at theta_op [rad], B (3, 1) in
        controller valve units."""
        p = self._linearization_params(theta_op)
        A, B = p.matrices()
        return A, (B * p.valve_ratio).reshape(3, 1)

    def _linearization_params(self, theta_op: float | None) -> HydraulicPaperParams:
        if theta_op is None:
            return self.params
        return replace(self.params, theta_op_rad=float(theta_op))

    def safe_command(self) -> float:
        """A centred valve (u = 0): no flow, the trapped oil holds the limb, leaking slowly."""
        return 0.0


class HydraulicPaperLinear(_HydraulicPaperBase):
    """The printed model, exactly: deviations about theta_op obey x' = A x + B u.

    In absolute terms gravity is its tangent at theta_op; no hard stop. ``u`` is in controller
    valve units (multiplied by valve_ratio before B). One period is ``linear_step``.
    """

    name = "hydraulic-paper-linear"
    core = staticmethod(linear_step)

    def _vector(self) -> np.ndarray:
        p = self.params
        A, b = p.matrices()
        tau_op = p.holding_torque(p.theta_op_rad)
        v = np.zeros(N_PLANT)
        v[P_A:P_A + 9] = A.ravel()
        v[P_BV:P_BV + 3] = b * p.valve_ratio
        v[P_XOP:P_XOP + 3] = (p.theta_op_rad, 0.0, tau_op)
        v[P_UOP] = p.d2_per_s * tau_op / p.ak_ctrl_nm_per_s
        v[P_EXT] = p.dt / p.inertia_kgm2
        return v

    def _linearization_params(self, theta_op: float | None) -> HydraulicPaperParams:
        return self.params  # the printed model: its A, B hold about theta_op only

    def gravity_torque(self, theta: float) -> float:
        p = self.params
        th0 = p.theta_op_rad
        return -p.mgl_nm * (math.sin(th0) + math.cos(th0) * (theta - th0))


class HydraulicPaper(_HydraulicPaperBase):
    """Full-range plant: the paper's actuator dynamics, gravity -M g l sin(theta), friction
    d1 and hard stops. Away from the stops one period is the forward-Euler map whose Jacobian
    is the printed A (``free_step``); in contact the limb is sub-stepped (``contact_step``,
    semi-implicit Euler, ``n_sub`` steps) because the stop is stiff (contact period ~13 ms).
    One period is ``paper_step``.
    """

    name = "hydraulic-paper"
    n_sub = CONTACT_SUBSTEPS
    core = staticmethod(paper_step)

    def _vector(self) -> np.ndarray:
        return self.params.vector(self.n_sub)

    def gravity_torque(self, theta: float) -> float:
        return -self.params.mgl_nm * math.sin(theta)
