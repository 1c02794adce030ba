"""The joint server: a registered plant run in real time in its own process, served over UDP.

It behaves like one joint on a robot's bus. Every plant period it takes the newest accepted
command, steps the plant (as many periods as the wall clock has passed) and sends a ``MEAS``
packet to the controller that last spoke to it. It starts in its safe stop
(``plant.safe_command()``); a ``RESET`` (put the simulated joint at a state) or ``ARM``
releases it; a ``STOP``, a non-finite command, or no command for ``watchdog_ticks`` periods
(its own watchdog) puts it back in its safe stop, latched until the next ``RESET`` / ``ARM``.
Every packet that is malformed, fails its CRC or HMAC, or is not strictly newer is dropped
and counted (``stats()``); nothing is unpickled or evaluated.

It binds to loopback by default and refuses any other address unless it has a key (then only
HMAC-signed packets are acted on).
"""

from __future__ import annotations

import gc
import ipaddress
import json
import math
import signal
import socket
import sys
import time

from jointlab.errors import JointlabError, check_range
from jointlab.hw.loop import wait_until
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
    PacketFilter,
)
from jointlab.plants.base import Plant

#: how far back before the server's start a sender's first sequence number may lie [ns]
REPLAY_WINDOW_NS = 10_000_000_000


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
    """See the module docstring. ``port=0`` picks a free port (``address`` tells which)."""

    def __init__(self, plant: Plant, host: str = "127.0.0.1", port: int = 0,
                 key: bytes | None = None, watchdog_ticks: int = 20,
                 max_catch_up: int = 1000) -> None:
        if not 0 <= int(port) <= 65535:
            raise JointlabError(f"--port={port!r} is out of range; allowed [0, 65535]")
        addr = check_bind_address(host, key)
        self.plant = plant
        self.key = key
        self.watchdog_ticks = int(watchdog_ticks)
        self.max_catch_up = int(max_catch_up)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        except OSError:
            pass
        try:
            self.sock.bind((addr, int(port)))
        except OSError as e:
            self.sock.close()
            raise JointlabError(f"cannot bind udp://{addr}:{port} ({e.strerror})") from None
        self.sock.setblocking(False)
        # sequence numbers count from the sender's wall clock [ns]: a packet numbered from
        # before this server started (less 10 s for clock offsets) is a replay
        self.filter = PacketFilter((CMD, RESET, STOP, ARM), key, pass_nonfinite=True,
                                   min_seq=time.time_ns() - REPLAY_WINDOW_NS)
        self.enc = Encoder(key)
        self.peer: tuple | None = None
        self.stopped = True
        self.u = plant.safe_command()
        self.ack_seq = 0
        self.ack_stamp = 0
        self.steps = 0
        self.catch_up_steps = 0
        self.tick = 0
        self.last_cmd_tick = 0
        self.commands_applied = 0
        self.resets = 0
        self.watchdog_trips = 0
        self.nonfinite_stops = 0
        self.sent = 0
        self.send_errors = 0
        self.plant.reset(0.0, 0.0, None)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    # -- packets -----------------------------------------------------------------------
    def handle(self, data: bytes, addr) -> bool:
        """Act on one datagram if it is accepted; returns whether it was."""
        pkt = self.filter.accept(data)
        if pkt is None:
            return False
        self.peer = addr
        if pkt.ptype == CMD:
            u = pkt.values[0]
            if not math.isfinite(u):
                self.nonfinite_stops += 1
                self._safe_stop()
            elif not self.stopped:
                self.u = u
                self.commands_applied += 1
            self.ack_seq, self.ack_stamp = pkt.seq, pkt.stamp_ns
            self.last_cmd_tick = self.tick
        elif pkt.ptype == RESET:
            th, om, tau = pkt.values
            self.plant.reset(th, om, None if pkt.flags & F_HOLD else tau)
            self.steps = 0
            self._arm(pkt)
            self.resets += 1
        elif pkt.ptype == ARM:
            self._arm(pkt)
        elif pkt.ptype == STOP:
            self._safe_stop()
            self.ack_seq, self.ack_stamp = pkt.seq, pkt.stamp_ns
        return True

    def _arm(self, pkt) -> None:
        self.stopped = False
        self.u = self.plant.safe_command()
        self.ack_seq, self.ack_stamp = pkt.seq, pkt.stamp_ns
        self.last_cmd_tick = self.tick

    def _safe_stop(self) -> None:
        self.stopped = True
        self.u = self.plant.safe_command()

    def drain(self) -> int:
        """Handle every datagram waiting; returns how many were read."""
        n = 0
        while True:
            try:
                data, addr = self.sock.recvfrom(MAX_PACKET + 1)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError:  # e.g. ICMP port unreachable reported on a UDP socket
                continue
            n += 1
            self.handle(data, addr)

    # -- one period --------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Watchdog, ``n`` plant periods with the held command, then one MEAS to the peer."""
        self.tick += 1
        if not self.stopped and self.tick - self.last_cmd_tick > self.watchdog_ticks:
            self.watchdog_trips += 1
            self._safe_stop()
        u = self.plant.safe_command() if self.stopped else self.u
        self.catch_up_steps += n - 1
        for _ in range(n):
            meas = self.plant.step(u, 0.0)
            self.steps += 1
        if self.peer is None:
            return
        pkt = self.enc.encode(MEAS, (meas.theta, meas.theta_dot, meas.tau,
                                     self.steps * self.plant.dt, u, self.ack_seq,
                                     self.ack_stamp), F_STOPPED if self.stopped else 0)
        try:
            self.sock.sendto(pkt, self.peer)
            self.sent += 1
        except OSError:
            self.send_errors += 1

    def serve(self, duration_s: float | None = None, spin_s: float = 5e-5) -> dict:
        """Run in real time until ``duration_s`` [s], SIGTERM or SIGINT; returns ``stats()``."""
        running = [True]

        def _quit(signum, frame):
            running[0] = False

        old = {s: signal.signal(s, _quit) for s in (signal.SIGTERM, signal.SIGINT)}
        dt = self.plant.dt
        gc.collect()
        gc.freeze()
        gc.disable()
        t0 = time.perf_counter()
        done = 0
        try:
            while running[0]:
                due = done + 1
                wait_until(t0 + due * dt, spin_s)
                self.drain()
                now_due = int((time.perf_counter() - t0) / dt)
                n = max(1, min(now_due - done, self.max_catch_up))
                self.step(n)
                done = max(done + n, now_due)
                if duration_s is not None and done * dt >= duration_s:
                    break
        finally:
            gc.enable()
            for s, h in old.items():
                signal.signal(s, h)
        return self.stats()

    def stats(self) -> dict:
        """Counters: packets (received, accepted, drops by reason), commands applied, ...;
        catch_up_steps: plant periods stepped late, in a burst, because the server itself
        fell behind real time (0 on a machine that keeps up)."""
        return {"packets": dict(self.filter.counts), "dropped": self.filter.dropped(),
                "commands_applied": self.commands_applied, "resets": self.resets,
                "watchdog_trips": self.watchdog_trips, "nonfinite_stops": self.nonfinite_stops,
                "measurements_sent": self.sent, "send_errors": self.send_errors,
                "plant_steps": self.steps, "catch_up_steps": self.catch_up_steps,
                "stopped": self.stopped}

    def close(self) -> None:
        self.sock.close()


def serve_sim(plant_name: str, host: str = "127.0.0.1", port: int = 0,
              key: bytes | None = None, duration_s: float | None = None,
              out=sys.stdout, watchdog_s: float = 0.02) -> dict:
    """``jointlab serve-sim``: build the plant, print ``listening udp://HOST:PORT``, serve,
    print the stats as one JSON line at the end. watchdog_s: safe stop after this long
    without a command [s]."""
    from jointlab.plants import make_plant

    plant = make_plant(plant_name)
    check_range("watchdog_s", watchdog_s, plant.dt, 60.0)
    server = JointServer(plant, host, port, key,
                         watchdog_ticks=max(1, int(round(watchdog_s / plant.dt))))
    h, p = server.address
    print(f"listening udp://{h}:{p} plant={plant_name} auth={'hmac-sha256' if key else 'none'}",
          file=out, flush=True)
    try:
        stats = server.serve(duration_s)
    finally:
        server.close()
    print(json.dumps(stats), file=out, flush=True)
    return stats
