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


def test_a_model_digest_of_zeros_is_not_compared():
    """A robot's joint server knows no model: it offers zeros, and only the family, unit
    and joints are compared."""
    from jointlab.hw.identity import NO_MODEL, check_offer

    mine = identity_of(make_plant("hydraulic-paper"))
    check_offer(mine, mine.digest, NO_MODEL, b"robot", "udp://x")
    other = identity_of(make_plant("hydraulic-physical"))
    with pytest.raises(JointlabError, match="another model"):
        check_offer(mine, other.digest, other.model, other.packed()[2], "udp://x")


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
    from jointlab.tune.gains_file import apply_gains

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
    from jointlab.tune.gains_file import gain_keys
    from jointlab.tune.problem import make_problem

    prob = make_problem(name, {}, set())
    assert set(gain_keys(name)) == {g.key for g in prob.gains} | set(prob.fixed_gains)


def test_a_gains_file_of_version_true_is_refused(tmp_path):
    from jointlab.tune.gains_file import read_gains

    with pytest.raises(JointlabError, match="version"):
        read_gains(_gains_file(tmp_path, {"k_pos": 1.0}, version=True))


# -- 3. a refused run never touches the previous log; a log never lands on an input -------
def _old_log(folder, rows: int = 50):
    """A previous run's log ``hyd-step_up.mcap`` (``rows`` cycles) and its stop report."""
    from jointlab.hw.mcap_log import McapLogWriter
    from jointlab.ros2msg import FIELDS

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
    from jointlab.hw.mcap_log import read_mcap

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
