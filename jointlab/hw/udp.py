"""The UDP driver: the controller's side of the joint protocol (``jointlab.hw.protocol``).

``start`` opens a session: ``HELLO`` (with a fresh random nonce) until the joint offers a
session id (``CHALLENGE``), then ``RESET`` (put the simulated joint at x0) or ``ARM`` (x0
None: a real joint starts where it is) naming that id until a measurement of the session
acknowledges it (the first ``read`` returns that measurement, unless a newer one came, so
the loop's first cycle commands the joint; with no such measurement within ``OFFER_WAIT_S``
the offer went void, e.g. another controller opened a session in between, and it sends
``HELLO`` again); a refusal (``END``: the joint is in use by
another controller) is a one-line error, and ``take_over=True`` takes the joint over
instead. ``read`` drains the socket and returns the newest accepted measurement of the
session (waiting at most ``wait_s`` for one; one with the sensor time of the last is a
repeat, not a new one: a reset joint re-sends its start until its first command);
``write`` sends a ``CMD`` naming the
measurement it answers; ``stop`` sends ``STOP``. Packets of other sessions, malformed, stale
or unauthenticated ones are dropped and counted (``stats()``). A measurement with a NaN or
inf in any field is passed on with ``meas_fault`` set, so that the safety monitor stops the
joint in that cycle; an ``END`` of the session (taken over, server shut down or restarted)
is reported by ``joint_stopped`` / ``stop_reason``. Each measurement gives the round trip of
the command it acknowledges (``latency_s``: its send time to the measurement's arrival [s]).
"""

from __future__ import annotations

import math
import secrets
import select
import socket
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from jointlab.errors import JointlabError
from jointlab.hw.driver import Driver
from jointlab.hw.identity import JointIdentity, check_offer
from jointlab.hw.protocol import (
    ARM,
    CHALLENGE,
    CMD,
    END,
    END_TEXT,
    F_HOLD,
    F_STOPPED,
    F_TAKEOVER,
    HELLO,
    LCHALLENGE,
    LMEAS,
    MAX_PACKET,
    MEAS,
    RESET,
    STOP,
    VERSION,
    Encoder,
    Packet,
    PacketFilter,
)
from jointlab.signals import JointState, Start

if TYPE_CHECKING:
    from jointlab.hw.faults import PacketFaults


def parse_udp_url(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); raises JointlabError naming the expected form."""
    if not url.startswith("udp://"):
        raise JointlabError(f"--robot {url!r}: expected udp://HOST:PORT or inproc://")
    rest = url[len("udp://"):]
    host, sep, port = rest.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not sep or not host or not 1 <= p <= 65535:
        raise JointlabError(f"--robot {url!r}: expected udp://HOST:PORT with PORT in [1, 65535]")
    return host, p


#: datagrams read per ``read`` at most (the joint sends one a period): a flood cannot hold
#: the loop past its deadline; what is left waits for the next cycle
MAX_READS = 256
# how long start waits for a measurement of an offered session before asking afresh [s]
OFFER_WAIT_S = 0.5
#: names of the MEAS payload's float fields, for the reason of a stop
MEAS_FIELDS = ("theta", "theta_dot", "tau", "plant time", "applied command")


class UdpDriver(Driver):
    """A joint served over UDP (``jointlab serve-sim`` or a robot's joint server).

    take_over: open the session even if another controller's session is live (that
    controller is stopped, told why); identity: what the joint must be
    (``jointlab.hw.identity.identity_of`` of the plant the run was built for): a joint that
    offers another is refused before it is armed (None: not checked); faults: optional
    ``jointlab.hw.faults.PacketFaults`` applied to the received datagrams (delays,
    reordering, garbage), for tests; off by default.
    """

    def __init__(self, host: str, port: int, key: bytes | None = None,
                 faults: PacketFaults | None = None, period_s: float = 1e-3,
                 command_name: str = "u", take_over: bool = False,
                 identity: JointIdentity | None = None) -> None:
        try:
            infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
        except socket.gaierror as e:
            raise JointlabError(f"robot host {host!r} does not resolve ({e})") from None
        sockaddr = infos[0][4]  # AF_INET: (host, port)
        self.addr: tuple[str, int] = (str(sockaddr[0]), int(sockaddr[1]))
        self.key = key
        self.faults = faults
        self.period_s = float(period_s)
        self.command_name = command_name
        self.take_over = bool(take_over)
        self.identity = identity
        #: the handshake's note on a joint simulating another model (``check_offer``)
        self.model_note: str | None = None
        self._last_cmd: Any = None
        self._stopping = False
        self.commands_resent = 0  # the lockstep clock: commands sent again for a lost one
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        except OSError:
            pass
        self.sock.bind(("0.0.0.0" if not self.addr[0].startswith("127.") else "127.0.0.1", 0))
        self.sock.setblocking(False)
        self.enc = Encoder(key)
        self.max_packet = MAX_PACKET
        # until a session is open only the answer to this driver's own nonce is accepted
        self.nonce = secrets.randbits(64) | 1
        self.session = 0
        self.filter = PacketFilter((CHALLENGE, END, MEAS), key, pass_nonfinite=True,
                                   session=self.nonce)
        self.last_seq = 0
        self.last_arrival: float | None = None
        self.remote_stopped = True
        self.ended: int | None = None
        self.meas_fault: str | None = None
        self.latency_s: float | None = None
        self.applied_u: float | None = None
        self.sent = 0
        self.send_errors = 0
        self.offers_void = 0  # session offers that went void before they opened (start)
        self._armed = False
        self._pending: JointState | None = None  # the start's measurement, until read
        self._rtt: list[float] = []
        self._t_start = 0.0
        self._arrival_ns = 0

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def _send(self, pkt: bytes) -> None:
        try:
            self.sock.sendto(pkt, self.addr)
            self.sent += 1
        except OSError:  # e.g. the server's port is closed (ICMP): the watchdog decides
            self.send_errors += 1

    def _drain(self) -> Packet | None:
        """Read the datagrams waiting (at most ``MAX_READS``); the newest accepted MEAS or
        CHALLENGE packet, or None (an END of this session is noted in ``ended``)."""
        got: list[bytes] = []
        while len(got) < MAX_READS:
            try:
                data, _ = self.sock.recvfrom(self.max_packet + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable after the server died
                continue
            got.append(data)
        if self.faults is not None:
            got = self.faults.inbound(got, time.perf_counter() - self._t_start)
        newest = None
        for data in got:
            pkt = self.filter.accept(data)
            if pkt is None:
                continue
            if pkt.ptype == END:
                if self.ended is None:
                    self.ended = int(pkt.values[0])
            else:
                newest = pkt
        if newest is not None:
            self.last_arrival = time.perf_counter()
            self._arrival_ns = time.monotonic_ns()
        return newest

    def _take(self, pkt: Packet) -> JointState:
        vals = pkt.values
        th, om, tau, t_plant, u, _ack_seq, ack_stamp = vals
        self.last_seq = pkt.seq
        self.meas_time_s = t_plant
        self.applied_u = u
        bad = [f"{n}={v!r}" for n, v in zip(MEAS_FIELDS, vals[:5], strict=True)
               if not math.isfinite(v)]
        self.meas_fault = f"non-finite {', '.join(bad)} in the joint's measurement" if bad \
            else None
        self.remote_stopped = bool(pkt.flags & F_STOPPED)
        if ack_stamp:
            self.latency_s = (self._arrival_ns - ack_stamp) * 1e-9
            if len(self._rtt) < 200000:
                self._rtt.append(self.latency_s)
        return JointState(th, om, tau)

    # -- the packets of one joint (a limb driver overrides these) -----------------------
    def _reset_packet(self, x0: Start) -> bytes:
        hold = x0.tau is None
        return self.enc.encode(RESET, (x0.theta, x0.theta_dot, 0.0 if hold else x0.tau,
                                       self.nonce),
                               (F_HOLD if hold else 0) | (F_TAKEOVER if self.take_over else 0))

    def _check_offer(self, pkt: Packet) -> None:
        """Raise JointlabError if the joint's offer does not fit this driver: with an
        ``identity``, another family, command unit, joints or model (``check_offer``)."""
        if self.identity is not None:
            self.model_note = check_offer(self.identity, pkt.values[1], pkt.values[2],
                                          pkt.values[3], self._where())

    def _acked(self, pkt: Packet) -> int:
        """The sequence number of the last command a measurement acknowledges."""
        return int(pkt.values[5])

    def _sensor_time(self, pkt: Packet) -> float:
        """A measurement's plant time [s]."""
        return float(pkt.values[3])

    def _where(self) -> str:
        return f"udp://{self.addr[0]}:{self.addr[1]}"

    def start(self, x0: Start | None = None, timeout_s: float = 1.0) -> float:
        self._t_start = time.perf_counter()
        t_end = self._t_start + timeout_s
        # the first RESET / ARM sent for the offered session: a measurement acknowledging it
        # or any copy sent since answers it (on a link slower than the resend interval the
        # joint answers the first copy and drops the rest as replays)
        seq: int | None = None
        t_send = -1.0
        flt = self.filter
        t_offer = 0.0
        while time.perf_counter() < t_end:
            now = time.perf_counter()
            if self.session and now - t_offer > OFFER_WAIT_S:
                # no measurement of the offered session: the offer went void before our
                # RESET / ARM arrived (another controller opened a session in between, or
                # its time slot ran out on a stalled machine); ask for a new one
                self.session = 0
                seq = None
                flt.begin(self.nonce)
                self.offers_void += 1
                t_send = -1.0
            if now - t_send > 0.05:
                if not self.session:
                    data = self.enc.encode(HELLO, session=self.nonce)
                elif x0 is None:
                    data = self.enc.encode(ARM, (self.nonce,),
                                           F_TAKEOVER if self.take_over else 0)
                else:
                    data = self._reset_packet(x0)
                if self.session and seq is None:
                    seq = self.enc.seq
                self._send(data)
                t_send = time.perf_counter()
            select.select([self.sock], [], [], 0.005)
            pkt = self._drain()
            if self.ended is not None:
                raise JointlabError(f"{self._where()}: {END_TEXT.get(self.ended, 'refused')}")
            if pkt is None:
                continue
            if pkt.ptype in (CHALLENGE, LCHALLENGE) and not self.session:
                # the joint offers a session: open it (a new id counts its packets afresh)
                self._check_offer(pkt)
                self.session = int(pkt.values[0])
                self.enc.session = self.session
                flt.begin(self.session)
                t_offer = time.perf_counter()
                t_send = -1.0  # send the RESET / ARM at once
            elif pkt.ptype in (MEAS, LMEAS) and seq is not None and self._acked(pkt) >= seq and \
                    not pkt.flags & F_STOPPED:
                # the first read returns it: the first cycle has a measurement to answer
                self._pending = self._take(pkt)
                self._armed = True
                arrival = self.last_arrival
                assert arrival is not None  # set by _drain with the packet
                self._t_start = arrival
                return arrival
        if flt.seen_version is not None:
            raise JointlabError(f"the joint at {self._where()} speaks jointlab protocol version "
                                f"{flt.seen_version}; this client speaks version {VERSION} "
                                f"(update one of them)")
        raise JointlabError(f"no answer from the joint at {self._where()} within "
                            f"{timeout_s:g} s (is serve-sim running, with the same key and "
                            f"jointlab protocol version {VERSION}?)")

    def read(self, wait_s: float = 0.0) -> JointState | None:
        # the start's measurement, not yet read: returned at once unless a newer one came
        wait = 0.0 if self._pending is not None else wait_s
        t_end = time.perf_counter() + wait
        while True:
            pkt = self._drain()
            # the same sensor time again (a reset joint re-sends its start state until its
            # first command arrives; a lockstep joint its last one): no new measurement
            if pkt is not None and pkt.ptype in (MEAS, LMEAS):
                if self._sensor_time(pkt) != self.meas_time_s:
                    self._pending = None
                    return self._take(pkt)
                if self.lockstep and self._pending is None and \
                        (self._stopping or self._last_cmd is not None):
                    # a lockstep joint re-sent the state it waits in: our command (or its
                    # answer) was lost; send it again (the joint steps once per state)
                    self.commands_resent += 1
                    if self._stopping:
                        self.stop()
                    else:
                        self.write(self._last_cmd)
            left = t_end - time.perf_counter()
            if left <= 0 or self.ended is not None:  # (the session ended: no more to come)
                break
            select.select([self.sock], [], [], left)
        first, self._pending = self._pending, None
        return first

    def write(self, u: float) -> None:
        if not math.isfinite(u):
            raise JointlabError(f"command u={u!r} is not finite")  # the monitor stops first
        self._last_cmd = u
        self._send(self.enc.encode(CMD, (float(u), self.last_seq)))

    def stop(self) -> None:
        self._stopping = True  # (latched: what a lockstep joint's re-sent state asks again)
        self._send(self.enc.encode(STOP))

    def joint_stopped(self) -> bool:
        return self._armed and (self.remote_stopped or self.ended is not None)

    def stop_reason(self) -> str | None:
        if self.ended is not None:
            return f"{self._where()}: {END_TEXT.get(self.ended, 'session ended')}"
        return None

    def held_command(self) -> float | None:
        return self.applied_u

    def close(self) -> None:
        self.sock.close()

    def stats(self) -> dict:
        rtt = np.asarray(self._rtt)
        out = {"packets": dict(self.filter.counts), "dropped": self.filter.dropped(),
               "sent": self.sent, "send_errors": self.send_errors,
               "model_note": self.model_note, "commands_resent": self.commands_resent,
               "session_ended":
               None if self.ended is None else END_TEXT.get(self.ended, str(self.ended))}
        if rtt.size:
            out["round_trip"] = {"p50_s": float(np.percentile(rtt, 50)),
                                 "p99_s": float(np.percentile(rtt, 99)),
                                 "max_s": float(rtt.max())}
        return out
