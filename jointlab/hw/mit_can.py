"""The MIT mini-cheetah CAN protocol: frames, a driver behind ``Driver``, over ``python-can``.

``--robot mit://INTERFACE/CHANNEL?node=N[&master=M][&p_max=..][&v_max=..][&t_max=..]
[&tau_max=..][&kp_max=..][&kd_max=..][&command_per_t=..][&sim=1]``, e.g.
``mit://socketcan/can0?node=1&p_max=12.5&v_max=45&t_max=18&tau_max=18``.

Frames (standard 11-bit ids, big-endian bit fields, as the mini-cheetah firmware):

* command, to id ``node``, 8 bytes: p_des 16 bits, v_des 12, kp 12, kd 12, t_ff 12, each
  linear over its range ([-p_max, p_max] rad, [-v_max, v_max] rad/s, [0, kp_max] N m/rad,
  [0, kd_max] N m s/rad, [-t_max, t_max]); a value outside its range is saturated (counted);
* enter motor mode ``FF x7 FC``, exit motor mode ``FF x7 FD``, zero position ``FF x7 FE``;
* reply, to id ``master``, 6 bytes: the node id, position 16 bits, velocity 12, torque 12
  (over [-p_max, p_max], [-v_max, v_max], [-tau_max, tau_max]).

Packing rounds to the nearest code (the firmware truncates), so a value on the code grid
round-trips exactly. The driver sends the controller's command as t_ff (kp = kd = 0: the
actuator is a torque source; ``command_per_t`` command units per t unit) and reads the
reply to each command as the next measurement. A reply whose velocity or torque sits at the
end of its range (the true value may be beyond it) is reported to the safety monitor as a
bad measurement; replies of another length or node are dropped and counted.
"""

from __future__ import annotations

import math
import time
from dataclasses import fields

from jointlab.errors import JointlabError
from jointlab.hw.driver import BusDriver
from jointlab.hw.mit_frames import (
    ENTER,
    EXIT,
    MitRanges,
    message,
    pack_command,
    unpack_command,
    unpack_reply,
)
from jointlab.signals import JointState


class LockstepBus:
    """A python-can bus whose ``send`` first lets in-process simulated devices (``pump``)
    take the frame and answer it: one thread, deterministic."""

    def __init__(self, bus, peers: tuple = ()) -> None:
        self.bus = bus
        self.peers = list(peers)

    def send(self, msg) -> None:
        self.bus.send(msg)
        for p in self.peers:
            p.pump()

    def recv(self, timeout: float | None = None):
        return self.bus.recv(timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()


class MitDriver(BusDriver):
    """One MIT-protocol actuator (see the module docstring). bus: a python-can bus (or a
    ``LockstepBus``); node: the actuator's id; master: the id its replies carry."""

    def __init__(self, bus, node: int, ranges: MitRanges | None = None, master: int = 0,
                 period_s: float = 1e-3, command_name: str = "t_ff [command units]",
                 reply_wait_s: float | None = None) -> None:
        self.bus = bus
        self.node = int(node)
        self.master = int(master)
        self.ranges = ranges or MitRanges()
        self.period_s = float(period_s)
        self.command_name = command_name
        self.reply_wait_s = 0.8 * self.period_s if reply_wait_s is None else reply_wait_s
        self._pending: JointState | None = None
        self._replies = 0
        self._sent = 0
        self._held = 0.0
        self._stopped = False
        self.on_close: list = []
        self.sim: object | None = None
        self.supervise_heartbeat = False  # the MIT protocol has none
        self.counters = {"commands": 0, "replies": 0, "malformed": 0, "other_node": 0,
                         "saturated": 0, "at_range_end": 0, "late": 0}

    def _recv_reply(self, until: float) -> JointState | None:
        """The newest reply of this node before ``until`` (perf_counter s), or None."""
        newest: JointState | None = None
        while True:
            left = until - time.perf_counter()
            msg = self.bus.recv(max(0.0, left) if newest is None else 0.0)
            if msg is None:
                return newest
            if msg.arbitration_id != self.master or msg.is_error_frame:
                continue
            data = bytes(msg.data)
            if len(data) != 6:
                self.counters["malformed"] += 1
                continue
            if data[0] != self.node:
                self.counters["other_node"] += 1
                continue
            _, p, v, tau, cv, ct = unpack_reply(self.ranges, data)
            self._replies += 1
            self.counters["replies"] += 1
            self.meas_time_s = (self._replies - 1) * self.period_s
            ends = (0, 4095)
            self.meas_fault = None
            if cv in ends or ct in ends:
                self.counters["at_range_end"] += 1
                which = "velocity" if cv in ends else "torque"
                rng = self.ranges.v_max if cv in ends else self.ranges.tau_max
                self.meas_fault = (f"MIT actuator {self.node}: {which} at the end of its "
                                   f"range +-{rng:g} (the true value may be beyond)")
            newest = JointState(p, v, tau)

    def start(self, x0=None, timeout_s: float = 1.0) -> float:
        import can

        t_end = time.perf_counter() + timeout_s
        try:
            while self.bus.recv(0.0) is not None:  # what was there before is not ours
                pass
            self.bus.send(message(self.node, ENTER))
        except can.CanError as e:
            raise JointlabError(f"MIT actuator {self.node}: cannot send: {e}") from None
        m = self._recv_reply(t_end)
        if m is None:
            raise JointlabError(f"MIT actuator {self.node} does not answer (is it powered, "
                                f"the id and bitrate right, or serve-sim --bus running?)")
        self._pending = m
        self._held = 0.0
        return time.perf_counter()

    def read(self, wait_s: float = 0.0) -> JointState | None:
        if self._pending is not None:
            first, self._pending = self._pending, None
            return first
        n0 = self._replies
        m = self._recv_reply(time.perf_counter() + max(wait_s, self.reply_wait_s))
        if m is not None and self._replies - n0 > 1:
            self.counters["late"] += self._replies - n0 - 1
        return m

    def _command(self, t: float) -> None:
        frame, sat = pack_command(self.ranges, 0.0, 0.0, 0.0, 0.0, t)
        self.counters["saturated"] += sat
        self.bus.send(message(self.node, frame))
        self.counters["commands"] += 1
        _, _, _, _, tq = unpack_command(self.ranges, frame)
        self._held = tq * self.ranges.command_per_t

    def write(self, u: float) -> None:
        if not math.isfinite(u):
            raise JointlabError(f"command u={u!r} is not finite")
        self._command(u / self.ranges.command_per_t)

    def stop(self) -> None:
        """Zero torque, then exit motor mode (latched: the actuator needs enter again)."""
        self._stopped = True
        self._command(0.0)
        self.bus.send(message(self.node, EXIT))

    def joint_stopped(self) -> bool:
        return self._stopped

    def held_command(self) -> float | None:
        return self._held

    def sim_log_columns(self, log) -> dict:
        """sim=1: the simulated actuator's disturbance torque per row (``tau_ext``)."""
        from jointlab.hw.can_sim import tau_ext_column

        if self.sim is None:
            return {}
        return {"tau_ext": tau_ext_column(log, self.sim, self.period_s, 0)}

    def stats(self) -> dict:
        out = {**self.counters, "node": self.node}
        if self.sim is not None:  # sim=1: the simulated actuator's own counters
            out["device"] = self.sim.stats()  # type: ignore[attr-defined]
        return out

    def close(self) -> None:
        self.bus.shutdown()
        for f in self.on_close:
            f()
        self.on_close = []


_RANGE_KEYS = tuple(f.name for f in fields(MitRanges))


def ranges_from(b, default: MitRanges) -> MitRanges:
    """The URL's range parameters over ``default``."""
    kw = {}
    for k in _RANGE_KEYS:
        v = b.get(k)
        if v is not None:
            try:
                kw[k] = float(v)
            except ValueError:
                raise JointlabError(f"--robot: {k}={v!r} is not a number") from None
    return MitRanges(**{**default.__dict__, **kw})


_channels = iter(range(1, 1 << 30))


def driver_for(url: str, case) -> MitDriver:
    """``--robot mit://...`` for one case: on ``sim=1`` a simulated actuator with the case's
    plant, start state and disturbance on a fresh in-process bus, in lockstep."""
    from jointlab.hw.can_bus import need_can_libraries

    need_can_libraries()
    import can

    from jointlab.hw.can_bus import parse_bus_url
    from jointlab.hw.can_sim import LockstepCanBus
    from jointlab.hw.sim_mit import SimMitActuator, sim_mit_ranges

    b = parse_bus_url(url, "mit", extra=("master", *_RANGE_KEYS))
    master = int(b.get("master", "0") or 0)
    if not 0 <= master <= 0x7FF or master == b.node:
        raise JointlabError(f"--robot {url!r}: master={master} must be in [0, 2047] and not "
                            f"the node id")
    period = case.control_period or case.plant.dt
    if b.sim:
        ranges = ranges_from(b, sim_mit_ranges(case.plant))
        ch = f"jointlab-mit-{b.channel}-{next(_channels)}"
        sim = SimMitActuator(case.plant, LockstepCanBus(ch), b.node, master, ranges,
                             case.disturbance, case.x0, threaded=False)
        lock = LockstepBus(LockstepCanBus(ch), (sim,))
        drv = MitDriver(lock, b.node, ranges, master, period, case.plant.command_name)
        drv.sim = sim
        drv.on_close.append(sim.close)
        return drv
    try:
        bus = can.Bus(**b.bus_kwargs())
    except (can.CanError, OSError, ValueError, ImportError) as e:
        raise JointlabError(f"cannot open CAN bus {b.interface}/{b.channel}: {e}") from None
    return MitDriver(bus, b.node, ranges_from(b, MitRanges()), master, period,
                     case.plant.command_name)

