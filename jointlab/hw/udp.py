"""The UDP driver: the controller's side of the joint protocol (``jointlab.hw.protocol``).

``start`` sends ``RESET`` (put the simulated joint at x0; a real joint server would answer
``ARM`` only) until a measurement acknowledges it; ``read`` drains the socket and returns the
newest accepted measurement (waiting at most ``wait_s`` for one); ``write`` sends a ``CMD``
naming the measurement it answers; ``stop`` sends ``STOP``. Malformed, stale or
unauthenticated packets are dropped and counted (``stats()``); a measurement with a NaN in it
is passed on so that the safety monitor stops the joint in that cycle.
"""

from __future__ import annotations

import math
import select
import socket
import time
from typing import TYPE_CHECKING

import numpy as np

from jointlab.errors import JointlabError
from jointlab.hw.driver import Driver
from jointlab.hw.protocol import (
    ARM,
    CMD,
    F_HOLD,
    F_STOPPED,
    MAX_PACKET,
    MEAS,
    RESET,
    STOP,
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


class UdpDriver(Driver):
    """A joint served over UDP (``jointlab serve-sim`` or a robot's joint server).

    faults: optional ``jointlab.hw.faults.PacketFaults`` applied to the received datagrams
    (delays, reordering, garbage), for tests; off by default.
    """

    def __init__(self, host: str, port: int, key: bytes | None = None,
                 faults: PacketFaults | None = None, period_s: float = 1e-3,
                 command_name: str = "u") -> None:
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
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        except OSError:
            pass
        self.sock.bind(("0.0.0.0" if not self.addr[0].startswith("127.") else "127.0.0.1", 0))
        self.sock.setblocking(False)
        self.enc = Encoder(key)
        # a measurement must acknowledge one of this session's packets (no replays)
        self.filter = PacketFilter((MEAS,), key, pass_nonfinite=True,
                                   min_ack_seq=self.enc.seq + 1)
        self.last_seq = 0
        self.last_arrival: float | None = None
        self.remote_stopped = True
        self.sent = 0
        self.send_errors = 0
        self._armed = False
        self._rtt: list[float] = []
        self._t_start = 0.0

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
        """Read every datagram waiting; the newest accepted MEAS packet, or None."""
        got = []
        while True:
            try:
                data, _ = self.sock.recvfrom(MAX_PACKET + 1)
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
            if pkt is not None:
                newest = pkt
        if newest is not None:
            self.last_arrival = time.perf_counter()
        return newest

    def _take(self, pkt: Packet) -> JointState:
        th, om, tau, t_plant, _u, ack_seq, ack_stamp = pkt.values
        self.last_seq = pkt.seq
        self.meas_time_s = t_plant
        self.remote_stopped = bool(pkt.flags & F_STOPPED)
        if ack_stamp and len(self._rtt) < 200000:
            self._rtt.append((time.monotonic_ns() - ack_stamp) * 1e-9)
        return JointState(th, om, tau)

    def start(self, x0: Start | None = None, timeout_s: float = 1.0) -> float:
        self._t_start = time.perf_counter()
        t_end = self._t_start + timeout_s
        seq = None
        t_send = 0.0
        while time.perf_counter() < t_end:
            if time.perf_counter() - t_send > 0.05:
                if x0 is None:
                    data = self.enc.encode(ARM)
                else:
                    hold = x0.tau is None
                    data = self.enc.encode(RESET, (x0.theta, x0.theta_dot,
                                                   0.0 if hold else x0.tau),
                                           F_HOLD if hold else 0)
                seq = self.enc.seq
                self._send(data)
                t_send = time.perf_counter()
            select.select([self.sock], [], [], 0.005)
            pkt = self._drain()
            if pkt is not None and pkt.values[5] >= seq and not pkt.flags & F_STOPPED:
                self._take(pkt)
                self._armed = True
                arrival = self.last_arrival
                assert arrival is not None  # set by _drain with the packet
                self._t_start = arrival
                return arrival
        raise JointlabError(f"no answer from the joint at udp://{self.addr[0]}:{self.addr[1]} "
                            f"within {timeout_s:g} s (is serve-sim running, with the same key?)")

    def read(self, wait_s: float = 0.0) -> JointState | None:
        pkt = self._drain()
        if pkt is None and wait_s > 0:
            t_end = time.perf_counter() + wait_s
            while pkt is None:
                left = t_end - time.perf_counter()
                if left <= 0:
                    break
                select.select([self.sock], [], [], left)
                pkt = self._drain()
        return None if pkt is None else self._take(pkt)

    def write(self, u: float) -> None:
        if not math.isfinite(u):
            raise JointlabError(f"command u={u!r} is not finite")  # the monitor stops first
        self._send(self.enc.encode(CMD, (float(u), self.last_seq)))

    def stop(self) -> None:
        self._send(self.enc.encode(STOP))

    def joint_stopped(self) -> bool:
        return self._armed and self.remote_stopped

    def close(self) -> None:
        self.sock.close()

    def stats(self) -> dict:
        rtt = np.asarray(self._rtt)
        out = {"packets": dict(self.filter.counts), "dropped": self.filter.dropped(),
               "sent": self.sent, "send_errors": self.send_errors}
        if rtt.size:
            out["round_trip"] = {"p50_s": float(np.percentile(rtt, 50)),
                                 "p99_s": float(np.percentile(rtt, 99)),
                                 "max_s": float(rtt.max())}
        return out
