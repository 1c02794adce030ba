"""A simulated MIT-protocol actuator on a python-can bus: ``SimMitActuator`` and its ranges
(``sim_mit_ranges``); what it does is described in ``jointlab.hw.bus_sim``.
"""

from __future__ import annotations

import math
import threading
import time

from jointlab.hw.can_sim import PlantClock
from jointlab.hw.mit_frames import ENTER, EXIT, ZERO, MitRanges, message, pack_reply, unpack_command


def sim_mit_ranges(plant):
    """The simulated MIT actuator's ranges for ``plant``: position +-pi rad, velocity +-4
    rad/s, the command's t_ff over the plant's command range (``command_limits``, else
    +-5e4; the t field carries the command: command_per_t = 1), the reply's torque over
    +-600 N m (hydraulic: the hip's step asks up to 392 N m) / +-100 N m (else)."""
    from jointlab.plants.base import HydraulicPlant

    lim = plant.command_limits() if hasattr(plant, "command_limits") else None
    umax = max(abs(lim[0]), abs(lim[1])) if lim else 5.0e4
    tau = 600.0 if isinstance(plant, HydraulicPlant) else 100.0
    return MitRanges(p_max=math.pi, v_max=4.0, kp_max=500.0, kd_max=5.0, t_max=float(umax),
                     tau_max=tau, command_per_t=1.0)


class SimMitActuator:
    """A simulated MIT-protocol actuator on a python-can bus (see the module docstring).

    Each command frame (in motor mode) steps the plant one period under
    ``kp (p_des - p) + kd (v_des - v) + t_ff * command_per_t`` (p, v: the last measurement)
    and is answered with the new measurement; enter motor mode answers the present one
    (the clock starts with the first command); exit motor mode (and ``timeout_s`` without a
    command) puts it on its safe command, and every frame but enter is then ignored.
    Frames of another length are dropped and counted. threaded: serve the bus from a
    thread (another process's driver); else ``pump()`` (lockstep in-process).
    """

    def __init__(self, plant, bus, node: int = 1, master: int = 0, ranges=None,
                 disturbance=None, x0=None, timeout_s: float = 0.02,
                 threaded: bool = True) -> None:
        self.plant = plant
        self.bus = bus
        self.node = int(node)
        self.master = int(master)
        self.ranges = ranges or MitRanges()
        self.clock = PlantClock(plant, disturbance)
        self.timeout_s = float(timeout_s)
        self.motor_mode = False
        self.supervise = True  # the wall-clock CAN timeout
        self._started = False
        self._offset = 0.0
        self._t_cmd: float | None = None
        self._lock = threading.RLock()
        self.counters = {"commands": 0, "steps": 0, "replies": 0, "malformed": 0,
                         "ignored": 0, "timeouts": 0}
        x = x0
        self.clock.reset(x.theta if x else 0.0, x.theta_dot if x else 0.0, x.tau if x else None)
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._watchdog, daemon=True,
                                          name="sim-mit-watchdog")]
        if threaded:
            self._threads.append(threading.Thread(target=self._serve, daemon=True,
                                                  name="sim-mit-rx"))
        for t in self._threads:
            t.start()

    def _reply(self) -> None:
        m = self.clock.meas
        self.bus.send(message(self.master, pack_reply(self.ranges, self.node,
                                                       m.theta - self._offset, m.theta_dot,
                                                       m.tau)))
        self.counters["replies"] += 1

    def handle(self, can_id: int, data: bytes) -> None:
        """One frame from the bus."""
        if can_id != self.node:
            return
        with self._lock:
            if len(data) != 8:
                self.counters["malformed"] += 1
                return
            if data == ENTER:
                self.motor_mode = True
                self._t_cmd = time.perf_counter()
                self._reply()
                return
            if data == EXIT:
                self.motor_mode = False
                self._reply()
                return
            if data == ZERO:
                if not self.motor_mode:
                    self._offset = self.clock.meas.theta
                else:
                    self.counters["ignored"] += 1  # zeroing while driving: refused
                return
            if not self.motor_mode:
                self.counters["ignored"] += 1
                return
            p, v, kp, kd, t = unpack_command(self.ranges, data)
            self.counters["commands"] += 1
            self._t_cmd = time.perf_counter()
            m = self.clock.meas
            u = kp * (p - (m.theta - self._offset)) + kd * (v - m.theta_dot) \
                + t * self.ranges.command_per_t
            self.clock.step(u)
            self._started = True
            self.counters["steps"] += 1
            self._reply()

    def pump(self) -> None:
        while True:
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            if not (msg.is_error_frame or msg.is_remote_frame):
                self.handle(msg.arbitration_id, bytes(msg.data))

    def _serve(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.01)
            if msg is not None and not (msg.is_error_frame or msg.is_remote_frame):
                self.handle(msg.arbitration_id, bytes(msg.data))

    def _watchdog(self) -> None:
        while not self._stop.wait(1e-3):
            with self._lock:
                t = self._t_cmd
                if self.supervise and self.motor_mode and t is not None and \
                        time.perf_counter() - t > self.timeout_s:
                    self.motor_mode = False  # the firmware's CAN timeout: motor off
                    self.counters["timeouts"] += 1

    def stats(self) -> dict:
        return {**self.counters, "motor_mode": self.motor_mode, "plant": self.plant.name}

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1.0)
        self.bus.shutdown()
