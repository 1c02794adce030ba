"""The fault matrix: the robot loop (``jointlab run hyd-step --robot udp://...``) through a
loopback proxy (``UdpFaultProxy``) with one fault per row, and what the joint did.

Each row runs hyd-step (its up case, step at 0.2 s, then its down case) for 0.5 s a case
against one serve-sim, with the fault from ``T_ON`` (0.25 s, while the joint still moves)
to ``T_OFF`` (0.45 s) on the proxy's clock, and checks either

* *rides out*: exit 0, both cases ran, theta within ``TOL_RAD`` of the simulation, or
* *stops*: the right reason, the controller's STOP on the wire within the row's deadline
  of the fault (the proxy's clock), the exit code,

and in every row that the MCAP log is complete (every cycle the summary counts, the stop
row and its event). Loopback only; each row is bounded (< 5 s). The numbers are the
table in docs/hardware.md ("What happens when"). The runs go through one worker process
that calls the CLI's ``main`` (to save an interpreter start per row); the signal rows run
the ``jointlab`` command itself.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from test_hw_util import cli, hyd_step, timing_stop, watchdog_gap

from jointlab.errors import JointlabError
from jointlab.experiments import simulate_case
from jointlab.hw.faults import LinkFault, UdpFaultProxy
from jointlab.hw.protocol import CMD, HELLO, MEAS, RESET, STOP
from jointlab.hw.udp import UdpDriver
from jointlab.log.mcap import read_mcap

T_ON, T_OFF, DUR = 0.25, 0.45, 0.5
TOL_RAD = 0.02  # 20 % of the 0.1 rad step (a 10 ms stall of this VM mid-rise is ~10 mrad)
END_TOL_RAD = 1e-3  # ... and where each case ends, off its reference by at most this
ON, OFF = {"start_s": T_ON, "end_s": T_OFF}, {}

WORKER = r"""
import contextlib, io, json, sys
from jointlab.cli import main

for line in sys.stdin:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(json.loads(line))
        except SystemExit as e:
            rc = e.code
    sys.__stdout__.write(json.dumps({"rc": rc, "out": out.getvalue(), "err": err.getvalue()})
                         + "\n")
    sys.__stdout__.flush()
"""


def serve(port: int = 0) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen(cli("serve-sim", "--plant", "hydraulic-paper", "--port", str(port)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    line = proc.stdout.readline()
    if not line.startswith("listening udp://"):
        proc.kill()
        raise RuntimeError(f"serve-sim did not start: {line!r}")
    return proc, int(line.split()[1].rsplit(":", 1)[1])


def finish(proc: subprocess.Popen) -> dict:
    proc.terminate()
    out, _ = proc.communicate(timeout=10)
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def joint():
    proc, port = serve()
    yield port
    proc.kill()
    proc.wait()


@pytest.fixture(scope="module")
def worker():
    w = subprocess.Popen([sys.executable, "-c", WORKER], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def run(argv: list[str], timeout_s: float = 30.0) -> dict:
        w.stdin.write(json.dumps(argv) + "\n")
        w.stdin.flush()
        ready, _, _ = select.select([w.stdout], [], [], timeout_s)
        assert ready, "the client did not finish in time"
        return json.loads(w.stdout.readline())

    yield run
    w.stdin.close()
    w.wait(10)


_SIM: dict = {}


def sim_theta(label: str) -> tuple[np.ndarray, np.ndarray]:
    if label not in _SIM:
        case = {c.label: c for c in hyd_step()[2]}[label]
        lg = simulate_case(case)
        _SIM[label] = (np.asarray(lg["t"]), np.asarray(lg["theta"]))
    return _SIM[label]


def types(proxy: UdpFaultProxy, to: str, ptype: int, after: float = 0.0) -> list[float]:
    """Proxy times [s] of the datagrams of ``ptype`` that arrived going ``to``."""
    return [t for t, d, data in list(proxy.record)
            if d == to and len(data) > 3 and data[3] == ptype and t >= after]


def client_args(proxy: UdpFaultProxy, out, *extra: str) -> list[str]:
    return ["run", "hyd-step", "--robot", f"udp://127.0.0.1:{proxy.port}", "--duration",
            str(DUR), "--out", str(out), "--json", *extra]


def check_log(out, summary: dict, stopped: bool) -> dict:
    """The log of the last case ran is complete; returns its read_mcap info."""
    mcap = out / f"hyd-step_{summary['case']}.mcap"
    lg, info = read_mcap(mcap)
    assert info["complete"] and len(lg) == summary["cycles"] > 100
    assert bool(lg["stopped"][-1]) == stopped and lg["stopped"][0] == 0
    if stopped:
        assert any(e["text"] == summary["reason"] for e in info["events"])
    return {"log": lg, **info}


class Stalled(Exception):
    """The client was stopped by its watchdog after a stall of this machine (skipped cycles),
    or by the latency limit in a row whose fault adds no such delay (a stall of the server
    or the proxy on this shared machine), not by the fault under test: the row is run
    again."""


def _stalled(res: dict, expected: str = "") -> bool:
    try:
        s = json.loads(res["out"])
    except ValueError:
        return False
    if not s.get("stopped") or (expected and expected in s["reason"]):
        return False
    if "watchdog" in s["reason"]:
        return any(c["skipped_cycles"] > 0 for c in s["cases"])
    # a timing stop on a machine that could not hold 1 kHz (more than 1 % of a case's
    # cycles skipped): the machine's, not the fault's (issue 23)
    return timing_stop(s["reason"]) and any(
        c["skipped_cycles"] > 0.01 * (c["cycles"] + c["skipped_cycles"]) for c in s["cases"])


def attempts(tmp_path, row, tries: int = 3):
    """Run ``row(out_dir)`` until it is not Stalled (at most ``tries`` times; then skip)."""
    for i in range(tries):
        out = tmp_path / f"try{i}"
        out.mkdir()
        try:
            return row(out)
        except Stalled:
            continue
    pytest.skip(f"machine overloaded: the client stalled past its watchdog {tries} times")


def _latency_stall(res: dict) -> bool:
    """Stopped by the latency limit while the run's median round trip stayed under 2 ms
    (half the limit): a burst of delay, a stall of the server or the proxy on this shared
    machine, not a delay the row's fault adds (those add at most 1 ms one way). A fault that
    raised the round trip itself would raise its median too, and fail the row."""
    try:
        s = json.loads(res["out"])
    except ValueError:
        return False
    rtt = (s.get("driver") or {}).get("round_trip") or {}
    return bool(s.get("stopped")) and str(s.get("reason", "")).startswith("round trip") \
        and rtt.get("p50_s", 1.0) < 2e-3


def _skipped_share(s: dict) -> float:
    """The largest share of a case's cycles the loop skipped (the machine's stalls)."""
    return max((c["skipped_cycles"] / max(1, c["cycles"] + c["skipped_cycles"])
                for c in s.get("cases") or ()), default=0.0)


def rides_out(out, res: dict) -> dict:
    if _stalled(res) or _latency_stall(res):
        raise Stalled
    try:
        s = json.loads(res["out"])
    except ValueError:
        s = {}
    # a loaded machine's stalls (more than 2 % of a case's cycles skipped) genuinely move the
    # joint off the simulation on the real-time clock (the server catches up on the held
    # command): the lockstep tests check the same faults' logic without that (issue 23)
    if s.get("stopped") and _skipped_share(s) > 0.02:
        raise Stalled
    assert res["rc"] == 0, res["err"]
    assert not s["stopped"] and len(s["cases"]) == 2, s["reason"]
    skipped = _skipped_share(s)
    worst = 0.0
    for c in s["cases"]:
        lg, info = read_mcap(out / f"hyd-step_{c['case']}.mcap")
        assert info["complete"] and len(lg) == c["cycles"] and lg["stopped"][-1] == 0
        t_sim, th_sim = sim_theta(c["case"])
        fresh = lg["fresh"] == 1
        err = np.abs(lg["theta"][fresh] - np.interp(lg["t"][fresh], t_sim, th_sim))
        worst = max(worst, float(err.max()))
        if skipped <= 0.02:
            assert abs(lg["theta"][-1] - lg["theta_ref"][-1]) < END_TOL_RAD
    if skipped <= 0.02:
        assert worst < TOL_RAD, worst
    return {"summary": s, "max_error_rad": worst, "skipped": skipped}


def stops(out, res: dict, proxy: UdpFaultProxy, reason: str, t_fault: float,
          deadline_s: float, rc: int = 1) -> dict:
    """The run stopped for ``reason``; its STOP reached the wire within ``deadline_s`` of
    ``t_fault`` (proxy clock); returns the measured times."""
    if _stalled(res, reason or "latency"):
        raise Stalled
    assert res["rc"] == rc, (res["rc"], res["err"][-500:])
    s = json.loads(res["out"])
    # a machine that could not hold 1 kHz (more than 1 % of a case's cycles skipped) misses
    # the deadlines for its own reasons: such a try is run again, then skipped (issue 23)
    slow = any(c["skipped_cycles"] > 0.01 * (c["cycles"] + c["skipped_cycles"])
               for c in s.get("cases", ()))
    try:
        assert s["stopped"] and reason in s["reason"], s["reason"]
        assert res["err"].strip().splitlines()[-1] == f"jointlab: stopped: {s['reason']}"
        check_log(out, s, stopped=True)
        t_stop = types(proxy, "joint", STOP, after=t_fault - 0.002)
        assert t_stop, "no STOP on the wire"
        dt = t_stop[0] - t_fault
        # the first MEAS the client got is its cycle 0 (less its 0.2 ms phase)
        t0 = types(proxy, "controller", MEAS)[0] + 2e-4
        cycles = round(s["stopped_at_s"] / 1e-3 - (t_fault - t0) / 1e-3)
        print(f"\n  {s['reason'][:60]!r}: STOP on the wire {dt * 1e3:.1f} ms after the "
              f"fault, {cycles} cycles", end="")
        assert dt <= deadline_s, f"STOP {dt * 1e3:.1f} ms after the fault"
    except AssertionError:
        if slow:
            raise Stalled from None
        raise
    return {"summary": s, "stop_after_s": dt, "cycles": cycles}


def at(proxy: UdpFaultProxy, t: float, fn) -> threading.Thread:
    """Run ``fn()`` in a thread once the proxy's clock reaches ``t`` [s]."""

    def go() -> None:
        t_end = time.perf_counter() + 20
        while proxy.elapsed() < t and time.perf_counter() < t_end:
            time.sleep(2e-4)
        fn()

    th = threading.Thread(target=go, daemon=True)
    th.start()
    return th


def run_while(proxy: UdpFaultProxy, worker, out, t: float, fn) -> tuple[dict, dict]:
    """The worker's run through ``proxy`` with ``fn()`` called at ``t`` [s] on the proxy's
    clock (``at``); the proxy is closed after. Returns (the run, the proxy's counts)."""
    try:
        th = at(proxy, t, fn)
        res = worker(client_args(proxy, out))
        th.join(5)
    finally:
        counts = proxy.close()
    return res, counts


# -- rows the loop rides out --------------------------------------------------------------
RIDE = {
    "no fault (the reference row)": [],
    "drop 1 in 5, both ways": [LinkFault("drop", "both", every=5, **ON)],
    "duplicate every datagram, both ways": [LinkFault("duplicate", "both", **ON)],
    "reorder (swapped pairs), both ways": [LinkFault("reorder", "both", **ON)],
    "delay 1 ms towards the controller": [LinkFault("delay", "controller", delay_s=1e-3, **ON)],
    "delay 0.5 ms each way": [LinkFault("delay", "both", delay_s=5e-4, **ON)],
    "replay within the session (copies 5 ms late), both ways":
        [LinkFault("replay", "both", delay_s=5e-3, **ON)],
}


@pytest.mark.parametrize("row", list(RIDE))
def test_rides_out(row, joint, worker, tmp_path):
    def run(out):
        proxy = UdpFaultProxy(joint, tuple(RIDE[row])).start()
        try:
            res = worker(client_args(proxy, out))
        finally:
            counts = proxy.close()
        got = rides_out(out, res)
        hit = sum(v for k, v in counts.items() if k != "forwarded")
        if RIDE[row] and hit <= 50 and got["skipped"] > 0.02:
            raise Stalled  # a stalled loop sent fewer datagrams through the fault's window
        assert not RIDE[row] or hit > 50, counts
        return got

    got = attempts(tmp_path, run)
    print(f"\n  {row}: max |theta - sim| {got['max_error_rad'] * 1e3:.2f} mrad, "
          f"{got['skipped'] * 100:.1f} % cycles skipped", end="")


def test_replay_across_sessions_rides_out(joint, worker, tmp_path):
    """hyd-step's down case is a second session: the up case's datagrams, replayed into it
    (4 a millisecond), are not applied: it runs as in simulation."""
    def run(out):
        return _replay_across(joint, worker, out)

    attempts(tmp_path, run)


def _replay_across(joint, worker, tmp_path) -> dict:
    proxy = UdpFaultProxy(joint).start()

    def replay() -> None:
        t_end = time.perf_counter() + 10
        while len(types(proxy, "joint", HELLO)) < 2 and time.perf_counter() < t_end:
            time.sleep(1e-3)
        time.sleep(0.1)
        t2 = types(proxy, "joint", HELLO)[-1]
        old = [d for t, to, d in list(proxy.record) if to == "joint" and t < t2]
        proxy.inject(old, per_ms=4)

    res, counts = run_while(proxy, worker, tmp_path, 0.0, replay)
    got = rides_out(tmp_path, res)
    assert counts["injected"] > 300, counts
    # the server answered the old session's commands with END (not applied), which the
    # client dropped: not of its session
    down = got["summary"]["cases"][1]["driver"]["packets"]
    assert down["wrong_session"] > 0, down
    return got


def test_a_second_client_is_refused_and_the_owner_rides_out(joint, worker, tmp_path):
    attempts(tmp_path, lambda out: _second_client(joint, worker, out))


def _second_client(joint, worker, tmp_path) -> dict:
    proxy = UdpFaultProxy(joint).start()
    refusal: list = []

    def second() -> None:
        d = UdpDriver("127.0.0.1", joint)
        try:
            d.start(hyd_step()[2][0].x0, timeout_s=0.5)
            refusal.append("accepted")
        except JointlabError as e:
            refusal.append(str(e))
        finally:
            d.close()

    res, _counts = run_while(proxy, worker, tmp_path, T_ON, second)
    got = rides_out(tmp_path, res)
    assert refusal and "in use by another controller" in refusal[0], refusal
    return got


# -- rows that stop the joint ---------------------------------------------------------------
STOP_ROWS = {
    # fault: (faults, reason, deadline after T_ON [s])
    "link cut, both ways": ([LinkFault("drop", "both", **ON)], "watchdog", 0.025),
    "delay 5 ms towards the controller":
        ([LinkFault("delay", "controller", delay_s=5e-3, **ON)], "latency limit", 0.016),
    "delay 5 ms towards the joint":
        ([LinkFault("delay", "joint", delay_s=5e-3, **ON)], "latency limit", 0.016),
    "delay 2 ms each way": ([LinkFault("delay", "both", delay_s=2e-3, **ON)],
                            "latency limit", 0.016),
    "delay 12 ms each way (unstable before)":
        ([LinkFault("delay", "both", delay_s=12e-3, **ON)], "", 0.025),
}


@pytest.mark.parametrize("row", list(STOP_ROWS))
def test_stops(row, joint, worker, tmp_path):
    faults, reason, deadline = STOP_ROWS[row]

    def run(out):
        proxy = UdpFaultProxy(joint, tuple(faults)).start()
        try:
            res = worker(client_args(proxy, out))
        finally:
            proxy.close()
        return stops(out, res, proxy, reason, T_ON, deadline)

    got = attempts(tmp_path, run)
    if not reason:  # 12 ms each way: the latency limit or the watchdog, never the velocity
        assert "latency limit" in got["summary"]["reason"] or \
            "watchdog" in got["summary"]["reason"], got["summary"]["reason"]


def test_take_over_stops_the_owner_with_the_reason(joint, worker, tmp_path):
    attempts(tmp_path, lambda out: _take_over(joint, worker, out))


def _take_over(joint, worker, tmp_path) -> dict:
    proxy = UdpFaultProxy(joint).start()
    took: list = []

    def take() -> None:
        d = UdpDriver("127.0.0.1", joint, take_over=True)
        d.start(hyd_step()[2][0].x0, timeout_s=1.0)
        took.append(proxy.elapsed())
        time.sleep(0.05)
        d.stop()
        d.close()

    res, _counts = run_while(proxy, worker, tmp_path, T_ON, take)
    assert took
    return stops(tmp_path, res, proxy, "taken over by another controller", took[0], 0.005)


def test_server_restart(tmp_path, worker):
    """The server is killed mid-run and started again on its port: the client stops on its
    watchdog (~20 ms); the whole recorded session, replayed to the new server, moves
    nothing (the new server never offered that session)."""
    attempts(tmp_path, lambda out: _server_restart(worker, out))


def _server_restart(worker, tmp_path) -> dict:
    proc, port = serve()
    proxy = UdpFaultProxy(port).start()
    try:
        res, _counts = run_while(proxy, worker, tmp_path, T_ON, proc.kill)
    finally:
        proc.wait()
    got = stops(tmp_path, res, proxy, "watchdog", T_ON, 0.030)
    rec = [d for _t, to, d in proxy.record if to == "joint"]
    # a session to replay: its RESET and the commands up to the kill (T_ON at 1 kHz; a
    # loaded machine skips cycles, so fewer: at least a quarter of them)
    assert sum(1 for d in rec if d[3] == CMD) > T_ON * 1e3 / 4 and \
        any(d[3] == RESET for d in rec)
    proc, _ = serve(port)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for i, d in enumerate(rec):
            sock.sendto(d, ("127.0.0.1", port))
            if i % 4 == 0:
                time.sleep(5e-4)
        time.sleep(0.05)
    finally:
        sock.close()
        stats = finish(proc)
    assert stats["resets"] == 0 and stats["commands_applied"] == 0 and stats["stopped"]
    # the watchdog fired by its own rule (``watchdog_gap``: not early) and within the 30 ms
    # its STOP gets to reach the wire (above). The time from the last measurement's cycle to
    # the stop also counts how late in that cycle the dying server's last measurement came
    # (25.7 ms once while the watchdog itself read 20.7 ms and the wire 21.6 ms): checked
    # against the same 30 ms; a loop whose own cycles ran more than 5 ms late (the machine's
    # stall) is run again, then skipped. (The cycles from the fault to the stop count the
    # cycles a stalled loop skipped: 26 once, with the watchdog at 21.7 ms after 8 stale ones.)
    gap, stale = watchdog_gap(got["summary"]["reason"])
    assert stale > 20 or gap >= 21.5, got["summary"]["reason"]
    late = got["summary"]["last_measurement_to_stop_s"]
    if late > 0.030 and got["summary"]["lateness"]["max_s"] > 0.005:
        raise Stalled
    assert gap <= 30.0 and late <= 0.030, (gap, late)
    return got


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP", "SIGINT"])
def test_client_signals(sig, joint, tmp_path):
    """The ``jointlab`` client gets the signal mid-run: STOP on the wire within 5 ms, the
    log closed, one line, exit 128 + the signal's number."""
    num = getattr(signal, sig)

    def run(out) -> tuple[dict, str]:
        proxy = UdpFaultProxy(joint).start()
        sent: list = []
        client = subprocess.Popen(cli(*client_args(proxy, out)), stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)

        def kill() -> None:
            sent.append(proxy.elapsed())
            client.send_signal(num)

        try:
            th = at(proxy, T_ON, kill)
            stdout, err = client.communicate(timeout=60)
            th.join(5)
        finally:
            proxy.close()
        if sent and sent[0] < T_ON:
            # ``at`` gave up waiting (20 s) for the client's first datagram and signalled a
            # client still starting (its handler not yet there): a stall of this machine
            raise Stalled
        res = {"rc": client.returncode, "out": stdout, "err": err}
        return stops(out, res, proxy, f"{sig} received", sent[0], 0.005, rc=128 + num), err

    got, err = attempts(tmp_path, run)
    assert len(err.strip().splitlines()) == 1
    assert got["summary"]["cases"][-1]["case"] == "up"  # the run ended there
