"""The live view's own process: the Foxglove WebSocket server, fed rows by the run.

``jointlab.live.LiveView`` starts ``python -m jointlab.hw.live_server HOST PORT SPEC`` (SPEC:
JSON with the joints, the server's name and the per-client backlog). This process lowers
its priority (nice 10), serves the view, and reads frames from stdin::

    <BHq  kind (1: row, 2: event), payload bytes, start_ns (Unix time [ns] of the case)
    row:   the row's floats (<{n}d, ``ros2.Layout(joints)``)
    event: <dB  t [s], level, then the text (UTF-8)

It encodes the ROS 2 messages and publishes them while a client subscribes. It prints
``port N`` once it listens (or ``error: ...``), then a JSON line of counters every 0.05 s
and a last one when stdin ends (``rows_published``; ``subscribed``: a client subscribes to
the joint states; ``error``). So however many clients connect, and however slowly they
read, their handshakes, queues (``message_backlog_size`` messages each) and encoding run
here, never on the thread, nor in the process, of the joint's loop.
"""

from __future__ import annotations

import json
import os
import struct
import sys
import threading
import time
from typing import Any

FRAME = struct.Struct("<BHq")
EVENT = struct.Struct("<dB")
ROW, EV = 1, 2
#: the most bytes of one frame: one atomic write into a pipe (POSIX PIPE_BUF >= 512; Linux
#: 4096)
MAX_FRAME = 4096


def _read_exact(f, n: int) -> bytes | None:
    buf = b""
    while len(buf) < n:
        chunk = f.read(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return buf


def main(argv: list[str]) -> int:
    host, port, spec = argv[0], int(argv[1]), json.loads(argv[2])
    try:
        os.nice(10)  # the joint's loop first
    except OSError:
        pass
    try:
        import foxglove

        from jointlab.log import ros2
        from jointlab.log.ros2 import Layout

        ctx = foxglove.Context()
        server = foxglove.start_server(name=spec.get("name", "jointlab"), host=host,
                                       port=port, context=ctx,
                                       message_backlog_size=int(spec.get("backlog", 64)))
    except Exception as e:  # noqa: BLE001 - reported to the parent in one line
        print(f"error: {e}", flush=True)
        return 1
    lay = Layout(tuple(spec["joints"]))
    enc = ros2.encoders()
    ch = {typ: foxglove.Channel(topic, message_encoding="cdr", context=ctx,
                                schema=foxglove.Schema(name=typ, encoding="ros2msg",
                                                       data=ros2.MSGDEFS[typ].encode()))
          for topic, typ in ros2.TOPICS}
    js = ch[ros2.JOINT_STATE_TYPE]
    counts: dict[str, Any] = {"rows_published": 0, "error": None}
    lock = threading.Lock()
    done = threading.Event()

    def report() -> None:
        # non-blocking: a parent that reads rarely gets the newest counters, never stalls
        # this process (a full pipe drops the line)
        while not done.wait(0.05):
            with lock:
                counts["subscribed"] = bool(js.has_sinks())
                line = (json.dumps(counts) + "\n").encode()
            try:
                os.write(out_fd, line)
            except BlockingIOError:
                continue
            except OSError:
                return

    print(f"port {server.port}", flush=True)
    out_fd = sys.stdout.fileno()
    os.set_blocking(out_fd, False)
    threading.Thread(target=report, daemon=True).start()
    stdin = sys.stdin.buffer
    try:
        while True:
            head = _read_exact(stdin, FRAME.size)
            if head is None:
                break
            kind, n, start_ns = FRAME.unpack(head)
            body = _read_exact(stdin, n)
            if body is None:
                break
            if not js.has_sinks():
                continue
            try:
                if kind == EV:
                    t, level = EVENT.unpack_from(body)
                    ns, ev = ros2.event(t, body[EVENT.size:].decode("utf-8", "replace"),
                                           start_ns, level)
                    ch[ros2.EVENT_TYPE].log(enc[ros2.EVENT_TYPE](ev), log_time=ns)
                    continue
                row = struct.unpack(f"<{n // 8}d", body)
                ns, jmsg, cyc = lay.messages(row, start_ns)
                js.log(enc[ros2.JOINT_STATE_TYPE](jmsg), log_time=ns)
                ch[ros2.CYCLE_TYPE].log(enc[ros2.CYCLE_TYPE](cyc), log_time=ns)
                with lock:
                    counts["rows_published"] += 1
            except Exception as e:  # noqa: BLE001 - a bad row must not end the view
                with lock:
                    counts["error"] = f"{type(e).__name__}: {e}"
    finally:
        done.set()
        time.sleep(0.05)  # the last messages out
        server.stop()
        os.set_blocking(out_fd, True)
        with lock:
            os.write(out_fd, ("\n" + json.dumps(counts) + "\n").encode())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
