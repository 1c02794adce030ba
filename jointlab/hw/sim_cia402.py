"""A simulated CiA 402 drive (CANopen) on a ``canopen.Network``: ``SimCia402Drive``, its
shipped EDS (``default_eds``) and units (``sim_units``); what it does is described in
``jointlab.hw.bus_sim``.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from importlib import resources
from pathlib import Path

from jointlab.hw import cia402
from jointlab.hw.can_sim import PlantClock
from jointlab.hw.cia402 import OD, State, Units

#: EMCY codes the simulated drive sends (CiA 301)
EMCY_SYNC_LOST = 0x8100
EMCY_HEARTBEAT = 0x8130
EMCY_GENERIC = 0x1000

_FMT = {1: "?", 2: "b", 3: "h", 4: "i", 5: "B", 6: "H", 7: "I"}


def _fraction(x: float) -> tuple[int, int]:
    """x as a ratio of two whole numbers (numerator, denominator <= 10^6)."""
    from fractions import Fraction

    f = Fraction(x).limit_denominator(10 ** 6)
    return int(f.numerator), int(f.denominator)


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
        self.clock = PlantClock(plant, disturbance)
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
