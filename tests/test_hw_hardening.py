"""Issue 12, the robot path: each hole found by an adversarial user, closed at its root.

1. packets recorded in one server run, replayed to a restarted server (same key or none),
   are never applied (sessions offered by the server, bound into every packet);
2. a second controller is refused while the owner runs; taking over is explicit and the
   owner then stops saying so;
3. a non-finite value in any field (the sensor time of a measurement, say) is a stop, and
   no input can switch the stuck-sensor check off;
5. the first command is rate-limited from what the joint is applying;
6. the latency limit: the loop with the default gains loses stability with ~7 ms of added
   delay, the limit (4 ms round trip) stops it well before;
7. one forged packet with the largest sequence number does not lock a keyless server out;
   a flood of packets with a valid CRC and a bad HMAC does not make the server fall behind.

(4, signals, and the network faults are in tests/test_hw_fault_matrix.py.) Loopback only.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time
from collections import deque

import numpy as np
import pytest
from test_hw_util import LOCKSTEP, cli, hyd_step, start_server

from jointlab.errors import JointlabError
from jointlab.hw.driver import Driver
from jointlab.hw.protocol import ARM, CMD, RESET, STOP, Encoder
from jointlab.hw.runner import run_case
from jointlab.hw.safety import SafetyLimits, SafetyMonitor
from jointlab.hw.udp import UdpDriver
from jointlab.signals import Command, JointState, Reference

KEY = b"k" * 32


def serve(port: int = 0, key_file=None, watchdog_ms: float | None = None,
          clock: str = "lockstep") -> tuple[subprocess.Popen, int]:
    """``jointlab serve-sim`` of hydraulic-paper on loopback; (process, port). On the
    lockstep clock unless a test measures timing: the sessions' logic does not depend on
    how busy the machine is (issue 23)."""
    return start_server("hydraulic-paper", key_file, watchdog_ms, port=port, clock=clock)


def finish(proc: subprocess.Popen) -> tuple[dict, str]:
    """SIGTERM the server: (its stats line, its stderr)."""
    proc.terminate()
    out, err = proc.communicate(timeout=10)
    return json.loads(out.strip().splitlines()[-1]), err


def up_case():
    return hyd_step()[2][0]


class Recording(UdpDriver):
    """A UdpDriver that keeps a copy of every datagram it sends (what an eavesdropper has)."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.record: list[bytes] = []

    def _send(self, pkt: bytes) -> None:
        self.record.append(pkt)
        super()._send(pkt)


# -- 1. replay across a server restart ---------------------------------------------------
@pytest.mark.parametrize("keyed", [False, True])
def test_packets_of_an_earlier_server_run_are_never_applied(tmp_path, keyed):
    kf = None
    if keyed:
        kf = tmp_path / "k"
        kf.write_bytes(KEY)
    proc, port = serve(key_file=kf)
    case = up_case()
    drv = Recording("127.0.0.1", port, key=KEY if keyed else None)
    try:
        res = run_case(case, drv, 0.25, realtime=LOCKSTEP)
    finally:
        first, _ = finish(proc)
    assert first["resets"] >= 1 and first["commands_applied"] > 100
    rec = drv.record
    assert len(rec) > 200
    proc, _ = serve(port, key_file=kf)  # restarted: same port, same key
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for i, pkt in enumerate(rec):  # the whole session again, at its own pace
            sock.sendto(pkt, ("127.0.0.1", port))
            if i % 4 == 0:
                time.sleep(0.001)
        time.sleep(0.5)  # (a loaded machine: the server reads them before its SIGTERM)
    finally:
        sock.close()
        stats, _ = finish(proc)
    assert not res.stopped or res.reason.startswith("watchdog"), res.reason
    assert stats["packets"]["received"] >= len(rec) // 2  # (the rest: a full buffer)
    assert stats["resets"] == 0 and stats["commands_applied"] == 0 and stats["stopped"]


def test_a_session_of_this_server_run_cannot_be_replayed_either():
    """The packets of a finished session, sent again to the same server: a RESET whose
    session id is no longer offered opens nothing, its commands belong to no session."""
    proc, port = serve()
    case = up_case()
    drv = Recording("127.0.0.1", port)
    try:
        run_case(case, drv, 0.15, realtime=LOCKSTEP)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i, pkt in enumerate(drv.record):
            sock.sendto(pkt, ("127.0.0.1", port))
            if i % 4 == 0:
                time.sleep(0.001)
        time.sleep(0.05)
        sock.close()
    finally:
        stats, _ = finish(proc)
    assert stats["resets"] == 1 and stats["sessions"] == 1
    assert stats["commands_applied"] <= sum(1 for p in drv.record if p[3] == CMD)


# -- 2. one owner per joint ---------------------------------------------------------------
def test_a_second_controller_is_refused_and_take_over_is_explicit(tmp_path):
    """The owner opens a session (the server's own watchdog is 10 s, so it stays live
    without commands); a second ``jointlab run`` is refused with one line, exit 2, and the
    owner keeps its joint; ``--take-over`` runs, the owner learns it was taken over, the
    server prints and counts the takeover."""
    proc, port = serve(watchdog_ms=60_000)  # (a loaded machine starts a process slowly)
    url = f"udp://127.0.0.1:{port}"
    owner = UdpDriver("127.0.0.1", port)
    try:
        owner.start(up_case().x0)
        r = subprocess.run(cli("run", "hyd-step", "--robot", url, "--duration", "0.1",
                               "--clock", "lockstep", "--out", str(tmp_path)),
                           capture_output=True, text=True,
                           timeout=60)
        err = r.stderr.strip()
        assert r.returncode == 2 and "\n" not in err, err
        assert err.startswith("jointlab: error:") and "in use by another controller" in err
        assert "--take-over" in err
        owner.write(0.0)
        assert owner.read(0.05) is not None and not owner.joint_stopped()
        r = subprocess.run(cli("run", "hyd-step", "--robot", url, "--duration", "0.1",
                               "--clock", "lockstep", "--out", str(tmp_path), "--take-over",
                               "--json"),
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["stopped"] is False
        t_end = time.time() + 1.0
        while not owner.joint_stopped() and time.time() < t_end:
            owner.read(0.01)
        assert owner.joint_stopped() and "taken over" in owner.stop_reason()
    finally:
        owner.close()
        stats, err = finish(proc)
    assert stats["takeovers"] == 1 and stats["refused"] == 1
    assert "taken over by 127.0.0.1:" in err


def test_a_server_that_shuts_down_tells_its_owner():
    proc, port = serve(watchdog_ms=10_000)
    owner = UdpDriver("127.0.0.1", port)
    try:
        owner.start(up_case().x0)
        stats, _ = finish(proc)
        t_end = time.time() + 1.0
        while not owner.joint_stopped() and time.time() < t_end:
            owner.read(0.01)
        assert owner.joint_stopped() and "shut down" in owner.stop_reason()
        assert stats["ends_sent"] >= 1 and stats["stopped"]
    finally:
        owner.close()


def test_the_owner_stops_with_the_reason_when_taken_over():
    """In the loop: the owner's monitor stops within a few cycles, reason 'taken over' (not
    'no measurement'), and the new owner runs."""
    proc, port = serve()
    case = up_case()
    import threading

    res = {}
    mine = UdpDriver("127.0.0.1", port)

    def owner() -> None:
        # a run longer than the taker's handshake may take: the owner ends at the takeover
        res["owner"] = run_case(case, mine, 6.0, realtime=LOCKSTEP)

    th = threading.Thread(target=owner)
    try:
        th.start()
        t_end = time.time() + 30  # the owner's session open first (a loaded machine: slow)
        while not mine.joint_stopped() and mine.meas_time_s is None and time.time() < t_end:
            time.sleep(0.01)
        time.sleep(0.1)
        taker = UdpDriver("127.0.0.1", port, take_over=True)
        # (the handshake is not what is tested: on a loaded 2-core CI machine the owner's
        # session may open after the taker's CHALLENGE, which voids the taker's offer; the
        # driver then asks again, see test_an_offer_voided_by_another_controller_...)
        taker.start(case.x0, timeout_s=5.0)
        taker.stop()
        taker.close()
        th.join(10)
    finally:
        finish(proc)
    r = res["owner"]
    assert r.stopped and "taken over" in r.reason, r.reason
    assert r.log["stopped"][-1] == 1


class Overtaken(UdpDriver):
    """A driver whose offer goes void at once: as it gets its CHALLENGE, another controller
    (``other``) opens a session first, as a second controller can on a stalled machine."""

    def __init__(self, other: UdpDriver, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.other: UdpDriver | None = other

    def _check_offer(self, pkt) -> None:
        if self.other is not None:
            other, self.other = self.other, None
            other.start(up_case().x0, timeout_s=5.0)


@pytest.mark.parametrize("take_over", [False, True])
def test_an_offer_voided_by_another_controller_is_asked_for_again(take_over):
    """A session opened between a client's CHALLENGE and its RESET voids the client's offer:
    the client asks again instead of resending the void one until its time-out, so it is
    told the joint is busy (or takes it over), in well under the time-out."""
    proc, port = serve(watchdog_ms=10_000)
    first = UdpDriver("127.0.0.1", port)
    late = Overtaken(first, "127.0.0.1", port, take_over=take_over)
    try:
        t0 = time.perf_counter()
        if take_over:
            late.start(up_case().x0, timeout_s=8.0)
            t_end = time.time() + 2.0
            while first.ended is None and time.time() < t_end:
                first.read(0.01)
            assert "taken over" in (first.stop_reason() or "")
        else:
            with pytest.raises(JointlabError, match="in use by another controller"):
                late.start(up_case().x0, timeout_s=8.0)
        assert late.offers_void >= 1 and time.perf_counter() - t0 < 6.0
        late.stop()
    finally:
        late.close()
        first.close()
        stats, _ = finish(proc)
    assert stats["sessions"] == 1 + take_over and stats["refused"] == (not take_over)


# -- 3. finiteness everywhere; no check switched off by its inputs -------------------------
class TimedDriver(Driver):
    """Hands the monitor measurements with a sensor time that the test sets."""

    def __init__(self, held: float | None = None) -> None:
        self.writes: list[float] = []
        self.stops = 0
        self.held = held

    def start(self, x0=None, timeout_s=1.0) -> float:
        return 0.0

    def read(self, wait_s=0.0):
        return None

    def write(self, u: float) -> None:
        self.writes.append(u)

    def stop(self) -> None:
        self.stops += 1

    def held_command(self):  # (the base class's answer, on a tree that has one)
        return self.held


class Const:
    def __init__(self, u: float = 0.0) -> None:
        self.u = u

    def reset(self) -> None:
        pass

    def step(self, meas, ref) -> Command:
        return Command(self.u, 0.0)


REF = Reference(0.5, 0.0, 0.0, 0.0)


def test_a_nan_sensor_time_stops_the_joint_in_its_cycle():
    d = TimedDriver()
    m = SafetyMonitor(Const(), d, SafetyLimits())
    for k in range(10):
        d.meas_time_s = k * 1e-3
        m.cycle(k, JointState(0.5, 0.0, 10.0), REF)
    d.meas_time_s = math.nan
    m.cycle(10, JointState(0.5, 0.0, 10.0), REF)
    assert m.stopped and m.stop_cycle == 10 and "sensor time" in m.reason


def test_a_stuck_sensor_is_caught_after_a_nan_time_stamp_too():
    """The joint moves at 1 rad/s; from cycle 20 theta is frozen while theta_dot still says
    1 rad/s. One NaN time stamp in cycle 20 (before: the check off until the next gap), or
    time stamps frozen with theta, do not hide it: stop within 0.01 rad of motion."""
    for bad in ("nan", "frozen"):
        d = TimedDriver()
        m = SafetyMonitor(Const(), d, SafetyLimits())
        stop = None
        for k in range(200):
            t = k * 1e-3
            th = 0.5 + min(k, 20) * 1e-3
            if bad == "nan" and k == 20:
                t = math.nan
            if bad == "frozen" and k >= 20:
                t = 0.020
            d.meas_time_s = t
            m.cycle(k, JointState(th, 1.0, 10.0), REF)
            if m.stopped:
                stop = k
                break
        assert stop is not None and 20 <= stop <= 32, (bad, stop, m.reason)


def test_a_sensor_clock_that_always_jumps_cannot_switch_the_check_off():
    """Time stamps 1 s apart (a clock in the wrong unit): every sample a 'gap', so the window
    would never fill; that is a stop within a few samples, not a check silently off."""
    d = TimedDriver()
    m = SafetyMonitor(Const(), d, SafetyLimits())
    for k in range(60):
        d.meas_time_s = float(k)
        m.cycle(k, JointState(0.5, 1.0, 10.0), REF)  # theta frozen, theta_dot 1 rad/s
        if m.stopped:
            break
    assert m.stopped and m.stop_cycle <= 10, m.reason


def test_a_non_finite_field_of_a_measurement_packet_stops_the_joint():
    """plant time and applied command: fields that are not joint values."""
    from jointlab.hw.protocol import MEAS

    for field in (3, 4):
        drv = UdpDriver("127.0.0.1", 9)
        try:
            drv.filter.begin(77)
            vals = [0.5, 0.0, 10.0, 0.001, 0.0, 0, 0]
            vals[field] = math.nan
            drv.sock.sendto(Encoder(session=77).encode(MEAS, tuple(vals)), drv.local_address)
            time.sleep(0.01)
            meas = drv.read(0.01)
            m = SafetyMonitor(Const(), drv, SafetyLimits())
            m.cycle(0, meas, REF)
            assert m.stopped and "non-finite" in m.reason, m.reason
        finally:
            drv.close()


# -- 5. the first command is rate-limited -------------------------------------------------
def test_the_first_command_is_rate_limited_from_the_held_one():
    d = TimedDriver(held=0.0)
    m = SafetyMonitor(Const(100.0), d, SafetyLimits(u_min=-50.0, u_max=50.0, du_max=20.0))
    for k in range(4):
        m.cycle(k, JointState(0.5, 0.0, 10.0), REF)
    assert d.writes == [20.0, 40.0, 50.0, 50.0]
    d = TimedDriver(held=45.0)  # the joint applies 45 already: from there
    m = SafetyMonitor(Const(-100.0), d, SafetyLimits(u_min=-50.0, u_max=50.0, du_max=20.0))
    m.cycle(0, JointState(0.5, 0.0, 10.0), REF)
    assert d.writes == [25.0]


def test_the_first_command_on_a_joint_is_rate_limited():
    """In the loop: a controller that asks for the limit in its first cycle gets du_max."""
    from jointlab.hw.driver import InProcessDriver

    case = up_case()
    drv = InProcessDriver(case.plant)
    lim = SafetyLimits(u_min=-5e4, u_max=5e4, du_max=1e3, theta_min=-0.6, theta_max=1.9)
    res = run_case(case, drv, 0.01, limits=lim, controller=Const(4e4))
    u = res.log["u"]
    assert abs(u[0] - case.plant.safe_command()) <= 1e3 + 1e-9
    assert np.all(np.abs(np.diff(u[np.isfinite(u)])) <= 1e3 + 1e-9)


# -- 6. the latency limit ------------------------------------------------------------------
def _delayed_step(delay_periods: int, duration_s: float = 1.0) -> tuple[bool, float]:
    """hyd-step up with its default gains, the measurement ``delay_periods`` periods old
    (discrete, exact plant steps): (unstable: |theta_dot| > 10 rad/s, peak |theta_dot|)."""
    case = up_case()
    plant, ctrl = case.plant, case.controller
    ctrl.reset()
    x0 = case.x0
    meas = plant.reset(x0.theta, x0.theta_dot, x0.tau)
    n = int(round(duration_s / 1e-3))
    r = case.reference.sample(np.arange(n) * 1e-3)
    cols = [np.broadcast_to(np.asarray(getattr(r, f), dtype=float), (n,)) for f in
            ("theta", "theta_dot", "theta_ddot", "tau_ff")]
    q = deque([meas] * delay_periods)
    peak = 0.0
    for k in range(n):
        q.append(meas)
        cmd = ctrl.step(q.popleft(), Reference(*(float(c[k]) for c in cols)))
        meas = plant.step(float(cmd.u), 0.0)
        peak = max(peak, abs(meas.theta_dot))
        if not peak <= 10.0:
            return True, peak
    return False, peak


def test_the_default_latency_limit_stops_well_before_the_loop_goes_unstable():
    """The numbers behind the default (docs/hardware.md). The torque loop of hyd-step (the
    paper's gains) has 88 degrees of phase margin at 34 Hz: a delay margin of ~7.2 ms. The
    plant stepped with measurements k periods old agrees: the step is as without delay up to
    4 ms added, overshoots at 5, rings at 6 and is unstable from 7 ms. The nominal round
    trip over UDP is one period (the loop computes right after the joint sends), so the
    4 ms limit allows 3 ms added: less than half the delay margin, >= 51 degrees left."""
    from jointlab.design.margins import case_margins

    # the delay-free loop (delay_periods=0): _delayed_step applies the whole delay itself
    m = case_margins(up_case(), delay_periods=0)
    pm, fc = m["torque_loop_phase_margin_deg"], m["torque_loop_crossover_hz"]
    delay_margin = pm / 360.0 / fc
    assert 6.5e-3 < delay_margin < 7.5e-3
    nominal = _delayed_step(0)[1]
    for k in (2, 4):
        unstable, peak = _delayed_step(k)
        assert not unstable and peak < 1.05 * nominal, (k, peak)
    assert _delayed_step(math.ceil(delay_margin * 1e3))[0]
    added = SafetyLimits().max_round_trip_s - 1e-3
    assert added == pytest.approx(3e-3) and added < delay_margin / 2
    assert pm - added * fc * 360.0 > 45.0


# -- 7. availability ----------------------------------------------------------------------
@pytest.mark.parametrize("ptype", [CMD, RESET, ARM, STOP])
def test_one_forged_packet_with_the_largest_sequence_number_locks_nobody_out(ptype):
    proc, port = serve()
    case = up_case()
    forged = Encoder(first_seq=(1 << 64) - 2)
    vals = {CMD: (0.0, 0), RESET: (0.5, 0.0, 0.0), ARM: (), STOP: ()}[ptype]
    try:
        pkt = forged.encode(ptype, vals)
    except Exception:  # noqa: BLE001 - this version's layout has one more field (a nonce)
        pkt = forged.encode(ptype, (*vals, 1))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.sendto(pkt, ("127.0.0.1", port))
        time.sleep(0.05)
        drv = UdpDriver("127.0.0.1", port)
        try:
            drv.start(case.x0, timeout_s=1.0)
        except JointlabError as e:
            pytest.fail(f"locked out by one forged packet: {e}")
        drv.stop()
        drv.close()
    finally:
        sock.close()
        finish(proc)


FLOOD = r"""
import socket, sys, time
from jointlab.hw.protocol import CMD, Encoder
port, session, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
try:
    enc = Encoder(b"w" * 32, session=session)
except TypeError:
    enc = Encoder(b"w" * 32)
pkts = [enc.encode(CMD, (5e4, 0)) for _ in range(64)]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
n, t_end = 0, time.perf_counter() + seconds
while time.perf_counter() < t_end:
    for p in pkts:
        try:
            s.sendto(p, ("127.0.0.1", port))
            n += 1
        except OSError:
            pass
print(n)
"""


def test_a_flood_with_bad_hmacs_does_not_make_the_server_fall_behind(tmp_path):
    """A keyed server with a live session, and ~1 s of packets with the right CRC and the
    session's id (what an eavesdropper sees) signed with another key, as fast as a process
    sends them (~0.5 M/s here). The server keeps its clock (it sheds what is over its
    budget; before, it verified every one and fell ~1 s behind), and the owner's commands
    still get through and are answered."""
    kf = tmp_path / "k"
    kf.write_bytes(KEY)
    proc, port = serve(key_file=kf, watchdog_ms=10_000, clock="realtime")
    owner = UdpDriver("127.0.0.1", port, key=KEY)
    answered = asked = 0
    try:
        owner.start(up_case().x0)
        flood = subprocess.Popen([sys.executable, "-c", FLOOD, str(port),
                                  str(getattr(owner, "session", 0)), "1.0"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(0.3)  # (the flooder's start)
        while flood.poll() is None:
            owner.write(0.0)
            asked += 1
            t_end = time.perf_counter() + 0.01
            while time.perf_counter() < t_end:
                # a measurement that acknowledges a command of the last 10 ms
                if owner.read(0.002) is not None and \
                        (getattr(owner, "latency_s", None) or math.inf) < 0.01:
                    answered += 1
                    break
            time.sleep(0.005)
        out, err = flood.communicate(timeout=30)
    finally:
        owner.close()
        stats, _ = finish(proc)
    sent = int(out.strip() or 0)
    assert sent > 20_000, err
    assert stats["packets"]["received"] > 10_000
    # the server stayed on its clock (before: ~1 s behind; what is left here is this shared
    # machine's scheduling of three busy processes on two cores)
    assert stats.get("max_lag_s", math.inf) < 0.1, stats
    # and the owner was served throughout (its own socket; commands answered within 10 ms)
    assert asked > 20 and answered >= 0.5 * asked, (answered, asked)


def test_the_work_per_period_on_unauthenticated_packets_is_bounded():
    """5,000 packets signed with another key wait in the server's socket: one period's
    drain reads a bounded number (the rest waits or is shed unexamined), and every one is
    counted by the end."""
    from jointlab.hw.server import JointServer
    from jointlab.plants import make_plant

    server = JointServer(make_plant("hydraulic-paper"), key=KEY)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
    wrong = Encoder(b"w" * 32)
    try:
        for _ in range(5000):
            sock.sendto(wrong.encode(CMD, (5e4, 0)), server.address)
        time.sleep(0.05)
        n = server.drain()
        assert 0 < n <= 200, n
        total = n
        for _ in range(1000):
            got = server.drain()
            total += got
            if not got:
                break
        c = server.filter.counts
        assert c["received"] == total and c["accepted"] == 0 and server.filter.dropped() == total
        assert server.commands_applied == 0 and server.stopped
    finally:
        sock.close()
        server.close()
