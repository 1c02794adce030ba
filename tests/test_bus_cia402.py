"""CiA 402 over CANopen: the state machine, the units, the driver against the simulated drive
on an in-process bus (lockstep: deterministic on a loaded machine), faults, malformed frames,
and hyd-step / tbvc-torque through the drive against the simulation."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import time

import numpy as np
import pytest

pytest.importorskip("canopen")
pytest.importorskip("can")

from bus_util import hyd_case, through_the_bus  # noqa: E402
from test_hw_util import watchdog_gap  # noqa: E402

from jointlab.errors import JointlabError  # noqa: E402
from jointlab.hw import cia402  # noqa: E402
from jointlab.hw.can_bus import parse_bus_url  # noqa: E402
from jointlab.hw.can_sim import lockstep_pair  # noqa: E402
from jointlab.hw.canopen_driver import Cia402Driver, driver_for  # noqa: E402
from jointlab.hw.cia402 import OD, Controlword, DriveStateMachine, State, Units  # noqa: E402
from jointlab.hw.safety import SafetyLimits, SafetyMonitor  # noqa: E402
from jointlab.hw.sim_cia402 import (  # noqa: E402
    EMCY_HEARTBEAT,
    EMCY_SYNC_LOST,
    SimCia402Drive,
    sim_units,
)
from jointlab.signals import Reference  # noqa: E402

_n = itertools.count()


def pair(case, units: Units | None = None, heartbeat_ms: int = 50, wall_clock: bool = False,
         **sim_kw):
    """(driver, sim) on a fresh lockstep bus; wall_clock: with the wall-clock watchdogs
    (the drive's SYNC and master-heartbeat watchdogs, the driver's heartbeat check), which a
    stall of this shared machine can trip on its own."""
    master, dev = lockstep_pair(f"test-cia402-{next(_n)}")
    sim = SimCia402Drive(case.plant, dev, 3, disturbance=case.disturbance, x0=case.x0,
                         units=units, **sim_kw)
    drv = Cia402Driver(master, 3, heartbeat_ms=heartbeat_ms, own_network=True,
                       command_name=case.plant.command_name)
    drv.sim = sim
    drv.on_close += [sim.close, dev.disconnect]
    sim.supervise = drv.supervise_heartbeat = wall_clock
    return drv, sim


def attempts(run, tries: int = 3):
    """run() -> (stop cycle, reason, injection cycle, ...) until the stop came after the
    injection (a stall of this machine can trip a wall-clock watchdog before it)."""
    for _ in range(tries):
        res = run()
        if res[2] is not None and res[0] is not None and res[0] >= res[2]:
            return res
    pytest.skip(f"machine stalls tripped the watchdogs before the fault in {tries} tries: "
                f"{res[1]}")


# -- the state machine ------------------------------------------------------------------

def test_statusword_decodes_every_state_and_rejects_undefined_patterns():
    for st in State:
        for extra in (0, cia402.SW_VOLTAGE_ENABLED | cia402.SW_REMOTE, 0xFF90):
            assert cia402.decode_state(cia402.statusword_of(st, extra)) is st
    assert cia402.decode_state(0x0001) is None  # ready bit alone: no CiA 402 state
    assert cia402.decode_command(0x0F) == "enable operation"
    assert cia402.decode_command(0x8F) == "fault reset"
    assert cia402.decode_command(0x0B) == "quick stop"


def test_enable_sequence_and_refusals():
    sm = DriveStateMachine()
    assert sm.state is State.SWITCH_ON_DISABLED and not sm.torque_enabled
    assert sm.command(Controlword.ENABLE_OPERATION) is State.SWITCH_ON_DISABLED  # refused
    assert sm.command(Controlword.SWITCH_ON) is State.SWITCH_ON_DISABLED        # refused
    assert sm.refused == 2
    path = []
    st = sm.state
    while (cw := cia402.next_command(st)) is not None:
        st = sm.command(cw)
        path.append((Controlword(cw).name, st))
    assert path == [("SHUTDOWN", State.READY_TO_SWITCH_ON),
                    ("SWITCH_ON", State.SWITCHED_ON),
                    ("ENABLE_OPERATION", State.OPERATION_ENABLED)]
    assert sm.torque_enabled
    # quick stop (option 2): torque off, then switch on disabled, latched
    assert sm.command(Controlword.QUICK_STOP) is State.SWITCH_ON_DISABLED
    assert sm.command(Controlword.ENABLE_OPERATION) is State.SWITCH_ON_DISABLED
    # option 6: stays in quick stop active until enable operation
    sm6 = DriveStateMachine(quick_stop_option=6)
    for cw in (Controlword.SHUTDOWN, Controlword.SWITCH_ON, Controlword.ENABLE_OPERATION,
               Controlword.QUICK_STOP):
        sm6.command(cw)
    assert sm6.state is State.QUICK_STOP_ACTIVE and not sm6.torque_enabled
    assert sm6.command(Controlword.ENABLE_OPERATION) is State.OPERATION_ENABLED


def test_fault_is_reset_only_on_request_and_on_a_rising_edge():
    sm = DriveStateMachine()
    for cw in (Controlword.SHUTDOWN, Controlword.SWITCH_ON, Controlword.ENABLE_OPERATION):
        sm.command(cw)
    sm.fault()
    assert sm.state is State.FAULT and not sm.torque_enabled
    for cw in (Controlword.SHUTDOWN, Controlword.ENABLE_OPERATION):
        assert sm.command(cw) is State.FAULT
    with pytest.raises(JointlabError, match="reset only on request"):
        cia402.next_command(State.FAULT)
    assert cia402.next_command(State.FAULT, fault_reset=True) == Controlword.FAULT_RESET
    sm.command(0x80)
    assert sm.state is State.SWITCH_ON_DISABLED
    sm.fault()
    assert sm.command(0x80) is State.FAULT  # bit 7 held high: no new edge
    sm.command(0x00)
    assert sm.command(0x80) is State.SWITCH_ON_DISABLED


# -- units ------------------------------------------------------------------------------

def test_units_round_trip_exactly_on_their_grid():
    u = Units(increments_per_rev=16384, gear_ratio=160, rated_torque_nm=0.5,
              rated_command=12.0, max_per_mille=3000, velocity_scale=1000)
    for n in (0, 1, -1, 12345, -2**31, 2**31 - 1):
        assert u.position_counts(u.position_rad(n)) == n
        assert u.velocity_counts(u.velocity_rad_s(n)) == n
    for n in (0, 1, -1, 999, -32768, 32767):
        assert u.torque_per_mille(u.torque_nm(n)) == n
    for n in (0, 1, -1, 2999, -3000):
        assert u.command_per_mille_of(u.command(n)) == n
    # the declared conversions: one joint revolution, the joint's torque through the gear
    assert u.position_rad(16384 * 160) == pytest.approx(2 * math.pi, rel=1e-15)
    assert u.torque_nm(1000) == pytest.approx(0.5 * 160)
    assert u.command(1000) == pytest.approx(12.0)
    assert u.command_per_mille_of(1e9) == 3000 and u.command_per_mille_of(-1e9) == -3000
    with pytest.raises(JointlabError, match="not finite"):
        u.command_per_mille_of(math.nan)
    with pytest.raises(JointlabError, match="outside the object's range"):
        u.torque_per_mille(1e6)
    with pytest.raises(JointlabError, match="gear_ratio"):
        Units(increments_per_rev=10, gear_ratio=0.0)


def test_joint_file_overrides_the_drive_and_names_bad_keys(tmp_path):
    base = Units(increments_per_rev=4096, rated_torque_nm=1.0)
    f = tmp_path / "joint.json"
    f.write_text(json.dumps({"gear_ratio": 100, "rated_command": 10.0}))
    u = Units.from_file(f, base)
    assert (u.increments_per_rev, u.gear_ratio, u.rated_command) == (4096, 100, 10.0)
    f.write_text(json.dumps({"gear": 100}))
    with pytest.raises(JointlabError, match="unknown keys.*gear.*allowed"):
        Units.from_file(f, base)


class FakeOD:
    """An ``ObjectAccess`` over a dict {(index, sub): value}; what is missing is missing."""

    def __init__(self, values: dict, writable: set | None = None) -> None:
        self.values, self.reads, self.writable = values, [], writable

    def read(self, obj):
        self.reads.append((obj.index, obj.sub))
        if (obj.index, obj.sub) not in self.values:
            raise cia402.NoSuchObject(f"0x{obj.index:04X}")
        return self.values[(obj.index, obj.sub)]

    def write(self, obj, value):
        if self.writable is not None and (obj.index, obj.sub) not in self.writable:
            raise cia402.NoSuchObject(f"0x{obj.index:04X}")
        self.values[(obj.index, obj.sub)] = value


def test_units_from_the_objects_optional_ones_defaulted_required_ones_named():
    od = {(0x608F, 1): 4096, (0x608F, 2): 1, (0x6091, 1): 160, (0x6091, 2): 1,
          (0x6076, 0): 250, (0x6075, 0): 6000}
    u = Units.from_od(FakeOD(od))  # no 0x6072, no 0x6096: their defaults
    assert (u.increments_per_rev, u.gear_ratio, u.rated_torque_nm, u.rated_command,
            u.max_per_mille, u.velocity_scale) == (4096, 160, 0.25, 6.0, 32767, 1.0)
    del od[(0x6075, 0)]
    with pytest.raises(JointlabError, match="no 0x6075.*give rated_command in a joint file"):
        Units.from_od(FakeOD(od))
    fake = FakeOD(od)
    u = Units.from_od(fake, {"rated_command": 2.5, "gear_ratio": 100})
    assert u.rated_command == 2.5 and u.gear_ratio == 100
    assert (0x6075, 0) not in fake.reads and (0x6091, 1) not in fake.reads  # not read
    od[(0x6091, 2)] = 0
    with pytest.raises(JointlabError, match="gear ratio.*has a zero: give gear_ratio"):
        Units.from_od(FakeOD(od))


def test_cst_setup_over_any_object_access():
    od = {(0x6061, 0): cia402.MODE_CST}
    cia402.configure_cst(FakeOD(od, {(0x6060, 0), (0x6071, 0)}), 1e-3)  # no 0x605A, 0x1006
    assert (0x605A, 0) not in od and (0x1006, 0) not in od
    assert od[(0x6060, 0)] == cia402.MODE_CST and od[(0x6071, 0)] == 0
    od[(0x6061, 0)] = 8  # the drive shows CSP: refused
    with pytest.raises(JointlabError, match="shows mode 8"):
        cia402.configure_cst(FakeOD(od), 1e-3)
    with pytest.raises(JointlabError, match="not a CiA 402 drive"):
        cia402.check_device(FakeOD({(0x1000, 0): 0x00020191}))
    with pytest.raises(JointlabError, match="does not offer cyclic synchronous torque"):
        cia402.check_device(FakeOD({(0x1000, 0): 0x00020192, (0x6502, 0): 0x80}))


def test_url_parsing_errors_name_the_part():
    b = parse_bus_url("canopen://socketcan/can0?node=3&bitrate=1000000&fault_reset=1")
    assert (b.interface, b.channel, b.node, b.bitrate, b.fault_reset, b.sim) == \
        ("socketcan", "can0", 3, 1_000_000, True, False)
    for url, msg in (("canopen://nosuch/can0?node=1", "interface 'nosuch'"),
                     ("canopen://socketcan/can0?node=0", r"node='0' outside \[1, 127\]"),
                     ("canopen://socketcan/can0", "needs node=N"),
                     ("canopen://socketcan/can0?node=1&speed=5", "unknown parameter 'speed'"),
                     ("canopen://socketcan/can0?node=1&sim=1", "in-process bus only"),
                     ("canopen://socketcan/can0?node=1&eds=/nonexistent.eds", "not found"),
                     ("udp://socketcan/can0?node=1", "expected canopen://")):
        with pytest.raises(JointlabError, match=msg):
            parse_bus_url(url)


# -- the driver against the simulated drive ------------------------------------------------

def test_sdo_setup_maps_the_pdos_and_enables_cst():
    drv, sim = pair(hyd_case())
    try:
        drv.start()
        g = sim._get
        assert sim.mode == cia402.MODE_CST and g(OD.CYCLE_PERIOD.index, 0) == 1000
        for i, objs in enumerate(cia402.TPDO_MAP):
            assert g(0x1A00 + i, 0) == len(objs)
            assert [g(0x1A00 + i, k + 1) for k in range(len(objs))] == \
                [cia402.mapping_entry(o) for o in objs]
            assert g(0x1800 + i, 2) == 1  # synchronous, every SYNC
        assert [g(0x1600, k + 1) for k in range(2)] == \
            [cia402.mapping_entry(o) for o in cia402.RPDO_MAP[0]]
        assert g(OD.PRODUCER_HEARTBEAT.index, 0) == 50
        assert sim.sm.state is State.OPERATION_ENABLED and sim.node.nmt.state == "OPERATIONAL"
        assert drv.units == sim.units  # read back from the drive's own objects
    finally:
        drv.stop()
        drv.close()


def test_pdo_values_and_units_round_trip_exactly():
    case = hyd_case()
    drv, sim = pair(case)
    try:
        drv.start()
        u = drv.units
        assert u is not None
        for k in range(30):
            m = drv.read()
            assert m is not None
            truth = sim.clock.meas  # what the drive's sensors read at this SYNC
            # the hip's angle is on its sensor's 2^16 grid: the bus carries it exactly
            assert m.theta == truth.theta
            assert m.theta_dot == u.velocity_rad_s(u.velocity_counts(truth.theta_dot))
            assert abs(m.theta_dot - truth.theta_dot) <= 0.5 * u.rad_per_count / 1000
            assert m.tau == u.torque_nm(u.torque_per_mille(truth.tau))
            assert drv.meas_time_s == pytest.approx(k * 1e-3, abs=1e-12)
            cmd = 100.0 * k - 1234.567
            drv.write(cmd)
            # the drive applies exactly the command the driver reports as held
            assert sim.units.command(sim.target) == drv.held_command()
            assert abs(drv.held_command() - cmd) <= 0.5 * u.command_per_mille
        assert sim.counters["steps"] == 29  # one plant period per SYNC after the first target
    finally:
        drv.stop()
        drv.close()


def test_a_drive_in_fault_is_reset_only_on_request():
    case = hyd_case()
    drv, sim = pair(case)
    sim.sm.state = State.FAULT
    try:
        with pytest.raises(JointlabError, match="reset only on request"):
            drv.start()
    finally:
        drv.close()
    drv, sim = pair(case)
    sim.sm.state = State.FAULT
    drv.fault_reset = True
    try:
        drv.start()
        assert sim.sm.state is State.OPERATION_ENABLED
    finally:
        drv.stop()
        drv.close()


def test_malformed_lost_and_out_of_range_frames_are_dropped_and_counted():
    case = hyd_case()
    drv, sim = pair(case, units=dataclasses.replace(sim_units(case.plant), max_per_mille=30000))
    try:
        drv.start()
        m0 = drv.read()
        sim.network.send_message(0x183, b"\x01\x02\x03")  # a TPDO1 of 3 bytes
        m1 = drv.read()
        assert drv.counters["tpdo_malformed"] == 1 and m1 is not None
        assert m1.theta == m0.theta  # the good frames still arrive
        sim.drop_tpdo[0x283] = 1  # one TPDO2 lost on the wire: that cycle has none
        assert drv.read() is None and drv.counters["incomplete"] == 1
        m2 = drv.read()  # the next SYNC's answer is whole again
        assert m2 is not None and drv.meas_time_s == pytest.approx(3e-3)
        net = drv.network
        net.send_message(0x203, b"\x0f\x00\x10")          # an RPDO of 3 bytes
        assert sim.counters["rpdo_malformed"] == 1
        drv.write(5000.0)
        held = sim.target
        net.send_message(0x203, cia402.pdo_struct(cia402.RPDO_MAP[0]).pack(0x0F, 31000))
        assert sim.counters["rpdo_out_of_range"] == 1 and sim.target == held
        drv.write(1e9)  # saturated by the driver to the drive's max torque
        assert sim.target == 30000
    finally:
        drv.stop()
        drv.close()


def test_quick_stop_is_the_safe_stop_and_latches():
    case = hyd_case()
    drv, sim = pair(case)
    try:
        drv.start()
        drv.read()
        drv.write(3000.0)
        drv.read()
        drv.stop()
        assert sim.sm.state is State.SWITCH_ON_DISABLED and sim.target == 0
        drv.read()
        assert drv.joint_stopped() and drv.held_command() == 0.0
        steps = sim.counters["steps"]
        drv.write(3000.0)  # a command after the stop does not re-enable the drive
        drv.read()
        assert sim.sm.state is State.SWITCH_ON_DISABLED
        assert sim.counters["steps"] == steps + 1  # the joint goes on, on its safe command
    finally:
        drv.close()


def paced(drv, case, inject, n: int = 1500, lim: SafetyLimits | None = None):
    """Cycles at the control period (sleeping to each deadline) through the safety monitor
    holding the start angle; ``inject(k)`` before each; returns (stop cycle, reason, cycle
    of the injection, monitor)."""
    mon = SafetyMonitor(case.controller, drv, lim or SafetyLimits.for_plant(case.plant),
                        1e-3)
    ref = Reference(case.x0.theta, 0.0, 0.0, 0.0)
    drv.start(case.x0)
    mon.rearm()
    t0 = time.perf_counter()
    at = None
    try:
        for k in range(n):
            dt = t0 + k * 1e-3 - time.perf_counter()
            if dt > 0:
                time.sleep(dt)
            if inject(k):
                at = k
            mon.cycle(k, drv.read(), ref)
            if mon.stopped:
                return k, mon.reason, at, mon
    finally:
        drv.stop()
        drv.close()
    return None, None, at, mon


@pytest.mark.parametrize("fault", ["drive_fault", "emcy", "unexpected_state"])
def test_drive_faults_stop_the_joint_in_the_cycle_they_show(fault):
    """A drive fault (statusword and EMCY), an EMCY alone, a state the driver did not ask
    for: the safety monitor stops the joint in the first cycle after (the SYNC of that cycle
    brings the frames): bound 1 cycle, on the lockstep bus exactly that cycle."""
    case = hyd_case()
    drv, sim = pair(case)

    def inject(k):
        if k != 100:
            return False
        if fault == "drive_fault":
            sim.fault(0x2310, "over-current")
        elif fault == "emcy":
            sim.node.emcy.send(0x4210, 0x08)
        else:
            sim.force_state(State.SWITCH_ON_DISABLED)  # e.g. its safe torque off input
        return True

    k, reason, at, mon = paced(drv, case, inject, n=300)
    assert at == 100 and k is not None and 0 <= k - at <= 1, (k, reason)
    want = {"drive_fault": "EMCY 0x2310 (continuous over-current)",
            "emcy": "EMCY 0x4210 (excess temperature",
            "unexpected_state": "switch on disabled, not the operation enabled"}[fault]
    assert want in reason
    assert sim.sm.state in (State.FAULT, State.SWITCH_ON_DISABLED)  # no torque either way


def test_lost_sync_faults_the_drive_and_stops_the_joint():
    """The master's SYNC stops (a broken transmitter): the drive's SYNC watchdog (20 ms)
    faults it (EMCY 0x8100), and the loop's own watchdog (20 cycles without a measurement)
    is there too; whichever comes first stops the joint. Bound: 20 ms + 1 cycle, counted
    by the watchdog that fired (a stall of this machine only makes it later)."""
    case = hyd_case()
    box: dict = {}

    def run():
        drv, sim = box["drv"], box["sim"] = pair(case, wall_clock=True)

        def inject(k):
            if k == 50:
                drv.sync_enabled = False
                return True
            return False

        return paced(drv, case, inject, n=1000)

    k, reason, at, mon = attempts(run)
    sim = box["sim"]
    assert k is not None and reason is not None
    assert ("SYNC lost" in reason or "watchdog: no measurement" in reason), reason
    # not before either watchdog's limit (both hold 20 ms), as each counts it
    if "SYNC lost" in reason:
        assert sim.fault_reason is not None and sim.error_code == EMCY_SYNC_LOST
        gap = float(sim.fault_reason.split("for ")[1].split(" ms")[0])
        assert gap >= 20.0
    else:
        # the loop's watchdog (``watchdog_gap``): its time is from the last fresh
        # measurement's read, which a loaded machine makes late within its cycle, so 21
        # cycles can read 19.9 ms: the rule is checked as it counts
        gap, cycles = watchdog_gap(reason)
        assert cycles > 20 or gap >= 21.5, reason


def test_lost_heartbeat_stops_the_joint():
    """The drive's heartbeat stops (its CANopen stack hung): the driver stops the joint once
    the last heartbeat is 3 producer periods old (150 ms at 50 ms), reported in the reason;
    the drive's own heartbeat consumer of the master (3 x 50 ms) is not involved."""
    case = hyd_case()
    box: dict = {}

    def run():
        drv, sim = box["drv"], box["sim"] = pair(case, wall_clock=True)
        sim.sync_timeout_s = 0.0  # this test is about the heartbeat alone

        def inject(k):
            if k == 30:
                sim.stop_heartbeat()
                return True
            return False

        return paced(drv, case, inject, n=2000)

    k, reason, at, mon = attempts(run)
    sim = box["sim"]
    assert k is not None and "heartbeat of CiA 402 node 3 lost" in reason, reason
    age = float(reason.split("lost (")[1].split(" ms")[0])
    assert 150 <= age  # not before the consumer time
    assert sim.counters["emcy"] == 0


def test_master_heartbeat_lost_faults_the_drive():
    """The master stops (its heartbeat, SYNC and commands end): the drive's consumer of the
    master's heartbeat (0x1016, 150 ms) or its SYNC watchdog (20 ms) faults it: torque off
    without the master's help."""
    case = hyd_case()
    drv, sim = pair(case, wall_clock=True)
    drv.start(case.x0)
    drv.read()
    drv.write(0.0)
    drv.read()
    drv.sync_enabled = False
    drv._hb_task.stop()
    t_end = time.perf_counter() + 5.0
    while sim.sm.state is not State.FAULT and time.perf_counter() < t_end:
        time.sleep(0.005)
    assert sim.sm.state is State.FAULT and sim.error_code in (EMCY_SYNC_LOST, EMCY_HEARTBEAT)
    drv._hb_task = None
    drv.close()


# -- the experiments through the drive ----------------------------------------------------

def _compare(name: str, sets: dict | None = None):
    return through_the_bus(name, sets, lambda c: driver_for(
        f"canopen://virtual/t{next(_n)}?node=1&sim=1", c))


def test_hyd_step_through_the_drive_is_the_simulation():
    _, sim, bus = _compare("hyd-step")
    for k in ("t90_s", "overshoot", "settling_time_s", "steady_error_rad"):
        assert bus[k] == pytest.approx(sim[k], rel=0.05), k


#: tbvc-torque's middle case (5 N m at rest on the hand), held 1 s (of 1.5): 5050 cycles
TBVC = {"tau_des_nm": "5", "hold_s": "1.0"}


def test_tbvc_torque_through_the_drive_is_the_simulation():
    _, sim, bus = _compare("tbvc-torque", TBVC)
    for k in ("velocity_rms_error_rel", "contact_force_n", "peak_contact_force_n", "max_kd",
              "contact_torque_nm", "contact_time_s",
              "contact_excess_torque_nm", "contact_velocity_rad_s"):
        assert bus[k] == pytest.approx(sim[k], rel=0.05), k
    # contact_torque_error_ratio (2e-5..2e-4 of the set point) is below one torque count of
    # the bus (0.003 N m of 5 N m) and is not compared


def test_run_cli_against_the_simulated_drive_writes_a_robot_log(tmp_path, capsys):
    """``jointlab run hyd-step --robot canopen://virtual/...&sim=1``: the real-time loop
    (on this shared machine it may skip cycles or be stopped by a watchdog: then with its
    reason); the log reads as every robot log."""
    from jointlab.cli import main
    from jointlab.log.mcap import read_mcap

    rc = main(["run", "hyd-step", "--robot", "canopen://virtual/cli?node=2&sim=1",
               "--duration", "0.3", "--json", "--out", str(tmp_path), "-q"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc in (0, 1)
    assert out["driver"]["node"] == 2 and out["driver"]["syncs"] >= 1
    log, info = read_mcap(tmp_path / "hyd-step_up.mcap")
    assert info["complete"] and len(log["t"]) == out["cases"][0]["cycles"]
    assert np.all(np.isfinite(log["theta"]))
    if rc == 1:
        assert out["reason"] and (tmp_path / f"hyd-step_{out['case']}.stop.json").exists()


def _serve(url: str, plant: str, start_rad: float):
    import io
    import threading

    from jointlab.hw.bus_sim import serve_bus

    stop, out = threading.Event(), io.StringIO()
    th = threading.Thread(target=serve_bus, args=(url, plant, 30.0, "realistic", start_rad,
                                                  out, stop), daemon=True)
    th.start()
    t_end = time.perf_counter() + 10
    while "listening" not in out.getvalue() and time.perf_counter() < t_end:
        time.sleep(0.01)
    return stop, th, out


@pytest.mark.parametrize("scheme", ["canopen", "mit"])
def test_serve_bus_drives_a_client_through_receive_threads(scheme):
    """``serve-sim --bus``'s device served from its own receive threads (as in another
    process), the driver opening the bus itself: python-can's virtual bus here (another
    process needs udp_multicast or vcan). Not lockstep: no timing asserted, only that the
    joint is enabled, answers every cycle it can and stops."""
    from jointlab.hw import mit_can

    case = hyd_case()
    ch = f"serve-{scheme}-{next(_n)}"
    stop, th, out = _serve(f"{scheme}://virtual/{ch}?node=6", "hydraulic-paper", 0.5)
    try:
        url = f"{scheme}://virtual/{ch}?node=6"
        if scheme == "mit":  # the served ranges, as serve-sim prints them
            url += "&" + out.getvalue().split(" ranges ")[1].split()[0]
        drv = driver_for(url, case) if scheme == "canopen" else mit_can.driver_for(url, case)
        drv.start(timeout_s=5.0)
        got = 0
        for _ in range(100):
            m = drv.read(0.005)
            if m is not None:
                got += 1
                assert abs(m.theta - 0.5) < 0.05
            drv.write(0.0)
        drv.stop()
        drv.close()
        assert got >= 50
    finally:
        stop.set()
        th.join(10)
    stats = json.loads(out.getvalue().strip().splitlines()[-1])
    assert stats["plant"] == "hydraulic-paper" and stats["steps"] >= 50


def test_serve_sim_bus_errors_are_one_line(capsys):
    from jointlab.cli import main

    assert main(["serve-sim", "--bus", "canopen://virtual/x?node=1"]) == 2
    assert "give --plant NAME" in capsys.readouterr().err
    assert main(["serve-sim", "--plant", "hydraulic-paper", "--bus",
                 "canopen://nosuch/x?node=1"]) == 2
    assert "--bus 'canopen://nosuch/x?node=1': interface 'nosuch'" in capsys.readouterr().err


def test_a_drive_fault_in_a_real_time_run_lands_in_the_mcap_log(tmp_path):
    """``run_case`` (the real-time loop) on the simulated drive: an over-current fault of the
    drive at cycle 60 stops the joint through the safety monitor, with the EMCY's reason, in
    the summary and as an event of the MCAP log."""
    from jointlab.hw.runner import run_case
    from jointlab.log.mcap import read_mcap

    case = hyd_case()
    drv = driver_for(f"canopen://virtual/rt{next(_n)}?node=2&sim=1", case)
    sim = drv.sim
    sim.supervise = drv.supervise_heartbeat = False  # a stall here is not the fault tested

    class FaultAt:
        def __init__(self, inner):
            self.inner, self.k = inner, 0

        def reset(self):
            self.inner.reset()
            self.k = 0

        def step(self, meas, ref):
            self.k += 1
            if self.k == 60:
                sim.fault(0x2310, "over-current")
            return self.inner.step(meas, ref)

    res = run_case(case, drv, 0.4, mcap_path=tmp_path / "f.mcap",
                   controller=FaultAt(case.controller))
    assert res.stopped and res.reason.startswith("EMCY 0x2310 (continuous over-current)")
    log, info = read_mcap(tmp_path / "f.mcap")
    assert info["complete"] and any(e["text"] == res.reason for e in info["events"])
    assert res.driver["state"] == "fault" and res.driver["emcy"] == ["0x2310"]


def test_no_device_on_the_bus_is_a_one_line_error(capsys, tmp_path):
    """Nothing answers on the bus: exit 2 with what to check, within the SDO timeout."""
    from jointlab.cli import main

    for url, msg in (("canopen://virtual/empty?node=5", "CiA 402 node 5 does not answer"),
                     ("mit://virtual/empty?node=5", "MIT actuator 5 does not answer")):
        assert main(["run", "hyd-step", "--robot", url, "--duration", "0.1", "-q",
                     "--out", str(tmp_path)]) == 2
        assert msg in capsys.readouterr().err


def test_serve_sim_bus_ends_on_sigterm_with_its_counters():
    import os
    import signal
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.Popen([sys.executable, "-m", "jointlab.cli", "serve-sim", "--plant",
                          "hydraulic-paper", "--bus", "canopen://virtual/term?node=1",
                          "--duration", "60"], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert p.stdout is not None
        line = p.stdout.readline()
        assert line.startswith("listening canopen://virtual/term?node=1 plant=hydraulic-paper")
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=30)
    finally:
        p.kill()
    assert p.returncode == 0
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["syncs"] == 0 and stats["state"] == "switch on disabled"


@pytest.mark.parametrize("scheme", ["canopen", "mit"])
def test_serve_sim_bus_across_processes_on_vcan(scheme):
    """``serve-sim --bus`` in another process, on SocketCAN vcan0 where the machine has it
    (``ip link add dev vcan0 type vcan``); skipped otherwise (the in-process buses above
    are what runs everywhere)."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no SocketCAN vcan0 on this machine")
    from jointlab.hw import mit_can

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    url = f"{scheme}://socketcan/vcan0?node=9"
    p = subprocess.Popen([sys.executable, "-m", "jointlab.cli", "serve-sim", "--plant",
                          "hydraulic-paper", "--bus", url, "--start-rad", "0.5",
                          "--duration", "60"], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert p.stdout is not None
        line = p.stdout.readline()
        assert line.startswith("listening")
        case = hyd_case()
        if scheme == "mit":
            url += "&" + line.split(" ranges ")[1].split()[0]
        drv = driver_for(url, case) if scheme == "canopen" else mit_can.driver_for(url, case)
        drv.start(timeout_s=5.0)
        got = sum(1 for _ in range(200) if (drv.read(0.005), drv.write(0.0))[0] is not None)
        drv.stop()
        drv.close()
        assert got >= 100
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=30)
    finally:
        p.kill()
    assert json.loads(out.strip().splitlines()[-1])["steps"] >= 100
