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
import hmac
import ipaddress
import json
import math
import secrets
import select
import signal
import socket
import struct
import sys
import threading
import time
from collections import OrderedDict
from typing import Any, TextIO

from jointlab.errors import JointlabError, check_range
from jointlab.hw.identity import identity_of
from jointlab.hw.loop import wait_until
from jointlab.hw.protocol import (
    ARM,
    CHALLENGE,
    CMD,
    END,
    END_BAD_START,
    END_BUSY,
    END_REPLACED,
    END_SHUTDOWN,
    END_TAKEN_OVER,
    END_UNKNOWN,
    F_HOLD,
    F_STOPPED,
    F_TAKEOVER,
    HELLO,
    LCMD,
    LRESET,
    MASK64,
    MAX_PACKET,
    MEAS,
    RESET,
    STOP,
    VERSION,
    Encoder,
    Packet,
    PacketFilter,
    peek_header,
)
from jointlab.plants.base import Plant
from jointlab.sensing import SensorStream

#: a session id offered in a CHALLENGE is good for this slot and the next [s]
COOKIE_SLOT_S = 1.0
#: sessions that ended, remembered (bounded) to tell their controllers why
ENDED_KEPT = 16
#: copies of END sent to an owner whose session was taken over or shut down
END_COPIES = 3
#: the largest start state a RESET may name: |theta| [rad], |theta_dot| [rad/s], |tau| [N m]
#: (``jointlab.simulate``'s divergence limits)
START_LIMITS = (1e3, 1e3, 1e7)
#: the lockstep clock: the last measurement re-sent this often while no command comes [s]
LOCKSTEP_RESEND_S = 0.005
#: the lockstep clock's watchdog: the safe stop after this long without a command [s]
LOCKSTEP_WATCHDOG_S = 5.0
_ADDR = struct.Struct("<QQ4sHQ")


def check_bind_address(host: str, key: bytes | None) -> str:
    """The numeric address to bind; refuses a non-loopback one without a key."""
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as e:
        raise JointlabError(f"--host {host!r} does not resolve ({e})") from None
    addr = str(infos[0][4][0])  # AF_INET: (host, port)
    if not ipaddress.ip_address(addr).is_loopback and key is None:
        raise JointlabError(f"--host {host!r} ({addr}) is not a loopback address: serving a "
                            f"joint beyond this machine needs --key-file (HMAC-signed packets)")
    return addr


class JointServer:
    """See the module docstring. ``port=0`` picks a free port (``address`` tells which).

    max_reads: datagrams read per period at most; verify_budget: packets per period from
    other addresses than the owner's whose CRC / HMAC check fails (or that get an END reply)
    before the rest is shed unexamined; log: where takeovers and protocol-version mismatches
    are reported (one line each; None: nowhere).
    """

    def __init__(self, plant: Plant, host: str = "127.0.0.1", port: int = 0,
                 key: bytes | None = None, watchdog_ticks: int = 20,
                 max_catch_up: int = 1000, max_reads: int = 64, verify_budget: int = 16,
                 log: TextIO | None = None, lockstep: bool = False) -> None:
        if not 0 <= int(port) <= 65535:
            raise JointlabError(f"--port={port!r} is out of range; allowed [0, 65535]")
        addr = check_bind_address(host, key)
        self.plant = plant
        self.key = key
        self.watchdog_ticks = int(watchdog_ticks)
        self.max_catch_up = int(max_catch_up)
        self.max_reads = int(max_reads)
        self.verify_budget = int(verify_budget)
        self.log = log
        #: the lockstep clock: one plant period per command (``serve``), never by wall time
        self.lockstep = bool(lockstep)
        #: the lockstep clock's watchdog [s]: ``LOCKSTEP_WATCHDOG_S``, or the joint's own
        #: watchdog where that is longer
        self.lockstep_watchdog_s = max(LOCKSTEP_WATCHDOG_S, self.watchdog_ticks * plant.dt)
        self.steps_total = 0
        self._last_meas: Any = None
        self._running = [False]
        self._answered = -1
        #: the lockstep clock: sequence numbers of the MEAS packets sent of the plant's
        #: present state (its first and any re-sent copy); a command answering one of them
        #: steps the plant, a late copy of one answering an older state does not
        self._state_seqs: set[int] = set()
        #: a ``jointlab.live.LiveView`` (or any row sink) the joint's state goes to
        self.live: Any = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        except OSError:
            pass
        # the owner's own socket shares the port (only with this user's sockets, on Linux)
        self._reuse = hasattr(socket, "SO_REUSEPORT")
        if self._reuse:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            except OSError:
                self._reuse = False
        self.owner_sock: socket.socket | None = None
        try:
            self.sock.bind((addr, int(port)))
        except OSError as e:
            self.sock.close()
            raise JointlabError(f"cannot bind udp://{addr}:{port} ({e.strerror})") from None
        self.sock.setblocking(False)
        # the session ids this server offers derive from this secret: none from an earlier
        # run of the server (or from any other server) is ever offered again
        self._secret = secrets.token_bytes(32)
        self.filter = PacketFilter((CMD, STOP, RESET, ARM, HELLO), key, pass_nonfinite=True,
                                   open_types=(HELLO, RESET, ARM))
        self.max_packet = MAX_PACKET
        self.enc = Encoder(key)
        self.session = 0
        self.sessions_opened = 0
        self.peer: tuple | None = None  # the owner of the session: measurements go there
        self._ended: OrderedDict[int, int] = OrderedDict()  # session -> END code
        self.stopped = True
        self.u = plant.safe_command()
        self.ack_seq = 0
        self.ack_stamp = 0
        self.steps = 0
        self.awaiting_first = False  # after a RESET: the plant waits for the first command
        self.catch_up_steps = 0
        self.max_lag_s = 0.0
        self.tick = 0
        self.last_cmd_tick = 0
        self.commands_applied = 0
        self.resets = 0
        self.watchdog_trips = 0
        self.nonfinite_stops = 0
        self.stops_received = 0
        self.takeovers = 0
        self.refused = 0
        self.ends_sent = 0
        self.sent = 0
        self.send_errors = 0
        self._budget = self.verify_budget
        self._versions_told: set = set()
        # the simulated joint's sensors (``plant.sensing``): applied here, once a plant period;
        # the client's loop reads the MEAS as a robot's sensors and adds none (a limb's,
        # per joint: ``LimbServer``)
        sensing = getattr(plant, "sensing", None)
        self._sensors = None if sensing is None or sensing.is_ideal else \
            SensorStream(sensing)
        #: what this joint is, offered in every CHALLENGE (``jointlab.hw.identity``)
        self.identity = identity_of(plant)
        self._initial_reset()

    def _initial_reset(self) -> None:
        """The plant's state before any session: at rest at zero, holding its weight."""
        self._reset_state(0.0, 0.0, None)

    def _reset_state(self, theta: float, theta_dot: float, tau: float | None) -> None:
        """Put the simulated joint at (theta [rad], theta_dot [rad/s], tau [N m] or None: the
        holding torque), its sensors restarted on it."""
        meas = self.plant.reset(theta, theta_dot, tau)
        if self._sensors is not None:
            self._sensors.start(meas)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    # -- sessions ----------------------------------------------------------------------
    def _offer(self, addr, nonce: int, slot: int) -> int:
        """The session id offered to ``addr`` for its ``nonce`` in time ``slot`` (never 0)."""
        try:
            ip, port = socket.inet_aton(addr[0]), int(addr[1]) & 0xFFFF
        except (OSError, TypeError, IndexError, ValueError):
            ip, port = b"\0\0\0\0", 0
        msg = _ADDR.pack(self.sessions_opened & MASK64, slot & MASK64, ip, port,
                         nonce & MASK64)
        return int.from_bytes(hmac.digest(self._secret, msg, "sha256")[:8], "little") | 1

    def _offered(self, addr, nonce: int, session: int) -> bool:
        slot = int(time.monotonic() // COOKIE_SLOT_S)
        return any(hmac.compare_digest(self._offer(addr, nonce, s).to_bytes(8, "little"),
                                       session.to_bytes(8, "little")) for s in (slot, slot - 1))

    def _reply(self, ptype: int, values: tuple, addr, session: int) -> None:
        try:
            self.sock.sendto(self.enc.encode(ptype, values, session=session), addr)
            self.sent += 1
            if ptype == END:
                self.ends_sent += 1
        except OSError:
            self.send_errors += 1

    def _end_session(self, code: int, copies: int = 0) -> None:
        """Forget the open session (remembered as ended with ``code``), telling its owner."""
        if not self.session:
            return
        self._ended[self.session] = code
        while len(self._ended) > ENDED_KEPT:
            self._ended.popitem(last=False)
        for _ in range(copies):
            if self.peer is not None:
                self._reply(END, (code,), self.peer, self.session)

    def _open(self, pkt: Packet, addr) -> bool:
        """A RESET / ARM: open its session if the server offered it and the joint is free."""
        if not self._offered(addr, pkt.values[-1], pkt.session):
            # a copy of the packet that opened this session, or an id not offered now (a
            # replay or a forgery): nothing to do
            self._unaccept("stale")
            self._spend(addr)
            return False
        if pkt.ptype in (RESET, LRESET) and not self._start_ok(pkt):
            self._reply(END, (END_BAD_START,), addr, pkt.session)
            return False
        # the owner's own address opening again is the owner (its socket holds that port):
        # it asked afresh when its first measurement was slow, so it replaces its session
        live = bool(self.session) and not self.stopped and addr != self.peer
        if live and not pkt.flags & F_TAKEOVER:
            self.refused += 1
            self._reply(END, (END_BUSY,), addr, pkt.session)
            return False
        if live:
            self.takeovers += 1
            self._say(f"serve-sim: joint taken over by {addr[0]}:{addr[1]} from "
                      f"{self.peer[0]}:{self.peer[1]}" if self.peer else
                      f"serve-sim: joint taken over by {addr[0]}:{addr[1]}")
            self._end_session(END_TAKEN_OVER, END_COPIES)
        else:
            self._end_session(END_REPLACED)
        self.sessions_opened += 1  # every id offered so far is void from now on
        self.session = pkt.session
        self.filter.begin(pkt.session)
        self.enc.session = pkt.session
        self.peer = addr
        self._connect_owner(addr)
        if pkt.ptype in (RESET, LRESET):
            self._reset_plant(pkt)
            self.steps = 0
            self.resets += 1
            self.awaiting_first = True
        self.stopped = False
        self.u = self.plant.safe_command()
        self.ack_seq, self.ack_stamp = pkt.seq, pkt.stamp_ns
        self.last_cmd_tick = self.tick
        return True

    def _start_ok(self, pkt: Packet) -> bool:
        """A RESET's / LRESET's start state is finite and within ``START_LIMITS`` (theta
        [rad], theta_dot [rad/s], tau [N m] per joint: beyond them the simulated joint
        would only send NaN)."""
        vals = pkt.values[:self.filter.n_floats[pkt.ptype]]
        n = len(vals) // 3
        return all(math.isfinite(v) and abs(v) <= START_LIMITS[i // n]
                   for i, v in enumerate(vals))

    # -- what a joint does (a limb server overrides these) ------------------------------
    def _reset_plant(self, pkt: Packet) -> None:
        """Put the plant at the state a RESET names (F_HOLD: holding its weight)."""
        th, om, tau, _nonce = pkt.values
        self._reset_state(th, om, None if pkt.flags & F_HOLD else tau)

    def _start_meas(self):
        """The measurement of a reset joint waiting for its first command (through its
        sensors)."""
        return self.plant.measure() if self._sensors is None else self._sensors.held

    def _command(self, pkt: Packet):
        """The command a CMD carries, or None if it is not finite (the joint stops)."""
        u = pkt.values[0]
        return u if math.isfinite(u) else None

    def _advance(self, u, n: int):
        """Step the plant ``n`` periods under ``u``; the last measurement."""
        meas = None
        for _ in range(n):
            meas = self.plant.step(u, 0.0)
            if self._sensors is not None:
                meas = self._sensors.read(meas)
            self.steps += 1
        return meas

    def _live_row(self, meas, u) -> tuple:
        t = self.steps * self.plant.dt
        return (t, meas.theta, meas.theta_dot, meas.tau, math.nan, u, math.nan, math.nan,
                math.nan, math.nan, math.nan, 1.0, 1.0 if self.stopped else 0.0, t, u)

    def _meas_packet(self, meas, u) -> bytes:
        return self.enc.encode(MEAS, (meas.theta, meas.theta_dot, meas.tau,
                                      self.steps * self.plant.dt, u, self.ack_seq,
                                      self.ack_stamp), F_STOPPED if self.stopped else 0)

    def _challenge(self, addr, pkt: Packet) -> None:
        slot = int(time.monotonic() // COOKIE_SLOT_S)
        self._reply(CHALLENGE, (self._offer(addr, pkt.session, slot), *self.identity.packed()),
                    addr, pkt.session)

    def _connect_owner(self, addr) -> None:
        """A socket on the server's port connected to the owner: the system hands it the
        owner's datagrams only (others keep arriving on ``sock``)."""
        if self.owner_sock is not None:
            self.owner_sock.close()
            self.owner_sock = None
        if not self._reuse:
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            s.bind(self.sock.getsockname())
            s.connect(addr)
            s.setblocking(False)
        except OSError:
            s.close()
            return
        self.owner_sock = s

    def _unaccept(self, reason: str) -> None:
        """Count a packet the filter accepted as dropped for ``reason`` after all."""
        c = self.filter.counts
        c["accepted"] -= 1
        c[reason] += 1
        self.filter.last_drop = reason

    def _say(self, line: str) -> None:
        if self.log is not None:
            print(line, file=self.log, flush=True)

    def _spend(self, addr) -> None:
        if addr != self.peer:
            self._budget -= 1

    # -- packets -----------------------------------------------------------------------
    def handle(self, data: bytes, addr) -> bool:
        """Act on one datagram if it is accepted; returns whether it changed anything."""
        flt = self.filter
        pkt = flt.accept(data)
        if pkt is None:
            why = flt.last_drop
            if why in ("bad_crc", "unauthenticated"):
                self._spend(addr)
            elif why == "wrong_session":
                self._answer_other_session(data, addr)
            elif why == "version" and addr not in self._versions_told and \
                    len(self._versions_told) < 16:
                self._versions_told.add(addr)
                self._say(f"serve-sim: dropping packets of jointlab protocol version "
                          f"{flt.seen_version} from {addr[0]}:{addr[1]} (this server speaks "
                          f"version {VERSION}: update that client)")
            return False
        if pkt.ptype == HELLO:
            # stateless: the answer is derived, nothing is stored
            self._spend(addr)
            self._challenge(addr, pkt)
            return False
        if pkt.ptype in (RESET, ARM, LRESET):
            return self._open(pkt, addr)
        # a packet of the open session (the filter checked its id)
        if pkt.ptype in (CMD, LCMD):
            u = self._command(pkt)
            if u is None:
                self.nonfinite_stops += 1
                self._safe_stop()
            elif not self.stopped:
                self.u = u
                self.commands_applied += 1
                self.awaiting_first = False
                self._answered = int(pkt.values[-1])  # the measurement it was computed from
            self.ack_seq, self.ack_stamp = pkt.seq, pkt.stamp_ns
            self.last_cmd_tick = self.tick
        elif pkt.ptype == STOP:
            self.stops_received += 1
            self._safe_stop()
            self.ack_seq, self.ack_stamp = pkt.seq, pkt.stamp_ns
        return True

    def _answer_other_session(self, data: bytes, addr) -> None:
        """A packet of a session that is not open: if it is authentic, tell its sender (once
        per budget) that this session ended, or that this server never opened it."""
        head = peek_header(data)
        if head is None or head[0] not in (CMD, LCMD, STOP) or self._budget <= 0:
            return
        self._spend(addr)
        if not self.filter.authentic(data):
            return
        self._reply(END, (self._ended.get(head[2], END_UNKNOWN),), addr, head[2])

    def _safe_stop(self) -> None:
        self.stopped = True
        self.awaiting_first = False
        self.u = self.plant.safe_command()

    def drain(self) -> int:
        """Handle the datagrams waiting, within this period's budget: the owner's socket
        first, then the shared one; returns how many were read (at most ``max_reads`` from
        each; the rest stays queued for the next period)."""
        self._budget = self.verify_budget
        n = 0
        if self.owner_sock is not None:
            n += self._drain(self.owner_sock, owner=True)
        return n + self._drain(self.sock, owner=False)

    def _drain(self, sock: socket.socket, owner: bool) -> int:
        n = 0
        while n < self.max_reads:
            try:
                if owner:
                    data, addr = sock.recv(self.max_packet + 1), self.peer
                else:
                    data, addr = sock.recvfrom(self.max_packet + 1)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError:  # e.g. ICMP port unreachable reported on a UDP socket
                n += 1
                continue
            n += 1
            if self._budget <= 0 and addr != self.peer:
                self.filter.shed()  # over budget: not examined
                continue
            self.handle(data, addr)
        return n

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
