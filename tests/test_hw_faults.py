"""Fault injection in the real-time loop: each fault, its expected outcome and its deadline.

Runs are hyd-step's up case (step at 0.2 s) cut to 0.6 s, in real time. Deadlines: a stop the
fault demands within 25 ms of it (the issue's figure for a dead server), a NaN in the same
cycle; faults the loop must ride out end without a stop.
"""

from __future__ import annotations

import json
import subprocess
import time

import numpy as np
import pytest
from test_hw_util import cli, hyd_step, start_server, timing_stop

from jointlab.hw.driver import InProcessDriver
from jointlab.hw.faults import FaultyDriver, NanCommand, PacketFaults, Window, kill_after
from jointlab.hw.runner import run_case
from jointlab.hw.udp import UdpDriver
from jointlab.log.mcap import read_mcap

DUR = 0.6
T_FAULT = 0.3
DEADLINE_S = 0.025


def _case():
    return hyd_step()[2][0]


def _inproc(**faults):
    case = _case()
    return case, FaultyDriver(InProcessDriver(case.plant), **faults)


def _machine_held(res, expect: str | None = None) -> None:
    """Skip, with the numbers, a run on which this machine could not hold the 1 kHz loop:
    more than 1 % of its cycles skipped, or a timing stop other than the one the fault
    demands (``expect``). These tests measure the real-time reaction to a fault; the robot
    path's logic under the same faults, whatever the load, is tested on the lockstep clock
    (tests/test_hw_dependable.py)."""
    total = res.cycles + res.skipped
    other = res.stopped and timing_stop(res.reason) and not (
        expect is not None and expect in (res.reason or ""))
    if res.skipped > 0.01 * total or other:
        pytest.skip(f"machine overloaded: {res.skipped} of {total} cycles skipped, stop: "
                    f"{res.reason!r}")


def _first(mask: np.ndarray) -> int:
    idx = np.nonzero(mask)[0]
    return int(idx[0]) if idx.size else -1


# -- sensor faults (in-process joint) ------------------------------------------------------
def test_short_dropout_is_ridden_out_on_the_held_command():
    case, drv = _inproc(dropout=Window(T_FAULT, T_FAULT + 0.008))
    res = run_case(case, drv, DUR)
    _machine_held(res)
    assert not res.stopped, res.reason
    n = drv.stats()["injected"]["dropout"]
    # every read lost in the 8 ms window ran on the held command; fewer than 4 lost reads
    # only when a stall of the loaded machine swallowed cycles in the window
    assert n >= 1 and res.safety["held_cycles"] >= n
    assert n >= 4 or res.skipped > 0


def test_long_dropout_stops_within_deadline():
    case, drv = _inproc(dropout=Window(T_FAULT, 10.0))
    res = run_case(case, drv, DUR)
    _machine_held(res, "watchdog")
    assert res.stopped and res.reason.startswith("watchdog")
    # the last command is held 20 cycles (counted from the log: the window opens on the wall
    # clock, so a loop running a period late sees it one cycle early), then the stop
    lg = res.log
    first_stale = _first((lg["fresh"] == 0) & (lg["t"] >= T_FAULT - 0.002))
    stop = _first(lg["stopped"] == 1)
    assert lg["t"][stop] - lg["t"][first_stale] >= 0.020 - 1e-9  # skipped cycles count too
    assert res.stopped_at_s - T_FAULT <= DEADLINE_S
    assert res.last_fresh_to_stop_s <= DEADLINE_S


def test_stuck_sensor_during_motion_stops_within_deadline():
    """theta frozen at 0.25 s (moving ~1 rad/s): theta_dot disagrees, stop in 0.01 rad/v."""
    case, drv = _inproc(stuck=Window(0.25, 10.0))
    res = run_case(case, drv, DUR)
    _machine_held(res, "sensor inconsistency")
    assert res.stopped and "sensor inconsistency" in res.reason
    assert res.stopped_at_s - 0.25 <= 0.030


@pytest.mark.parametrize("channel", ["theta", "theta_dot", "tau"])
def test_nan_measurement_stops_in_the_same_cycle(channel):
    case, drv = _inproc(nan_at_s=T_FAULT, nan_channel=channel)
    res = run_case(case, drv, DUR)
    if not (res.stopped and "non-finite" in res.reason):
        _machine_held(res)  # (a timing stop of a stalled machine before the NaN)
    lg = res.log
    k_nan = _first(np.isnan(lg[channel]))
    assert res.stopped and "non-finite measurement" in res.reason
    assert k_nan >= 0 and _first(lg["stopped"] == 1) == k_nan
    assert np.all(lg["stopped"][k_nan:] == 1)  # latched to the end


def test_nan_command_stops_in_the_same_cycle():
    case = _case()
    drv = InProcessDriver(case.plant)
    res = run_case(case, drv, DUR, controller=NanCommand(case.controller, T_FAULT))
    if not (res.stopped and "non-finite" in res.reason):
        _machine_held(res)  # (a timing stop of a stalled machine before the NaN)
    lg = res.log
    k = _first(lg["stopped"] == 1)
    k_fired = _first(np.cumsum(lg["fresh"]) == round(T_FAULT / 1e-3) + 1)  # its 301st call
    assert res.stopped and "non-finite command" in res.reason
    assert k == k_fired and np.isnan(lg["u"][k]) and np.isfinite(lg["u"][k - 1])
    assert np.all(np.isnan(lg["u"][k:]))  # nothing but the safe stop afterwards


def test_small_noise_burst_is_ridden_out():
    case, drv = _inproc(noise=Window(0.1, 0.4), noise_std=(1e-4, 0.02, 2.0), seed=1)
    res = run_case(case, drv, DUR)
    _machine_held(res)
    assert not res.stopped, res.reason
    assert drv.stats()["injected"]["noise"] > 200


def test_large_noise_burst_trips_the_velocity_limit_at_once():
    case, drv = _inproc(noise=Window(T_FAULT, 10.0), noise_std=(0.0, 100.0, 0.0), seed=2)
    res = run_case(case, drv, DUR)
    if not (res.stopped and "velocity limit" in res.reason):
        _machine_held(res)  # (a timing stop of a stalled machine before the burst)
    assert res.stopped and "velocity limit" in res.reason
    assert res.stopped_at_s - T_FAULT <= 0.005


# -- packet faults (UDP joint) -------------------------------------------------------------
def _udp(port, **faults):
    case = _case()
    return case, UdpDriver("127.0.0.1", port, faults=PacketFaults(**faults))


def test_constant_1ms_delay_is_ridden_out(server):
    """1 ms more on every measurement (a round trip of ~2 ms): within the latency limit."""
    case, drv = _udp(server, delay=Window(T_FAULT, 10.0), delay_s=0.001)
    res = run_case(case, drv, DUR)
    _machine_held(res)
    assert not res.stopped, res.reason
    assert drv.faults.injected["delayed"] > 200 and res.safety["held_cycles"] >= 1


def test_constant_5ms_delay_stops_on_the_latency_limit(server):
    """5 ms more on every measurement (a round trip of ~6 ms): the torque loop would keep
    ~27 degrees of its 88 degrees of phase margin (it goes unstable with ~7 ms added, see
    docs/hardware.md), so the round-trip limit (4 ms, 5 measurements in a row) stops it:
    5 ms until the first late measurement arrives, 5 more to confirm."""
    case, drv = _udp(server, delay=Window(T_FAULT, 10.0), delay_s=0.005)
    res = run_case(case, drv, DUR)
    _machine_held(res, "latency limit")
    assert res.stopped and "latency limit" in res.reason, res.reason
    assert res.stopped_at_s - T_FAULT <= 0.015 + 0.005  # (+ 5 ms: a loaded machine's stall)


def test_delay_beyond_the_watchdog_stops_within_deadline(server):
    case, drv = _udp(server, delay=Window(T_FAULT, 10.0), delay_s=0.040)
    res = run_case(case, drv, DUR)
    _machine_held(res, "watchdog")
    assert res.stopped and res.reason.startswith("watchdog")
    assert res.stopped_at_s - T_FAULT <= DEADLINE_S
    assert res.last_fresh_to_stop_s <= DEADLINE_S


def test_reordered_packets_are_dropped_as_stale_and_ridden_out(server):
    case, drv = _udp(server, reorder=Window(T_FAULT, 0.45))
    res = run_case(case, drv, DUR)
    _machine_held(res)
    assert not res.stopped, res.reason
    n = drv.faults.injected["reordered"]
    assert n > 30 and res.driver["packets"]["stale"] == n


def test_garbage_packets_are_counted_and_ridden_out(server):
    case, drv = _udp(server, garbage=Window(T_FAULT, 0.5), garbage_per_read=3)
    res = run_case(case, drv, DUR)
    _machine_held(res)
    assert not res.stopped, res.reason
    n = drv.faults.injected["garbage"]
    assert n > 300 and res.driver["dropped"] == n


def test_server_killed_mid_run(tmp_path):
    """The CLI client stops within 25 ms of the last packet, exits 1 with the reason, and its
    MCAP log exports to CSV with every cycle it ran. (The server's own watchdog is set to
    10 s, so that a client stalled by a loaded machine cannot make the server stop first:
    the fault under test is the kill alone.)"""
    proc, port = start_server(watchdog_ms=10_000)
    client = subprocess.Popen(cli("run", "hyd-step", "--robot", f"udp://127.0.0.1:{port}",
                                  "--duration", "5", "--out", str(tmp_path), "--json"),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mcap = tmp_path / "hyd-step_up.mcap"
    t_end = time.time() + 30
    while not mcap.exists() and time.time() < t_end:
        time.sleep(0.01)
    kill_after(proc, 0.6)
    out, err = client.communicate(timeout=30)
    proc.wait()
    assert client.returncode == 1, err
    summary = json.loads(out)
    if not summary["reason"].startswith("watchdog") and timing_stop(summary["reason"]):
        pytest.skip(f"machine overloaded: the client stopped before the kill: "
                    f"{summary['reason']} ({summary['skipped_cycles']} cycles skipped)")
    assert err.strip().splitlines()[-1].startswith("jointlab: stopped: watchdog: no measurement")
    assert summary["stopped"] and summary["last_measurement_to_stop_s"] <= DEADLINE_S
    report = json.loads((tmp_path / "hyd-step_up.stop.json").read_text())
    assert len(report["last_cycles"]) == 50 and report["reason"] == summary["reason"]
    assert report["last_cycles"][-1]["event"] == "stopped"
    csv = tmp_path / "run.csv"
    r = subprocess.run(cli("log", "export", str(mcap), "--csv", str(csv)), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and csv.exists(), r.stderr
    lg, info = read_mcap(mcap)
    # every cycle it ran is in the log (~600 before the kill at 1 kHz; a loaded machine runs
    # fewer in the 0.6 s: at least the 50 of the stop report)
    assert info["complete"] and len(lg) == summary["cycles"] >= 50
    assert lg["stopped"][-1] == 1 and lg["stopped"][0] == 0
    assert any("watchdog" in e["text"] for e in info["events"])
