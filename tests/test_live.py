"""The live view: a WebSocket client (Foxglove protocol, loopback, bounded in time and
messages) subscribes to /joint_states of `run --robot`, a simulated `run` and `serve-sim`,
and receives joint states with plausible values; addresses and progress lines."""

from __future__ import annotations

import asyncio
import io
import json
import os
import struct
import subprocess
import time

import numpy as np
import pytest
from test_hw_util import cli

from jointlab.errors import JointlabError
from jointlab.live import Progress, check_host, parse_live, progress_wanted
from jointlab.log import Log
from jointlab.log.ros2 import JOINT_STATE_TOPIC, JOINT_STATE_TYPE, decoders, stamp_ns

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

#: the Foxglove SDK's WebSocket subprotocol (foxglove-sdk 0.30 refuses foxglove.websocket.v1)
SUBPROTOCOL = "foxglove.sdk.v1"


async def _joint_states(url: str, count: int, timeout_s: float) -> list:
    """Subscribe to /joint_states and return ``count`` decoded JointStates."""
    decode = decoders()[JOINT_STATE_TYPE]
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        chan = None
        while chan is None:
            msg = json.loads(await ws.recv())
            if msg["op"] == "advertise":
                for c in msg["channels"]:
                    if c["topic"] == JOINT_STATE_TOPIC:
                        assert c["schemaName"] == JOINT_STATE_TYPE
                        assert c["encoding"] == "cdr" and c["schemaEncoding"] == "ros2msg"
                        chan = c["id"]
        await ws.send(json.dumps({"op": "subscribe",
                                  "subscriptions": [{"id": 1, "channelId": chan}]}))
        out = []
        while len(out) < count:
            try:
                data = await ws.recv()
            except websockets.exceptions.ConnectionClosed:  # the run ended first
                return out
            if isinstance(data, bytes) and data[0] == 1:  # message data
                _, sub, log_ns = struct.unpack_from("<BIQ", data)
                m = decode(data[13:])
                assert sub == 1 and log_ns == stamp_ns(m.header.stamp)
                out.append(m)
        return out


def _receive(url: str, count: int = 30, timeout_s: float = 20.0) -> list:
    return asyncio.run(asyncio.wait_for(_joint_states(url, count, timeout_s), timeout_s))


def _start(*args: str) -> tuple[subprocess.Popen, str]:
    """A CLI process with --live 127.0.0.1:0; returns it and the live view's URL."""
    proc = subprocess.Popen(cli(*args, "--live", "127.0.0.1:0"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    t_end = time.time() + 60
    while time.time() < t_end:
        line = proc.stderr.readline()
        if line.startswith("live view: ws://"):
            return proc, line.split()[2]
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"no live view line: {proc.communicate()}")


def _end(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
    proc.communicate(timeout=30)


def test_run_robot_live_serves_joint_states_at_100_hz(tmp_path):
    proc, url = _start("run", "hyd-step", "--robot", "inproc://", "--duration", "4",
                       "--out", str(tmp_path), "--json")
    try:
        states = _receive(url, 40)
        out, err = proc.communicate(timeout=60)
    finally:
        _end(proc)
    if len(states) < 40 and proc.returncode == 1:  # as test_hw_loop: not ours to judge
        pytest.skip(f"machine overloaded: the run's safety monitor stopped it ({err.strip()})")
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["live"]["rate_hz"] == pytest.approx(100.0)
    assert summary["live"]["rows_published"] >= 40
    theta = np.array([m.position[0] for m in states])
    assert all(list(m.name) == ["hip_pitch"] for m in states)  # the joint, not the plant
    # hyd-step "up" steps the hip from 0.5 to 0.6 rad: the joint stays near that range
    assert np.all(np.isfinite(theta)) and np.all((theta > 0.3) & (theta < 0.8))
    assert np.all(np.isfinite([m.effort[0] for m in states]))
    # each 10th period of the 1 kHz loop (or the first cycle after it, if that one was
    # skipped): 10 ms apart on average
    t = np.array([stamp_ns(m.header.stamp) for m in states]) * 1e-9
    assert (t[-1] - t[0]) / (len(t) - 1) == pytest.approx(0.01, rel=0.1)


def test_simulated_run_live_plays_the_runs_log(tmp_path):
    proc, url = _start("run", "hyd-step", "--out", str(tmp_path))
    try:
        states = _receive(url, 30)
    finally:
        _end(proc)
    lg = Log.from_csv(tmp_path / "hyd-step_up.csv")
    # the first case, every 10th sample, from its start: exactly the log's values
    got = np.array([m.position[0] for m in states])
    np.testing.assert_array_equal(got, lg["theta"][: 10 * len(got): 10])
    t = (np.array([stamp_ns(m.header.stamp) for m in states]) - stamp_ns(states[0].header
                                                                          .stamp)) * 1e-9
    np.testing.assert_allclose(t, lg["t"][: 10 * len(got): 10], atol=1e-9)


def test_serve_sim_live_shows_the_joint_in_its_safe_stop():
    proc, url = _start("serve-sim", "--plant", "hydraulic-paper", "--duration", "20")
    try:
        states = _receive(url, 20)
    finally:
        _end(proc)
    theta = np.array([m.position[0] for m in states])
    assert np.all(np.isfinite(theta)) and np.all(np.abs(theta) < 3.0)
    assert np.all(np.diff([stamp_ns(m.header.stamp) for m in states]) > 0)


def test_live_addresses():
    assert parse_live("8765") == ("127.0.0.1", 8765)
    assert parse_live("localhost:0") == ("localhost", 0)
    for bad in ("", "x", "127.0.0.1:70000", "-1", "host:"):
        with pytest.raises(JointlabError, match="--live"):
            parse_live(bad)
    assert check_host("localhost") == "127.0.0.1"
    with pytest.raises(JointlabError, match="--live-allow-remote"):
        check_host("192.0.2.1")  # TEST-NET-1: not loopback
    assert check_host("192.0.2.1", allow_remote=True) == "192.0.2.1"
    r = subprocess.run(cli("run", "hyd-step", "--live", "192.0.2.1:8765"),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--live-allow-remote" in r.stderr
    assert "Traceback" not in r.stderr


def test_progress_lines_every_few_seconds_only_on_a_terminal():
    buf = io.StringIO()
    assert not progress_wanted(False, buf) and not progress_wanted(True, buf)
    p = Progress("hyd-step", ("hip",), stream=buf, every_s=0.05)
    p.begin("up", 10.0)
    p.push((2.5,) + (0.0,) * 13)
    time.sleep(0.3)
    p.close()
    lines = buf.getvalue().splitlines()
    assert p.lines == len(lines) >= 2
    assert lines[-1] == "hyd-step [up]: 2.5 / 10.0 s (25 %)"
    p.push((3.0,) + (0.0,) * 11 + (1.0, 0.0))
    assert p.line().endswith(", stopped")
