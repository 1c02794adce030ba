"""Simulated devices on a CAN bus: a CiA 402 drive (CANopen) and an MIT-protocol actuator.

Each wraps any jointlab plant (with its sensors, ``plant.sensing``, applied here once, as the
joint server does) and is stepped by the bus, not by a clock. On the in-process lockstep bus
(``LockstepCanBus``, ``lockstep_pair``: each frame taken and answered before ``send``
returns) a run is deterministic; ``run_lockstep`` runs a case's cycles so, without deadlines.
On any other python-can bus (``virtual`` across threads, ``udp_multicast``, SocketCAN) the
device serves from receive threads (``serve_bus``, ``jointlab serve-sim --bus``):

* ``SimCia402Drive``: a ``canopen.LocalNode`` with the object dictionary of the shipped EDS
  (``jointlab/hw/data/sim_drive.eds``): SDO server, NMT, heartbeat producer and consumer,
  EMCY producer, the CiA 402 state machine (``cia402.DriveStateMachine``) and a PDO engine
  that follows the mapping the master wrote into 0x1400-0x1A01. Every SYNC steps the plant
  one period under the target torque received before it (RPDO, applied on receipt), then
  sends the synchronous TPDOs with the new measurement. Until the first target after the
  drive is enabled its clock stands (the measurement at its start state is re-sent), as the
  UDP joint server waits for its first command. Outside OPERATION_ENABLED the plant runs on
  its safe command (``Plant.safe_command``: zero current, a centred valve). A SYNC lost for
  ``sync_timeout_s`` or the master's heartbeat for its consumer time (0x1016) faults the
  drive (EMCY 0x8100 / 0x8130, torque off).
* ``SimMitActuator``: the MIT mini-cheetah frames (``jointlab.hw.mit_can``): enter / exit
  motor mode, zero position; each command frame steps the plant one period under
  ``kp (p_des - p) + kd (v_des - v) + t_ff`` and is answered by one reply frame.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from importlib import resources
from pathlib import Path

import numpy as np

from jointlab.disturbances import NoDisturbance
from jointlab.hw import cia402
from jointlab.hw.cia402 import OD, State, Units
from jointlab.sensing import SensorStream
from jointlab.signals import JointState

#: EMCY codes the simulated drive sends (CiA 301)
EMCY_SYNC_LOST = 0x8100
EMCY_HEARTBEAT = 0x8130
EMCY_GENERIC = 0x1000

_FMT = {1: "?", 2: "b", 3: "h", 4: "i", 5: "B", 6: "H", 7: "I"}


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


def default_eds() -> Path:
    """The shipped EDS of the simulated drive."""
    return Path(str(resources.files("jointlab.hw") / "data" / "sim_drive.eds"))


def sim_units(plant) -> Units:
    """The simulated drive's units for ``plant``: the bus resolves at least what the plant's
    sensors do. Position: increments a revolution = 2 pi / the angle quantum where that is
    a whole number (2^16 for the hydraulic hip, 2^19 for the ARMAR-6 elbow: the bus then
    carries the sensor's counts exactly), else 2^20; gear 1 (the encoder at the joint).
    Torque: one per-mille is the fewest whole sensor counts (to 1e-4; the rated torque in
    mN m is a whole number) for +-32767 per-mille to span +-600 N m (hydraulic: the hip's
    step asks up to 392 N m) / +-100 N m (else): 2 counts (0.0183 N m) for the hip, 1
    (0.0031 N m) for the elbow; 20 N m rated without a quantum. Velocity in
    milli-increments per second (velocity factor 1000, 0x6096).
    Command: its range (``command_limits``, else +-5e4) over +-32000 per-mille."""
    q = float(plant.sensing.theta_quantum_rad)
    n = 2.0 * math.pi / q if q > 0 else 0.0
    inc = int(round(n)) if n > 0 and abs(n - round(n)) < 1e-6 * n else 2 ** 20
    from jointlab.plants.base import HydraulicPlant

    tq = float(plant.sensing.tau_quantum_nm)
    span = 600.0 if isinstance(plant, HydraulicPlant) else 100.0  # |tau| it must carry [N m]
    counts = max(1, math.ceil(span / (32767 * tq))) if tq > 0 else 1
    rated_mnm = max(1, int(math.floor(counts * tq * 1e6))) if tq > 0 else 20000
    lim = plant.command_limits() if hasattr(plant, "command_limits") else None
    umax = max(abs(lim[0]), abs(lim[1])) if lim else 5.0e4
    rated_ma = max(1, int(math.ceil(umax * 1e6 / 32000.0)))
    return Units(increments_per_rev=inc, gear_ratio=1.0, rated_torque_nm=rated_mnm / 1000.0,
                 rated_command=rated_ma / 1000.0, max_per_mille=32767, velocity_scale=1000.0)


class _PlantClock:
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


class SimCia402Drive:
    """A simulated CiA 402 drive on a ``canopen.Network`` (see the module docstring).

    x0: the start state (theta [rad], theta_dot [rad/s], tau [N m] or None: holding its
    weight); sync_timeout_s: the drive's SYNC watchdog [s] (0: off).
    """

    def __init__(self, plant, network, node_id: int = 1, eds: str | Path | None = None,
                 disturbance=None, x0=None, sync_timeout_s: float = 0.02,
                 units: Units | None = None) -> None:
        import canopen

        self.network = network
        self.node_id = int(node_id)
        self.clock = _PlantClock(plant, disturbance)
        self.plant = plant
        self.units = units or sim_units(plant)
        self.sm = cia402.DriveStateMachine()
        self.sync_timeout_s = float(sync_timeout_s)
        self.node = canopen.LocalNode(self.node_id, canopen.import_od(
            str(eds or default_eds()), self.node_id))
        self._lock = threading.RLock()
        self.counters = {"syncs": 0, "steps": 0, "rpdo": 0, "tpdo": 0, "rpdo_malformed": 0,
                         "rpdo_out_of_range": 0, "refused_commands": 0, "emcy": 0}
        self.mode = 0
        self.target = 0           # target torque [per mille]
        self.error_code = 0
        self.fault_reason: str | None = None
        self._commanded = False   # a target arrived since enabling: the clock runs
        self._started = False     # the plant has run (its clock never stops again)
        self._t_sync: float | None = None
        self._t_master_hb: float | None = None
        self._rpdo: dict[int, list] = {}
        self._tpdo: list = []
        self._pdo_dirty = True
        self.heartbeat_enabled = True
        self.drop_tpdo: dict[int, int] = {}  # tests: COB-ID -> how many of its frames to lose
        self.tau_ext_at: dict[int, float] = {}  # SYNC number -> its step's disturbance [N m]
        self.supervise = True  # the wall-clock watchdogs (SYNC, the master's heartbeat)
        x = x0 if x0 is not None else None
        self.clock.reset(x.theta if x else 0.0, x.theta_dot if x else 0.0,
                         x.tau if x else None)
        self._init_od()
        network.add_node(self.node)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        network.subscribe(0x80, self._on_sync)
        self._stop = threading.Event()
        self._watch = threading.Thread(target=self._watchdog, name="sim-cia402-watchdog",
                                       daemon=True)
        self._watch.start()
        self.node.nmt.state = "PRE-OPERATIONAL"
        network.send_message(0x700 + self.node_id, bytes([0]))  # boot-up

    # -- the object dictionary -------------------------------------------------------------
    def _set(self, obj: cia402.Obj, value: int) -> None:
        self.node.data_store.setdefault(obj.index, {})[obj.sub] = obj.pack(value)

    def _get(self, index: int, sub: int) -> int:
        obj = self.node._find_object(index, sub)
        return int(struct.unpack("<" + _FMT[obj.data_type],
                                 self.node.get_data(index, sub))[0])

    def _init_od(self) -> None:
        u = self.units
        frac = _fraction(u.increments_per_rev)
        self._set(OD.ENCODER_INCREMENTS, frac[0])
        self._set(OD.ENCODER_REVS, frac[1])
        g = _fraction(u.gear_ratio)
        self._set(OD.GEAR_MOTOR_REVS, g[0])
        self._set(OD.GEAR_SHAFT_REVS, g[1])
        self._set(OD.RATED_TORQUE, int(round(u.rated_torque_nm * 1000)))
        self._set(OD.RATED_CURRENT, int(round(u.rated_command * 1000)))
        self._set(OD.MAX_TORQUE, u.max_per_mille)
        vf = _fraction(u.velocity_scale)
        self._set(OD.VELOCITY_FACTOR_NUM, vf[0])
        self._set(OD.VELOCITY_FACTOR_DIV, vf[1])

    def _on_read(self, index: int, subindex: int, od) -> int | None:
        """SDO reads of the live objects."""
        with self._lock:
            live = {OD.STATUSWORD.index: self.sm.statusword,
                    OD.MODE_DISPLAY.index: self.mode,
                    OD.ERROR_CODE.index: self.error_code,
                    OD.ERROR_REGISTER.index: 1 if self.error_code else 0}
            if index in live:
                return live[index]
            if index in (OD.POSITION_ACTUAL.index, OD.VELOCITY_ACTUAL.index,
                         OD.TORQUE_ACTUAL.index):
                return self._actual()[index]
        return None

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        """SDO writes (also what the PDO engine stores)."""
        with self._lock:
            if index == OD.CONTROLWORD.index:
                self._controlword(OD.CONTROLWORD.unpack(data))
            elif index == OD.MODE.index:
                self.mode = OD.MODE.unpack(data)
            elif index == OD.TARGET_TORQUE.index:
                self._target(OD.TARGET_TORQUE.unpack(data))
            elif 0x1400 <= index <= 0x1BFF:
                self._pdo_dirty = True
            elif index == OD.CONSUMER_HEARTBEAT.index:
                self._t_master_hb = None
                self._subscribe_master_hb(OD.CONSUMER_HEARTBEAT.unpack(data))

    # -- the drive ----------------------------------------------------------------------
    def _controlword(self, cw: int) -> None:
        before = self.sm.state
        after = self.sm.command(cw)
        self.counters["refused_commands"] = self.sm.refused
        if after is State.OPERATION_ENABLED and before is not State.OPERATION_ENABLED:
            self._commanded = self._started  # a fresh enable waits for its first target
        if before is State.FAULT and after is not State.FAULT:
            self.error_code = 0
            self.fault_reason = None
            self.node.emcy.reset()

    def _target(self, per_mille: int) -> None:
        if abs(per_mille) > self.units.max_per_mille or self.mode != cia402.MODE_CST:
            self.counters["rpdo_out_of_range"] += 1  # refused: the last target stays
            return
        self.target = per_mille
        if self.sm.torque_enabled:
            self._commanded = True

    def fault(self, code: int = EMCY_GENERIC, reason: str = "injected fault") -> None:
        """A drive fault: torque off, FAULT, EMCY ``code`` sent."""
        with self._lock:
            if self.sm.state is State.FAULT:
                return
            self.sm.fault()
            self.error_code = int(code)
            self.fault_reason = reason
            self.counters["emcy"] += 1
        self.node.emcy.send(int(code), 1)

    def force_state(self, state: State) -> None:
        """Put the drive in ``state`` on its own (e.g. its safe torque off input)."""
        with self._lock:
            self.sm.state = state

    def _actual(self) -> dict[int, int]:
        m, u = self.clock.meas, self.units
        return {OD.POSITION_ACTUAL.index: u.position_counts(m.theta),
                OD.VELOCITY_ACTUAL.index: u.velocity_counts(m.theta_dot),
                OD.TORQUE_ACTUAL.index: max(-32768, min(32767, int(round(
                    m.tau / u.nm_per_mille))))}

    # -- PDOs ---------------------------------------------------------------------------
    def _entries(self, map_index: int) -> list[tuple[int, int, str]]:
        n = self._get(map_index, 0)
        out = []
        for i in range(1, n + 1):
            e = self._get(map_index, i)
            idx, sub, bits = e >> 16, (e >> 8) & 0xFF, e & 0xFF
            obj = self.node._find_object(idx, sub)
            fmt = _FMT[obj.data_type]
            if 8 * struct.calcsize("<" + fmt) != bits:
                raise ValueError(f"mapping 0x{e:08X}: 0x{idx:04X} is not {bits} bits")
            out.append((idx, sub, fmt))
        return out

    def _load_pdos(self) -> None:
        for cob in self._rpdo:
            self.network.unsubscribe(cob, self._on_rpdo)
        self._rpdo, self._tpdo = {}, []
        for i in range(4):
            if 0x1400 + i in self.node.object_dictionary:
                cob = self._get(0x1400 + i, 1)
                if not cob & 0x80000000:
                    ent = self._entries(0x1600 + i)
                    self._rpdo[cob & 0x7FF] = [ent, struct.Struct(
                        "<" + "".join(f for _, _, f in ent))]
            if 0x1800 + i in self.node.object_dictionary:
                cob = self._get(0x1800 + i, 1)
                if not cob & 0x80000000:
                    ent = self._entries(0x1A00 + i)
                    self._tpdo.append((cob & 0x7FF, self._get(0x1800 + i, 2), ent,
                                       struct.Struct("<" + "".join(f for _, _, f in ent))))
        for cob in self._rpdo:
            self.network.subscribe(cob, self._on_rpdo)
        self._pdo_dirty = False

    def _operational(self) -> bool:
        if self.node.nmt.state != "OPERATIONAL":
            return False
        if self._pdo_dirty:
            self._load_pdos()
        return True

    def _on_rpdo(self, can_id: int, data, timestamp: float) -> None:
        with self._lock:
            if not self._operational() or can_id not in self._rpdo:
                return
            ent, st = self._rpdo[can_id]
            if len(data) != st.size:
                self.counters["rpdo_malformed"] += 1
                return
            self.counters["rpdo"] += 1
            for (idx, _sub, _f), v in zip(ent, st.unpack(bytes(data)), strict=True):
                if idx == OD.CONTROLWORD.index:
                    self._controlword(v)
                elif idx == OD.TARGET_TORQUE.index:
                    self._target(v)

    def _on_sync(self, can_id: int, data, timestamp: float) -> None:
        with self._lock:
            self._t_sync = time.perf_counter()
            self.counters["syncs"] += 1
            if not self._operational():
                return
            if self.sm.torque_enabled and self._commanded:
                self.clock.step(self.units.command(self.target))
                self._started = True
                self.counters["steps"] += 1
                self.tau_ext_at[self.counters["syncs"]] = self.clock.tau_ext[-1]
            elif self._started and not self.sm.torque_enabled:
                self.clock.step(self.plant.safe_command())  # the joint goes on moving
                self.counters["steps"] += 1
                self.tau_ext_at[self.counters["syncs"]] = self.clock.tau_ext[-1]
            frames = self._tpdo_frames()
        for cob, payload in frames:
            if self.drop_tpdo.get(cob, 0) > 0:
                self.drop_tpdo[cob] -= 1
                continue
            self.network.send_message(cob, payload)

    def _tpdo_frames(self) -> list[tuple[int, bytes]]:
        act = self._actual()
        values = {OD.STATUSWORD.index: self.sm.statusword, OD.MODE_DISPLAY.index: self.mode,
                  OD.ERROR_CODE.index: self.error_code, **act}
        out = []
        n = self.counters["syncs"]
        for cob, ttype, ent, st in self._tpdo:
            if 1 <= ttype <= 240 and n % ttype == 0:
                out.append((cob, st.pack(*(values.get(idx, 0) for idx, _s, _f in ent))))
                self.counters["tpdo"] += 1
        return out

    # -- supervision ---------------------------------------------------------------------
    def _subscribe_master_hb(self, entry: int) -> None:
        self._hb_node, self._hb_ms = (entry >> 16) & 0x7F, entry & 0xFFFF
        if self._hb_ms:
            self.network.subscribe(0x700 + self._hb_node, self._on_master_hb)

    def _on_master_hb(self, can_id: int, data, timestamp: float) -> None:
        self._t_master_hb = time.perf_counter()

    def _watchdog(self) -> None:
        while not self._stop.wait(1e-3):
            now = time.perf_counter()
            with self._lock:
                if not (self.sm.torque_enabled and self.supervise):
                    continue
                ts, th = self._t_sync, self._t_master_hb
                hb_ms = getattr(self, "_hb_ms", 0)
            if self.sync_timeout_s and ts is not None and now - ts > self.sync_timeout_s:
                self.fault(EMCY_SYNC_LOST, f"SYNC lost for {(now - ts) * 1e3:.1f} ms")
            elif hb_ms and th is not None and now - th > hb_ms * 1e-3:
                self.fault(EMCY_HEARTBEAT, f"master heartbeat lost for "
                                           f"{(now - th) * 1e3:.1f} ms")

    def stop_heartbeat(self) -> None:
        """Stop producing heartbeats (a test's broken drive)."""
        self.node.nmt.stop_heartbeat()
        self.heartbeat_enabled = False

    def stats(self) -> dict:
        with self._lock:
            return {**self.counters, "state": self.sm.state.value, "plant": self.plant.name}

    def close(self) -> None:
        self._stop.set()
        self._watch.join(1.0)
        self.node.nmt.stop_heartbeat()
        self.network.unsubscribe(0x80, self._on_sync)
        for cob in self._rpdo:
            self.network.unsubscribe(cob, self._on_rpdo)


def _fraction(x: float) -> tuple[int, int]:
    """x as a ratio of two whole numbers (numerator, denominator <= 10^6)."""
    from fractions import Fraction

    f = Fraction(x).limit_denominator(10 ** 6)
    return int(f.numerator), int(f.denominator)


def sim_mit_ranges(plant):
    """The simulated MIT actuator's ranges for ``plant``: position +-pi rad, velocity +-4
    rad/s, the command's t_ff over the plant's command range (``command_limits``, else
    +-5e4; the t field carries the command: command_per_t = 1), the reply's torque over
    +-600 N m (hydraulic: the hip's step asks up to 392 N m) / +-100 N m (else)."""
    from jointlab.hw.mit_can import MitRanges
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
        from jointlab.hw.mit_can import MitRanges

        self.plant = plant
        self.bus = bus
        self.node = int(node)
        self.master = int(master)
        self.ranges = ranges or MitRanges()
        self.clock = _PlantClock(plant, disturbance)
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
        from jointlab.hw.mit_can import _message, pack_reply

        m = self.clock.meas
        self.bus.send(_message(self.master, pack_reply(self.ranges, self.node,
                                                       m.theta - self._offset, m.theta_dot,
                                                       m.tau)))
        self.counters["replies"] += 1

    def handle(self, can_id: int, data: bytes) -> None:
        """One frame from the bus."""
        from jointlab.hw.mit_can import ENTER, EXIT, ZERO, unpack_command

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
    if isinstance(sim, SimCia402Drive):
        rec = sim.tau_ext_at
        out[ok] = [rec.get(int(i), np.nan) for i in idx]
    else:
        h = sim.clock.tau_ext
        out[ok] = [h[i] if 0 <= i < len(h) else np.nan for i in idx]
    ran = np.flatnonzero(np.isfinite(out))
    if ran.size:
        out[ran[-1] + 1:] = out[ran[-1]]
    return out


def run_lockstep(case, driver, limits=None, duration: float | None = None,
                 stop_after_stop_s: float = 0.05, wall_clock_watchdogs: bool = False):
    """Run one case's controller, through the safety monitor, against a lockstep simulated
    device's ``driver``, one cycle after the other as fast as the machine goes (no
    deadlines: the device's clock is the bus's, one period per SYNC / command frame). The
    cycle is the real-time loop's (``read``, ``SafetyMonitor.cycle``, the same log columns,
    the stop re-sent for ``stop_after_stop_s`` of cycles), so the run is deterministic on a
    loaded machine. The wall-clock watchdogs of the simulated device (SYNC lost, the
    master's heartbeat, the MIT CAN timeout) and the driver's heartbeat check are off unless
    ``wall_clock_watchdogs``: a stall of this machine is not a lost frame when the bus's
    clock is the cycle count. Returns (Log, the monitor's report)."""
    from jointlab.hw.safety import SafetyLimits, SafetyMonitor
    from jointlab.log import Log
    from jointlab.log.mcap import FIELDS
    from jointlab.signals import Reference

    period = case.control_period or case.plant.dt
    dur = case.duration if duration is None else float(duration)
    n = int(round(dur / period))
    t = np.arange(n) * period
    ref = case.reference.sample(t)
    arrs = [np.broadcast_to(np.asarray(getattr(ref, f), dtype=float), t.shape).tolist()
            for f in ("theta", "theta_dot", "theta_ddot", "tau_ff")]
    mon = SafetyMonitor(case.controller, driver, limits or SafetyLimits.for_plant(case.plant),
                        period)
    rows = []
    stop_k = None
    nan = math.nan
    last = JointState(nan, nan, nan)
    if not wall_clock_watchdogs:  # the bus's time is not the wall clock's here
        driver.lockstep = True
    try:
        driver.start(case.x0)
        mon.rearm()
        for k in range(n):
            r = Reference(arrs[0][k], arrs[1][k], arrs[2][k], arrs[3][k])
            meas = driver.read(0.0)
            held = driver.held_command()
            cmd = mon.cycle(k, meas, r)
            if meas is not None:
                last = meas
            if mon.stopped and stop_k is None:
                stop_k = k
            rows.append((k * period, last.theta, last.theta_dot, last.tau, cmd.tau_des, cmd.u,
                         r.theta, r.theta_dot, r.tau_ff, 0.0, mon.compute_s,
                         1.0 if meas is not None else 0.0, 1.0 if mon.stopped else 0.0,
                         nan if driver.meas_time_s is None else driver.meas_time_s,
                         nan if held is None else float(held)))
            if stop_k is not None and (k - stop_k) * period >= stop_after_stop_s:
                break
        if stop_k is None and getattr(driver, "steps_on_sync", False):
            driver.read(0.0)  # the last command's period (``simulate`` runs it too)
    finally:
        driver.stop()
        driver.close()
    a = np.array(rows, dtype=float).reshape(-1, len(FIELDS))
    cols = {f: a[:, i].copy() for i, f in enumerate(FIELDS)}
    log = Log(cols,
              {"driver": type(driver).__name__, "control_period_s": period,
               "case": case.label, "plant": case.plant.name})
    if hasattr(driver, "sim_log_columns"):  # the disturbance, as ``simulate``'s tau_ext
        log.columns.update(driver.sim_log_columns(log))
    return log, mon.report()


def serve_bus(url: str, plant_name: str, duration_s: float | None = None,
              sensing: str = "realistic", start_rad: float = 0.0, out=None,
              stop: threading.Event | None = None) -> dict:
    """``jointlab serve-sim --plant NAME --bus URL``: a simulated CiA 402 drive
    (``canopen://INTERFACE/CHANNEL?node=N[&eds=FILE]``) or MIT actuator
    (``mit://...?node=N[&master=M][&ranges]``) on a bus other processes reach (python-can's
    ``udp_multicast``, SocketCAN ``vcan``; ``virtual`` reaches this process's threads only).
    The joint starts at ``start_rad`` [rad], at rest, holding its weight, and stays where
    the last client left it (as a real joint). Prints ``listening URL ...`` (an MIT
    actuator: with its ranges, ``ranges p_max=..&v_max=..``, which the client's URL must
    repeat: they are the firmware's constants, not on the wire), serves until
    ``duration_s`` [s], SIGTERM / SIGINT or ``stop``, then prints its counters as one JSON
    line and returns them."""
    import json
    import signal
    import sys

    from jointlab.errors import JointlabError
    from jointlab.hw.canopen_driver import need_can_libraries, open_network, parse_bus_url

    need_can_libraries()
    import can

    from jointlab.hw.mit_can import ranges_from
    from jointlab.plants import make_plant
    from jointlab.signals import StartState

    out = out if out is not None else sys.stdout
    plant = make_plant(plant_name, sensing=sensing)
    x0 = StartState(float(start_rad), 0.0)
    ev = stop or threading.Event()
    old = {}
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGTERM, signal.SIGINT):
            old[s] = signal.signal(s, lambda *_: ev.set())
    try:
        note = ""
        if url.startswith("canopen://"):
            b = parse_bus_url(url, flag="--bus")
            net = open_network(b)
            dev: SimCia402Drive | SimMitActuator = SimCia402Drive(plant, net, b.node, b.eds,
                                                                  x0=x0)
            closers = [dev.close, net.disconnect]
        elif url.startswith("mit://"):
            from jointlab.hw.mit_can import _RANGE_KEYS

            b = parse_bus_url(url, "mit", extra=("master", *_RANGE_KEYS), flag="--bus")
            try:
                bus = can.Bus(**b.bus_kwargs())
            except (can.CanError, OSError, ValueError, ImportError) as e:
                raise JointlabError(f"cannot open CAN bus {b.interface}/{b.channel}: {e}") \
                    from None
            rg = ranges_from(b, sim_mit_ranges(plant))
            dev = SimMitActuator(plant, bus, b.node, int(b.get("master", "0") or 0), rg, x0=x0)
            closers = [dev.close]
            note = " ranges " + "&".join(f"{k}={getattr(rg, k):.17g}" for k in _RANGE_KEYS)
        else:
            raise JointlabError(f"--bus {url!r}: expected canopen://... or mit://...")
        print(f"listening {url} plant={plant_name} sensing={sensing}{note}", file=out,
              flush=True)
        ev.wait(duration_s)
        stats = dev.stats()
        for c in closers:
            c()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    print(json.dumps(stats), file=out, flush=True)
    return stats
