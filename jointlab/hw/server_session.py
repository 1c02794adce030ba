"""The simulated joint's UDP endpoint below ``jointlab.hw.server.JointServer``: the socket,
the sessions (HELLO / CHALLENGE cookies, takeovers, END), the packets' checks and replies,
and the hooks of what a joint does (a limb server overrides them); the protocol and the
server's periods and serving loop are described in ``jointlab.hw.server``.
"""

from __future__ import annotations

import hmac
import ipaddress
import math
import secrets
import socket
import struct
import time
from collections import OrderedDict
from typing import Any, TextIO

from jointlab.errors import JointlabError
from jointlab.hw.identity import identity_of
from jointlab.hw.protocol import (
    ARM,
    CHALLENGE,
    CMD,
    END,
    END_BAD_START,
    END_BUSY,
    END_REPLACED,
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


class SessionServer:
    """The socket, sessions and packets of ``JointServer`` (see ``jointlab.hw.server``)."""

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
