"""The joint server: a registered plant run in real time in its own process, served over UDP.

It behaves like one joint on a robot's bus. Every plant period it takes the newest accepted
command, steps the plant (as many periods as the wall clock has passed) and sends a ``MEAS``
packet to the controller that owns the session. It starts in its safe stop
(``plant.safe_command()``); a session opened by ``RESET`` (put the simulated joint at a
state) or ``ARM`` releases it. After a ``RESET`` the simulated joint waits at that state
(its clock stopped, its measurement re-sent each period) until the session's first
command, which then drives it from the state the first measurement reported: no period
runs on the centred valve between arming and control. A ``STOP``, a non-finite command, or
no command for
``watchdog_ticks`` periods (its own watchdog) puts it back in its safe stop, latched until
the next session.

Sessions (``jointlab.hw.protocol``): a controller sends ``HELLO``, the server answers with a
session id (``CHALLENGE``) that it derives from a secret drawn at its start, and the
controller opens the session with a ``RESET`` / ``ARM`` naming that id. The ``CHALLENGE``
also tells what the joint is (``jointlab.hw.identity``: family, command unit, joints, model
digest), so that a controller built for another joint refuses it before arming it. Only
packets of the open session are acted on, so nothing recorded in an earlier session or
before a restart is ever applied. One controller owns the joint: while its session is live
(not stopped), a second controller's ``RESET`` / ``ARM`` is refused (``END`` with
``END_BUSY``) and the owner keeps running, unless it asks to take over (``F_TAKEOVER``):
then the old owner gets ``END`` (``END_TAKEN_OVER``) and the takeover is printed and
counted. The owner's own address opening again replaces its session (a client that asked
afresh because its first measurement was slow). Opening a session voids every offer made
before, so a client whose offer went void meanwhile gets no answer to its ``RESET`` /
``ARM`` and asks again.

Availability: the owner's packets arrive on a socket of their own (one connected to the
owner's address on the same port, where the system allows it: Linux's SO_REUSEPORT), read
first each period, so a flood from other addresses does not queue in front of them. Each
period reads at most ``max_reads`` datagrams per socket and spends the CRC / HMAC work on at
most ``verify_budget`` packets from anyone but the owner that fail it (or that it answers
with ``END``); the rest is read and dropped unexamined (``shed``), so a flood cannot make the
plant fall behind real time. A packet that fails any check changes nothing
but the drop counters; nothing is unpickled or evaluated.

It binds to loopback by default and refuses any other address unless it has a key (then only
HMAC-signed packets are acted on).
"""

from __future__ import annotations

import gc
import json
import select
import signal
import sys
import threading
import time

from jointlab.errors import check_range
from jointlab.hw.loop import wait_until
from jointlab.hw.protocol import (
    END_SHUTDOWN,
    VERSION,
)
from jointlab.hw.server_session import (
    END_COPIES,
    LOCKSTEP_RESEND_S,
    SessionServer,
)


class JointServer(SessionServer):
    """See the module docstring. ``port=0`` picks a free port (``address`` tells which).

    max_reads: datagrams read per period at most; verify_budget: packets per period from
    other addresses than the owner's whose CRC / HMAC check fails (or that get an END reply)
    before the rest is shed unexamined; log: where takeovers and protocol-version mismatches
    are reported (one line each; None: nowhere).
    """

    # -- one period --------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Watchdog, ``n`` plant periods with the held command, then one MEAS to the owner."""
        self.tick += 1
        if not self.stopped and self.tick - self.last_cmd_tick > self.watchdog_ticks:
            self.watchdog_trips += 1
            self._safe_stop()
        u = self.plant.safe_command() if self.stopped else self.u
        if self.awaiting_first:  # a reset joint waits for its first command, at its start
            meas = self._start_meas()
        else:
            self.catch_up_steps += n - 1
            meas = self._advance(u, n)
            self.steps_total += n
        self._last_meas = meas
        if self.live is not None:  # O(1): the view's thread publishes
            self.live.push(self._live_row(meas, u))
        if self.peer is None or not self.session:
            return
        pkt = self._meas_packet(meas, u)
        self._state_seqs = {self.enc.seq}
        try:
            self.sock.sendto(pkt, self.peer)
            self.sent += 1
        except OSError:
            self.send_errors += 1

    def _resend(self) -> None:
        """The lockstep clock's wait for a command: the last measurement again (its sensor
        time unchanged, so the client counts no new one), the plant not stepped."""
        if self.peer is None or not self.session:
            return
        meas = self._last_meas
        if meas is None or self.awaiting_first:
            meas = self._start_meas()
        u = self.plant.safe_command() if self.stopped else self.u
        pkt = self._meas_packet(meas, u)
        if len(self._state_seqs) < 4096:
            self._state_seqs.add(self.enc.seq)
        try:
            self.sock.sendto(pkt, self.peer)
            self.sent += 1
        except OSError:
            self.send_errors += 1

    def _serve_lockstep(self, running: list, duration_s: float | None) -> None:
        """The lockstep clock: a command answering the plant's present state (one of the
        MEAS packets sent of it) steps the plant one period and is answered by the new
        measurement; while none comes, the last one is re-sent every ``LOCKSTEP_RESEND_S``
        (the client re-sends its command on such a copy: a lost datagram either way costs
        a few ms, never a period) and, after ``LOCKSTEP_WATCHDOG_S`` without a command, the
        joint goes to its safe stop."""
        t0 = time.monotonic()
        t_sent = t_cmd = t0
        while running[0]:
            socks = [self.sock] if self.owner_sock is None else [self.owner_sock, self.sock]
            select.select(socks, [], [], LOCKSTEP_RESEND_S / 4)
            before, opened = self.commands_applied, self.sessions_opened
            stops = self.stops_received
            self.drain()
            now = time.monotonic()
            if self.sessions_opened != opened:
                self._state_seqs = set()  # the new session's start: RESET's own answer below
                t_cmd = now
            if (self.commands_applied != before and (self._answered in self._state_seqs or
                                                     not self._state_seqs)) or \
                    (self.stops_received != stops and self.session):
                # a command answering the present state, or a STOP (a stopped controller
                # sends one a cycle): one period (a copy of a command re-sent for a lost
                # answer changes u only)
                t_cmd = t_sent = now
                self.step(1)
            elif now - t_sent >= LOCKSTEP_RESEND_S:
                if not self.stopped and now - t_cmd > self.lockstep_watchdog_s:
                    self.watchdog_trips += 1
                    self._safe_stop()
                self._resend()
                t_sent = now
            if duration_s is not None and now - t0 >= duration_s:
                break

    def serve(self, duration_s: float | None = None, spin_s: float = 5e-5) -> dict:
        """Run until ``duration_s`` [s] (wall time), ``shutdown``, or SIGTERM, SIGHUP or SIGINT
        (caught in the main thread only): in real time,
        or on the lockstep clock (``lockstep``); returns ``stats()``. At the end the owner
        of a live session is told (``END_SHUTDOWN``)."""
        running = self._running = [True]

        def _quit(signum, frame):
            running[0] = False

        main = threading.current_thread() is threading.main_thread()
        old = {s: signal.signal(s, _quit) for s in (signal.SIGTERM, signal.SIGINT,
                                                    signal.SIGHUP)} if main else {}
        dt = self.plant.dt
        gc.collect()
        gc.freeze()
        gc.disable()
        t0 = time.perf_counter()
        done = 0
        try:
            if self.lockstep:
                self._serve_lockstep(running, duration_s)
            while running[0] and not self.lockstep:
                due = done + 1
                wait_until(t0 + due * dt, spin_s)
                self.drain()
                now = time.perf_counter() - t0
                now_due = int(now / dt)
                self.max_lag_s = max(self.max_lag_s, now - due * dt)
                n = max(1, min(now_due - done, self.max_catch_up))
                self.step(n)
                done = max(done + n, now_due)
                if duration_s is not None and done * dt >= duration_s:
                    break
        finally:
            gc.enable()
            if not self.stopped:
                self._safe_stop()
                self._end_session(END_SHUTDOWN, END_COPIES)
            for s, h in old.items():
                signal.signal(s, h)
        return self.stats()

    def shutdown(self) -> None:
        """End ``serve`` (from another thread) at its next period."""
        self._running[0] = False

    def stats(self) -> dict:
        """Counters: packets (received, accepted, drops by reason), commands applied, ...;
        catch_up_steps: plant periods stepped late, in a burst, because the server itself
        fell behind real time (0 on a machine that keeps up), counted like plant_steps
        (every period stepped since the server started; session_plant_steps: this
        session's); max_lag_s: the most a period
        started late [s]; takeovers, refused (handshakes refused: joint in use), sessions."""
        return {"packets": dict(self.filter.counts), "dropped": self.filter.dropped(),
                "commands_applied": self.commands_applied, "resets": self.resets,
                "sessions": self.sessions_opened, "takeovers": self.takeovers,
                "refused": self.refused, "stops_received": self.stops_received,
                "ends_sent": self.ends_sent,
                "watchdog_trips": self.watchdog_trips, "nonfinite_stops": self.nonfinite_stops,
                "measurements_sent": self.sent, "send_errors": self.send_errors,
                "plant_steps": self.steps_total, "session_plant_steps": self.steps,
                "catch_up_steps": self.catch_up_steps,
                "clock": "lockstep" if self.lockstep else "realtime",
                "max_lag_s": self.max_lag_s, "stopped": self.stopped}

    def close(self) -> None:
        if self.owner_sock is not None:
            self.owner_sock.close()
        self.sock.close()


def serve_sim(plant_name: str, host: str = "127.0.0.1", port: int = 0,
              key: bytes | None = None, duration_s: float | None = None,
              out=sys.stdout, watchdog_s: float = 0.02, live: str | None = None,
              live_allow_remote: bool = False, sensing: str = "realistic",
              lockstep: bool = False) -> dict:
    """``jointlab serve-sim``: build the plant, print ``listening udp://HOST:PORT``, serve,
    print the stats as one JSON line at the end. watchdog_s: safe stop after this long
    without a command [s]; live: ``[HOST:]PORT`` of a Foxglove live view of the joint
    (``jointlab.live``; a non-loopback host needs live_allow_remote); sensing: the simulated
    sensors, realistic or ideal; lockstep: one plant period per command (``JointServer``)."""
    from jointlab.plants import make_plant

    plant = make_plant(plant_name, sensing=sensing)
    check_range("watchdog_s", watchdog_s, plant.dt, 60.0)
    server = JointServer(plant, host, port, key,
                         watchdog_ticks=max(1, int(round(watchdog_s / plant.dt))),
                         log=sys.stderr, lockstep=lockstep)
    try:
        if live is not None:
            from jointlab.live import open_live
            from jointlab.log.ros2 import joint_names

            server.live = open_live(live, joint_names(plant), plant.dt, live_allow_remote)
            server.live.begin()
        h, p = server.address
        print(f"listening udp://{h}:{p} plant={plant_name} "
              f"clock={'lockstep' if lockstep else 'realtime'} "
              f"auth={'hmac-sha256' if key else 'none'} protocol={VERSION}", file=out,
              flush=True)
        stats = server.serve(duration_s)
    finally:
        server.close()
        live_stats = server.live.close() if server.live is not None else None
    if live_stats is not None:
        stats["live"] = live_stats
    print(json.dumps(stats), file=out, flush=True)
    return stats
