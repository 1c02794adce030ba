"""Over UDP against serve-sim on loopback: hyd-step matches simulation; a wrong key moves
nothing; bad packets on the wire are all counted and change nothing."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from test_hw_util import (
    LOCKSTEP,
    STEP_KEYS,
    close_enough,
    hyd_step,
    start_server,
    stop_server,
    timing_stop,
)

from jointlab.errors import JointlabError
from jointlab.experiments import run_experiment
from jointlab.hw.faults import garbage_packet
from jointlab.hw.loop import LoopConfig, run_loop
from jointlab.hw.protocol import CMD, MEAS, RESET, Encoder
from jointlab.hw.runner import run_case
from jointlab.hw.safety import SafetyLimits, SafetyMonitor
from jointlab.hw.udp import UdpDriver, parse_udp_url

KEY = b"k" * 32


def test_hyd_step_over_udp_within_5_percent_of_simulation(server):
    """The claim holds for a loop that meets its deadlines: an attempt counts if it skipped
    at most 1 % of its cycles (this VM is shared; stalls of several ms happen under load, and
    then the joint genuinely runs on a held command). Up to three attempts; the first that
    counts must match simulation within 5 %. Every attempt must keep the paper's t90 band."""
    exp, p, cases = hyd_step()
    sim = run_experiment("hyd-step").metrics
    keys = [f"{k}_{lab}" for k in STEP_KEYS for lab in ("up", "down")]
    skipped = []
    for _attempt in range(3):
        logs, skip = {}, 0
        stopped = None
        for case in cases:
            res = run_case(case, UdpDriver("127.0.0.1", server))
            if res.stopped:  # on the real-time clock: only the machine's timing stops it
                assert timing_stop(res.reason), res.reason
                stopped = res.reason
                break
            logs[case.label] = res.log
            skip = max(skip, res.skipped / (res.cycles + res.skipped))
        if stopped is not None:
            skipped.append(("stopped", stopped))
            continue
        ours = exp.metrics(p, logs)
        assert 0.085 <= ours["t90_s"] <= 0.125  # the paper's claim, whatever the load
        bad = {k: (ours[k], sim[k]) for k in keys if not close_enough(k, ours[k], sim[k])}
        skipped.append((round(skip, 4), bad))
        if skip <= 0.01:
            assert not bad, f"UDP vs simulation (ours, sim): {bad}"
            return
    pytest.skip(f"machine overloaded: (skipped cycle fraction, metrics off by > 5 %) per "
                f"attempt: {skipped} (need <= 1 % skipped; the same run on the lockstep clock "
                f"is test_hyd_step_over_udp_on_the_lockstep_clock_matches_simulation)")


def test_hyd_step_over_udp_on_the_lockstep_clock_matches_simulation():
    """The robot path's logic, whatever the load: both cases of hyd-step over loopback UDP
    on the lockstep clock, every cycle run, every metric within 5 % of the simulation (the
    paper's t90 band too). No attempt is discarded, nothing is skipped."""
    exp, p, cases = hyd_step()
    sim = run_experiment("hyd-step").metrics
    proc, port = start_server(clock="lockstep")
    logs = {}
    try:
        for case in cases:
            res = run_case(case, UdpDriver("127.0.0.1", port), realtime=LOCKSTEP)
            assert not res.stopped, res.reason
            assert res.skipped == 0 and res.cycles == round(case.duration / case.plant.dt)
            logs[case.label] = res.log
    finally:
        stats = stop_server(proc)
    assert stats["catch_up_steps"] == 0 and stats["clock"] == "lockstep"
    ours = exp.metrics(p, logs)
    assert 0.085 <= ours["t90_s"] <= 0.125
    keys = [f"{k}_{lab}" for k in STEP_KEYS for lab in ("up", "down")]
    bad = {k: (ours[k], sim[k]) for k in keys if not close_enough(k, ours[k], sim[k])}
    assert not bad, f"UDP (lockstep) vs simulation (ours, sim): {bad}"


def test_parse_url_errors():
    assert parse_udp_url("udp://127.0.0.1:9870") == ("127.0.0.1", 9870)
    for bad in ("tcp://a:1", "udp://a", "udp://:5", "udp://a:0", "udp://a:x"):
        with pytest.raises(JointlabError, match="udp://HOST:PORT"):
            parse_udp_url(bad)


def test_packets_signed_with_another_key_move_nothing(tmp_path):
    (tmp_path / "right.key").write_bytes(b"r" * 32)
    proc, port = start_server(key_file=tmp_path / "right.key")
    try:
        drv = UdpDriver("127.0.0.1", port, key=b"w" * 32)
        with pytest.raises(JointlabError, match="no answer from the joint"):
            drv.start(None, timeout_s=0.3)
        for u in (1e4, -1e4, 3e4):
            drv.write(u)
        drv.close()
        good = UdpDriver("127.0.0.1", port, key=b"r" * 32)
        good.start(None, timeout_s=2.0)  # the right key is answered
        good.stop()
        good.close()
        time.sleep(0.05)
    finally:
        stats = stop_server(proc)
    pk = stats["packets"]
    assert pk["unauthenticated"] >= 4 and stats["commands_applied"] == 0
    assert pk["accepted"] >= 2 and pk["received"] == pk["accepted"] + stats["dropped"]
    assert stats["resets"] == 0 and stats["stopped"]


def _fuzzed_step(case, seed: int):
    """One hyd-step 'up' run over UDP while random and mutated packets go to the server and
    to the client; returns (result, client stats, server stats, datagrams sent to each)."""
    import socket

    proc, server = start_server(clock="lockstep")  # the counts, not the machine's timing
    drv = UdpDriver("127.0.0.1", server)
    fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    old = Encoder(first_seq=1)  # ancient sequence numbers: even unmutated copies are stale
    pool = [old.encode(CMD, (5e4, 0)), old.encode(RESET, (1.0, 0.0, 0.0, 1)),
            old.encode(MEAS, (1.0, 1.0, 1.0, 1.0, 1.0, 1, 1))]
    sent = {"server": 0, "client": 0}
    done = threading.Event()
    rng = np.random.default_rng(seed)
    targets = {"server": ("127.0.0.1", server), "client": drv.local_address}

    def blast():
        time.sleep(0.1)
        while not done.is_set():
            for name, addr in targets.items():
                for i in range(10):
                    fuzz.sendto(garbage_packet(rng, pool[i % 3] if i % 3 else None), addr)
                    sent[name] += 1
            time.sleep(0.002)

    mon = SafetyMonitor(case.controller, drv, SafetyLimits.for_plant(case.plant))
    th = threading.Thread(target=blast, daemon=True)
    th.start()
    try:
        res = run_loop(drv, mon, case.reference, case.duration, case.x0,
                       LoopConfig(period_s=case.plant.dt, lockstep=True))
    finally:
        done.set()
        th.join()
        time.sleep(0.05)
        drv.read()  # count what is still queued
        cstats = drv.stats()
        drv.close()
        fuzz.close()
        sstats = stop_server(proc)
    return res, cstats, sstats, sent


def test_bad_packets_on_the_wire_are_counted_and_change_nothing():
    """While hyd-step runs over UDP, random and mutated packets go to the server and to the
    client: every one is counted as dropped, the server acts on the client's packets only,
    and the step is the same as in simulation. Every attempt checks the counts; the step is
    compared (within 5 %) on the first attempt whose timing was clean: at most 1 % of the
    client's cycles skipped and of the server's plant periods stepped late. Under heavy load
    both genuinely change the step (the joint runs on a held command), so that comparison
    is only skipped, with the numbers, after three unclean attempts."""
    exp, p, cases = hyd_step()
    sim = run_experiment("hyd-step").metrics
    timing = []
    for attempt in range(3):
        res, cstats, sstats, sent = _fuzzed_step(cases[0], seed=3 + attempt)
        # a stall of the loaded machine longer than a watchdog rightly stops the joint: the
        # client's own (it skipped cycles), or the server's, which then tells its owner
        # (protocol v2) before the client's watchdog would
        why = res.reason or ""
        stall = (why.startswith("watchdog") and res.skipped > 0) or (
            why.startswith("the joint reports its safe stop") and sstats["watchdog_trips"] > 0)
        assert not res.stopped or stall, (res.reason, res.skipped, sstats["watchdog_trips"])
        assert sstats["dropped"] == sent["server"]
        assert sstats["packets"]["accepted"] == cstats["sent"]
        assert cstats["dropped"] == sent["client"]
        if res.stopped:
            timing.append(res.reason)
            continue
        assert min(sent["server"], sent["client"], cstats["sent"]) > 1000
        late = (res.skipped / (res.cycles + res.skipped),
                sstats["catch_up_steps"] / sstats["plant_steps"])
        ours = exp.metrics(p, {"up": res.log, "down": res.log})
        bad = {k: (ours[f"{k}_up"], sim[f"{k}_up"]) for k in STEP_KEYS
               if not close_enough(k, ours[f"{k}_up"], sim[f"{k}_up"])}
        timing.append((tuple(round(x, 4) for x in late), bad))
        if max(late) <= 0.01:
            assert not bad, f"fuzzed UDP vs simulation (ours, sim): {bad}"
            return
    pytest.skip(f"machine overloaded, step not compared (counts were): (skipped cycle "
                f"fraction, late server periods fraction), metrics off by > 5 % per attempt: "
                f"{timing}")


def test_100k_bad_datagrams_over_udp_to_server_and_client(tmp_path):
    """100,000 datagrams each to a keyed serve-sim and to a keyed client socket: random bytes,
    mutated packets, and well-formed packets signed with another key. None is acted on, every
    one is counted. (Sent in bursts of 50 a millisecond; the receive buffers hold thousands.)"""
    import socket

    (tmp_path / "k").write_bytes(KEY)
    proc, port = start_server(key_file=tmp_path / "k")
    drv = UdpDriver("127.0.0.1", port, key=KEY)  # not started: its socket and filter only
    fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    wrong = Encoder(b"w" * 32)
    old = Encoder(KEY, first_seq=1)
    pool = [old.encode(CMD, (5e4, 0)), old.encode(MEAS, (1.0, 1.0, 1.0, 1.0, 1.0, 1, 1))]
    rng = np.random.default_rng(4)
    n = 100_000

    def bad(i: int, ptype: int) -> bytes:
        if i % 3 == 0:
            return wrong.encode(ptype, (1e4, 0) if ptype == CMD else (1.0,) * 5 + (0, 0))
        return garbage_packet(rng, pool[i % 2] if i % 3 == 1 else None)

    try:
        for start in range(0, n, 50):
            for i in range(start, min(start + 50, n)):
                fuzz.sendto(bad(i, CMD), ("127.0.0.1", port))
                fuzz.sendto(bad(i, MEAS), drv.local_address)
            assert drv.read() is None
            time.sleep(0.001)
        time.sleep(0.1)
        assert drv.read() is None
        cstats = drv.stats()
    finally:
        drv.close()
        stats = stop_server(proc)
    assert cstats["packets"]["received"] == n and cstats["dropped"] == n
    assert cstats["packets"]["accepted"] == 0
    pk = stats["packets"]
    assert pk["received"] == n and stats["dropped"] == n and pk["accepted"] == 0
    # (signed with another key, of no open session: dropped before any hashing)
    assert pk["unauthenticated"] + pk["wrong_session"] >= n // 3
    assert stats["commands_applied"] == 0 and stats["resets"] == 0 and stats["stopped"]
