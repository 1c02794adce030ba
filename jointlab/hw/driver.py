"""The driver interface between the real-time loop and a joint, and the in-process driver.

A driver reads the joint's newest measurement and writes its command; the loop calls it once
a cycle. ``read`` never blocks longer than asked: it returns None when no new measurement has
arrived since the last read (the safety monitor's watchdog counts those cycles). ``stop`` puts
the actuator in its safe stop, the one its family declares (``Plant.safe_command``: a centred
valve for a hydraulic joint, zero current for an electric one).

A real robot's driver implements the same five methods (see docs/hardware.md).
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod

from jointlab.disturbances import NoDisturbance
from jointlab.errors import JointlabError
from jointlab.plants.base import Plant
from jointlab.sensing import SensorStream
from jointlab.signals import JointState, Start, StartState


class Driver(ABC):
    """One joint seen from the controller. ``period_s`` is its native update period [s]."""

    period_s: float = 1e-3
    #: joints driven: 1 (scalars) or a limb's n (``jointlab.hw.limb``: (n,) arrays in
    #: ``read``, ``write`` and ``held_command``, and ``joints`` names them)
    n_joints: int = 1
    #: what ``u`` means, with its units
    command_name: str = "u"
    #: the sensor time [s] of the measurement ``read`` returned last (None: unknown)
    meas_time_s: float | None = None
    #: what is wrong with that measurement beyond its three values, e.g. a non-finite field
    #: of its packet (None: nothing); the safety monitor stops on it
    meas_fault: str | None = None
    #: round trip [s] of the command that measurement acknowledges (None: not measured)
    latency_s: float | None = None
    #: the simulated joint's lockstep clock (``LoopConfig.lockstep`` sets it before
    #: ``start``): the plant advances one period per command, whatever the wall clock
    lockstep: bool = False

    @abstractmethod
    def start(self, x0: Start | None = None, timeout_s: float = 1.0) -> float:
        """Connect and arm the joint (a simulated one is first put at ``x0``; tau None = holding
        its weight); wait at most ``timeout_s`` [s] for the first measurement. Returns the
        ``time.perf_counter()`` at which that measurement was taken or arrived: the loop
        aligns its deadlines to it. Raises JointlabError if the joint does not answer."""

    @abstractmethod
    def read(self, wait_s: float = 0.0) -> JointState | None:
        """The newest measurement since the last read, waiting at most ``wait_s`` [s] for one;
        None if none arrived."""

    @abstractmethod
    def write(self, u: float) -> None:
        """Send the command ``u`` [command units] for the coming period."""

    @abstractmethod
    def stop(self) -> None:
        """Put the actuator in its safe stop and keep it there (latched by the joint where the
        joint supports it)."""

    def close(self) -> None:  # noqa: B027 - optional; most drivers have nothing to release
        """Release the connection (after ``stop``)."""

    def joint_stopped(self) -> bool:
        """True if the joint itself reports being in its safe stop (e.g. its own watchdog)."""
        return False

    def stop_reason(self) -> str | None:
        """Why the joint stopped or the connection ended, where the driver knows (e.g. taken
        over by another controller); None: no more than ``joint_stopped`` says."""
        return None

    def held_command(self) -> float | None:
        """The command the joint applies now, as it reports it [command units] (after
        ``start``: its safe command); None: unknown (the monitor assumes 0)."""
        return None

    def stats(self) -> dict:
        """Counters for the run summary (packets, drops, steps), JSON-able."""
        return {}



class BusDriver(Driver):
    """A fieldbus driver (CiA 402, MIT CAN) whose device may be simulated on the same bus
    (``sim``: its wall-clock watchdogs behind ``sim.supervise``). On the lockstep clock the
    bus's time is the cycle count, not the wall clock's, so setting ``lockstep`` turns those
    watchdogs and the driver's own heartbeat check off (as ``bus_sim.run_lockstep`` does): a
    stall of this machine is then no lost frame. A real device keeps its own."""

    sim: object | None = None
    supervise_heartbeat: bool = False
    _lockstep: bool = False

    @property
    def lockstep(self) -> bool:
        return self._lockstep

    @lockstep.setter
    def lockstep(self, on: bool) -> None:
        self._lockstep = bool(on)
        if on:
            self.supervise_heartbeat = False
            if self.sim is not None:
                self.sim.supervise = False  # type: ignore[attr-defined]


class InProcessDriver(Driver):
    """A registered plant stepped in real time inside this process.

    Each ``read`` advances the plant by as many periods ``plant.dt`` as the wall clock has
    passed since ``start`` (rounded to the nearest period, so a loop waking on its deadlines
    sees exactly one step a cycle), holding the last command written, with the optional
    disturbance torque [N m] applied every plant period. The plant's sensors
    (``plant.sensing``, ``jointlab.sensing``) are applied here, once a plant period: this
    driver is the simulated joint, the loop reading it adds none.

    With ``lockstep`` the plant advances exactly one period per command written (the first
    ``read`` after ``start`` gives the start state), never by the wall clock: a slow machine
    slows the run and never changes it.
    """

    def __init__(self, plant: Plant, disturbance=None, max_catch_up: int = 1000) -> None:
        self.plant = plant
        self.disturbance = disturbance if disturbance is not None else NoDisturbance()
        self.period_s = float(plant.dt)
        self.command_name = plant.command_name
        self.max_catch_up = int(max_catch_up)
        self._u = plant.safe_command()
        self._stopped = True
        self._t0 = 0.0
        self._steps = 0
        self._meas: JointState | None = None
        self._fresh = False
        self._caught_up = 0
        self._sensors = None if plant.sensing.is_ideal else SensorStream(plant.sensing)

    def start(self, x0: Start | None = None, timeout_s: float = 1.0) -> float:
        x0 = x0 or StartState(0.0, 0.0)
        self._meas = self.plant.reset(x0.theta, x0.theta_dot, x0.tau)
        if self._sensors is not None:
            self._sensors.start(self._meas)
            self._meas = self._sensors.read(self._meas)
        self.disturbance.reset()
        return self._armed()

    def _armed(self) -> float:
        """The plant reset: hold its safe command, count periods from now (returned [s])."""
        self._u = self.plant.safe_command()
        self._stopped = False
        self._steps = 0
        self._fresh = True
        self.meas_time_s = None
        self._t0 = time.perf_counter()
        return self._t0

    def _advance(self) -> None:
        if self.lockstep:
            if getattr(self, "_cmd_new", False):
                self._cmd_new = False
                u = self.plant.safe_command() if self._stopped else self._u
                self._meas = self._step_once(u, self._steps * self.period_s)
                self._steps += 1
                self._fresh = True
            return
        due = int(math.floor((time.perf_counter() - self._t0) / self.period_s + 0.5))
        n = due - self._steps
        if n <= 0:
            return
        if n > self.max_catch_up:  # the process was suspended: do not simulate a backlog
            self._caught_up += n - self.max_catch_up
            self._steps += n - self.max_catch_up
            n = self.max_catch_up
        u = self.plant.safe_command() if self._stopped else self._u
        dt = self.period_s
        for _ in range(n):
            self._meas = self._step_once(u, self._steps * dt)
            self._steps += 1
        self._fresh = True

    def _step_once(self, u, t: float):
        """One plant period at time t [s] under u, with the disturbance's torque; the
        measurement through the joint's sensors."""
        meas = self.plant.step(u, self.disturbance.torque(t, self.plant.true_state()))
        return meas if self._sensors is None else self._sensors.read(meas)

    def read(self, wait_s: float = 0.0) -> JointState | None:
        self._advance()
        if not self._fresh and wait_s > 0:
            t_end = time.perf_counter() + wait_s
            while not self._fresh and time.perf_counter() < t_end:
                self._advance()
        if not self._fresh:
            return None
        self._fresh = False
        self.meas_time_s = self._steps * self.period_s
        return self._meas

    def write(self, u: float) -> None:
        if not math.isfinite(u):
            raise JointlabError(f"command u={u!r} is not finite")  # the monitor stops first
        self._u = float(u)
        self._cmd_new = True

    def stop(self) -> None:
        self._advance()
        self._stopped = True
        self._u = self.plant.safe_command()
        self._cmd_new = True  # (lockstep: a stopped loop's STOP a cycle steps the safe stop)

    def joint_stopped(self) -> bool:
        return self._stopped

    def held_command(self) -> float | None:
        return self.plant.safe_command() if self._stopped else self._u

    def stats(self) -> dict:
        return {"plant": self.plant.name, "plant_steps": self._steps,
                "skipped_plant_steps": self._caught_up}
