"""A CiA 402 drive over CANopen behind the ``Driver`` interface (``canopen`` over ``python-can``).

``--robot canopen://INTERFACE/CHANNEL?node=N[&eds=FILE][&bitrate=B][&joint=FILE]
[&fault_reset=1][&sim=1]``, e.g. ``canopen://socketcan/can0?node=3&eds=drive.eds``,
``canopen://virtual/jl?node=1&sim=1`` (a simulated drive on the in-process bus, with the
case's plant and disturbance), ``canopen://udp_multicast/239.74.108.1?node=1`` (a
``serve-sim --bus`` drive in another process).

At ``start`` (all confirmed SDO transfers, before any torque): the node answers (0x1000 is
a CiA 402 drive offering CST, 0x6502), NMT pre-operational; the units from the drive's
objects or a joint file (``cia402.Units``); CST mode, zero target torque, quick stop
option 2, the cycle period (0x1006); the PDO mapping (TPDO1 statusword, position actual,
torque actual; TPDO2 velocity actual; both synchronous, every SYNC; RPDO1 controlword,
target torque, applied on receipt); heartbeat: the drive produces every
``heartbeat_ms`` and consumes the master's (0x1016, 3 x that); NMT operational; then the
state machine: shutdown -> switch on -> enable operation (a drive in FAULT is reset only
with ``fault_reset``); then one SYNC and the drive's answer: the first measurement.

Each cycle ``read`` sends SYNC (the drive samples and steps on it) and waits for both
TPDOs answering it (a TPDO lost or late makes that cycle's read None: the loop holds the
command, its watchdog counts; the next SYNC's answer is paired afresh); ``write`` sends
RPDO1 (enable operation, the command in per-mille).
``stop`` sends quick stop (the drive's safe stop: torque off, then switch on disabled,
latched: the whole enable sequence is needed again). ``joint_stopped`` / ``stop_reason``
report, for the safety monitor, a drive fault (statusword), an EMCY, the drive's heartbeat
lost for ``3 x heartbeat_ms`` or reporting another NMT state, a state the driver did not ask
for: the monitor stops the joint with that reason, which lands in the MCAP log.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from jointlab.errors import JointlabError
from jointlab.hw import cia402
from jointlab.hw.can_bus import need_can_libraries, open_network, parse_bus_url
from jointlab.hw.cia402 import OD, State, Units
from jointlab.hw.driver import BusDriver
from jointlab.signals import JointState

#: the master's own node id (its heartbeat's COB-ID is 0x700 + this)
MASTER_ID = 0x7F
#: CiA 301 / 402 EMCY codes named more precisely than canopen's classes
EMCY_NAMES = {0x8100: "communication: SYNC lost", 0x8110: "CAN overrun",
              0x8120: "CAN error passive", 0x8130: "heartbeat / life guard error",
              0x8140: "recovered from bus off", 0x8210: "PDO length error",
              0x2310: "continuous over-current", 0x3210: "DC link over-voltage",
              0x3220: "DC link under-voltage", 0x4210: "excess temperature, device",
              0x5441: "safe torque off", 0x7305: "incremental sensor fault",
              0x8611: "following error", 0xFF00: "device specific"}

class _Sdo:
    """``cia402.ObjectAccess`` over a CANopen SDO client."""

    def __init__(self, node) -> None:
        self.node = node

    def read(self, obj: cia402.Obj) -> int:
        import canopen

        try:
            return obj.unpack(self.node.sdo.upload(obj.index, obj.sub))
        except canopen.SdoAbortedError as e:
            if e.code in (0x06020000, 0x06090011):
                raise cia402.NoSuchObject(f"no object 0x{obj.index:04X}:{obj.sub}") from None
            raise

    def write(self, obj: cia402.Obj, value: int) -> None:
        import canopen

        try:
            self.node.sdo.download(obj.index, obj.sub, obj.pack(value))
        except canopen.SdoAbortedError as e:
            if e.code in (0x06020000, 0x06090011):
                raise cia402.NoSuchObject(f"no object 0x{obj.index:04X}:{obj.sub}") from None
            raise


class Cia402Driver(BusDriver):
    """One joint behind a CiA 402 drive (see the module docstring).

    (``steps_on_sync``: the drive applies a command over the period that ends at the next
    SYNC, which the next ``read`` sends.)

    network: a connected ``canopen.Network`` (``open_network``); eds: the drive's EDS/DCF
    (default: the simulated drive's); units: override the drive's own (a joint file);
    period_s: the control period = the SYNC period [s]; heartbeat_ms: the drive's heartbeat
    period [ms]; sync_wait_s: how long ``read`` waits for the TPDOs answering its SYNC [s].
    """

    steps_on_sync = True

    def __init__(self, network, node_id: int, eds: str | Path | None = None,
                 units: Units | None = None, joint_file: str | None = None,
                 period_s: float = 1e-3, command_name: str = "target torque [command units]",
                 fault_reset: bool = False, heartbeat_ms: int = 50,
                 sync_wait_s: float | None = None, sdo_timeout_s: float = 0.5,
                 own_network: bool = False) -> None:
        from jointlab.hw.sim_cia402 import default_eds

        self.network = network
        self.node_id = int(node_id)
        self.eds = str(eds or default_eds())
        self.units: Units | None = units
        self.joint_file = joint_file
        self.period_s = float(period_s)
        self.command_name = command_name
        self.fault_reset = bool(fault_reset)
        self.heartbeat_ms = int(heartbeat_ms)
        self.sync_wait_s = 0.8 * self.period_s if sync_wait_s is None else float(sync_wait_s)
        self.own_network = own_network
        self.node = network.add_node(self.node_id, self.eds)
        self.node.sdo.RESPONSE_TIMEOUT = float(sdo_timeout_s)
        self.sdo = _Sdo(self.node)
        self._cv = threading.Condition()
        self._t1: tuple | None = None  # newest TPDO1 (sw, pos, torque)
        self._t2: tuple | None = None  # newest TPDO2 (vel)
        self._n1 = self._n2 = 0     # TPDOs received
        # the SYNC each newest TPDO answers: the number of SYNCs sent when it arrived (CAN
        # keeps a sender's frames in order, the drive answers each SYNC at once)
        self._tag1 = self._tag2 = 0
        self._taken = 0             # the SYNC of the last measurement read
        self._syncs = 0
        self._pending: JointState | None = None
        self._st1 = cia402.pdo_struct(cia402.TPDO_MAP[0])
        self._st2 = cia402.pdo_struct(cia402.TPDO_MAP[1])
        self._rst = cia402.pdo_struct(cia402.RPDO_MAP[0])
        self._cw = int(cia402.Controlword.ENABLE_OPERATION)
        self._held_pm = 0
        self._stopping = False
        self._reason: str | None = None
        self._hb_t: float | None = None
        self._hb_state = 0
        self._hb_task = None
        self.sync_enabled = True  # tests: a broken SYNC producer
        self.supervise_heartbeat = True
        self.counters = {"syncs": 0, "tpdo": 0, "tpdo_malformed": 0, "rpdo": 0, "emcy": 0,
                         "measurements": 0, "incomplete": 0, "heartbeats": 0, "at_range_end": 0}
        self.statusword = 0
        self.state: State | None = None
        self.emcy: list[tuple[int, int]] = []
        self.latency_s = None
        self.on_close: list = []  # called after the bus is released (a simulated drive)
        self.sim: object | None = None

    # -- set-up -------------------------------------------------------------------------
    def _subscribe(self) -> None:
        n = self.node_id
        self.network.subscribe(0x180 + n, self._on_tpdo1)
        self.network.subscribe(0x280 + n, self._on_tpdo2)
        self.network.subscribe(0x80 + n, self._on_emcy)
        self.network.subscribe(0x700 + n, self._on_heartbeat)

    def _map_pdos(self) -> None:
        n, w = self.node_id, self.sdo.write
        for i, objs in enumerate(cia402.TPDO_MAP):
            comm, mp, cob = 0x1800 + i, 0x1A00 + i, (0x180 + 0x100 * i) + n
            w(cia402.Obj(comm, 1, "I", ""), 0x80000000 | cob)  # disable while mapping
            w(cia402.Obj(mp, 0, "B", ""), 0)
            for k, o in enumerate(objs, 1):
                w(cia402.Obj(mp, k, "I", ""), cia402.mapping_entry(o))
            w(cia402.Obj(mp, 0, "B", ""), len(objs))
            w(cia402.Obj(comm, 2, "B", ""), 1)                   # synchronous, every SYNC
            w(cia402.Obj(comm, 1, "I", ""), cob)
        for i in range(2, 4):  # any further TPDO the drive has: off
            if 0x1800 + i in self.node.object_dictionary:
                w(cia402.Obj(0x1800 + i, 1, "I", ""), 0x80000000 | (0x180 + 0x100 * i + n))
        for i, objs in enumerate(cia402.RPDO_MAP):
            comm, mp, cob = 0x1400 + i, 0x1600 + i, (0x200 + 0x100 * i) + n
            w(cia402.Obj(comm, 1, "I", ""), 0x80000000 | cob)
            w(cia402.Obj(mp, 0, "B", ""), 0)
            for k, o in enumerate(objs, 1):
                w(cia402.Obj(mp, k, "I", ""), cia402.mapping_entry(o))
            w(cia402.Obj(mp, 0, "B", ""), len(objs))
            w(cia402.Obj(comm, 2, "B", ""), 255)                 # applied on receipt
            w(cia402.Obj(comm, 1, "I", ""), cob)

    def _heartbeats(self) -> None:
        self.sdo.write(OD.PRODUCER_HEARTBEAT, self.heartbeat_ms)
        self.sdo.write(OD.CONSUMER_HEARTBEAT, (MASTER_ID << 16) | 3 * self.heartbeat_ms)
        self._hb_task = self.network.send_periodic(0x700 + MASTER_ID, bytes([5]),
                                                   self.heartbeat_ms / 1000.0)

    def _await_operational(self, deadline: float) -> None:
        """Wait for the drive's heartbeat to report NMT operational (its producer time at
        most, ``3 x heartbeat_ms``)."""
        self._hb_state = 0
        t_end = min(deadline, time.perf_counter() + 3 * self.heartbeat_ms * 1e-3)
        pump = getattr(self.network, "pump", None)
        while self._hb_state != 5:
            if time.perf_counter() > t_end:
                raise JointlabError(f"CiA 402 node {self.node_id}: no heartbeat in NMT "
                                    f"operational within {3 * self.heartbeat_ms} ms of the "
                                    f"start command")
            if pump is not None:
                pump()
            time.sleep(2e-4)

    def _enable(self, deadline: float) -> None:
        """shutdown -> switch on -> enable operation, each confirmed by the statusword."""
        while True:
            sw = self.sdo.read(OD.STATUSWORD)
            st = cia402.decode_state(sw)
            cw = cia402.next_command(st, self.fault_reset)
            if cw is None:
                return
            if time.perf_counter() > deadline:
                raise JointlabError(f"CiA 402 node {self.node_id}: still "
                                    f"{st.value if st else hex(sw)} after the enable sequence")
            self.sdo.write(OD.CONTROLWORD, cw)
            if cw == cia402.Controlword.FAULT_RESET:
                self.sdo.write(OD.CONTROLWORD, 0)  # the next reset needs a new edge

    def start(self, x0=None, timeout_s: float = 1.0) -> float:
        import canopen

        deadline = time.perf_counter() + max(timeout_s, 2.0)
        self._subscribe()
        try:
            self.node.nmt.send_command(0x80)  # pre-operational
            cia402.check_device(self.sdo)
            if self.units is None:  # the joint file's keys, the rest from the drive
                over = cia402.read_joint_file(self.joint_file) if self.joint_file else None
                self.units = Units.from_od(self.sdo, over)
            cia402.configure_cst(self.sdo, self.period_s)
            self._map_pdos()
            self._heartbeats()
            self.node.nmt.send_command(0x01)  # operational
            self._await_operational(deadline)
            self._enable(deadline)
        except canopen.SdoCommunicationError as e:
            raise JointlabError(f"CiA 402 node {self.node_id} does not answer on the bus "
                                f"({e}): is the drive powered, the node id and bitrate "
                                f"right (or serve-sim --bus running)?") from None
        except canopen.SdoAbortedError as e:
            raise JointlabError(f"CiA 402 node {self.node_id} refused its set-up: {e}") \
                from None
        self._held_pm = 0
        self._send_rpdo(self._cw, 0)
        t_end = time.perf_counter() + timeout_s
        while time.perf_counter() < t_end:
            m = self._sync_read(min(0.05, timeout_s))
            if m is not None:
                self._pending = m
                return time.perf_counter()
        raise JointlabError(f"CiA 402 node {self.node_id}: no process data after SYNC")

    # -- bus callbacks (the network's receive thread) ------------------------------------
    def _on_tpdo1(self, can_id: int, data, timestamp: float) -> None:
        if len(data) != self._st1.size:
            self.counters["tpdo_malformed"] += 1
            return
        with self._cv:
            self._t1 = self._st1.unpack(bytes(data))
            self._n1 += 1
            self._tag1 = self._syncs
            self.counters["tpdo"] += 1
            self._cv.notify_all()

    def _on_tpdo2(self, can_id: int, data, timestamp: float) -> None:
        if len(data) != self._st2.size:
            self.counters["tpdo_malformed"] += 1
            return
        with self._cv:
            self._t2 = self._st2.unpack(bytes(data))
            self._n2 += 1
            self._tag2 = self._syncs
            self.counters["tpdo"] += 1
            self._cv.notify_all()

    def _on_emcy(self, can_id: int, data, timestamp: float) -> None:
        if len(data) != 8:
            return
        code, reg = int.from_bytes(bytes(data[:2]), "little"), data[2]
        self.counters["emcy"] += 1
        if code != 0:  # 0: error reset / no error
            self.emcy.append((code, reg))
            if self._reason is None:
                import canopen.emcy

                desc = EMCY_NAMES.get(code) or canopen.emcy.EmcyError(
                    code, reg, bytes(data[3:]), timestamp).get_desc()
                self._reason = (f"EMCY 0x{code:04X} ({desc}) from CiA 402 node "
                                f"{self.node_id}")

    def _on_heartbeat(self, can_id: int, data, timestamp: float) -> None:
        if len(data) < 1:
            return
        self._hb_t = time.perf_counter()
        self._hb_state = data[0] & 0x7F
        self.counters["heartbeats"] += 1

    # -- the cycle ----------------------------------------------------------------------
    def _send_sync(self) -> None:
        self._syncs += 1  # first: on a lockstep bus the answer arrives inside send
        self.counters["syncs"] += 1
        if self.sync_enabled:
            self.network.send_message(0x80, b"")

    def _sync_read(self, wait_s: float) -> JointState | None:
        self._send_sync()
        return self._wait_measurement(self._syncs, wait_s)

    def _complete(self, n: int) -> bool:
        return self._tag1 == n and self._tag2 == n

    def _wait_measurement(self, n: int, wait_s: float) -> JointState | None:
        """Both TPDOs answering SYNC n, waiting at most wait_s [s]; None if either did not
        come (lost, late or malformed: counted ``incomplete``; the loop holds the command
        and its watchdog counts)."""
        t_end = time.perf_counter() + wait_s
        pump = getattr(self.network, "pump", None)  # a lockstep in-process bus
        with self._cv:
            while not self._complete(n):
                left = t_end - time.perf_counter()
                if left <= 0:
                    break
                if pump is not None:
                    self._cv.release()
                    try:
                        pump()
                    finally:
                        self._cv.acquire()
                    if not self._complete(n):
                        self._cv.wait(min(left, 1e-4))
                else:
                    self._cv.wait(left)
            if not self._complete(n) or self._t1 is None or self._t2 is None:
                self.counters["incomplete"] += 1
                return None
            (sw, pos, tq), (vel,) = self._t1, self._t2
            self._taken = n
        u = self.units
        assert u is not None
        self.statusword = sw
        self.state = cia402.decode_state(sw)
        self.meas_fault = None
        if tq in (-32768, 32767):
            self.counters["at_range_end"] += 1
            self.meas_fault = (f"CiA 402 node {self.node_id}: torque actual at the end of its "
                               f"range ({tq} per mille; the true value may be beyond)")
        self.meas_time_s = (self._taken - 1) * self.period_s
        self.counters["measurements"] += 1
        return JointState(u.position_rad(pos), u.velocity_rad_s(vel), u.torque_nm(tq))

    def read(self, wait_s: float = 0.0) -> JointState | None:
        if self._pending is not None:
            m, self._pending = self._pending, None
            return m
        return self._sync_read(max(wait_s, self.sync_wait_s))

    def _send_rpdo(self, cw: int, per_mille: int) -> None:
        self.network.send_message(0x200 + self.node_id, self._rst.pack(cw, per_mille))
        self.counters["rpdo"] += 1

    def write(self, u: float) -> None:
        assert self.units is not None
        pm = self.units.command_per_mille_of(u)
        self._send_rpdo(self._cw, pm)
        self._held_pm = pm

    def stop(self) -> None:
        """Quick stop (the drive's safe stop) with zero target torque, re-sent each call."""
        self._stopping = True
        self._held_pm = 0
        if self.network.bus is not None:
            self._send_rpdo(int(cia402.Controlword.QUICK_STOP), 0)

    def _check(self) -> str | None:
        if self._reason is not None:
            return self._reason
        st, sw = self.state, self.statusword
        if st is State.FAULT or st is State.FAULT_REACTION_ACTIVE:
            return f"CiA 402 node {self.node_id} reports a fault (statusword 0x{sw:04X})"
        if st is not State.OPERATION_ENABLED and self._n1:
            return (f"CiA 402 node {self.node_id} is in "
                    f"{st.value if st else f'an undefined state (0x{sw:04X})'}, not the "
                    f"operation enabled the driver asked for")
        if self._hb_t is not None and self.supervise_heartbeat:
            age = time.perf_counter() - self._hb_t
            if age > 3 * self.heartbeat_ms * 1e-3:
                return (f"heartbeat of CiA 402 node {self.node_id} lost "
                        f"({age * 1e3:.0f} ms, limit {3 * self.heartbeat_ms} ms)")
            if self._hb_state != 5:
                return f"CiA 402 node {self.node_id} left NMT operational " \
                       f"(heartbeat state {self._hb_state})"
        return None

    def joint_stopped(self) -> bool:
        if self._stopping:
            return True
        r = self._check()
        if r is not None and self._reason is None:
            self._reason = r
        return r is not None

    def stop_reason(self) -> str | None:
        return self._reason

    def held_command(self) -> float | None:
        return None if self.units is None else self.units.command(self._held_pm)

    def sim_log_columns(self, log) -> dict:
        """sim=1: the simulated drive's disturbance torque per row (``tau_ext``, as
        ``simulate`` logs it: the experiments' metrics of a disturbance read it)."""
        from jointlab.hw.can_sim import tau_ext_column

        if self.sim is None:
            return {}
        return {"tau_ext": tau_ext_column(log, self.sim, self.period_s, 2)}

    def stats(self) -> dict:
        out = {**self.counters, "node": self.node_id,
               "state": self.state.value if self.state else None,
               "statusword": self.statusword, "emcy": [hex(c) for c, _ in self.emcy]}
        if self.sim is not None:  # sim=1: the simulated drive's own counters
            out["device"] = self.sim.stats()  # type: ignore[attr-defined]
        return out

    def close(self) -> None:
        if self._hb_task is not None:
            self._hb_task.stop()
            self._hb_task = None
        n = self.node_id
        for cob, cb in ((0x180 + n, self._on_tpdo1), (0x280 + n, self._on_tpdo2),
                        (0x80 + n, self._on_emcy), (0x700 + n, self._on_heartbeat)):
            self.network.unsubscribe(cob, cb)
        if self.own_network:
            self.network.disconnect()
        for f in self.on_close:
            f()
        self.on_close = []



_channels = iter(range(1, 1 << 30))


def driver_for(url: str, case) -> Cia402Driver:
    """``--robot canopen://...`` for one experiment case: on ``sim=1`` a simulated drive
    with the case's plant, start state and disturbance on a fresh in-process bus, in
    lockstep with this driver (closed with it); else the drive on the named bus."""
    from jointlab.hw.can_sim import lockstep_pair
    from jointlab.hw.sim_cia402 import SimCia402Drive

    need_can_libraries()
    b = parse_bus_url(url)
    period = case.control_period or case.plant.dt
    kw = dict(eds=b.eds, joint_file=b.joint, period_s=period,
              command_name=case.plant.command_name, fault_reset=b.fault_reset)
    if not b.sim:
        return Cia402Driver(open_network(b), b.node, own_network=True, **kw)
    master, dev = lockstep_pair(f"jointlab-{b.channel}-{next(_channels)}")
    sim = SimCia402Drive(case.plant, dev, b.node, b.eds, case.disturbance, case.x0)
    drv = Cia402Driver(master, b.node, own_network=True, **kw)
    drv.on_close.append(sim.close)
    drv.on_close.append(dev.disconnect)
    drv.sim = sim
    return drv
