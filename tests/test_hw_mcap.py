"""MCAP run logs: round trip, a file cut anywhere reads up to its last complete chunk, a
killed client loses under a second, a full queue drops (counted) instead of blocking."""

from __future__ import annotations

import math
import signal
import subprocess
import time

import numpy as np
import pytest
from test_hw_util import cli, start_server, stop_server

from jointlab.errors import JointlabError
from jointlab.log import Log
from jointlab.log.mcap import FIELDS, McapLogWriter, export_csv, read_mcap


def _rows(n, t0=0.0):
    for k in range(n):
        t = t0 + k * 1e-3
        yield (t, math.sin(t), math.cos(t), 10.0 + k, 1.0, 2.0 * k, 0.5, 0.0, 0.0, 1e-5, 2e-6,
               1.0, 0.0, t, 2.0 * (k - 1))


def test_round_trip_with_nan_and_events(tmp_path):
    w = McapLogWriter(tmp_path / "a.mcap", {"case": "up"}, flush_s=0.05)
    rows = list(_rows(500))
    rows[7] = rows[7][:5] + (math.nan,) + rows[7][6:]
    for r in rows:
        assert w.push(r)
    w.event(0.1, "something happened")
    stats = w.close()
    assert stats["rows_written"] == 500 and stats["rows_dropped"] == 0 and stats["chunks"] >= 1
    lg, info = read_mcap(tmp_path / "a.mcap")
    assert info["complete"] and len(lg) == 500 and lg.names == list(FIELDS)
    np.testing.assert_array_equal(lg["t"], [r[0] for r in rows])
    np.testing.assert_array_equal(lg["tau"], [r[3] for r in rows])
    assert math.isnan(lg["u"][7]) and lg["u"][8] == 16.0
    assert info["events"] == [{"t": 0.1, "text": "something happened"}]
    assert lg.meta["case"] == "up" and lg.meta["units"]["lateness_s"] == "s"
    path, _ = export_csv(tmp_path / "a.mcap", tmp_path / "a.csv")
    back = Log.from_csv(path)
    np.testing.assert_array_equal(back["theta"], lg["theta"])


def test_a_file_cut_anywhere_reads_up_to_its_last_complete_chunk(tmp_path):
    w = McapLogWriter(tmp_path / "b.mcap", flush_s=10.0, fsync=False)
    sizes = []
    for i in range(6):  # six chunks of 200 rows, closed by hand to know their ends
        for r in _rows(200, t0=i * 0.2):
            w.push(r)
        w._drain()
        sizes.append((tmp_path / "b.mcap").stat().st_size)
    w.close()
    data = (tmp_path / "b.mcap").read_bytes()
    rng = np.random.default_rng(0)
    cuts = sorted(set(rng.integers(sizes[0] - 50, len(data), 40).tolist()) | set(sizes))
    for cut in cuts:
        (tmp_path / "c.mcap").write_bytes(data[:cut])
        # chunks with their message indexes inside the cut; the next chunk may be whole too
        # if the cut falls in its message index
        whole = sum(1 for s in sizes if s <= cut)
        try:
            lg, info = read_mcap(tmp_path / "c.mcap")
        except JointlabError:
            assert whole == 0  # not even the first chunk: nothing to recover
            continue
        assert len(lg) in (200 * whole, 200 * (whole + 1)), (cut, len(lg))
        np.testing.assert_allclose(lg["t"], np.arange(len(lg)) * 1e-3, atol=1e-12)
        assert info["complete"] == (cut == len(data))


def test_full_queue_drops_and_counts_instead_of_blocking(tmp_path):
    w = McapLogWriter(tmp_path / "d.mcap", queue_max=100, flush_s=10.0)
    t0 = time.perf_counter()
    ok = sum(w.push(r) for r in _rows(1000))
    assert time.perf_counter() - t0 < 1.0  # generous: it is O(1) a row, never waits
    assert ok == 100 and w.dropped == 900
    assert w.close()["rows_written"] == 100


def test_a_row_of_the_wrong_length_is_refused_where_it_is_pushed(tmp_path):
    """The loop's caller hears of it at once; the rows before and after are all written."""
    w = McapLogWriter(tmp_path / "w.mcap", flush_s=0.05)
    rows = list(_rows(20))
    for r in rows[:10]:
        assert w.push(r)
    for bad in (rows[10][:-1], rows[10] + (0.0,)):
        with pytest.raises(JointlabError, match=f"row of {len(bad)} fields for the 15"):
            w.push(bad)
    for r in rows[10:]:
        assert w.push(r)
    stats = w.close()
    assert stats["rows_written"] == 20 and stats["error"] is None
    assert len(read_mcap(tmp_path / "w.mcap")[0]) == 20


def test_read_errors(tmp_path):
    with pytest.raises(JointlabError, match="does not exist"):
        read_mcap(tmp_path / "none.mcap")
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(JointlabError, match="not a readable"):
        read_mcap(tmp_path / "x.mcap")
    r = subprocess.run(cli("log", "export", str(tmp_path / "x.mcap"), "--csv",
                           str(tmp_path / "x.csv")), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("jointlab: error:")
    assert "Traceback" not in r.stderr


def test_killed_client_loses_at_most_one_second(tmp_path):
    """SIGKILL the client mid-run: its MCAP is cut off, yet exports every cycle from the start
    up to at most 1 s before the kill."""
    proc, port = start_server()
    try:
        client = subprocess.Popen(cli("run", "hyd-step", "--robot", f"udp://127.0.0.1:{port}",
                                      "--duration", "10", "--out", str(tmp_path)),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        mcap = tmp_path / "hyd-step_up.mcap"
        t_end = time.time() + 30
        while not mcap.exists() and time.time() < t_end:
            time.sleep(0.005)
        t_created = time.perf_counter()
        time.sleep(1.5)
        ended_itself = client.poll() is not None  # (a timing stop of a loaded machine)
        client.send_signal(signal.SIGKILL)
        t_kill = time.perf_counter()
        client.wait()
    finally:
        stop_server(proc)
    if ended_itself:
        pytest.skip(f"machine overloaded: the client stopped itself before the kill "
                    f"(exit {client.returncode}); nothing was cut off")
    r = subprocess.run(cli("log", "export", str(mcap), "--csv", str(tmp_path / "k.csv")),
                       capture_output=True, text=True, timeout=60)
    if r.returncode == 0 and "cut off" not in r.stdout and \
            read_mcap(mcap)[0]["stopped"][-1] == 1:
        pytest.skip("machine overloaded: the client's safety monitor stopped it and it "
                    "closed its log before the kill; nothing was cut off")
    assert r.returncode == 0 and "cut off" in r.stdout, r.stdout + r.stderr
    lg = Log.from_csv(tmp_path / "k.csv")
    t = lg["t"]
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    # the loop ran from shortly after the file was created until the kill
    ran_s = t_kill - t_created
    assert t[-1] >= ran_s - 1.0, (t[-1], ran_s)
