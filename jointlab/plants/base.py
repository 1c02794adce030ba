"""The plant interface every joint model implements.

A plant owns its state, advances by its own period ``dt`` [s] under a held command ``u``
(in the plant's command units) and an external torque on the limb [N m], and returns what
its sensors measure. The loop (``jointlab.simulate``) is apart from the plant.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from jointlab.errors import JointlabError, check_range
from jointlab.sensing import SensingParams
from jointlab.signals import JointState


class Plant(ABC):
    """One actuated joint. Subclasses set ``name``, ``dt``, ``command_name``, ``params``."""

    name: str = "plant"
    #: the actuator family: which controllers and experiments fit it ("hydraulic",
    #: "electric"); the registry's ``PlantSpec.family`` is checked against it
    family: ClassVar[str] = "generic"
    #: native period [s]; the control period must be a whole multiple of it.
    dt: float = 1e-3
    #: what ``u`` is, with its units, for logs and plots.
    command_name: str = "u"
    #: the command that stops the actuator safely (see ``safe_command``).
    params: Any

    def __init__(self) -> None:
        self._rng_obj: np.random.Generator | None = None  # made on first use (seed 0)
        self._theta_noise = 0.0
        self._theta_dot_noise = 0.0
        self._tau_noise = 0.0

    @property
    def _rng(self) -> np.random.Generator:
        """The plant's noise generator: seed 0 unless ``reset(seed=...)`` set one. Made on
        first use (building one costs ~10 us, a batch builds two plants a variant)."""
        rng = getattr(self, "_rng_obj", None)
        if rng is None:
            rng = self._rng_obj = np.random.default_rng(0)
        return rng

    @_rng.setter
    def _rng(self, rng: np.random.Generator) -> None:
        self._rng_obj = rng

    # -- state -----------------------------------------------------------------------
    @abstractmethod
    def reset(self, theta: float = 0.0, theta_dot: float = 0.0, tau: float | None = None,
              seed: int | None = None) -> JointState:
        """Put the joint at rest-or-moving state; ``tau=None`` means the torque that holds it
        [N m]. Returns the measurement."""

    @abstractmethod
    def step(self, u: float, tau_ext: float = 0.0) -> JointState:
        """Advance one period ``dt`` with command ``u`` and external torque ``tau_ext`` [N m];
        return the new measurement."""

    @abstractmethod
    def true_state(self) -> JointState:
        """The noise-free joint state (theta [rad], theta_dot [rad/s], tau [N m])."""

    @abstractmethod
    def gravity_torque(self, theta: float) -> float:
        """The torque gravity exerts on the limb at ``theta`` [N m] (the plant's truth)."""

    def safe_command(self) -> float:
        """The command that puts this actuator in its safe stop (default 0)."""
        return 0.0

    def signals(self) -> dict[str, float]:
        """Extra internal signals to log each period (name with unit suffix -> value)."""
        return {}

    def command_limits(self) -> tuple[float, float] | None:
        """The command range the actuator delivers, (low, high) in the units of ``u``
        (beyond it the command saturates), or None where the model has no limit."""
        return None

    # -- sensing ---------------------------------------------------------------------
    @property
    def sensing(self) -> SensingParams:
        """The sensors the loop puts between this plant's measurement and the controller
        (``jointlab.sensing``): the parameter record's ``sensing``, else ideal."""
        sp = getattr(getattr(self, "params", None), "sensing", None)
        return sp if isinstance(sp, SensingParams) else SensingParams.ideal()

    def set_sensor_noise(self, theta_std: float = 0.0, theta_dot_std: float = 0.0,
                         tau_std: float = 0.0) -> None:
        """White Gaussian measurement noise, standard deviations in rad, rad/s, N m."""
        for n, v in (("theta_std", theta_std), ("theta_dot_std", theta_dot_std),
                     ("tau_std", tau_std)):
            check_range(n, v, 0.0, math.inf)
        self._theta_noise = theta_std
        self._theta_dot_noise = theta_dot_std
        self._tau_noise = tau_std

    def _seed(self, seed: int | None) -> None:
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def _initial(self, theta: float, theta_dot: float, tau: float | None,
                 seed: int | None) -> tuple[float, float, float]:
        """Common part of ``reset``: seed the sensor noise, default tau to the holding torque
        [N m], and refuse a non-finite initial state. Returns floats (theta, theta_dot, tau)."""
        self._seed(seed)
        if tau is None:
            tau = -self.gravity_torque(theta)
        for n, v in (("theta", theta), ("theta_dot", theta_dot), ("tau", tau)):
            if not math.isfinite(v):
                raise JointlabError(f"initial {n}={v!r} must be finite")
        return float(theta), float(theta_dot), float(tau)

    def measure(self) -> JointState:
        """What the sensors read now: the true state plus the configured noise."""
        s = self.true_state()
        if self._theta_noise == 0.0 and self._theta_dot_noise == 0.0 and self._tau_noise == 0.0:
            return s
        n = self._rng.standard_normal(3)
        return JointState(s.theta + self._theta_noise * n[0],
                          s.theta_dot + self._theta_dot_noise * n[1],
                          s.tau + self._tau_noise * n[2])


class HydraulicPlant(Plant):
    """A hydraulic joint: what the hydraulic controller stack, its experiments, the loop
    margins and the safety limits ask of a plant beyond ``Plant``. ``u`` is the valve
    command in controller valve units."""

    family: ClassVar[str] = "hydraulic"
    #: the joint it is (ROS ``/joint_states`` names it): the Sarcos hip pitch of paper 000
    joint_names: ClassVar[tuple[str, ...]] = ("hip_pitch",)
    #: "euler": a discrete model whose linearisation is its own A, B (the paper's plants);
    #: "continuous": a continuous-time plant that reduces itself to the paper's form
    model_form: ClassVar[str] = "euler"

    @property
    @abstractmethod
    def valve_ratio(self) -> float:
        """Model valve units (the identified B's) per controller valve unit [-]."""

    @abstractmethod
    def torque_servo_dc_gain(self, k_torque: float, theta: float | None = None) -> float:
        """Steady-state tau / tau_des of the P torque servo u = k_torque (tau_des - tau),
        k_torque [valve units/(N m)], with the limb held still at theta [rad] (None: the
        plant's operating point) [-]."""

    @abstractmethod
    def k_od_cancel(self) -> float:
        """K_od that cancels the velocity term of the torque dynamics [controller valve units
        per rad/s]."""

    @property
    @abstractmethod
    def inertia_kgm2(self) -> float:
        """The limb's inertia about the joint axis [kg m^2]."""

    @abstractmethod
    def paper_form(self, theta_op: float | None = None, continuous: bool = False
                   ) -> tuple[Any, Any]:
        """The joint reduced to the paper's model at theta_op [rad]: (A (3, 3), B (3,)) over
        x = [theta, theta_dot, tau], B in *model* valve units; discrete (period dt) or, with
        ``continuous``, its continuous-time form."""

    @abstractmethod
    def stops(self) -> tuple[float, float]:
        """The joint's range of motion, lower and upper hard stop [rad]."""

    @abstractmethod
    def linear_matrices(self, theta_op: float | None = None) -> tuple[Any, Any]:
        """The discrete linear model at rest at theta_op [rad] as arrays: (A (3, 3), B (3, 1))
        over x = y = [theta, theta_dot, tau], u in controller valve units, period dt (what
        ``linearize`` wraps; no python-control object, so cheap)."""

    @abstractmethod
    def linearize(self, theta_op: float | None = None) -> Any:
        """Discrete linear model (python-control ``StateSpace``, period dt) at rest at
        theta_op [rad]: states and outputs [theta, theta_dot, tau], input u [controller
        valve units]."""
