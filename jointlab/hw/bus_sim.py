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

The devices: ``jointlab.hw.sim_cia402`` and ``jointlab.hw.sim_mit``; the lockstep bus they
share: ``jointlab.hw.can_sim``. This module runs a case in lockstep and serves a bus.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from jointlab.hw.sim_cia402 import SimCia402Drive
from jointlab.hw.sim_mit import SimMitActuator, sim_mit_ranges
from jointlab.signals import JointState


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
    from jointlab.hw.can_bus import need_can_libraries, open_network, parse_bus_url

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
