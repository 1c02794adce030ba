"""Crash-safe run logs in ROS 2 form: a writer thread streaming cycles to MCAP, and a reader
that recovers a cut-off file.

The loop hands each cycle's row (a tuple of floats, ``ros2.Layout``: ``FIELDS`` for one
joint) to ``McapLogWriter.push``, which only appends to a bounded deque (never blocks; a full
queue drops the row and counts it). A writer thread drains the queue every ``flush_s`` [s]
(default 0.25 s), encodes each row as ROS 2 messages (``jointlab.log.ros2``: a
``sensor_msgs/msg/JointState`` on ``/joint_states`` and a ``jointlab_msgs/msg/Cycle`` on
``/jointlab/cycle``, CDR with their ``ros2msg`` schemas in the file; events as
``rcl_interfaces/msg/Log`` on ``/jointlab/events``), and closes a chunk (zstd, with its CRC)
at each drain, then flushes (and by default fsyncs) the file. The file's profile is
``ros2``: Foxglove opens it with no set-up, ``rosbags`` (``AnyReader``) and ROS 2 tools read
it. A process killed at any moment leaves a file whose complete chunks hold every cycle up to
at most ``flush_s`` plus one drain before the kill (well under 1 s).

``read_mcap`` reads a file, complete or cut off, up to its last complete chunk, and returns a
``jointlab.log.Log`` (logs of earlier versions, JSON on ``/joint/cycle``, too); ``export_csv``
writes it as CSV.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from jointlab.errors import JointlabError
from jointlab.files import _MODE, check_input, check_output_file, is_input, shown_path
from jointlab.log import Log, ros2
from jointlab.log.ros2 import FIELDS, HW_UNITS, WARN, Layout

#: topic and schema of the JSON logs written before the ROS 2 form (still read)
LEGACY_TOPIC = "/joint/cycle"
LEGACY_EVENT_TOPIC = "/joint/events"

__all__ = ["FIELDS", "HW_UNITS", "McapLogWriter", "export_csv", "read_mcap"]


class McapLogWriter:
    """Streams rows to ``path`` from a background thread; see the module docstring.

    joints: the joint names (``ros2.joint_names(plant)``); a row is ``Layout(joints)``.

    The file is written under a temporary name in ``path``'s folder and renamed to ``path``
    by ``publish`` (at once with ``publish_now``; a robot run publishes it after the
    handshake, so a run refused there leaves the previous log of that name as it was, and
    ``close`` removes the unpublished file). The rename replaces ``path`` itself (a symlink
    there is replaced, never written through); a ``path`` that is (or leads to) an input of
    the running command is refused here (``jointlab.files.guard_inputs``).
    """

    def __init__(self, path: str | Path, meta: dict | None = None,
                 joints: tuple[str, ...] = ("joint",), queue_max: int = 20000,
                 flush_s: float = 0.25, fsync: bool = True, publish_now: bool = True) -> None:
        from mcap.writer import CompressionType, Writer

        self.layout = Layout(tuple(joints))
        self._width = len(self.layout.columns)
        self.path = Path(path)
        check_output_file(self.path, "log file")  # a folder, an input: one line, now
        self.published = False
        self.queue_max = int(queue_max)
        self.flush_s = float(flush_s)
        self.fsync = fsync
        self.dropped = 0
        self.written = 0
        self.chunks = 0
        self.error: str | None = None
        self._q: deque = deque()
        self._stop = threading.Event()
        self._enc = ros2.encoders()
        #: the run's clock: message stamps are this (Unix time [ns]) plus the loop time
        self.start_ns = time.time_ns()
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.",
                                   suffix=".tmp.mcap")
        self._tmp = Path(tmp)
        os.chmod(fd, _MODE)
        self._file = os.fdopen(fd, "wb")
        # chunks are closed by time (every drain), not by size
        self._w = Writer(self._file, chunk_size=1 << 30, compression=CompressionType.ZSTD)
        self._w.start(profile="ros2", library="jointlab")
        m = {k: json.dumps(v, default=str) for k, v in (meta or {}).items()}
        m["joints"] = json.dumps(list(self.layout.joints))
        m["start_time_ns"] = json.dumps(self.start_ns)
        self._w.add_metadata("jointlab", m)
        self._ch = {}
        for topic, typ in ros2.TOPICS:
            sid = self._w.register_schema(typ, "ros2msg", ros2.MSGDEFS[typ].encode())
            self._ch[typ] = self._w.register_channel(topic, "cdr", sid)
        self._file.flush()
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()
        if publish_now:
            self.publish()

    def publish(self) -> None:
        """Rename the file to ``path`` (replacing what was there); O(1), called once the
        joint answered. Refuses (JointlabError) a ``path`` that became an input."""
        if self.published:
            return
        if is_input(self.path):
            raise JointlabError(f"refusing to write the log {shown_path(self.path)}: it is "
                                f"this command's input")
        os.replace(self._tmp, self.path)
        self.published = True

    @property
    def fields(self) -> tuple[str, ...]:
        """The row's column names."""
        return self.layout.columns

    # -- called from the loop: O(1), never blocks ------------------------------------------
    def push(self, row: tuple) -> bool:
        """Queue one row (``len(fields)`` floats); False (and counted) if the queue is full.
        A row of another length is refused here (JointlabError), where its caller is, not
        found by the writer thread, which would then write nothing more."""
        if len(row) != self._width:
            raise JointlabError(f"log row of {len(row)} fields for the {self._width} of "
                                f"this log ({', '.join(self.layout.columns[:3])}, ...)")
        if len(self._q) >= self.queue_max:
            self.dropped += 1
            return False
        self._q.append(row)
        return True

    def event(self, t: float, text: str) -> None:
        """Queue a text event at loop time t [s] (e.g. the reason of a stop)."""
        self._q.append(("event", t, text))

    # -- writer thread -------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.wait(self.flush_s):
            self._drain()
        self._drain()

    def _drain(self) -> None:
        if self.error is not None:
            self._q.clear()
            return
        try:
            n = 0
            q, w, t0, lay = self._q, self._w, self.start_ns, self.layout
            ch, enc = self._ch, self._enc
            js_ch, cyc_ch = ch[ros2.JOINT_STATE_TYPE], ch[ros2.CYCLE_TYPE]
            js_enc, cyc_enc = enc[ros2.JOINT_STATE_TYPE], enc[ros2.CYCLE_TYPE]
            while q:
                row = q.popleft()
                if row and row[0] == "event":
                    ns, ev = ros2.event(row[1], row[2], t0, WARN)
                    w.add_message(ch[ros2.EVENT_TYPE], ns,
                                  enc[ros2.EVENT_TYPE](ev), ns)
                    continue
                ns, js, cyc = lay.messages(row, t0)
                w.add_message(js_ch, ns, js_enc(js), ns, sequence=self.written)
                w.add_message(cyc_ch, ns, cyc_enc(cyc), ns, sequence=self.written)
                self.written += 1
                n += 1
            if n:
                w.flush()  # closes the chunk: everything so far survives a kill
                self.chunks += 1
                if self.fsync:
                    os.fsync(self._file.fileno())
        except Exception as e:  # noqa: BLE001 - a full disk must not stop the joint's loop
            self.error = f"{type(e).__name__}: {e}"

    def close(self) -> dict:
        """Write what is queued, finish the file (summary and index); returns counters."""
        self._stop.set()
        self._thread.join()
        try:
            self._w.finish()
        except Exception as e:  # noqa: BLE001
            self.error = self.error or f"{type(e).__name__}: {e}"
        self._file.close()
        if not self.published:  # the run never started: the previous log stays as it was
            with contextlib.suppress(OSError):
                self._tmp.unlink()
        return self.stats()

    def stats(self) -> dict:
        return {"path": str(self.path) if self.published else None,
                "rows_written": self.written, "rows_dropped": self.dropped,
                "chunks": self.chunks, "error": self.error}


class _Collect:
    """What the reader gathers, record by record (ROS 2 form, or the legacy JSON form)."""

    def __init__(self) -> None:
        self.schemas: dict[int, tuple[str, bytes]] = {}
        self.topic_of: dict[int, str] = {}
        self.decode = ros2.decoders()
        self.js: dict[int, Any] = {}
        self.cyc: dict[int, Any] = {}
        self.events: list[dict] = []
        self.legacy_rows: list[dict] = []
        self.legacy_fields: tuple[str, ...] | None = None
        self.meta: dict = {}
        self.start_ns = 0

    def channel(self, rec) -> None:
        self.topic_of[rec.id] = rec.topic
        if rec.topic == LEGACY_TOPIC:
            props = json.loads(self.schemas[rec.schema_id][1])["properties"]
            self.legacy_fields = tuple(props)

    def message(self, rec) -> None:
        topic = self.topic_of.get(rec.channel_id)
        if topic == ros2.JOINT_STATE_TOPIC:
            self.js[rec.sequence] = self.decode[ros2.JOINT_STATE_TYPE](rec.data)
        elif topic == ros2.CYCLE_TOPIC:
            self.cyc[rec.sequence] = self.decode[ros2.CYCLE_TYPE](rec.data)
        elif topic == ros2.EVENT_TOPIC:
            m: Any = self.decode[ros2.EVENT_TYPE](rec.data)
            t = (ros2.stamp_ns(m.stamp) - self.start_ns) * 1e-9
            self.events.append({"t": round(t, 9), "text": m.msg})
        elif topic == LEGACY_TOPIC:
            self.legacy_rows.append(json.loads(rec.data))
        elif topic == LEGACY_EVENT_TOPIC:
            self.events.append(json.loads(rec.data))

    @property
    def found(self) -> bool:
        return bool(self.js or self.legacy_rows or ros2.JOINT_STATE_TOPIC in
                    self.topic_of.values() or self.legacy_fields is not None)

    def columns(self) -> tuple[dict[str, np.ndarray], dict[str, str], int]:
        """Columns, their units and the row count."""
        if self.legacy_fields is not None:
            fields = self.legacy_fields
            cols = {f: np.array([np.nan if r.get(f) is None else r[f]
                                 for r in self.legacy_rows], dtype=float) for f in fields}
            return cols, {f: HW_UNITS.get(f, "") for f in fields}, len(self.legacy_rows)
        seqs = sorted(set(self.js) & set(self.cyc))
        joints = self.meta.get("joints")
        if seqs:
            joints = list(self.js[seqs[0]].name)
        lay = Layout(tuple(joints or ("joint",)))
        rows = np.array([lay.row(self.js[s], self.cyc[s]) for s in seqs], dtype=float)
        rows = rows.reshape(len(seqs), len(lay.columns))
        cols = {c: rows[:, i].copy() for i, c in enumerate(lay.columns)}
        return cols, {c: lay.unit(c) for c in lay.columns}, len(seqs)


def _checked_meta(raw: dict, name: str) -> dict:
    """The jointlab metadata record, each value JSON; ``start_time_ns`` an integer and
    ``joints`` a list of names where given; JointlabError naming the field otherwise."""
    try:
        meta = {str(k): json.loads(v) for k, v in raw.items()}
    except (ValueError, TypeError, RecursionError) as e:
        raise JointlabError(f"{name}: its jointlab metadata is not JSON ({str(e)[:80]})") \
            from None
    st = meta.get("start_time_ns", 0)
    if type(st) is not int or not 0 <= st < 1 << 63:
        raise JointlabError(f"{name}: metadata start_time_ns={str(st)[:40]!r} is not a time "
                            f"in ns (an integer in [0, 2^63))")
    joints = meta.get("joints")
    if joints is not None and (not isinstance(joints, list) or not joints or
                               not all(isinstance(j, str) for j in joints)):
        raise JointlabError(f"{name}: metadata joints={str(joints)[:40]!r} is not a list of "
                            f"joint names")
    return meta


def read_mcap(path: str | Path) -> tuple[Log, dict]:
    """The cycles in an MCAP log as a ``Log``, and info: ``complete`` (False if the file was
    cut off; rows then end at its last complete chunk), ``rows``, ``events``.

    Raises JointlabError for a missing file or one that is not a jointlab MCAP log.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import CRCValidationError, StreamReader
    from zstandard import ZstdError

    path = check_input(path, "log file")
    c = _Collect()
    complete = False
    with path.open("rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=1 << 28)
        try:
            for rec in reader.records:
                if isinstance(rec, Message):
                    c.message(rec)
                elif isinstance(rec, Schema):
                    c.schemas[rec.id] = (rec.name, rec.data)
                elif isinstance(rec, Channel):
                    c.channel(rec)
                elif isinstance(rec, Metadata) and rec.name == "jointlab":
                    c.meta = _checked_meta(rec.metadata, path.name)
                    c.start_ns = c.meta.get("start_time_ns", 0)
                elif isinstance(rec, Footer):
                    complete = True
        except (McapError, CRCValidationError, EOFError, ValueError, KeyError, OSError,
                struct.error, ZstdError, IndexError) as e:
            if not c.found:
                raise JointlabError(f"{path.name}: not a readable jointlab MCAP log ({e})") \
                    from None
    if not c.found:
        raise JointlabError(f"{path.name}: no {ros2.JOINT_STATE_TOPIC} channel: not a "
                            "jointlab hardware log")
    try:
        cols, units, n = c.columns()
    except (TypeError, ValueError, AttributeError, KeyError, IndexError) as e:
        raise JointlabError(f"{path.name}: malformed rows or schema in this jointlab log "
                            f"({type(e).__name__}: {str(e)[:120]})") from None
    meta = dict(c.meta)
    meta["units"] = units
    meta["events"] = c.events
    return Log(cols, meta), {"complete": complete, "rows": n, "events": c.events}


def export_csv(mcap_path: str | Path, csv_path: str | Path) -> tuple[Path, dict]:
    """Convert an MCAP log (possibly cut off) to a jointlab CSV; returns (path, info).
    Refuses a ``csv_path`` that is the MCAP file itself."""
    check_output_file(csv_path, "csv file", inputs=[mcap_path])
    log, info = read_mcap(mcap_path)
    return log.to_csv(csv_path), info
