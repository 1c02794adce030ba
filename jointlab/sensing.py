"""Measurement realism: what the joint's sensors hand the controller.

A block between the plant's measurement (``Plant.step`` / ``reset``: the true state on the
hydraulic plants, the encoder and the filtered strain-gauge torque on the electric one) and
the controller. Each control period it takes one sample:

* angle: white noise (std ``theta_noise_rad``), then quantisation to ``theta_quantum_rad``
  (an encoder's count or an ADC's least significant bit);
* velocity: white noise (std ``theta_dot_noise_rad_s``);
* torque: white noise (std ``tau_noise_nm``, a load cell's or strain gauge's electronics),
  then quantisation to ``tau_quantum_nm``;
* with ``delay_periods = 1`` the controller gets the sample of the previous period (the
  sample-compute-write cycle of a digital servo); in the first period the first sample.

The noise is a seeded sequence drawn beforehand (``noise_sequence``), so a run is
deterministic and the compiled loops, given the same array, compute the same numbers. The
numeric core is ``sense`` / ``sample`` (scalars and a parameter vector, layout S_*); the
Python loop, the compiled drivers and the simulated robot (``SensorStream``) call it.

``SensingParams.ideal()`` (all zero, no delay) is the identity: the loops then skip the block
or run it with zeros, which returns every value unchanged, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from jointlab.errors import JointlabError, check_range
from jointlab.params import SENSING_CHOICES, Param
from jointlab.signals import JointState

SENSING_OPTION = Param("sensing", "realistic", "measurement model: realistic (the plant "
                       "record's quantisation, noise and delay) or ideal (the plant's own "
                       "measurement, unchanged)", kind="str", choices=SENSING_CHOICES)
#: sensing vector layout: angle quantum [rad], angle noise std [rad], velocity noise std
#: [rad/s], torque noise std [N m], torque quantum [N m], delay [periods]
S_QTH, S_NTH, S_NOM, S_NTAU, S_QTAU, S_DELAY = range(6)
N_SENSE = 6
#: noise columns (standard normal draws per control period): angle, velocity, torque
N_NOISE = 3
#: the first word of the sensing generator's seed (apart from the plant's own generator)
SEED_TAG = 0x5E45
#: largest quantum and noise std allowed [rad, rad/s or N m]
MAX_SENSOR_VALUE = 100.0


@dataclass(frozen=True)
class SensingParams:
    """A joint's sensors (SI units); ``sources``: (field, where the value comes from).

    theta_quantum_rad: angle resolution, one count [rad] (0: none);
    theta_noise_rad: angle noise std [rad]; theta_dot_noise_rad_s: velocity noise std [rad/s];
    tau_noise_nm: torque noise std [N m]; tau_quantum_nm: torque resolution [N m];
    delay_periods: 0 or 1 control period between the sample and the controller [-].
    """

    theta_quantum_rad: float = 0.0
    theta_noise_rad: float = 0.0
    theta_dot_noise_rad_s: float = 0.0
    tau_noise_nm: float = 0.0
    tau_quantum_nm: float = 0.0
    delay_periods: int = 0
    sources: tuple[tuple[str, str], ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        for n in ("theta_quantum_rad", "theta_noise_rad", "theta_dot_noise_rad_s",
                  "tau_noise_nm", "tau_quantum_nm"):
            check_range(n, getattr(self, n), 0.0, MAX_SENSOR_VALUE)
        if self.delay_periods not in (0, 1):
            raise JointlabError(f"delay_periods={self.delay_periods!r} is not valid; "
                                "expected 0 or 1")

    @classmethod
    def ideal(cls) -> SensingParams:
        """No quantisation, no noise, no delay: the plant's measurement unchanged."""
        return cls()

    @property
    def is_ideal(self) -> bool:
        """Whether the block is the identity."""
        return not any(self.vector())

    def vector(self) -> np.ndarray:
        """The vector ``sense`` / ``sample`` read (layout S_*)."""
        v = np.zeros(N_SENSE)
        v[[S_QTH, S_NTH, S_NOM, S_NTAU, S_QTAU, S_DELAY]] = (
            self.theta_quantum_rad, self.theta_noise_rad, self.theta_dot_noise_rad_s,
            self.tau_noise_nm, self.tau_quantum_nm, float(self.delay_periods))
        return v

    def as_meta(self) -> dict:
        """The values for a log's meta (units in the names)."""
        return {"theta_quantum_rad": self.theta_quantum_rad,
                "theta_noise_rad": self.theta_noise_rad,
                "theta_dot_noise_rad_s": self.theta_dot_noise_rad_s,
                "tau_noise_nm": self.tau_noise_nm, "tau_quantum_nm": self.tau_quantum_nm,
                "delay_periods": self.delay_periods}


def choose(sensing: str, realistic: SensingParams) -> SensingParams:
    """The record for a ``sensing`` option value: the plant's ``realistic`` one or ideal; a
    one-line error naming the key and the allowed values otherwise."""
    SENSING_OPTION.parse(sensing)
    return realistic if sensing == "realistic" else SensingParams.ideal()


# -- the numeric core --------------------------------------------------------------------------
def quantise(x, q):
    """x rounded to the nearest multiple of the quantum q > 0 (q = 0 or x not finite: x)."""
    if q > 0.0 and math.isfinite(x):
        return q * math.floor(x / q + 0.5)
    return x


def sense(sv, th, om, tau, n_th, n_om, n_tau):
    """One sample of the sensors of vector sv (layout S_*) at theta [rad], theta_dot [rad/s],
    tau [N m] with standard normal draws n_*: returns the measured (theta, theta_dot, tau).
    A zero entry leaves its value untouched (no arithmetic), so the ideal vector is exact."""
    if sv[S_NTH] > 0.0:
        th = th + sv[S_NTH] * n_th
    th = quantise(th, sv[S_QTH])
    if sv[S_NOM] > 0.0:
        om = om + sv[S_NOM] * n_om
    if sv[S_NTAU] > 0.0:
        tau = tau + sv[S_NTAU] * n_tau
    tau = quantise(tau, sv[S_QTAU])
    return th, om, tau


def sample(sv, h_th, h_om, h_tau, th, om, tau, n_th, n_om, n_tau):
    """One control period of the block: the sample ``sense`` takes now, and what the
    controller gets (the held sample h_* with a one-period delay, else the new one).
    Returns (controller's theta, theta_dot, tau, new held theta, theta_dot, tau)."""
    s_th, s_om, s_tau = sense(sv, th, om, tau, n_th, n_om, n_tau)
    if sv[S_DELAY] > 0.0:
        return h_th, h_om, h_tau, s_th, s_om, s_tau
    return s_th, s_om, s_tau, s_th, s_om, s_tau


def noise_sequence(n: int, seed: int | None) -> np.ndarray:
    """The standard normal draws (n, N_NOISE) of n control periods for a run's ``seed``
    (None: 0); the stream continues where ``SensorStream`` would, block after block."""
    return _generator(seed).standard_normal((n, N_NOISE))


def _generator(seed: int | None) -> np.random.Generator:
    return np.random.default_rng((SEED_TAG, 0 if seed is None else int(seed)))


class Sensors:
    """The block for one run of a Python loop: ``start(meas)`` at reset, then ``read(meas)``
    once a control period gives what the controller sees (a ``JointState``)."""

    def __init__(self, params: SensingParams, noise: np.ndarray) -> None:
        self._sv = tuple(params.vector().tolist())
        self._noise = noise
        self._k = 0
        self._held = (0.0, 0.0, 0.0)

    def start(self, meas: JointState) -> None:
        """Reset on the first measurement (it is also the held sample of period 0)."""
        self._k = 0
        n = self._row(0)
        self._held = sense(self._sv, meas.theta, meas.theta_dot, meas.tau, float(n[0]),
                           float(n[1]), float(n[2]))

    def _row(self, k: int):
        return self._noise[k]

    @property
    def held(self) -> JointState:
        """The sample the controller gets next with a delay (the first one after ``start``)."""
        return JointState(*self._held)

    def read(self, meas: JointState) -> JointState:
        """This period's measurement as the controller gets it."""
        n = self._row(self._k)
        self._k += 1
        c0, c1, c2, h0, h1, h2 = sample(self._sv, *self._held, meas.theta, meas.theta_dot,
                                        meas.tau, float(n[0]), float(n[1]), float(n[2]))
        self._held = (h0, h1, h2)
        return JointState(c0, c1, c2)


class SensorStream(Sensors):
    """``Sensors`` for a run of open length (the simulated robot: in-process driver, UDP
    server): draws the noise in blocks from the same seeded stream as ``noise_sequence``."""

    BLOCK = 4096

    def __init__(self, params: SensingParams, seed: int | None = None) -> None:
        self._gen = _generator(seed)
        self._seed = seed
        super().__init__(params, self._gen.standard_normal((self.BLOCK, N_NOISE)))
        self._base = 0

    def start(self, meas: JointState) -> None:
        self._gen = _generator(self._seed)
        self._noise = self._gen.standard_normal((self.BLOCK, N_NOISE))
        self._base = 0
        super().start(meas)

    def _row(self, k: int):
        while k - self._base >= self._noise.shape[0]:
            self._base += self._noise.shape[0]
            self._noise = self._gen.standard_normal((self.BLOCK, N_NOISE))
        return self._noise[k - self._base]


# -- the limb: one record per joint ------------------------------------------------------------
def limb_noise_sequence(n: int, nj: int, seed: int | None) -> np.ndarray:
    """The standard normal draws (n, nj, N_NOISE) of a limb's nj joints over n control
    periods for a run's ``seed`` (None: 0): row k, joint j is what joint j's sensors use in
    period k (one joint: ``noise_sequence``'s numbers)."""
    return _generator(seed).standard_normal((n, nj, N_NOISE))


def limb_vectors(params: tuple[SensingParams, ...]) -> np.ndarray:
    """The (nj, N_SENSE) sensing vectors of a limb's joints (layout S_*)."""
    return np.array([p.vector() for p in params], float).reshape(len(params), N_SENSE)


class LimbSensors:
    """``Sensors`` for each joint of a limb (``JointState`` of (n,) arrays): every joint's
    sample through the same ``sense`` / ``sample``, with its own record (a row of sv,
    (nj, N_SENSE)) and its own column of the draws (n, nj, N_NOISE)."""

    def __init__(self, sv: np.ndarray, noise: np.ndarray) -> None:
        self._sv = [tuple(r) for r in np.asarray(sv, float).tolist()]
        self._noise = noise
        self._k = 0
        self._held: list[tuple[float, float, float]] = []

    def start(self, meas: JointState) -> None:
        """Reset on the first measurement (it is also the held sample of period 0)."""
        self._k = 0
        th, om, tau = (np.asarray(x, float).tolist() for x in (meas.theta, meas.theta_dot,
                                                                meas.tau))
        n = self._row(0).tolist()
        self._held = [sense(sv, th[j], om[j], tau[j], *n[j]) for j, sv in enumerate(self._sv)]

    def _row(self, k: int) -> np.ndarray:
        return self._noise[k]

    @property
    def held(self) -> np.ndarray:
        """The held samples (nj, 3): theta [rad], theta_dot [rad/s], tau [N m]."""
        return np.array(self._held, float).reshape(len(self._sv), 3)

    def read(self, meas: JointState) -> JointState:
        """This period's measurement of every joint as the controller gets it."""
        n = self._row(self._k).tolist()
        self._k += 1
        th, om, tau = (np.asarray(x, float).tolist() for x in (meas.theta, meas.theta_dot,
                                                                meas.tau))
        nj = len(self._sv)
        c = np.empty((3, nj))
        for j, sv in enumerate(self._sv):
            h = self._held[j]
            c[0, j], c[1, j], c[2, j], h0, h1, h2 = sample(sv, h[0], h[1], h[2], th[j], om[j],
                                                           tau[j], *n[j])
            self._held[j] = (h0, h1, h2)
        return JointState(c[0], c[1], c[2])


class LimbSensorStream(LimbSensors):
    """``LimbSensors`` for a run of open length (the robot path's simulated limb: the
    in-process driver, the UDP server): draws the noise in blocks of the same seeded stream
    as ``limb_noise_sequence``, so period k's draws are that array's row k."""

    BLOCK = 1024

    def __init__(self, sv: np.ndarray, seed: int | None = None) -> None:
        self._seed = seed
        self._nj = int(np.asarray(sv).shape[0])
        super().__init__(sv, np.zeros((0, self._nj, N_NOISE)))
        self._restart()

    def _restart(self) -> None:
        self._gen = _generator(self._seed)
        self._noise = self._gen.standard_normal((self.BLOCK, self._nj, N_NOISE))
        self._base = 0

    def start(self, meas: JointState) -> None:
        self._restart()
        super().start(meas)

    def _row(self, k: int) -> np.ndarray:
        while k - self._base >= self._noise.shape[0]:
            self._base += self._noise.shape[0]
            self._noise = self._gen.standard_normal((self.BLOCK, self._nj, N_NOISE))
        return self._noise[k - self._base]


def limb_sensor_stream(plant, seed: int | None) -> LimbSensorStream | None:
    """The open-length block of a limb plant's per-joint ``plant.joint_sensing`` for a
    run's ``seed`` (None: 0), or None if every joint's is ideal."""
    sps = plant.joint_sensing
    if all(sp.is_ideal for sp in sps):
        return None
    return LimbSensorStream(limb_vectors(sps), seed)


def limb_sensors_for(plant, n: int, seed: int | None) -> LimbSensors | None:
    """The block of a limb plant's per-joint ``plant.joint_sensing`` for a run of n control
    periods, or None if every joint's is ideal."""
    sps = plant.joint_sensing
    if all(sp.is_ideal for sp in sps):
        return None
    return LimbSensors(limb_vectors(sps), limb_noise_sequence(n, len(sps), seed))


def sensors_for(plant, n: int, seed: int | None) -> Sensors | None:
    """The block of ``plant.sensing`` for a run of n control periods, or None if ideal."""
    sp = plant.sensing
    if sp.is_ideal:
        return None
    return Sensors(sp, noise_sequence(n, seed))


__all__ = ["N_NOISE", "N_SENSE", "SENSING_CHOICES", "SENSING_OPTION", "LimbSensorStream",
           "LimbSensors", "SensingParams", "SensorStream", "Sensors", "choose",
           "limb_noise_sequence", "limb_sensor_stream", "limb_sensors_for", "limb_vectors",
           "noise_sequence", "quantise", "sample", "sense", "sensors_for"]
