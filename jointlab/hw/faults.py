"""Fault injection for the hardware path, off by default: nothing here runs unless built.

* ``FaultyDriver(driver, ...)`` wraps any driver's measurements: sensor dropout (no
  measurement), a stuck sensor (the same values again and again, still arriving), noise
  bursts (Gaussian noise of given standard deviations [rad, rad/s, N m]) and a NaN in one
  channel at one instant.
* ``NanCommand(controller, at_s)`` makes a controller return a NaN command once.
* ``PacketFaults`` acts on the datagrams a ``UdpDriver`` receives: delays [s], reordering
  (each pair swapped), garbage (random bytes and mutated copies of real packets mixed in).
* ``kill_after(process, seconds)`` kills a server process mid-run (SIGKILL).
* ``UdpFaultProxy(joint_port, faults)``: a loopback UDP proxy between a controller and a
  joint server that drops, duplicates, reorders, delays or replays datagrams in either
  direction (``LinkFault``), and records what passed (for the fault matrix's deadlines).

Times are seconds from the driver's ``start``. Each fault's expected outcome, and the
deadline for it, is checked in tests/test_hw_faults.py.
"""

from __future__ import annotations

import heapq
import math
import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from jointlab.hw.driver import Driver
from jointlab.signals import Command, JointState, Start

if TYPE_CHECKING:
    import subprocess


@dataclass(frozen=True)
class Window:
    """A fault active for start_s <= t < end_s [s from the driver's start]."""

    start_s: float
    end_s: float

    def __contains__(self, t: float) -> bool:
        return self.start_s <= t < self.end_s


class FaultyDriver(Driver):
    """Sensor faults on top of another driver (commands pass through unchanged)."""

    def __init__(self, driver: Driver, dropout: Window | None = None,
                 stuck: Window | None = None, noise: Window | None = None,
                 noise_std: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 nan_at_s: float | None = None, nan_channel: str = "tau",
                 seed: int = 0) -> None:
        if nan_channel not in ("theta", "theta_dot", "tau"):
            raise ValueError(f"nan_channel={nan_channel!r}: one of theta, theta_dot, tau")
        self.inner = driver
        self.period_s = driver.period_s
        self.command_name = driver.command_name
        self.dropout, self.stuck, self.noise = dropout, stuck, noise
        self.noise_std = tuple(float(s) for s in noise_std)
        self.nan_at_s, self.nan_channel = nan_at_s, nan_channel
        self.rng = np.random.default_rng(seed)
        self._t0 = 0.0
        self._stuck_value: JointState | None = None
        self._nan_done = False
        self.injected = {"dropout": 0, "stuck": 0, "noise": 0, "nan": 0}

    @property
    def meas_time_s(self) -> float | None:  # type: ignore[override]
        return self.inner.meas_time_s

    @property
    def meas_fault(self) -> str | None:  # type: ignore[override]
        return self.inner.meas_fault

    @property
    def latency_s(self) -> float | None:  # type: ignore[override]
        return self.inner.latency_s

    def start(self, x0: Start | None = None, timeout_s: float = 1.0) -> float:
        self._t0 = self.inner.start(x0, timeout_s)
        return self._t0

    def read(self, wait_s: float = 0.0) -> JointState | None:
        m = self.inner.read(wait_s)
        t = time.perf_counter() - self._t0
        if m is None:
            return None
        if self.dropout is not None and t in self.dropout:
            self.injected["dropout"] += 1
            return None
        if self.stuck is not None and t in self.stuck:
            if self._stuck_value is None:
                self._stuck_value = m
            self.injected["stuck"] += 1
            m = self._stuck_value
        if self.noise is not None and t in self.noise:
            n = self.rng.standard_normal(3) * self.noise_std
            m = JointState(m.theta + n[0], m.theta_dot + n[1], m.tau + n[2])
            self.injected["noise"] += 1
        if self.nan_at_s is not None and not self._nan_done and t >= self.nan_at_s:
            self._nan_done = True
            self.injected["nan"] += 1
            vals = {"theta": m.theta, "theta_dot": m.theta_dot, "tau": m.tau}
            vals[self.nan_channel] = math.nan
            m = JointState(**vals)
        return m

    def write(self, u: float) -> None:
        self.inner.write(u)

    def stop(self) -> None:
        self.inner.stop()

    def close(self) -> None:
        self.inner.close()

    def joint_stopped(self) -> bool:
        return self.inner.joint_stopped()

    def stop_reason(self) -> str | None:
        return self.inner.stop_reason()

    def held_command(self) -> float | None:
        return self.inner.held_command()

    def stats(self) -> dict:
        return {**self.inner.stats(), "injected": dict(self.injected)}


class NanCommand:
    """A controller whose command is NaN in the cycle at ``at_s`` [s of loop time] (once)."""

    def __init__(self, controller, at_s: float, period_s: float = 1e-3,
                 field: str = "u") -> None:
        self.inner, self.at_k, self.field = controller, int(round(at_s / period_s)), field
        self.k = 0

    def reset(self) -> None:
        self.inner.reset()
        self.k = 0

    def step(self, meas, ref) -> Command:
        cmd = self.inner.step(meas, ref)
        k, self.k = self.k, self.k + 1
        if k == self.at_k:
            return Command(math.nan, cmd.tau_des) if self.field == "u" else \
                Command(cmd.u, math.inf)
        return cmd


class PacketFaults:
    """Faults on received datagrams (``inbound(datagrams, t) -> datagrams`` each read).

    delay: Window in which every packet is held ``delay_s`` [s] before delivery;
    reorder: Window in which packets are delivered in swapped pairs (the older one of each pair
    arrives second and is stale); garbage: Window in which ``garbage_per_read`` random or
    mutated packets are mixed in at every read.
    """

    def __init__(self, delay: Window | None = None, delay_s: float = 0.0,
                 reorder: Window | None = None, garbage: Window | None = None,
                 garbage_per_read: int = 3, seed: int = 0) -> None:
        self.delay, self.delay_s = delay, float(delay_s)
        self.reorder, self.garbage = reorder, garbage
        self.garbage_per_read = int(garbage_per_read)
        self.rng = np.random.default_rng(seed)
        self._held: deque = deque()   # (release time, data)
        self._pair: bytes | None = None
        self.injected = {"delayed": 0, "reordered": 0, "garbage": 0}
        self._last_real: bytes | None = None

    def inbound(self, datagrams: list[bytes], t: float) -> list[bytes]:
        out: list[bytes] = []
        for d in datagrams:
            self._last_real = d
            if self.delay is not None and t in self.delay:
                self._held.append((t + self.delay_s, d))
                self.injected["delayed"] += 1
            elif self._held:  # keep order behind packets still held
                self._held.append((t, d))
            else:
                out.append(d)
        while self._held and self._held[0][0] <= t:
            out.append(self._held.popleft()[1])
        if self.reorder is not None and t in self.reorder:
            swapped: list[bytes] = []
            for d in out:
                if self._pair is None:
                    self._pair = d
                else:
                    swapped += [d, self._pair]
                    self._pair = None
                    self.injected["reordered"] += 1
            out = swapped
        elif self._pair is not None:
            out.insert(0, self._pair)
            self._pair = None
        if self.garbage is not None and t in self.garbage:
            for _ in range(self.garbage_per_read):
                out.append(garbage_packet(self.rng, self._last_real))
                self.injected["garbage"] += 1
        return out


def garbage_packet(rng: np.random.Generator, valid: bytes | None = None,
                   replay: bool = True) -> bytes:
    """A random datagram, or a mutated copy of ``valid`` (bit flips, truncation, extension,
    byte overwrite, or, with ``replay``, ``valid`` itself again, which is stale if ``valid``
    was delivered before): never one that should be acted on."""
    kind = int(rng.integers(0, 6 if replay else 5)) if valid else 0
    if kind == 0 or valid is None:  # (kind is 0 whenever valid is None or empty)
        return rng.bytes(int(rng.integers(0, 200)))
    b = bytearray(valid)
    if kind == 1:      # flip 1 to 3 distinct bits (CRC32 detects every such error)
        for i in rng.choice(len(b) * 8, size=int(rng.integers(1, 4)), replace=False):
            b[int(i) // 8] ^= 1 << (int(i) % 8)
    elif kind == 2:    # cut
        b = b[:int(rng.integers(0, len(b)))]
    elif kind == 3:    # extend
        b += rng.bytes(int(rng.integers(1, 40)))
    elif kind == 4:    # overwrite a burst of up to 4 bytes with different values
        i = int(rng.integers(0, len(b) - 4))
        for j in range(i, i + int(rng.integers(1, 5))):
            b[j] = (b[j] + int(rng.integers(1, 256))) % 256
    else:              # replay as is (stale once the original was seen)
        pass
    return bytes(b)


def kill_after(process: subprocess.Popen[Any], seconds: float) -> threading.Timer:
    """Kill ``process`` with SIGKILL after ``seconds``; returns the timer (started). The time
    of the kill is stored on the timer as ``killed_at`` (perf_counter)."""

    def kill() -> None:
        setattr(timer, "killed_at", time.perf_counter())  # noqa: B010 - not a Timer attribute
        process.kill()

    timer = threading.Timer(seconds, kill)
    timer.daemon = True
    timer.start()
    return timer


#: directions of a LinkFault: towards the joint, towards the controller, or both
DIRECTIONS = ("joint", "controller", "both")
FAULT_KINDS = ("drop", "duplicate", "reorder", "delay", "replay")


@dataclass(frozen=True)
class LinkFault:
    """A fault on the proxy's link, active for start_s <= t < end_s [s from the first
    datagram the proxy got from the controller].

    kind: ``drop`` (every ``every``-th datagram), ``duplicate`` (every ``every``-th sent
    twice), ``reorder`` (swapped in pairs), ``delay`` (each held ``delay_s`` [s]) or
    ``replay`` (each sent again ``delay_s`` [s] later; with ``packets``: those recorded
    datagrams are sent towards the joint instead, ``per_ms`` a millisecond, over the
    window); to: ``joint``, ``controller`` or ``both``.
    """

    kind: str
    to: str = "both"
    start_s: float = 0.0
    end_s: float = math.inf
    every: int = 1
    delay_s: float = 0.0
    packets: tuple[bytes, ...] = ()
    per_ms: int = 2

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"kind={self.kind!r}: one of {', '.join(FAULT_KINDS)}")
        if self.to not in DIRECTIONS:
            raise ValueError(f"to={self.to!r}: one of {', '.join(DIRECTIONS)}")
        if self.every < 1 or self.delay_s < 0 or self.per_ms < 1:
            raise ValueError("every >= 1, delay_s >= 0 and per_ms >= 1")

    def hits(self, to: str, t: float) -> bool:
        return self.to in (to, "both") and self.start_s <= t < self.end_s


class UdpFaultProxy:
    """A loopback UDP proxy: the controller talks to ``port``, the proxy forwards to the
    joint at ``joint_port`` (from a socket of its own) and the joint's answers back, with
    ``faults`` applied, in a thread (``start`` / ``close``). Bounded: it forwards at most
    ``max_datagrams`` in all and keeps a record of at most that many.

    ``record``: (t [s], direction, datagram) of every datagram as it arrived, before the
    faults; ``t_first``: the perf_counter of the first datagram from the controller (t = 0);
    ``counts``: forwarded, dropped, duplicated, reordered, delayed, replayed, injected.
    """

    def __init__(self, joint_port: int, faults: tuple[LinkFault, ...] = (),
                 host: str = "127.0.0.1", max_datagrams: int = 200_000) -> None:
        self.joint = (host, int(joint_port))
        self.faults = tuple(faults)
        self.max_datagrams = int(max_datagrams)
        self.down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.down.bind((host, 0))
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.up.bind((host, 0))
        for sk in (self.down, self.up):
            sk.setblocking(False)
        self.controller: tuple[str, int] | None = None
        self.t_first: float | None = None
        self.record: list[tuple[float, str, bytes]] = []
        self.counts = {k: 0 for k in ("forwarded", "dropped", "duplicated", "reordered",
                                      "delayed", "replayed", "injected")}
        self._heap: list[tuple[float, int, str, bytes]] = []
        self._n = 0
        self._seen = [0] * len(self.faults)
        self._held: dict[str, bytes | None] = {"joint": None, "controller": None}
        self._injected = [0] * len(self.faults)
        self._inject: deque = deque()  # datagrams handed in by inject(), towards the joint
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def inject(self, datagrams: list[bytes], per_ms: int = 2) -> None:
        """Send these datagrams towards the joint from now on, ``per_ms`` a millisecond
        (e.g. those recorded in an earlier session: a replay across sessions)."""
        t0 = time.perf_counter()
        for i, d in enumerate(datagrams):
            self._inject.append((t0 + i / (per_ms * 1e3), d))

    @property
    def port(self) -> int:
        """Where the controller connects (udp://127.0.0.1:port)."""
        return int(self.down.getsockname()[1])

    def elapsed(self) -> float:
        """Seconds since the first datagram from the controller (0 before it)."""
        return 0.0 if self.t_first is None else time.perf_counter() - self.t_first

    def start(self) -> UdpFaultProxy:
        self._thread.start()
        return self

    def close(self) -> dict:
        """Stop the thread, close the sockets; returns ``counts``."""
        self._stop.set()
        self._thread.join(5)
        self.down.close()
        self.up.close()
        return dict(self.counts)

    def _push(self, at: float, to: str, data: bytes) -> None:
        self._n += 1
        heapq.heappush(self._heap, (at, self._n, to, data))

    def _send(self, to: str, data: bytes) -> None:
        if self.counts["forwarded"] >= self.max_datagrams:
            return
        try:
            if to == "joint":
                self.up.sendto(data, self.joint)
            elif self.controller is not None:
                self.down.sendto(data, self.controller)
            self.counts["forwarded"] += 1
        except OSError:  # e.g. the joint's port is closed (a killed server)
            pass

    def _arrive(self, now: float, to: str, data: bytes) -> None:
        t = now - (self.t_first or now)
        if len(self.record) < self.max_datagrams:
            self.record.append((t, to, data))
        out = [(now, data)]
        for i, f in enumerate(self.faults):
            if f.packets or not f.hits(to, t):
                continue
            self._seen[i] += 1
            nth = self._seen[i] % f.every == 0
            if f.kind == "drop" and nth:
                self.counts["dropped"] += 1
                return
            if f.kind == "duplicate" and nth:
                out.append((now, data))
                self.counts["duplicated"] += 1
            elif f.kind == "delay":
                out = [(at + f.delay_s, d) for at, d in out]
                self.counts["delayed"] += 1
            elif f.kind == "replay":
                out.append((now + f.delay_s, data))
                self.counts["replayed"] += 1
            elif f.kind == "reorder":
                held = self._held[to]
                if held is None:
                    self._held[to] = data
                    return
                self._held[to] = None
                out = [(now, data), (now, held)]
                self.counts["reordered"] += 1
        for at, d in out:
            self._push(at, to, d)

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.perf_counter()
            wait = 5e-4 if not self._heap else max(0.0, min(5e-4, self._heap[0][0] - now))
            try:
                ready, _, _ = select.select([self.down, self.up], [], [], wait)
            except (OSError, ValueError):
                return
            now = time.perf_counter()
            for sk in ready:
                while True:
                    try:
                        data, addr = sk.recvfrom(512)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        continue
                    if sk is self.down:
                        self.controller = addr
                        if self.t_first is None:
                            self.t_first = now
                        self._arrive(now, "joint", data)
                    else:
                        self._arrive(now, "controller", data)
            t = now - (self.t_first or now)
            for to in ("joint", "controller"):  # a pair left open when a window closes
                held = self._held[to]
                if held is not None and not any(f.kind == "reorder" and f.hits(to, t)
                                                for f in self.faults):
                    self._held[to] = None
                    self._push(now, to, held)
            for i, f in enumerate(self.faults):  # recorded datagrams, towards the joint
                if not f.packets or self.t_first is None or t < f.start_s:
                    continue
                due = min(len(f.packets), int((min(t, f.end_s) - f.start_s) * 1e3 * f.per_ms))
                while self._injected[i] < due:
                    self._push(now, "joint", f.packets[self._injected[i]])
                    self._injected[i] += 1
                    self.counts["injected"] += 1
            while self._inject and self._inject[0][0] <= now:
                _at, d = self._inject.popleft()
                self._push(now, "joint", d)
                self.counts["injected"] += 1
            while self._heap and self._heap[0][0] <= now:
                _at, _n, to, data = heapq.heappop(self._heap)
                self._send(to, data)
