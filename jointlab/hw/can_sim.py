"""The in-process lockstep CAN bus and what every simulated bus device shares.

``LockstepCanBus`` / ``lockstep_pair`` / ``pumped_network``: each frame taken and answered
before ``send`` returns, so a run is deterministic on a loaded machine; ``PlantClock``: a
plant stepped one period at a time, its disturbance and sensors applied (the devices of
``sim_cia402`` and ``sim_mit``); ``tau_ext_column``: a device's disturbance torque per log
row. The devices and the lockstep runner: ``jointlab.hw.bus_sim``.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from jointlab.disturbances import NoDisturbance
from jointlab.sensing import SensorStream
from jointlab.signals import JointState


def pumped_network(bus, peers: tuple = ()):
    """A ``canopen.Network`` on ``bus`` without a receive thread: ``pump()`` delivers every
    frame its bus holds, in order, in the calling thread. With ``peers`` (other pumped
    networks on the same in-process bus) each ``send_message`` first lets the peers take
    the frame (and answer it), then takes their answers: a master and a simulated device in
    lockstep, one thread, deterministic whatever the machine's load."""
    import canopen

    class _Pumped(canopen.Network):
        _pumping: bool = False
        _peers: tuple = ()

        def pump(self) -> int:
            if self._pumping:
                return 0
            self._pumping = True
            n = 0
            try:
                while self.bus is not None:
                    msg = self.bus.recv(0)
                    if msg is None:
                        return n
                    if not (msg.is_error_frame or msg.is_remote_frame):
                        self.notify(msg.arbitration_id, msg.data, msg.timestamp)
                        n += 1
            finally:
                self._pumping = False
            return n

        def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
            super().send_message(can_id, data, remote)
            for p in self._peers:
                p.pump()
            if self._peers:
                self.pump()

        def disconnect(self) -> None:
            if self.bus is not None:
                self.bus.shutdown()
            self.bus = None

    net = _Pumped(bus)
    net._pumping = False
    net._peers = tuple(peers)
    return net


class LockstepCanBus:
    """One end of an in-process CAN bus for lockstep runs: ``send`` appends the frame to
    every other end's queue (in order, no copy: python-can's ``virtual`` bus deep-copies
    every frame, ~0.1 ms each on a loaded 2-core VM, more than four frames a 1 ms cycle
    allow); ``recv`` takes the oldest. The subset of ``can.BusABC`` that ``canopen`` and
    the MIT driver use."""

    def __init__(self, channel: str, _peers: dict | None = None) -> None:
        import collections

        self.channel_info = f"jointlab lockstep bus {channel}"
        self._q: collections.deque = collections.deque()
        self._ends = _LOCKSTEP.setdefault(channel, [])
        self._ends.append(self)
        self._channel = channel

    def send(self, msg, timeout: float | None = None) -> None:
        for end in self._ends:
            if end is not self:
                end._q.append(msg)

    def recv(self, timeout: float | None = None):
        try:
            return self._q.popleft()
        except IndexError:
            pass
        if timeout:
            t_end = time.perf_counter() + timeout
            while time.perf_counter() < t_end:
                time.sleep(5e-5)
                if self._q:
                    return self._q.popleft()
        return None

    def send_periodic(self, msgs, period: float, duration: float | None = None,
                      store_task: bool = True, **kwargs):
        from can.broadcastmanager import ThreadBasedCyclicSendTask

        return ThreadBasedCyclicSendTask(self, threading.Lock(), msgs,  # type: ignore[arg-type]
                                         period, duration)

    def shutdown(self) -> None:
        if self in self._ends:
            self._ends.remove(self)
        if not self._ends:
            _LOCKSTEP.pop(self._channel, None)


_LOCKSTEP: dict[str, list] = {}


def lockstep_pair(channel: str):
    """(master network, device network) on one in-process ``LockstepCanBus`` ``channel``,
    pumped in lockstep (``pumped_network``)."""
    dev = pumped_network(LockstepCanBus(channel))
    master = pumped_network(LockstepCanBus(channel), peers=(dev,))
    return master, dev

class PlantClock:
    """The plant stepped one period at a time, its disturbance and sensors applied."""

    def __init__(self, plant, disturbance=None) -> None:
        self.plant = plant
        self.disturbance = disturbance if disturbance is not None else NoDisturbance()
        self.sensors = None if plant.sensing.is_ideal else SensorStream(plant.sensing)
        self.steps = 0
        self.meas = JointState(0.0, 0.0, 0.0)
        self.tau_ext: list[float] = []  # the disturbance torque of each step [N m]

    def reset(self, theta: float, theta_dot: float, tau: float | None) -> JointState:
        self.meas = self.plant.reset(theta, theta_dot, tau)
        if self.sensors is not None:
            self.sensors.start(self.meas)
            self.meas = self.sensors.read(self.meas)
        self.disturbance.reset()
        self.steps = 0
        self.tau_ext = []
        return self.meas

    def step(self, u: float) -> JointState:
        t = self.steps * self.plant.dt
        te = self.disturbance.torque(t, self.plant.true_state())
        self.tau_ext.append(te)
        meas = self.plant.step(u, te)
        self.meas = meas if self.sensors is None else self.sensors.read(meas)
        self.steps += 1
        return self.meas

def tau_ext_column(log, sim, period_s: float, first: int) -> np.ndarray:
    """The disturbance torque [N m] of the period each row's command drove, as ``simulate``
    logs it (``tau_ext``), from a simulated device's record: row k's measurement has the
    sensor time t (``meas_time_s``); the step its command drove is the one ``first`` +
    round(t / period) (CiA 402: the next SYNC's; MIT: the next command's). NaN where that
    step did not run; the rows after the last step that ran (the run's last command, whose
    period the real-time loop ends before) repeat its value, as the hand goes on pushing."""
    t = np.asarray(log["meas_time_s"], dtype=float)
    out = np.full(len(t), np.nan)
    ok = np.isfinite(t)
    idx = first + np.rint(t[ok] / period_s).astype(int)
    rec = getattr(sim, "tau_ext_at", None)  # CiA 402: by SYNC count; MIT: a list
    if rec is not None:
        out[ok] = [rec.get(int(i), np.nan) for i in idx]
    else:
        h = sim.clock.tau_ext
        out[ok] = [h[i] if 0 <= i < len(h) else np.nan for i in idx]
    ran = np.flatnonzero(np.isfinite(out))
    if ran.size:
        out[ran[-1] + 1:] = out[ran[-1]]
    return out
