"""The joint protocol: small fixed-layout binary packets over UDP, bound to a session.

Every packet is ``header | payload | crc32 [| hmac]``, little endian, fixed length per type:

* header ``<2sBBB3xQQQ`` (32 bytes): magic ``b"JL"``, version (2), type, flags, 3 pad bytes,
  session (u64), sequence number (u64), sender timestamp (u64, ns on the sender's clock);
* payload, by type (all floats are IEEE doubles in SI units):

  - ``MEAS`` (joint -> controller) ``<5dQQ``: theta [rad], theta_dot [rad/s], tau [N m],
    plant time [s], applied command [command units], the sequence number of the last command
    applied, and that command's sender timestamp [ns] (echoed, for the round trip time);
  - ``CMD`` (controller -> joint) ``<dQ``: u [command units], the sequence number of the
    measurement it was computed from;
  - ``HELLO`` (controller -> joint): no payload; the header's session field carries a fresh
    random client nonce;
  - ``CHALLENGE`` (joint -> controller) ``<Q16s16s96s``: the session id the joint offers
    (header session: the client nonce it answers), then what the joint is
    (``jointlab.hw.identity``): the digest of its family, command unit, joint names and
    families, the digest of its model (zeros: none known) and a label (UTF-8, NUL padded);
  - ``RESET`` (controller -> simulated joint) ``<3dQ``: theta [rad], theta_dot [rad/s], tau
    [N m], the client nonce; with flag ``F_HOLD`` tau is ignored and the joint starts holding
    its weight; ``ARM`` ``<Q``: the client nonce (a real joint: release its safe stop). Both
    open a session (header session: the offered id); flag ``F_TAKEOVER`` takes the joint
    from a live session of another controller;
  - ``STOP`` (controller -> joint): no payload: latch the joint's safe stop;
  - ``END`` (joint -> controller) ``<Q``: a reason code (``END_TEXT``): the joint refused or
    ended this session.

  - a limb's packets (``LMEAS``, ``LCMD``, ``LRESET``, ``LCHALLENGE``: all of its N joints in
    one packet; their layouts depend on N, see ``limb_payloads``); a receiver built for N
    joints (``PacketFilter(..., joints=N)``) accepts them; the one-joint layouts are unchanged.

* ``crc32`` (u32, zlib) over header and payload;
* with a key, HMAC-SHA256 (32 bytes) over everything before it, and flag ``F_AUTH`` set.

Sessions: the server offers a session id that it derives from a secret drawn at its start,
the client's address and nonce, a counter of sessions opened and a 1 s time slot. A session
opens only with a ``RESET`` / ``ARM`` that carries an id the server offered (so a packet
recorded in an earlier session, or before a restart, names an id the server no longer
offers), and every later packet of the session carries its id (covered by the CRC and the
HMAC). A receiver (``PacketFilter``) accepts a packet only if its length, magic, version,
type, session, CRC and (with a key) HMAC are right and its sequence number is strictly newer
than the last one accepted in this session; everything else is dropped and counted by
reason. Nothing is unpickled or evaluated: packets are ``struct.unpack`` of fixed layouts.
"""

from __future__ import annotations

import hmac
import math
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

from jointlab.errors import JointlabError

MAGIC = b"JL"
#: protocol version: 2 added the session field to the header (and HELLO / CHALLENGE / END);
#: 3 added the joint's identity to CHALLENGE / LCHALLENGE (a client refuses another joint)
VERSION = 3

MEAS, CMD, RESET, STOP, ARM, HELLO, CHALLENGE, END = 1, 2, 3, 4, 5, 6, 7, 8
#: a limb's packets (all of its N joints in one packet; ``limb_payloads``)
LMEAS, LCMD, LRESET, LCHALLENGE = 9, 10, 11, 12
TYPE_NAMES = {MEAS: "MEAS", CMD: "CMD", RESET: "RESET", STOP: "STOP", ARM: "ARM",
              HELLO: "HELLO", CHALLENGE: "CHALLENGE", END: "END", LMEAS: "LMEAS",
              LCMD: "LCMD", LRESET: "LRESET", LCHALLENGE: "LCHALLENGE"}

#: flags
F_AUTH = 0x01      # an HMAC-SHA256 follows the CRC
F_STOPPED = 0x02   # MEAS: the joint is in its safe stop
F_HOLD = 0x04      # RESET: start holding the limb's weight (tau ignored)
F_TAKEOVER = 0x08  # RESET / ARM: take the joint over from another controller's live session

#: END reason codes and what they mean to the controller
END_BUSY, END_TAKEN_OVER, END_SHUTDOWN, END_UNKNOWN, END_REPLACED, END_BAD_START = \
    1, 2, 3, 4, 5, 6
END_BAD_CASE = 7
END_TEXT = {
    END_BUSY: "the joint is in use by another controller (a live session); not taking it "
              "over (--take-over does, and stops the other controller)",
    END_TAKEN_OVER: "the joint was taken over by another controller (--take-over)",
    END_SHUTDOWN: "the joint server shut down",
    END_UNKNOWN: "the joint server does not know this session (it was restarted): nothing "
                 "of this session is applied any more",
    END_REPLACED: "this session ended: another controller has opened a session since",
    END_BAD_START: "the joint refused its start state (non-finite, or beyond |theta| 1e3 "
                   "rad, |theta_dot| 1e3 rad/s, |tau| 1e7 N m)",
    END_BAD_CASE: "the limb server has no such case (serve-sim --experiment must name the "
                  "experiment this run runs, with the same --set values)",
}

HEADER = struct.Struct("<2sBBB3xQQQ")
VERSION_AT = struct.Struct("<2sB")  # magic and version: the same in every version
PAYLOAD = {MEAS: struct.Struct("<5dQQ"), CMD: struct.Struct("<dQ"),
           RESET: struct.Struct("<3dQ"), STOP: struct.Struct(""), ARM: struct.Struct("<Q"),
           HELLO: struct.Struct(""), CHALLENGE: struct.Struct("<Q16s16s96s"),
           END: struct.Struct("<Q")}
CRC = struct.Struct("<I")
HMAC_LEN = 32
#: how many float fields each type's payload starts with (checked for finiteness)
N_FLOATS = {MEAS: 5, CMD: 1, RESET: 3, STOP: 0, ARM: 0, HELLO: 0, CHALLENGE: 0, END: 0}
MAX_PACKET = 256
MASK64 = (1 << 64) - 1
#: the most joints a limb packet carries
MAX_JOINTS = 64
#: the float fields of a limb measurement per joint, and its contact sensor (after them)
LIMB_MEAS_FIELDS = ("theta", "theta_dot", "tau", "applied command")
CONTACT_FIELDS = 6


def limb_payloads(n: int) -> tuple[dict[int, struct.Struct], dict[int, int]]:
    """The payload layouts (and float fields checked for finiteness) of a limb of ``n``
    joints: this module's one-joint types plus

    - ``LMEAS`` ``<{4n+1}dQQ6d``: theta [rad], theta_dot [rad/s], tau [N m], the applied
      command per joint (each n values, joint order), the plant time [s], the sequence
      number of the last command applied and its sender stamp [ns], then the joint server's
      contact sensor: force [N] and point [m] (world axes; NaN: it has none, not checked);
    - ``LCMD`` ``<{n}dQ``: u per joint [command units], the measurement's sequence number;
    - ``LRESET`` ``<{3n}dQQ``: theta, theta_dot, tau per joint, the case index (which of the
      server's scenarios, e.g. an experiment's case with its disturbance), the client nonce;
    - ``LCHALLENGE`` ``<QQ16s16s96s``: the session id offered, the number of joints served
      and the limb's identity (as ``CHALLENGE``'s).
    """
    if not 1 <= int(n) <= MAX_JOINTS:
        raise JointlabError(f"joints={n!r} is out of range; allowed [1, {MAX_JOINTS}]")
    n = int(n)
    layouts = {**PAYLOAD, LMEAS: struct.Struct(f"<{4 * n + 1}dQQ{CONTACT_FIELDS}d"),
               LCMD: struct.Struct(f"<{n}dQ"), LRESET: struct.Struct(f"<{3 * n}dQQ"),
               LCHALLENGE: struct.Struct("<QQ16s16s96s")}
    floats = {**N_FLOATS, LMEAS: 4 * n + 1, LCMD: n, LRESET: 3 * n, LCHALLENGE: 0}
    return layouts, floats


def max_packet(payload: dict[int, struct.Struct]) -> int:
    """The longest packet [bytes] of these layouts, signed."""
    return HEADER.size + max(p.size for p in payload.values()) + CRC.size + HMAC_LEN

#: drop reasons, in the order they are checked (``shed``: not even checked, see the server)
DROP_REASONS = ("malformed", "version", "wrong_type", "wrong_session", "bad_crc",
                "unauthenticated", "stale", "nonfinite", "shed")

MIN_KEY_BYTES = 16


def load_key(path: str | Path | None) -> bytes | None:
    """The HMAC key in a file (its bytes, surrounding whitespace stripped); None for no file.

    Raises JointlabError if the file is missing, a folder, unreadable or holds fewer than
    16 bytes (``/dev/null``: 0 bytes).
    """
    if path is None:
        return None
    from jointlab.files import check_input, read_error

    p = check_input(path, "--key-file")  # missing, a folder, unreadable: said as such
    try:
        with p.open("rb") as f:
            key = f.read(1 << 16).strip()  # (a device such as /dev/zero: bounded)
    except OSError as e:
        raise read_error(p, e, "--key-file") from None
    if len(key) < MIN_KEY_BYTES:
        raise JointlabError(f"--key-file {p.name!r} holds {len(key)} bytes; a key needs at "
                            f"least {MIN_KEY_BYTES}")
    return key


def packet_size(ptype: int, authenticated: bool,
                payload: dict[int, struct.Struct] | None = None) -> int:
    """Total length [bytes] of a packet of this type (``payload``: the layouts, default the
    one-joint ones)."""
    lay = PAYLOAD if payload is None else payload
    return HEADER.size + lay[ptype].size + CRC.size + (HMAC_LEN if authenticated else 0)


@dataclass(frozen=True, slots=True)
class Packet:
    """A decoded, accepted packet: type, flags, session, seq, sender stamp [ns], values."""

    ptype: int
    flags: int
    session: int
    seq: int
    stamp_ns: int
    values: tuple


class Encoder:
    """Builds packets of one session with strictly increasing sequence numbers.

    ``session`` goes into every header (0 before a session is open); the first sequence
    number is the wall clock in ns at construction (any start works: the session binds).
    """

    def __init__(self, key: bytes | None = None, first_seq: int | None = None,
                 session: int = 0, payload: dict[int, struct.Struct] | None = None) -> None:
        self.key = key
        self.payload = PAYLOAD if payload is None else payload
        self.seq = time.time_ns() if first_seq is None else int(first_seq)
        self.session = int(session)

    def encode(self, ptype: int, values: tuple = (), flags: int = 0,
               stamp_ns: int | None = None, session: int | None = None) -> bytes:
        """One packet of ``ptype`` with these payload values; takes the next sequence number.
        ``session`` overrides the encoder's for this packet (a HELLO's nonce, a reply)."""
        self.seq = (self.seq + 1) & MASK64
        if self.key is not None:
            flags |= F_AUTH
        else:
            flags &= ~F_AUTH
        stamp = time.monotonic_ns() if stamp_ns is None else stamp_ns
        sess = self.session if session is None else session
        body = HEADER.pack(MAGIC, VERSION, ptype, flags, sess & MASK64, self.seq, stamp) + \
            self.payload[ptype].pack(*values)
        pkt = body + CRC.pack(zlib.crc32(body))
        if self.key is not None:
            pkt += hmac.digest(self.key, pkt, "sha256")
        return pkt


def peek_header(data: bytes) -> tuple[int, int, int, int] | None:
    """(type, flags, session, seq) of a datagram of this version's layout, unchecked (CRC and
    HMAC not verified: use only to decide what to verify); None if it has no such header."""
    if len(data) < HEADER.size or data[:2] != MAGIC or data[2] != VERSION:
        return None
    _m, _v, ptype, flags, session, seq, _stamp = HEADER.unpack_from(data, 0)
    return ptype, flags, session, seq


class PacketFilter:
    """Accepts well-formed, authentic, strictly newer packets of the allowed types and session.

    ``session``: the session id every packet must carry (0: none is open, and no packet
    belongs to session 0), except those of ``open_types``
    (the server's handshake packets, which it checks itself); ``begin(session)`` starts a
    new session (its sequence numbers count afresh). The checks run cheapest first: length,
    magic, version, type and session before the CRC and the HMAC, so a packet of another
    session costs no hashing.

    ``accept(data)`` returns a ``Packet`` or None; ``counts`` holds ``received``, ``accepted``
    and one counter per drop reason (``DROP_REASONS``), ``last_drop`` the reason of the last
    drop and ``seen_version`` the last other protocol version seen. Every float of every
    type is checked: with ``pass_nonfinite`` a packet with a NaN or inf value is counted as
    ``nonfinite`` but still returned (the receiver stops the joint on it); otherwise it is
    dropped.
    """

    def __init__(self, allowed: tuple[int, ...], key: bytes | None = None,
                 pass_nonfinite: bool = False, session: int = 0,
                 open_types: tuple[int, ...] = (), joints: int | None = None) -> None:
        self.allowed = frozenset(allowed)
        self.open_types = frozenset(open_types)
        self.key = key
        self.pass_nonfinite = pass_nonfinite
        self.session = int(session)
        self.last_seq = -1
        self.last_drop = ""
        self.seen_version: int | None = None
        self.counts = {"received": 0, "accepted": 0, **{r: 0 for r in DROP_REASONS}}
        #: the layouts: the one-joint ones, or with ``joints`` a limb's (``limb_payloads``)
        self.payload, self.n_floats = (PAYLOAD, N_FLOATS) if joints is None else \
            limb_payloads(joints)
        self._sizes = {t: packet_size(t, key is not None, self.payload) for t in self.payload}

    def begin(self, session: int) -> None:
        """Accept packets of ``session`` from now on, sequence numbers counted afresh."""
        self.session = int(session)
        self.last_seq = -1

    def _drop(self, reason: str) -> None:
        self.counts[reason] += 1
        self.last_drop = reason

    def shed(self) -> None:
        """Count a datagram read but not examined (over the receiver's budget)."""
        self.counts["received"] += 1
        self._drop("shed")

    def authentic(self, data: bytes) -> bool:
        """CRC and (with a key) HMAC of a datagram of a known type are right (not counted)."""
        head = peek_header(data)
        if head is None or head[0] not in self.payload:
            return False
        end = HEADER.size + self.payload[head[0]].size
        want = end + CRC.size + (HMAC_LEN if self.key is not None else 0)
        if len(data) != want or bool(head[1] & F_AUTH) != (self.key is not None):
            return False
        if CRC.unpack_from(data, end)[0] != zlib.crc32(memoryview(data)[:end]):
            return False
        if self.key is None:
            return True
        mac = hmac.digest(self.key, memoryview(data)[:end + CRC.size], "sha256")
        return hmac.compare_digest(mac, data[end + CRC.size:])

    def accept(self, data: bytes) -> Packet | None:
        """The decoded packet if it is to be acted on, else None (counted)."""
        c = self.counts
        c["received"] += 1
        n = len(data)
        if n < HEADER.size + CRC.size or data[:2] != MAGIC:
            self._drop("malformed")
            return None
        version = data[2]
        if version != VERSION:
            self.seen_version = version
            self._drop("version")
            return None
        _magic, _version, ptype, flags, session, seq, stamp = HEADER.unpack_from(data, 0)
        if ptype not in self.payload or \
                n != HEADER.size + self.payload[ptype].size + CRC.size + \
                (HMAC_LEN if flags & F_AUTH else 0):
            self._drop("malformed")
            return None
        if ptype not in self.allowed:
            self._drop("wrong_type")
            return None
        if (session != self.session or not session) and ptype not in self.open_types:
            self._drop("wrong_session")  # (session 0: none is open, nothing belongs to it)
            return None
        end = HEADER.size + self.payload[ptype].size
        if CRC.unpack_from(data, end)[0] != zlib.crc32(memoryview(data)[:end]):
            self._drop("bad_crc")
            return None
        if self.key is not None:
            if not flags & F_AUTH or n != self._sizes[ptype]:
                self._drop("unauthenticated")
                return None
            mac = hmac.digest(self.key, memoryview(data)[:end + CRC.size], "sha256")
            if not hmac.compare_digest(mac, data[end + CRC.size:]):
                self._drop("unauthenticated")
                return None
        elif flags & F_AUTH:
            # signed, but we hold no key to check it with: not acted on
            self._drop("unauthenticated")
            return None
        in_session = ptype not in self.open_types
        if in_session and seq <= self.last_seq:
            self._drop("stale")
            return None
        values = self.payload[ptype].unpack_from(data, HEADER.size)
        finite = all(math.isfinite(v) for v in values[:self.n_floats[ptype]])
        if not finite:
            self._drop("nonfinite")
            if not self.pass_nonfinite:
                if in_session:
                    self.last_seq = seq
                return None
        if in_session:
            self.last_seq = seq
        c["accepted"] += 1
        return Packet(ptype, flags, session, seq, stamp, values)

    def dropped(self) -> int:
        """Packets dropped so far (all reasons; non-finite ones passed on are not drops)."""
        c = self.counts
        return sum(c[r] for r in DROP_REASONS if not (r == "nonfinite" and self.pass_nonfinite))
