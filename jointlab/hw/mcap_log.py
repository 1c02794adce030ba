"""Crash-safe run logs: a writer thread streaming cycles to MCAP, and a reader that recovers.

The loop hands each cycle's row (a tuple of floats, ``FIELDS``) to ``McapLogWriter.push``,
which only appends to a bounded deque (never blocks; a full queue drops the row and counts
it). A writer thread drains the queue every ``flush_s`` [s] (default 0.25 s), encodes the rows
as JSON messages on the topic ``/joint/cycle`` (a ``jsonschema`` channel, so Foxglove plots
every field), and closes a chunk (zstd, with its CRC) at each drain, then flushes (and by
default fsyncs) the file. A process killed at any moment leaves a file whose complete chunks
hold every cycle up to at most ``flush_s`` plus one drain before the kill (well under 1 s).

``read_mcap`` reads a file, complete or cut off, up to its last complete chunk, and returns a
``jointlab.log.Log``; ``export_csv`` writes it as CSV.
"""

from __future__ import annotations

import json
import math
import os
import struct
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from jointlab.errors import JointlabError
from jointlab.files import check_input, check_output_file
from jointlab.log import UNITS, Log

#: one row per cycle, in this order (SI units; fresh/stopped are 0 or 1; meas_time_s is the
#: sensor time of the measurement, from the driver, NaN where it gives none; u is the
#: command this cycle sent, u_applied the one the joint applied over the period that ended
#: at the row's measurement, as the driver reports it: ``Driver.held_command``, on UDP the
#: joint's own echo in its measurement)
FIELDS = ("t", "theta", "theta_dot", "tau", "tau_des", "u", "theta_ref", "theta_dot_ref",
          "tau_ff", "lateness_s", "compute_s", "fresh", "stopped", "meas_time_s", "u_applied")
HW_UNITS = {**UNITS, "lateness_s": "s", "compute_s": "s", "fresh": "0/1", "stopped": "0/1",
            "meas_time_s": "s", "u_applied": UNITS["u"]}
TOPIC = "/joint/cycle"
EVENT_TOPIC = "/joint/events"
SCHEMA_NAME = "jointlab.Cycle"


def _schema(fields: tuple[str, ...]) -> bytes:
    props = {f: {"type": ["number", "null"], "description": HW_UNITS.get(f, "")} for f in fields}
    return json.dumps({"type": "object", "title": SCHEMA_NAME, "properties": props}).encode()


_EVENT_SCHEMA = json.dumps({"type": "object", "title": "jointlab.Event", "properties": {
    "t": {"type": "number"}, "text": {"type": "string"}}}).encode()


class McapLogWriter:
    """Streams rows to ``path`` from a background thread; see the module docstring."""

    def __init__(self, path: str | Path, meta: dict | None = None,
                 fields: tuple[str, ...] = FIELDS, queue_max: int = 20000,
                 flush_s: float = 0.25, fsync: bool = True) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fields = tuple(fields)
        self.queue_max = int(queue_max)
        self.flush_s = float(flush_s)
        self.fsync = fsync
        self.dropped = 0
        self.written = 0
        self.chunks = 0
        self.error: str | None = None
        self._q: deque = deque()
        self._stop = threading.Event()
        self._file = self.path.open("wb")
        # chunks are closed by time (every drain), not by size
        self._w = Writer(self._file, chunk_size=1 << 30, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="jointlab")
        m = {k: json.dumps(v, default=str) for k, v in (meta or {}).items()}
        self._w.add_metadata("jointlab", m)
        sid = self._w.register_schema(SCHEMA_NAME, "jsonschema", _schema(self.fields))
        self._ch = self._w.register_channel(TOPIC, "json", sid)
        eid = self._w.register_schema("jointlab.Event", "jsonschema", _EVENT_SCHEMA)
        self._ev = self._w.register_channel(EVENT_TOPIC, "json", eid)
        self._t0_ns = time.time_ns()
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    # -- called from the loop: O(1), never blocks ------------------------------------------
    def push(self, row: tuple) -> bool:
        """Queue one row (``len(fields)`` floats); False (and counted) if the queue is full."""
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
            q, w, ch, fields, t0 = self._q, self._w, self._ch, self.fields, self._t0_ns
            while q:
                row = q.popleft()
                if row and row[0] == "event":
                    ns = t0 + int(row[1] * 1e9)
                    w.add_message(self._ev, ns, json.dumps({"t": row[1], "text": row[2]})
                                  .encode(), ns)
                    continue
                rec = {f: (v if math.isfinite(v) else None)
                       for f, v in zip(fields, row, strict=True)}
                ns = t0 + int(row[0] * 1e9)
                w.add_message(ch, ns, json.dumps(rec).encode(), ns, sequence=self.written)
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
        return self.stats()

    def stats(self) -> dict:
        return {"path": str(self.path), "rows_written": self.written, "rows_dropped": self.dropped,
                "chunks": self.chunks, "error": self.error}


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
    fields: tuple[str, ...] | None = None
    cycle_ch = event_ch = None
    schemas: dict[int, bytes] = {}
    rows: list[dict] = []
    events: list[dict] = []
    meta: dict = {}
    complete = False
    with path.open("rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=1 << 28)
        try:
            for rec in reader.records:
                if isinstance(rec, Message):
                    if rec.channel_id == cycle_ch:
                        rows.append(json.loads(rec.data))
                    elif rec.channel_id == event_ch:
                        events.append(json.loads(rec.data))
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec.data
                elif isinstance(rec, Channel):
                    if rec.topic == TOPIC:
                        cycle_ch = rec.id
                        props = json.loads(schemas[rec.schema_id])["properties"]
                        fields = tuple(props)
                    elif rec.topic == EVENT_TOPIC:
                        event_ch = rec.id
                elif isinstance(rec, Metadata) and rec.name == "jointlab":
                    meta = {k: json.loads(v) for k, v in rec.metadata.items()}
                elif isinstance(rec, Footer):
                    complete = True
        except (McapError, CRCValidationError, EOFError, ValueError, KeyError, OSError,
                struct.error, ZstdError) as e:
            if fields is None and not rows:
                raise JointlabError(f"{path.name}: not a readable jointlab MCAP log ({e})") \
                    from None
    if fields is None:
        raise JointlabError(f"{path.name}: no {TOPIC} channel: not a jointlab hardware log")
    cols = {f: np.array([np.nan if r.get(f) is None else r[f] for r in rows], dtype=float)
            for f in fields}
    meta = dict(meta)
    meta["units"] = {f: HW_UNITS.get(f, "") for f in fields}
    meta["events"] = events
    return Log(cols, meta), {"complete": complete, "rows": len(rows), "events": events}


def export_csv(mcap_path: str | Path, csv_path: str | Path) -> tuple[Path, dict]:
    """Convert an MCAP log (possibly cut off) to a jointlab CSV; returns (path, info).
    Refuses a ``csv_path`` that is the MCAP file itself."""
    check_output_file(csv_path, "csv file", inputs=[mcap_path])
    log, info = read_mcap(mcap_path)
    return log.to_csv(csv_path), info
