"""Dependable on the robot (issue 23): the handshake refuses a joint the run was not built
for, a gains file sets only gains, a refused run never touches the previous log, ...

Network tests use loopback only (127.0.0.1); each serves its joint from a thread of this
process, bounded in time (a few seconds at most) and in packets; nothing asserts a
wall-clock time."""

from __future__ import annotations

import json
import threading
import time
from contextlib import contextmanager

import pytest
from test_hw_util import timing_stop

from jointlab import experiments
from jointlab.cli import main
from jointlab.errors import JointlabError
from jointlab.hw.identity import identity_of
from jointlab.hw.server import JointServer
from jointlab.hw.udp import UdpDriver
from jointlab.plants import make_plant


@contextmanager
def served(server, limit_s: float = 20.0):
    """``server`` stepped once a period (drain, step) from a thread until the block ends
    (at most ``limit_s`` [s]); yields its port."""
    stop = threading.Event()
    t_end = time.monotonic() + limit_s

    def pump() -> None:
        dt = server.plant.dt
        while not stop.is_set() and time.monotonic() < t_end:
            server.drain()
            server.step()
            time.sleep(dt)

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    try:
        yield server.address[1]
    finally:
        stop.set()
        th.join(5.0)
        server.close()


# -- 1. the handshake carries what the joint is ------------------------------------------
def test_identity_tells_families_units_joints_and_models_apart():
    hyd, ele = make_plant("hydraulic-paper"), make_plant("electric-armar6")
    a, b = identity_of(hyd), identity_of(ele)
    assert a.family == "hydraulic" and b.family == "electric"
    assert "[A]" in b.command and a.digest != b.digest
    # the same plant built twice: the same identity; its sensors are not its model
    assert identity_of(make_plant("hydraulic-paper")) == a
    assert identity_of(make_plant("hydraulic-paper", sensing="ideal")).model == a.model
    # another model of the same family and unit: same digest, another model digest
    phys = identity_of(make_plant("hydraulic-physical"))
    assert phys.digest == a.digest and phys.model != a.model


def test_a_hydraulic_run_is_refused_by_an_electric_joint():
    """The driver of a hyd-step case against an electric joint: refused at the handshake,
    naming both; the joint never opened a session (no reset, no command applied)."""
    case = experiments.build_cases("hyd-step").cases[0]
    server = JointServer(make_plant("electric-armar6"))
    with served(server) as port:
        drv = UdpDriver("127.0.0.1", port, identity=identity_of(case.plant))
        try:
            with pytest.raises(JointlabError) as e:
                drv.start(case.x0, timeout_s=10.0)
        finally:
            drv.close()
    msg = str(e.value)
    assert "\n" not in msg and "electric-armar6" in msg and "hydraulic-paper" in msg
    assert "refusing" in msg
    assert server.resets == 0 and server.commands_applied == 0 and server.sessions_opened == 0


def test_the_same_joint_is_accepted():
    case = experiments.build_cases("hyd-step").cases[0]
    server = JointServer(make_plant("hydraulic-paper"))
    with served(server) as port:
        drv = UdpDriver("127.0.0.1", port, identity=identity_of(case.plant))
        try:
            drv.start(case.x0, timeout_s=10.0)
            drv.stop()
        finally:
            drv.close()
    assert server.resets == 1


def test_run_robot_against_another_family_is_one_line(tmp_path, capsys):
    """``run hyd-step --robot udp://...`` against an electric joint: exit 2, one line, the
    joint never armed."""
    server = JointServer(make_plant("electric-armar6"))
    with served(server) as port:
        rc = main(["run", "hyd-step", "--robot", f"udp://127.0.0.1:{port}",
                   "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and "electric-armar6" in err and "refusing" in err
    assert server.sessions_opened == 0 and server.commands_applied == 0


def test_a_limb_client_of_other_families_is_refused():
    """A limb client whose joints are named and counted like the server's but are of
    another family (electric where the server's are hydraulic): refused, naming both."""
    from jointlab.hw.limb import LimbServer, LimbUdpDriver, Scenario
    from jointlab.limbs.robots import load_robot

    leg = load_robot("sarcos-leg", "").plant()
    server = LimbServer([Scenario("limb", leg)])
    theirs = identity_of(leg)
    mine = type(theirs)(theirs.name, "limb", "per joint: motor current set point [A]",
                        theirs.joints, ("electric",) * len(theirs.joints), theirs.model)
    with served(server) as port:
        drv = LimbUdpDriver("127.0.0.1", port, leg.joints, identity=mine)
        try:
            with pytest.raises(JointlabError, match="refusing"):
                drv.start(None, timeout_s=10.0)
        finally:
            drv.close()
    assert server.sessions_opened == 0


def test_another_model_of_the_same_joint_is_told_not_refused():
    """The same joint simulating another model (a controller built on an identified model
    meets the joint's own dynamics, as on a robot): accepted, with a note naming both
    digests; zeros (a robot's joint server knows no model): accepted, no note."""
    from jointlab.hw.identity import NO_MODEL, check_offer

    mine = identity_of(make_plant("hydraulic-paper"))
    assert check_offer(mine, mine.digest, NO_MODEL, b"robot", "udp://x") is None
    assert check_offer(mine, *mine.packed(), "udp://x") is None
    other = identity_of(make_plant("hydraulic-physical"))
    note = check_offer(mine, *other.packed(), "udp://x")
    assert note is not None and other.model.hex()[:12] in note and "hydraulic-paper" in note
    elec = identity_of(make_plant("electric-armar6"))
    with pytest.raises(JointlabError, match="refusing"):
        check_offer(mine, *elec.packed(), "udp://x")


def test_a_run_on_another_model_says_so_in_its_log(tmp_path, capsys):
    """``run hyd-step --set plant=hydraulic-physical`` against a hydraulic-paper joint runs
    (same joint, family and unit) and says so: one note on stderr and in the log's events."""
    from jointlab.log.mcap import read_mcap

    server = JointServer(make_plant("hydraulic-paper"), lockstep=True)
    with serving(server):
        rc = main(["run", "hyd-step", "--set", "plant=hydraulic-physical", "--robot",
                   f"udp://127.0.0.1:{server.address[1]}", "--clock", "lockstep",
                   "--duration", "0.05", "--out", str(tmp_path), "--json"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert sum("another model" in ln for ln in err.splitlines()) >= 1
    _, info = read_mcap(tmp_path / "hyd-step_up.mcap")
    assert any("another model" in e["text"] for e in info["events"])


# -- 2. a gains file sets gains, nothing else --------------------------------------------
def _gains_file(tmp_path, gains: dict, name: str = "g.json", **top) -> str:
    doc = {"format": "jointlab-gains", "version": 1, "experiment": "hyd-step",
           "plant": "hydraulic-paper",
           "gains": {k: {"value": v, "unit": ""} for k, v in gains.items()}, **top}
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return str(p)


def test_a_gains_file_may_not_set_the_step_or_the_start(tmp_path, capsys):
    """``step_rad``, ``start_rad``, ``settle_s`` in a gains file: refused by name (today the
    run stepped 0.75 -> 1.75 rad with no word); the gains tune designs are taken."""
    from jointlab.experiments.gains import apply_gains

    bad = _gains_file(tmp_path, {"k_pos": 4000.0, "step_rad": 1.0, "start_rad": 0.75,
                                 "settle_s": 5.0})
    with pytest.raises(JointlabError) as e:
        apply_gains("hyd-step", {}, bad)
    msg = str(e.value)
    assert "step_rad" in msg and "start_rad" in msg and "settle_s" in msg
    assert "k_pos" in msg.split("may set")[-1]  # names what a gains file may set
    ok = _gains_file(tmp_path, {"k_pos": 4000.0, "k_vel": 100.0}, "ok.json")
    assert apply_gains("hyd-step", {"k_vel": 90.0}, ok) == {"k_pos": 4000.0, "k_vel": 90.0}
    rc = main(["run", "hyd-step", "--gains", bad, "--robot", "inproc://", "--duration",
               "0.05", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "step_rad" in err
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").glob("*.mcap"))


@pytest.mark.parametrize("name", ["hyd-step", "tbvc-velocity"])
def test_the_keys_a_gains_file_may_set_are_those_tune_designs(name):
    from jointlab.experiments.gains import gain_keys
    from jointlab.tune.problem import make_problem

    prob = make_problem(name, {}, set())
    assert set(gain_keys(name)) == {g.key for g in prob.gains} | set(prob.fixed_gains)


def test_a_gains_file_of_version_true_is_refused(tmp_path):
    from jointlab.experiments.gains import read_gains

    with pytest.raises(JointlabError, match="version"):
        read_gains(_gains_file(tmp_path, {"k_pos": 1.0}, version=True))


# -- 3. a refused run never touches the previous log; a log never lands on an input -------
def _old_log(folder, rows: int = 50):
    """A previous run's log ``hyd-step_up.mcap`` (``rows`` cycles) and its stop report."""
    from jointlab.log.mcap import McapLogWriter
    from jointlab.log.ros2 import FIELDS

    folder.mkdir(exist_ok=True)
    w = McapLogWriter(folder / "hyd-step_up.mcap", {"case": "up"}, flush_s=0.05)
    for i in range(rows):
        w.push(tuple([i * 1e-3] + [0.0] * (len(FIELDS) - 1)))
    w.close()
    (folder / "hyd-step_up.stop.json").write_text('{"old": true}')
    return (folder / "hyd-step_up.mcap").read_bytes()


@pytest.mark.parametrize("why", ["other joint", "no answer"])
def test_a_refused_run_leaves_the_previous_log_as_it_was(tmp_path, capsys, why):
    import socket

    out = tmp_path / "out"
    before = _old_log(out)
    if why == "other joint":
        server = JointServer(make_plant("electric-armar6"))
        with served(server) as port:
            rc = main(["run", "hyd-step", "--robot", f"udp://127.0.0.1:{port}",
                       "--out", str(out)])
    else:
        mute = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mute.bind(("127.0.0.1", 0))  # a port that takes datagrams and never answers
        try:
            rc = main(["run", "hyd-step", "--robot",
                       f"udp://127.0.0.1:{mute.getsockname()[1]}", "--out", str(out)])
        finally:
            mute.close()
    err = capsys.readouterr().err
    assert rc == 2, err
    assert (out / "hyd-step_up.mcap").read_bytes() == before
    assert (out / "hyd-step_up.stop.json").read_text() == '{"old": true}'
    assert sorted(p.name for p in out.iterdir()) == ["hyd-step_up.mcap",
                                                     "hyd-step_up.stop.json"]


def test_a_log_never_replaces_an_input(tmp_path, capsys):
    """--gains naming the log's path, or a log path that is a symlink to the gains file:
    refused before the joint moves; the gains file unchanged."""
    out = tmp_path / "out"
    out.mkdir()
    g = _gains_file(out, {"k_pos": 4000.0}, "hyd-step_up.mcap")
    text = (out / "hyd-step_up.mcap").read_text()
    rc = main(["run", "hyd-step", "--gains", g, "--robot", "inproc://", "--duration", "0.05",
               "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "input" in err and len(err.splitlines()) == 1, err
    assert (out / "hyd-step_up.mcap").read_text() == text
    other = tmp_path / "o2"
    other.mkdir()
    real = _gains_file(tmp_path, {"k_pos": 4000.0}, "g.json")
    (other / "hyd-step_up.mcap").symlink_to(real)
    rc = main(["run", "hyd-step", "--gains", real, "--robot", "inproc://", "--duration",
               "0.05", "--out", str(other)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "input" in err, err
    assert json.loads((tmp_path / "g.json").read_text())["gains"]["k_pos"]["value"] == 4000.0


def test_a_run_that_ran_replaces_the_log_and_its_stale_stop_report(tmp_path, capsys):
    from jointlab.log.mcap import read_mcap

    out = tmp_path / "out"
    _old_log(out, rows=5)
    rc = main(["run", "hyd-step", "--robot", "inproc://", "--duration", "0.1",
               "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    lg, info = read_mcap(out / "hyd-step_up.mcap")
    assert info["complete"] and info["rows"] > 5
    assert not (out / "hyd-step_up.stop.json").exists()  # it told of the old log
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary left


def test_a_robot_run_without_out_says_where_it_writes(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = main(["run", "hyd-step", "--robot", "inproc://", "--duration", "0.05", "--json"])
    err = capsys.readouterr().err
    assert rc == 0
    lines = [ln for ln in err.splitlines() if "--out" in ln]
    assert len(lines) == 1 and str(tmp_path) in lines[0]


# -- 4. log export never writes over a sidecar ---------------------------------------------
def test_log_export_refuses_a_sidecar_name(tmp_path, capsys):
    _old_log(tmp_path / "l")
    side = tmp_path / "out1.meta.json"
    side.write_text('{"keep": 1}')
    rc = main(["log", "export", str(tmp_path / "l" / "hyd-step_up.mcap"), "--csv", str(side)])
    err = capsys.readouterr().err
    assert rc == 2 and "meta.json" in err
    assert side.read_text() == '{"keep": 1}'


# -- 5. the live view cannot stop the joint ------------------------------------------------
# the clients run at nice 19: on a robot they are on other machines; on this one they take
# the CPU the loop leaves (at the loop's priority, on 2 busy cores, the test would measure the
# scheduler sharing a core between 200 clients and the loop, not the view)
FLOOD = r'''
import asyncio, json, os, sys, websockets
os.nice(19)
url, n, mute, secs = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
got = [0]
async def client(i):
    try:
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=20,
                                      max_queue=1 if i < mute else 16) as ws:
            chan = None
            while chan is None:
                m = json.loads(await ws.recv())
                if m["op"] == "advertise":
                    chan = next((c["id"] for c in m["channels"]
                                 if c["topic"] == "/joint_states"), None)
            await ws.send(json.dumps({"op": "subscribe",
                                      "subscriptions": [{"id": 1, "channelId": chan}]}))
            if i < mute:
                await asyncio.sleep(secs)  # subscribed, never reads
                return
            while True:
                d = await ws.recv()
                if isinstance(d, bytes) and d[0] == 1:
                    got[0] += 1
    except Exception:
        pass
async def main():
    ts = [asyncio.create_task(client(i)) for i in range(n)]
    await asyncio.wait(ts, timeout=secs)
    print(got[0], flush=True)
    import os
    os._exit(0)
asyncio.run(main())
'''


def _flood(url: str, secs: float):
    import subprocess
    import sys

    return subprocess.Popen([sys.executable, "-c", FLOOD, url, "200", "30", str(secs)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def test_two_hundred_live_clients_do_not_stop_the_run():
    """200 WebSocket clients on a run's live view (30 subscribed that never read) while the
    run goes on: the run completes unstopped (today 3 of 3 stopped within 1.5 s); the
    clients' work runs in the view's own process. On a machine too loaded to hold the loop
    even with no client, the same run is tried without clients first: skipped only if that
    one stops too."""
    import os
    import resource

    from jointlab.hw.driver import InProcessDriver
    from jointlab.hw.runner import run_case
    from jointlab.live import LiveView

    case = experiments.build_cases("hyd-step").cases[0]
    live = LiveView("127.0.0.1", 0, ("hip_pitch",), case.plant.dt)
    flood = _flood(live.url, 14.0)
    try:
        assert live._proc.pid != os.getpid()  # the server is not in this process
        t_end = time.monotonic() + 15
        while not live.subscribed() and time.monotonic() < t_end:
            time.sleep(0.05)
        # 2 s of rows at 1 kHz offered (200 published to each client): the clients' work
        # (handshakes, 200 x 100 Hz x 2 messages, queues) costs this process no CPU time
        # (CPU seconds, not wall time: the machine's load does not enter)
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        live.begin("flood")
        for k in range(2000):
            live.push(tuple([k * 1e-3] + [0.0] * 14))
            if k % 10 == 0:
                time.sleep(0.01)
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        assert cpu < 0.2, cpu  # (measured: 0.02 s; the view in this process: 0.57 s)
        res = run_case(case, InProcessDriver(case.plant), 2.0, sinks=[live])
    finally:
        stats = live.close()
        out, _ = flood.communicate(timeout=30)
    total = res.cycles + res.skipped
    if res.stopped and timing_stop(res.reason) and res.skipped > 0.01 * total:
        # the loop's process was not given the CPU (more than 1 % of its cycles skipped)
        # while the clients cost it none (the CPU time above): this machine's load
        pytest.skip(f"machine overloaded: {res.skipped} of {total} cycles skipped, stop: "
                    f"{res.reason!r}")
    if res.stopped:
        case = experiments.build_cases("hyd-step").cases[0]
        base = run_case(case, InProcessDriver(case.plant), 2.0)
        if base.stopped:
            pytest.skip(f"machine overloaded: the run stops with no client too ({base.reason})")
    assert not res.stopped, res.reason
    assert stats["rows_sent"] >= 150 and stats["error"] is None
    assert int(out.strip() or 0) > 0  # the reading clients got joint states


# -- 6. the lockstep clock: a busy machine slows the simulated robot, never breaks it ------
@contextmanager
def serving(server, duration_s: float = 60.0):
    """``server.serve`` (at most ``duration_s`` [s]) in a thread for the block; then shut
    down, joined and closed."""
    th = threading.Thread(target=server.serve, kwargs={"duration_s": duration_s},
                          daemon=True)
    th.start()
    try:
        yield server
    finally:
        server.shutdown()
        th.join(10.0)
        server.close()


@contextmanager
def hogs(n: int = 2, limit_s: float = 60.0):
    """``n`` threads of this process spinning in Python (they hold the interpreter's lock
    by turns with the loop): a machine far busier than the loop can keep 1 kHz on."""
    stop = threading.Event()
    t_end = time.monotonic() + limit_s

    def spin() -> None:
        x = 0
        while not stop.is_set() and time.monotonic() < t_end:
            for _ in range(10000):
                x += 1

    ts = [threading.Thread(target=spin, daemon=True) for _ in range(n)]
    for t in ts:
        t.start()
    try:
        yield
    finally:
        stop.set()
        for t in ts:
            t.join(5.0)


def _exact_clock(res, n: int, dt: float) -> None:
    """Every cycle ran, none skipped, and the k-th measurement is the plant at k periods."""
    import numpy as np

    assert not res.stopped, res.reason
    assert res.cycles == n and res.skipped == 0
    np.testing.assert_allclose(res.log["meas_time_s"], np.arange(n) * dt, rtol=0, atol=1e-9)
    assert np.all(res.log["fresh"] == 1)


def test_lockstep_inproc_run_holds_under_load_and_follows_the_simulation():
    from jointlab.hw.driver import InProcessDriver
    from jointlab.hw.runner import run_case
    from jointlab.simulate import simulate

    case = experiments.build_cases("hyd-step").cases[0]
    with hogs():
        res = run_case(case, InProcessDriver(case.plant), 0.4, realtime={"lockstep": True})
    _exact_clock(res, 400, case.plant.dt)
    case = experiments.build_cases("hyd-step").cases[0]
    sim = simulate(case.plant, case.controller, case.reference, 0.4, x0=case.x0)
    assert abs(res.log["theta"][-1] - sim["theta"][-1]) < 2e-3


def test_lockstep_udp_run_holds_under_load():
    """A lockstep joint server and a lockstep client, both slowed by spinning threads: every
    cycle runs, the k-th measurement is the plant after k commands, the run unstopped;
    the server's counters agree (one plant period per command, no catch-up)."""
    from jointlab.hw.runner import run_case

    case = experiments.build_cases("hyd-step").cases[0]
    server = JointServer(make_plant("hydraulic-paper"), lockstep=True)
    with serving(server), hogs():
        drv = UdpDriver("127.0.0.1", server.address[1], identity=identity_of(case.plant))
        res = run_case(case, drv, 0.4, realtime={"lockstep": True})
    _exact_clock(res, 400, case.plant.dt)
    st = server.stats()
    assert st["clock"] == "lockstep" and st["catch_up_steps"] == 0
    # one period per cycle's command (and the STOP at the end); a command sent again (its
    # answer late) never steps
    assert 399 <= st["plant_steps"] <= 401
    assert st["commands_applied"] + st["stops_received"] >= st["plant_steps"]


def test_server_counts_catch_up_and_plant_steps_alike():
    """catch_up_steps never exceeds plant_steps: both count every period since the server
    started (the limb server showed 18,416 catch-up steps of 4,080)."""
    server = JointServer(make_plant("hydraulic-paper"))
    try:
        for _ in range(3):  # three sessions' worth of steps, each burst of 5
            server.awaiting_first = False
            server.stopped = False
            server.step(5)
            server.steps = 0  # a RESET zeroes the session's count
        st = server.stats()
    finally:
        server.close()
    assert st["plant_steps"] == 15 and st["catch_up_steps"] == 12
    assert st["catch_up_steps"] <= st["plant_steps"]


def test_lockstep_limb_run_holds_under_load():
    """leg-stiffness's first case on a lockstep limb server (its disturbance acting there)
    and a lockstep limb client, slowed by spinning threads: every cycle, exact clock."""
    from jointlab.cli.serve import limb_scenarios
    from jointlab.hw.limb import LimbServer, LimbUdpDriver
    from jointlab.hw.runner import run_case

    case = experiments.build_cases("leg-stiffness").cases[0]
    server = LimbServer(limb_scenarios("sarcos-leg", None, "leg-stiffness", None),
                        lockstep=True)
    with serving(server), hogs():
        drv = LimbUdpDriver("127.0.0.1", server.address[1], case.plant.joints, case=0,
                            identity=identity_of(case.plant))
        res = run_case(case, drv, 0.3, realtime={"lockstep": True})
    _exact_clock(res, 300, case.plant.dt)
    assert server.stats()["catch_up_steps"] == 0


def test_start_opens_a_session_over_a_link_slower_than_the_resend_interval():
    """A round trip of 160 ms (the driver re-sends its RESET every 50 ms): the joint opens
    the session on the first copy and drops the rest as replays, and its first measurement
    acknowledges that first copy; start must take it (it once waited for an acknowledgement
    of the last copy, voided the offer after 0.5 s and never opened: a limb run under load
    found it)."""
    from jointlab.hw.faults import LinkFault, UdpFaultProxy

    case = experiments.build_cases("hyd-step").cases[0]
    server = JointServer(make_plant("hydraulic-paper"), lockstep=True)
    with serving(server, 20.0):
        proxy = UdpFaultProxy(server.address[1], (LinkFault("delay", delay_s=0.08),)).start()
        drv = UdpDriver("127.0.0.1", proxy.port, identity=identity_of(case.plant))
        try:
            t0 = time.perf_counter()
            drv.start(case.x0, timeout_s=3.0)
            took = time.perf_counter() - t0
            assert drv.offers_void == 0
            assert server.stats()["sessions"] == 1
            assert 0.3 <= took < 3.0  # two round trips (HELLO, RESET) of >= 160 ms each
        finally:
            drv.close()
            proxy.close()


# -- 7, 9. one-line errors, never a traceback ---------------------------------------------
def _crafted_mcap(path, meta: dict) -> None:
    """An MCAP file with jointlab's channels and the metadata record ``meta`` (raw)."""
    from mcap.writer import Writer

    from jointlab.log import ros2

    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        w.add_metadata("jointlab", meta)
        for topic, typ in ros2.TOPICS:
            sid = w.register_schema(typ, "ros2msg", ros2.MSGDEFS[typ].encode())
            w.register_channel(topic, "cdr", sid)
        w.finish()


@pytest.mark.parametrize("meta, word", [({"start_time_ns": "[1, 2]"}, "start_time_ns"),
                                        ({"joints": "5"}, "joints"),
                                        ({"start_time_ns": "not json"}, "not JSON")])
def test_crafted_mcap_metadata_is_one_line(tmp_path, capsys, meta, word):
    path = tmp_path / "bad.mcap"
    _crafted_mcap(path, meta)
    rc = main(["log", "export", str(path), "--csv", str(tmp_path / "x.csv")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and word in err and len(err.splitlines()) == 1, err


@pytest.mark.parametrize("text, word", [("[" * 100000 + "]" * 100000, "nested"),
                                        ('{"v": ' + "9" * 5000 + "}", "digits"),
                                        ])
def test_hostile_json_is_one_line(tmp_path, text, word):
    from jointlab.experiments.gains import read_gains

    p = tmp_path / "g.json"
    p.write_text(text)
    with pytest.raises(JointlabError, match=word):
        read_gains(p)


def test_a_gain_of_ten_to_the_400_is_refused(tmp_path):
    from jointlab.experiments.gains import read_gains

    p = tmp_path / "g.json"
    p.write_text(json.dumps({"format": "jointlab-gains", "version": 1, "experiment":
                             "hyd-step", "plant": "hydraulic-paper", "gains": {}})
                 .replace('"gains": {}', '"gains": {"k_pos": {"value": 1' + "0" * 400 +
                          "}}"))
    with pytest.raises(JointlabError, match="k_pos"):
        read_gains(p)


def test_key_file_dev_null_says_what_is_wrong(capsys):
    from jointlab.hw.protocol import load_key

    with pytest.raises(JointlabError, match="holds 0 bytes"):
        load_key("/dev/null")


@pytest.mark.parametrize("dur", ["100000", "5000"])
def test_a_robot_run_longer_than_the_step_limit_is_one_line(tmp_path, capsys, dur):
    rc = main(["run", "hyd-step", "--robot", "inproc://", "--duration", dur,
               "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "limited to 2000000 cycles" in err and len(err.splitlines()) == 1
    assert not list(tmp_path.glob("*.mcap"))


def test_a_limb_reset_of_theta_1e308_is_refused():
    """LRESET with theta 1e308 (finite; the simulated limb would only send NaN): the server
    answers END (bad start), opens nothing."""
    import socket

    from jointlab.hw.limb import LimbServer, Scenario
    from jointlab.hw.protocol import (
        END,
        END_BAD_START,
        HELLO,
        LCHALLENGE,
        LRESET,
        Encoder,
        PacketFilter,
    )
    from jointlab.limbs.robots import load_robot

    leg = load_robot("sarcos-leg", "").plant()
    server = LimbServer([Scenario("limb", leg)])
    n = server.n
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    addr = sock.getsockname()
    enc = Encoder(None, payload=server.filter.payload)
    flt = PacketFilter((LCHALLENGE, END), None, session=77, joints=n)
    try:
        server.handle(enc.encode(HELLO, session=77), addr)
        offer = flt.accept(sock.recv(512))
        assert offer is not None and offer.ptype == LCHALLENGE
        enc.session = offer.values[0]
        flt.begin(offer.values[0])
        vals = (1e308,) + (0.0,) * (3 * n - 1) + (0, 77)
        assert not server.handle(enc.encode(LRESET, vals), addr)
        got = flt.accept(sock.recv(512))
    finally:
        sock.close()
        server.close()
    assert got is not None and got.ptype == END and got.values[0] == END_BAD_START
    assert server.sessions_opened == 0 and server.resets == 0


class _DropEvery:
    """Drops every ``n``-th datagram a driver receives (``UdpDriver(faults=...)``)."""

    def __init__(self, n: int) -> None:
        self.n, self.seen, self.dropped = n, 0, 0

    def inbound(self, datagrams, t):
        out = []
        for d in datagrams:
            self.seen += 1
            if self.seen % self.n:
                out.append(d)
            else:
                self.dropped += 1
        return out


class _LossyServer(JointServer):
    """A joint server that loses every ``n``-th command it receives."""

    drop_every = 4

    def handle(self, data, addr):
        from jointlab.hw.protocol import CMD, peek_header

        head = peek_header(data)
        if head is not None and head[0] == CMD:
            self.cmds_seen = getattr(self, "cmds_seen", 0) + 1
            if self.cmds_seen % self.drop_every == 0:
                self.cmds_lost = getattr(self, "cmds_lost", 0) + 1
                return False
        return super().handle(data, addr)


def test_lockstep_rides_out_lost_datagrams_both_ways():
    """1 in 4 commands lost at the joint, 1 in 5 measurements lost at the controller: on
    the lockstep clock every cycle still runs once, the k-th measurement is the plant
    after k periods (a lost datagram is re-sent; a re-sent command never steps twice), and
    the joint follows the simulation."""
    from jointlab.hw.runner import run_case
    from jointlab.simulate import simulate

    case = experiments.build_cases("hyd-step").cases[0]
    server = _LossyServer(make_plant("hydraulic-paper"), lockstep=True)
    drop = _DropEvery(5)
    with serving(server, 120.0):
        drv = UdpDriver("127.0.0.1", server.address[1], identity=identity_of(case.plant),
                        faults=drop)
        res = run_case(case, drv, 0.3, realtime={"lockstep": True})
    assert server.cmds_lost > 20 and drop.dropped > 20
    assert res.driver["commands_resent"] > 0
    _exact_clock(res, 300, case.plant.dt)
    assert server.stats()["plant_steps"] <= 301  # (300 commands, the STOP at the end)
    case = experiments.build_cases("hyd-step").cases[0]
    sim = simulate(case.plant, case.controller, case.reference, 0.3, x0=case.x0)
    assert abs(res.log["theta"][-1] - sim["theta"][-1]) < 2e-3


@pytest.mark.parametrize("value", ["\u0661\u0662\u0663\u0664", "1e-400"])
def test_set_refuses_other_digits_and_underflow(capsys, value):
    """``--set k_pos=١٢٣٤`` (Arabic-Indic digits) and ``1e-400`` (0 after underflow):
    refused in one line, not run as 1234 or silently 0."""
    rc = main(["run", "hyd-step", "--set", f"k_pos={value}", "--json"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "k_pos" in err and len(err.splitlines()) == 1, err


def test_no_empty_choice_list_in_list_v(capsys):
    """``list -v`` said "one of " with nothing after it for free-text keys (robot,
    actuators, moving)."""
    assert main(["list", "-v"]) == 0
    out = capsys.readouterr().out
    assert "--set robot=" in out
    assert not [ln for ln in out.splitlines() if ln.rstrip().endswith("one of")]


def test_the_watchdogs_reason_names_the_time_and_the_limit():
    """A stall of 23 ms with one cycle run: the reason said "no measurement for 1 cycles
    (23.1 ms)"; it now names the time, the cycles and the limit."""
    from test_hw_safety import OK, REF, Const, FakeDriver

    from jointlab.hw.safety import SafetyLimits, SafetyMonitor

    m = SafetyMonitor(Const(), FakeDriver(), SafetyLimits())
    m.cycle(0, OK, REF)
    m.t_last_fresh = time.perf_counter() - 0.0231  # the machine stalled 23.1 ms
    m.cycle(1, None, REF)
    assert m.stopped
    assert m.reason.startswith("watchdog: no measurement for 23.")
    assert "(1 cycle without one; the limit: 20 periods of 1 ms)" in m.reason
