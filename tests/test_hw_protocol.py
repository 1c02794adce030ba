"""The joint protocol: round trips, sessions, strictly newer sequence numbers, and 100,000 bad
packets to the server's and the client's packet handlers: no crash, nothing acted on, all
counted."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from jointlab.errors import JointlabError
from jointlab.hw.faults import garbage_packet
from jointlab.hw.protocol import (
    ARM,
    CHALLENGE,
    CMD,
    DROP_REASONS,
    END_UNKNOWN,
    HELLO,
    MEAS,
    RESET,
    STOP,
    VERSION,
    Encoder,
    PacketFilter,
    load_key,
    packet_size,
)
from jointlab.hw.server import JointServer
from jointlab.hw.server_session import check_bind_address
from jointlab.plants import make_plant

KEY = b"k" * 32


@pytest.mark.parametrize("key", [None, KEY])
def test_round_trip_and_sizes(key):
    enc, flt = Encoder(key, session=3), PacketFilter((MEAS, CMD), key, session=3)
    pkt = enc.encode(MEAS, (0.5, -1.0, 12.5, 3.0, 40.0, 7, 9))
    assert len(pkt) == packet_size(MEAS, key is not None) == 32 + 56 + 4 + (32 if key else 0)
    got = flt.accept(pkt)
    assert got.ptype == MEAS and got.values == (0.5, -1.0, 12.5, 3.0, 40.0, 7, 9)
    assert got.seq == enc.seq and flt.counts["accepted"] == 1


class Client:
    """A controller's end for handshakes with an in-process JointServer: a loopback socket
    (the server's replies go to it) and an encoder."""

    def __init__(self, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(1.0)
        self.addr = self.sock.getsockname()
        self.enc = Encoder(key)
        self.flt = PacketFilter((CHALLENGE, MEAS, 8), key, pass_nonfinite=True)
        self.nonce = 12345

    def recv(self):
        return self.flt.accept(self.sock.recv(512))

    def open(self, server: JointServer, ptype: int = RESET, flags: int = 0x04) -> bytes:
        """HELLO, CHALLENGE, then the RESET / ARM that opens the session (returned)."""
        self.flt.begin(self.nonce)
        assert not server.handle(self.enc.encode(HELLO, session=self.nonce), self.addr)
        got = self.recv()
        assert got.ptype == CHALLENGE and got.session == self.nonce
        self.enc.session = got.values[0]
        self.flt.begin(got.values[0])
        vals = (0.5, 0.0, 0.0, self.nonce) if ptype == RESET else (self.nonce,)
        pkt = self.enc.encode(ptype, vals, flags)
        assert server.handle(pkt, self.addr)
        return pkt

    def close(self) -> None:
        self.sock.close()


def test_a_session_opens_only_with_an_offered_id():
    server = JointServer(make_plant("hydraulic-paper"))
    c = Client()
    try:
        # a RESET naming an id the server never offered moves nothing
        forged = Encoder(session=987654321).encode(RESET, (0.5, 0.0, 0.0, c.nonce), 0x04)
        assert not server.handle(forged, c.addr) and server.stopped and server.resets == 0
        assert not server.handle(Encoder(session=987654321).encode(CMD, (1.0, 0)), c.addr)
        assert server.filter.counts["wrong_session"] == 1
        # ... and its sender is told that this server does not know that session
        c.flt.begin(987654321)
        assert c.recv().values == (END_UNKNOWN,)
        opened = c.open(server)
        assert not server.stopped and server.resets == 1 and server.peer == c.addr
        assert server.handle(c.enc.encode(CMD, (7.0, 0)), c.addr) and server.u == 7.0
        # the packet that opened it, again, is a copy: nothing happens
        assert not server.handle(opened, c.addr) and server.resets == 1
        # another client's handshake is refused while the session is live
        other = Client()
        other.nonce = 777
        other.flt.begin(other.nonce)
        server.handle(other.enc.encode(HELLO, session=other.nonce), other.addr)
        other.enc.session = other.recv().values[0]
        other.flt.begin(other.enc.session)
        assert not server.handle(other.enc.encode(ARM, (other.nonce,)), other.addr)
        assert other.recv().values == (1,) and server.refused == 1 and server.u == 7.0
        other.close()
    finally:
        c.close()
        server.close()


def test_the_owner_opening_again_replaces_its_session():
    """The owner's own address asking afresh (its first measurement was slow) is not a
    second controller: its new session replaces the old one, which is then void."""
    server = JointServer(make_plant("hydraulic-paper"))
    c = Client()
    try:
        c.open(server)
        old = c.enc.session
        assert server.handle(c.enc.encode(CMD, (7.0, 0)), c.addr)
        c.open(server)
        assert server.session == c.enc.session != old and server.refused == 0
        assert server.resets == 2 and server.takeovers == 0
        # the old session's commands are of no session now: not applied
        stale = Encoder(session=old, first_seq=10_000).encode(CMD, (9.0, 0))
        assert not server.handle(stale, c.addr) and server.u != 9.0
    finally:
        c.close()
        server.close()


def test_only_strictly_newer_sequence_numbers():
    enc, flt = Encoder(first_seq=100, session=9), PacketFilter((CMD,), session=9)
    a, b = enc.encode(CMD, (1.0, 0)), enc.encode(CMD, (2.0, 0))
    assert flt.accept(b).values[0] == 2.0
    assert flt.accept(a) is None and flt.accept(b) is None  # older, and a replay
    assert flt.counts["stale"] == 2
    assert PacketFilter((CMD,)).accept(Encoder().encode(CMD, (1.0, 0))) is None  # session 0
    flt.begin(5)  # a new session counts afresh, and only its own packets
    assert flt.accept(a) is None and flt.counts["wrong_session"] == 1
    assert flt.accept(Encoder(first_seq=1, session=5).encode(CMD, (3.0, 0))).values[0] == 3.0


def test_other_protocol_versions_are_counted_apart():
    flt = PacketFilter((CMD,))
    pkt = bytearray(Encoder().encode(CMD, (1.0, 0)))
    pkt[2] = VERSION - 1
    assert flt.accept(bytes(pkt)) is None
    assert flt.counts["version"] == 1 and flt.seen_version == VERSION - 1


def test_wrong_key_missing_key_and_unexpected_signature_are_unauthenticated():
    other = Encoder(b"x" * 32, session=3)
    flt = PacketFilter((CMD,), KEY, session=3)
    assert flt.accept(other.encode(CMD, (1.0, 0))) is None
    assert flt.accept(Encoder(None, session=3).encode(CMD, (1.0, 0))) is None  # unsigned
    assert flt.counts["unauthenticated"] == 2 and flt.counts["accepted"] == 0
    signed = Encoder(KEY, session=3).encode(CMD, (1.0, 0))
    assert PacketFilter((CMD,), None, session=3).accept(signed) is None


def test_nonfinite_values_counted_dropped_or_passed_on():
    enc = Encoder(session=3)
    drop, keep = PacketFilter((CMD,), session=3), PacketFilter((CMD,), pass_nonfinite=True,
                                                             session=3)
    pkt = enc.encode(CMD, (math.nan, 0))
    assert drop.accept(pkt) is None and drop.counts["nonfinite"] == 1
    got = keep.accept(pkt)
    assert math.isnan(got.values[0]) and keep.counts["nonfinite"] == 1
    assert keep.dropped() == 0


def test_load_key_errors(tmp_path):
    with pytest.raises(JointlabError, match="does not exist"):
        load_key(tmp_path / "none")
    (tmp_path / "short").write_bytes(b"abc\n")
    with pytest.raises(JointlabError, match="at least 16"):
        load_key(tmp_path / "short")
    (tmp_path / "k").write_bytes(b"  " + KEY + b"\n")
    assert load_key(tmp_path / "k") == KEY


def test_bind_refuses_non_loopback_without_key():
    assert check_bind_address("127.0.0.1", None) == "127.0.0.1"
    with pytest.raises(JointlabError, match="needs --key-file"):
        check_bind_address("0.0.0.0", None)
    assert check_bind_address("0.0.0.0", KEY) == "0.0.0.0"


def _bad_packets(rng, n, valid, n_seen):
    """n random or mutated packets (none acceptable) from a pool of valid ones; only the
    first ``n_seen`` (already delivered) are also replayed as they are."""
    for i in range(n):
        j = i % len(valid)
        yield garbage_packet(rng, valid[j] if i % 4 else None, replay=j < n_seen)


@pytest.mark.parametrize("key", [None, KEY])
def test_100k_bad_packets_to_the_server_move_nothing(key):
    server = JointServer(make_plant("hydraulic-paper"), key=key)
    c = Client(key)
    try:
        opened = c.open(server)
        client = c.enc
        good = [opened, client.encode(CMD, (123.0, 0))]
        assert server.handle(good[1], c.addr)
        assert server.u == 123.0 and not server.stopped
        valid = good + [client.encode(t, v) for t, v in
                        ((CMD, (999.0, 0)), (STOP, ()), (ARM, (c.nonce,)),
                         (RESET, (9.0, 9.0, 9.0, c.nonce)))]
        # the last four are newer than anything accepted: mutated copies must still fail
        rng = np.random.default_rng(1)
        before = dict(server.filter.counts)
        n = 100_000
        acted = sum(server.handle(p, ("127.0.0.1", 2)) for p in _bad_packets(rng, n, valid, 2))
        cnt = server.filter.counts
        assert acted == 0 and cnt["accepted"] == before["accepted"]
        assert cnt["received"] - before["received"] == n
        assert sum(cnt[r] - before[r] for r in DROP_REASONS) == n  # every one counted
        assert server.u == 123.0 and not server.stopped and server.resets == 1
        assert server.peer == c.addr  # not redirected either
        # a packet signed with another key moves nothing
        if key is not None:
            assert not server.handle(Encoder(b"y" * 32).encode(CMD, (5.0, 0)), None)
            assert server.u == 123.0
    finally:
        c.close()
        server.close()


def test_100k_bad_packets_to_the_client_are_dropped_and_counted():
    from jointlab.hw.udp import UdpDriver

    drv = UdpDriver("127.0.0.1", 9, key=KEY)  # never started: only its filter is exercised
    try:
        session = 424242
        drv.filter.begin(session)  # as if the joint had opened this session
        srv = Encoder(KEY, session=session)
        valid = [srv.encode(MEAS, (0.1 * i, 0.0, 1.0, 0.001 * i, 0.0, 1, 0))
                 for i in range(8)]
        flt = drv.filter
        # a measurement of another session (an earlier one, say) is not accepted
        assert flt.accept(Encoder(KEY, session=session + 2).encode(MEAS, (0.0,) * 5 + (1, 0))
                          ) is None
        assert flt.counts["wrong_session"] == 1
        assert flt.accept(valid[-1]) is not None
        rng = np.random.default_rng(2)
        n = 100_000
        got = [flt.accept(p) for p in _bad_packets(rng, n, valid, len(valid))]
        assert not any(got)
        assert flt.counts["accepted"] == 1 and flt.dropped() == n + 1
    finally:
        drv.close()
