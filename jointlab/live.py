"""What a run shows while it runs: the joint's signals live on a Foxglove WebSocket, and
progress lines on stderr.

``LiveView`` serves the rows of a run (``jointlab.log.ros2.Layout``) on a Foxglove WebSocket
server (``foxglove-sdk``; subprotocol ``foxglove.sdk.v1``) as the same ROS 2 messages the
MCAP logs hold (``/joint_states`` as ``sensor_msgs/msg/JointState``, ``/jointlab/cycle``,
``/jointlab/events``), so a Foxglove layout made on a log works live. The loop's ``push``
is O(1) and never blocks: it keeps every ``decimation``-th row (at least ``rate_hz``, default
100 Hz, from the loop's period) and writes it into a non-blocking pipe to the view's own
process (``jointlab.hw.live_server``, at a lower priority), which encodes and sends them
(only while a client subscribes), each client with a bounded queue of its own. If the view
falls behind, rows are dropped and counted, never the loop delayed; however many clients
connect, and however slowly they read, none of their work runs in the loop's process. The
server binds to loopback unless ``allow_remote``;
it offers no client capabilities (no publishing, parameters or services): a read-only view.

``Tee`` hands a row to several sinks (the MCAP writer, the live view, ``Progress``);
``Progress`` prints one line on stderr every few seconds of a long run. ``replay`` plays a
simulated run's log to a live view paced to real time.
"""

from __future__ import annotations

import contextlib
import ipaddress
import math
import os
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Protocol, TextIO

import numpy as np

from jointlab.errors import JointlabError, check_range, parse_live, shown
from jointlab.log import Log, ros2
from jointlab.log.ros2 import Layout

#: the live view's port when ``--live`` gives only a host [-]
DEFAULT_PORT = 8765
#: lowest publish rate offered [Hz]
MIN_RATE_HZ = 100.0


class RowSink(Protocol):
    """What the loop hands its rows to (``McapLogWriter``, ``LiveView``, ``Progress``)."""

    def push(self, row: tuple) -> bool: ...

    def event(self, t: float, text: str) -> None: ...


class CaseSink(RowSink, Protocol):
    """A row sink told when each case starts (``LiveView``, ``Progress``)."""

    def begin(self, label: str, duration_s: float, start_ns: int | None = None) -> None: ...


def check_host(host: str, allow_remote: bool = False) -> str:
    """The numeric address to bind the live view to; a non-loopback one only with
    ``allow_remote`` (``--live-allow-remote``)."""
    try:
        addr = str(socket.getaddrinfo(host, None, socket.AF_INET)[0][4][0])
    except (socket.gaierror, UnicodeError) as e:
        raise JointlabError(f"--live host {shown(host)} does not resolve ({e})") from None
    if not ipaddress.ip_address(addr).is_loopback and not allow_remote:
        raise JointlabError(f"--live host {shown(host)} ({addr}) is not a loopback address: "
                            "anyone reaching it would see the joint's signals; add "
                            "--live-allow-remote to serve it beyond this machine")
    return addr


class LiveView:
    """A Foxglove WebSocket server for one run's rows (see the module docstring), served by
    a process of its own (``jointlab.hw.live_server``, at a lower priority): the clients'
    handshakes, their queues (``backlog`` messages each, the oldest dropped for a slow
    reader) and the encoding never run in the joint loop's process. The loop's ``push``
    writes one frame into a non-blocking pipe (a full pipe drops the row, counted).

    host, port: where to listen (port 0: a free one; ``port`` tells which); joints: the joint
    names (a row is ``Layout(joints)``); period_s: the rows' period [s]; rate_hz: publish at
    least this often [Hz] (>= 100); queue_max: not used (the pipe bounds the queue).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 joints: Sequence[str] = ("joint",), period_s: float = 1e-3,
                 rate_hz: float = MIN_RATE_HZ, allow_remote: bool = False,
                 queue_max: int = 256, name: str = "jointlab", backlog: int = 64,
                 start_timeout_s: float = 60.0) -> None:
        import importlib.util
        import json
        import os
        import select
        import subprocess

        if importlib.util.find_spec("foxglove") is None:
            raise JointlabError("--live needs the Foxglove SDK: pip install 'jointlab[live]' "
                                "(foxglove-sdk)")
        check_range("period_s", period_s, 1e-6, 1.0)
        check_range("rate_hz", rate_hz, MIN_RATE_HZ, 1e4)
        check_range("backlog", backlog, 1, 100000)
        addr = check_host(host, allow_remote)
        self.layout = Layout(tuple(joints))
        self.period_s = float(period_s)
        #: rows per published row: publishes at 1 / (decimation * period_s) >= rate_hz
        self.decimation = max(1, math.floor(1.0 / (rate_hz * period_s) + 1e-9))
        self.rate_hz = 1.0 / (self.decimation * self.period_s)
        self.sent = 0
        self.dropped = 0
        self.error: str | None = None
        self.start_ns = time.time_ns()
        self._k = 0
        self._width = len(self.layout.columns)
        self._row = struct.Struct(f"<{self._width}d")
        spec = json.dumps({"joints": list(self.layout.joints), "name": name,
                           "backlog": int(backlog)})
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "jointlab.hw.live_server", addr, str(int(port)), spec],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._out = self._proc.stdout
        line = ""
        t_end = time.monotonic() + start_timeout_s
        while time.monotonic() < t_end:
            ready, _, _ = select.select([self._out], [], [], 0.5)
            if ready:
                line = self._out.readline().decode("utf-8", "replace").strip()
                break
            if self._proc.poll() is not None:
                break
        if not line.startswith("port "):
            self._kill()
            why = line[len("error: "):] if line.startswith("error: ") else \
                "its process did not start"
            raise JointlabError(f"--live {addr}:{port}: cannot serve there ({why})")
        self.host = addr
        self.port = int(line.split()[1])
        self._fd = self._proc.stdin.fileno()
        os.set_blocking(self._fd, False)
        os.set_blocking(self._out.fileno(), False)
        self._counts: dict = {"rows_published": 0, "error": None}
        self._tail = b""

    def _kill(self) -> None:
        with contextlib.suppress(OSError):
            self._proc.kill()
        with contextlib.suppress(Exception):
            self._proc.wait(5.0)

    @property
    def url(self) -> str:
        """The WebSocket address to open in Foxglove."""
        return f"ws://{self.host}:{self.port}"

    def subscribed(self) -> bool:
        """Whether a client subscribes to the joint states (as the view's process last
        reported, at most ~0.05 s ago)."""
        self._poll()
        return bool(self._counts.get("subscribed", False))

    @property
    def published(self) -> int:
        """Rows the view's process published so far (as it last reported)."""
        self._poll()
        return int(self._counts.get("rows_published", 0))

    # -- called from the loop: O(1), never blocks ------------------------------------------
    def begin(self, label: str = "", duration_s: float = math.nan,
              start_ns: int | None = None) -> None:
        """A new run (or case, ``label``) starts: its rows' t count from ``start_ns`` (Unix
        time [ns]; default now). duration_s [s] is not used."""
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self._k = 0
        if label:
            self.event(0.0, f"case {label}", ros2.INFO)

    def push(self, row: tuple) -> bool:
        """Offer one row; the first at or after each ``decimation``-th period is sent to the
        view (by its time t, so cycles the loop skipped do not lower the rate). False if the
        pipe was full (the row dropped, counted)."""
        k = int(row[0] / self.period_s + 0.5)
        if k < self._k:
            return True
        self._k = (k // self.decimation + 1) * self.decimation
        return self.offer(row)

    def offer(self, item: tuple) -> bool:
        """Send a row (or event) to the view, not decimated; False if it was dropped (the
        pipe full, or the view's process gone; counted)."""
        if item and item[0] == "event":
            body = _EVENT.pack(float(item[1]), int(item[3])) + \
                str(item[2]).encode("utf-8")[:_MAX_TEXT]
            kind = _EV
        else:
            if len(item) != self._width:
                raise JointlabError(f"live row of {len(item)} fields for the {self._width} "
                                    f"of this view")
            body = self._row.pack(*item)
            kind = _ROW
        frame = _FRAME.pack(kind, len(body), self.start_ns) + body
        try:
            os.write(self._fd, frame)  # <= PIPE_BUF: all of it or nothing
        except BlockingIOError:
            self.dropped += 1
            return False
        except (OSError, ValueError) as e:
            self.dropped += 1
            self.error = self.error or f"the live view's process: {type(e).__name__}: {e}"
            return False
        self.sent += 1
        return True

    def event(self, t: float, text: str, level: int = ros2.WARN) -> None:
        """Publish a text event at loop time t [s] (``rcl_interfaces/msg/Log`` level)."""
        self.offer(("event", t, text, level))

    def _poll(self) -> None:
        """Read the counters the view's process reported (non-blocking)."""
        if getattr(self, "_closed", False):
            return
        data = b""
        while True:  # everything waiting: the newest line is the last one
            try:
                chunk = os.read(self._out.fileno(), 1 << 16)
            except (BlockingIOError, OSError, ValueError):
                break
            if not chunk:
                break
            data += chunk
        if data:
            self._parse(data)

    def _parse(self, data: bytes) -> None:
        """Take the newest complete counters line of ``data`` (after what was left)."""
        import json

        buf = self._tail + data
        lines = buf.split(b"\n")
        self._tail = lines[-1]
        for ln in reversed(lines[:-1]):
            try:
                self._counts = json.loads(ln)
                return
            except ValueError:
                continue

    def close(self) -> dict:
        """Send what is queued, stop the view's process; returns ``stats()``."""
        with contextlib.suppress(OSError, ValueError):
            assert self._proc.stdin is not None
            os.set_blocking(self._fd, True)
            self._proc.stdin.close()
        try:
            rest, _ = self._proc.communicate(timeout=30)
        except Exception:  # noqa: BLE001 - a stuck view must not hang the run's end
            self._kill()
            rest = b""
        self._parse((rest or b"") + b"\n")
        self._closed = True
        return self.stats()

    def stats(self) -> dict:
        """Counters (rows published / dropped) and the publish rate [Hz]."""
        pub = self.published
        err = self.error or self._counts.get("error")
        return {"url": self.url, "rate_hz": self.rate_hz, "rows_published": pub,
                "rows_sent": self.sent, "rows_dropped": self.dropped, "error": err}


#: frames to the live view's process (``jointlab.hw.live_server``)
_FRAME = struct.Struct("<BHq")
_EVENT = struct.Struct("<dB")
_ROW, _EV = 1, 2
_MAX_TEXT = 2048


class Tee:
    """Hands each row and event to every sink; ``push`` returns the first sink's answer."""

    def __init__(self, *sinks: RowSink) -> None:
        self.sinks = tuple(sinks)

    def push(self, row: tuple) -> bool:
        ok = self.sinks[0].push(row)
        for s in self.sinks[1:]:
            s.push(row)
        return ok

    def event(self, t: float, text: str) -> None:
        for s in self.sinks:
            s.event(t, text)


class Progress:
    """A line on ``stream`` every ``every_s`` [s] of wall time while a run goes on:
    ``NAME [case]: t / duration s (p %), stopped``. The loop's ``push`` only stores the
    row's time; a thread prints."""

    def __init__(self, name: str, joints: Sequence[str] = ("joint",),
                 stream: TextIO | None = None, every_s: float = 5.0) -> None:
        check_range("every_s", every_s, 0.01, 3600.0)
        self.name = name
        self._i_stopped = Layout(tuple(joints)).index["stopped"][0]
        self.stream = stream if stream is not None else sys.stderr
        self.every_s = float(every_s)
        self.lines = 0
        self._t = 0.0
        self._stopped = False
        self._label = ""
        self._duration = math.nan
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="progress", daemon=True)
        self._thread.start()

    def begin(self, label: str, duration_s: float, start_ns: int | None = None) -> None:
        """A case of ``duration_s`` [s] starts (start_ns: not used)."""
        self._label, self._duration, self._t, self._stopped = label, float(duration_s), 0.0, \
            False

    def push(self, row: tuple) -> bool:
        self._t = row[0]
        self._stopped = row[self._i_stopped] == 1.0
        return True

    def event(self, t: float, text: str) -> None:
        """Events are not shown."""

    def line(self) -> str:
        """The progress line now."""
        pct = 100.0 * self._t / self._duration if self._duration > 0 else math.nan
        note = ", stopped" if self._stopped else ""
        return (f"{self.name} [{self._label}]: {self._t:.1f} / {self._duration:.1f} s "
                f"({pct:.0f} %){note}")

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            try:
                print(self.line(), file=self.stream, flush=True)
                self.lines += 1
            except (OSError, ValueError):  # the terminal went away: stop printing
                return

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


def progress_wanted(quiet: bool, stream: TextIO | None = None) -> bool:
    """Progress lines unless ``quiet`` or the stream (default stderr) is not a terminal."""
    s = stream if stream is not None else sys.stderr
    return not quiet and bool(getattr(s, "isatty", lambda: False)())


def open_live(spec: str, joints: Sequence[str], period_s: float, allow_remote: bool = False,
              stream: TextIO | None = None) -> LiveView:
    """A ``LiveView`` for ``--live [HOST:]PORT``; says on ``stream`` (stderr) where it is."""
    host, port = parse_live(spec)
    live = LiveView(host, port, joints, period_s, allow_remote=allow_remote)
    print(f"live view: {live.url} ({live.rate_hz:g} Hz; open it in Foxglove: Open "
          f"connection, Foxglove WebSocket)", file=stream or sys.stderr, flush=True)
    return live


@contextlib.contextmanager
def run_sinks(args, name: str, joints: Sequence[str], period_s: float,
              stream: TextIO | None = None) -> Iterator[list]:
    """The sinks a CLI run asks for: a ``LiveView`` with ``args.live`` (and
    ``args.live_allow_remote``), ``Progress`` lines unless ``args.quiet`` or stderr is not a
    terminal; closed at the end."""
    sinks: list = []
    try:
        spec = getattr(args, "live", None)
        if spec is not None:
            sinks.append(open_live(spec, joints, period_s,
                                   bool(getattr(args, "live_allow_remote", False)), stream))
        if progress_wanted(bool(getattr(args, "quiet", False)), stream):
            sinks.append(Progress(name, joints, stream))
        yield sinks
    finally:
        for s in sinks:
            s.close()


def log_rows(log: Log, layout: Layout) -> np.ndarray:
    """A simulated run's log as rows of ``layout`` (columns it lacks are NaN; fresh = 1)."""
    n = len(log)
    rows = np.full((n, len(layout.columns)), np.nan)
    for i, c in enumerate(layout.columns):
        if c in log:
            rows[:, i] = log[c]
    for c, v in (("fresh", 1.0), ("stopped", 0.0)):
        if c not in log:
            rows[:, layout.columns.index(c)] = v
    return rows


def replay(live: LiveView, logs: dict[str, Log],
           sleep: Callable[[float], None] = time.sleep) -> int:
    """Play simulated logs (case label -> Log, each with a uniform ``t`` [s]) on ``live``
    paced to real time, one case after the other, at least at the view's rate; returns the
    rows offered."""
    n = 0
    for label, lg in logs.items():
        rows = log_rows(lg, live.layout)
        if not len(rows):
            continue
        dt = float(rows[1, 0] - rows[0, 0]) if len(rows) > 1 else 1.0
        step = max(1, math.floor(1.0 / (live.rate_hz * dt) + 1e-9)) if dt > 0 else 1
        live.begin(label)
        wall0 = time.perf_counter()
        t0 = rows[0, 0]
        for r in rows[::step]:
            wait = wall0 + (r[0] - t0) - time.perf_counter()
            if wait > 0:
                sleep(wait)
            live.offer(tuple(r.tolist()))
            n += 1
    return n
