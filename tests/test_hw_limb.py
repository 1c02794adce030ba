"""The robot path for a limb: N-joint packets, serve-sim --robot, per-joint safety, metrics."""

from __future__ import annotations

import dataclasses
import json
import os
import struct
import subprocess
import zlib

import numpy as np
import pytest
from test_hw_util import LOCKSTEP, cli, stop_server

from jointlab import experiments
from jointlab.errors import JointlabError
from jointlab.hw.limb import LimbServer, LimbUdpDriver, Scenario
from jointlab.hw.limb_safety import LimbSafetyMonitor, limb_limits
from jointlab.hw.protocol import (
    HEADER,
    LCMD,
    LMEAS,
    MAGIC,
    MEAS,
    VERSION,
    Encoder,
    PacketFilter,
    limb_payloads,
)
from jointlab.hw.runner import run_case
from jointlab.hw.udp import UdpDriver
from jointlab.log.mcap import read_mcap
from jointlab.signals import JointState, Reference, StartState


def test_one_joint_packet_bytes_are_unchanged():
    """The default encoder still writes the v2 single-joint MEAS byte for byte."""
    vals = (0.1, -0.2, 3.0, 0.5, 7.0, 11, 12)
    pkt = Encoder(None, first_seq=41, session=99).encode(MEAS, vals, stamp_ns=5)
    body = HEADER.pack(MAGIC, VERSION, MEAS, 0, 99, 42, 5) + struct.pack("<5dQQ", *vals)
    assert pkt == body + struct.pack("<I", zlib.crc32(body))


def test_limb_packets_round_trip_signed_and_refuse_other_sizes():
    key = b"k" * 32
    n = 8
    payload, _ = limb_payloads(n)
    enc = Encoder(key, session=7, payload=payload)
    u = np.linspace(-1.0, 1.0, n)
    pkt = enc.encode(LCMD, (*u.tolist(), 3))
    got = PacketFilter((LCMD,), key, session=7, joints=n).accept(pkt)
    assert got is not None and np.array_equal(got.values[:n], u) and got.values[n] == 3
    # a limb of another size, or a tampered byte, is dropped (counted)
    flt2 = PacketFilter((LCMD,), key, session=7, joints=2)
    assert flt2.accept(pkt) is None and flt2.last_drop == "malformed"
    bad = bytearray(pkt)
    bad[40] ^= 1
    flt = PacketFilter((LCMD,), key, session=7, joints=n)
    assert flt.accept(bytes(bad)) is None and flt.last_drop == "bad_crc"
    # a NaN on one joint is counted as non-finite
    meas = enc.encode(LMEAS, (*[0.0] * (4 * n), float("nan"), 1, 2, *[0.0] * 6))
    fm = PacketFilter((LMEAS,), key, session=7, joints=n)
    assert fm.accept(meas) is None and fm.last_drop == "nonfinite"
    with pytest.raises(JointlabError, match="joints=0 is out of range"):
        limb_payloads(0)


def _limb_server(*args: str) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen(cli("serve-sim", "--port", "0", *args), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    line = proc.stdout.readline()
    if not line.startswith("listening udp://"):
        proc.kill()
        raise RuntimeError(f"serve-sim did not start: {line!r} {proc.stderr.read()!r}")
    return proc, int(line.split()[1].rsplit(":", 1)[1])


def test_limit_on_one_joint_stops_every_joint_over_udp(tmp_path):
    """leg-quintic's knee moves 1.2 -> 0.5 rad; with the knee's lower limit at 1.0 rad the
    monitor stops the limb as the knee passes it: the reason names the knee, and the joint
    server reports every joint at its safe command (zero valve)."""
    built = experiments.build_cases("leg-quintic", {"compare_single": "false",
                                                    "move_s": "0.5"})
    case = built.cases[0]
    lim = limb_limits(case.plant)
    lim = dataclasses.replace(lim, theta_min=(lim.theta_min[0], 1.0))
    proc, port = _limb_server("--robot", "sarcos-leg", "--clock", "lockstep")
    try:
        drv = LimbUdpDriver("127.0.0.1", port, case.plant.joints)
        res = run_case(case, drv, duration=1.2, limits=lim, mcap_path=tmp_path / "q.mcap",
                       realtime=LOCKSTEP)  # (the logic, whatever the machine's load)
    finally:
        stats = stop_server(proc)
    assert res.stopped and res.reason.startswith("joint knee_pitch: theta="), res.reason
    assert res.safety["stopped_joint"] == "knee_pitch"
    assert stats["stopped"] and stats["stops_received"] >= 1
    lg = res.log
    # the knee passed its limit once, the hip never had one to pass
    assert lg["theta.knee_pitch"][-1] < 1.0 + 0.05
    # after the stop every joint's applied command is the safe one (the server's echo)
    tail = lg["t"] > res.stopped_at_s + 0.01
    assert tail.any()
    for j in case.plant.joints:
        assert np.all(lg[f"u_applied.{j}"][tail] == 0.0), j
    # the MCAP log carries both joints
    mc, _info = read_mcap(tmp_path / "q.mcap")
    assert {"theta.hip_pitch", "theta.knee_pitch"} <= set(mc.columns)


@pytest.mark.parametrize("sensing", ["realistic", "ideal"])
def test_leg_stiffness_over_udp_matches_simulation(sensing):
    """Both cases of leg-stiffness over loopback against serve-sim --robot --experiment (the
    foot force applied at the server), on the lockstep clock: every cycle runs, and the
    stiffness is within 5 % of the simulation's, whatever the machine's load (on the
    real-time clock a loaded machine skipped cycles or stopped 3 of 3 runs, issue 23). With
    the default sensors the server applies each joint's (seeded with the case's seed): the
    angles the client gets lie on the encoder's grid, and they are the simulation's
    readings, noise and delay included (measured: the same to the bit; asserted within two
    counts)."""
    sets = {"duration_s": "1.0", "sensing": sensing}
    sim_run = experiments.run_experiment("leg-stiffness", sets)
    sim = sim_run.metrics
    built = experiments.build_cases("leg-stiffness", sets)
    proc, port = _limb_server("--robot", "sarcos-leg", "--experiment", "leg-stiffness",
                              "--set", "duration_s=1.0", "--set", f"sensing={sensing}",
                              "--clock", "lockstep")
    logs = {}
    try:
        for i, case in enumerate(built.cases):
            drv = LimbUdpDriver("127.0.0.1", port, case.plant.joints, case=i)
            res = run_case(case, drv, realtime=LOCKSTEP)
            assert not res.stopped, res.reason
            assert res.skipped == 0
            logs[case.label] = res.log
    finally:
        stats = stop_server(proc)
    assert stats["resets"] >= 2 and stats["catch_up_steps"] == 0
    ours = built.metrics(logs)
    for k in ("stiffness_xx_measured_n_per_m", "stiffness_zz_measured_n_per_m",
              "stiffness_xz_measured_n_per_m", "stiffness_error_rel"):
        assert abs(ours[k] - sim[k]) <= 0.05 * abs(sim[k]), (k, ours[k], sim[k])
    plant = built.cases[0].plant
    for lab, lg in logs.items():
        for j, sp in zip(plant.joints, plant.joint_sensing, strict=True):
            th, th_sim = np.asarray(lg[f"theta.{j}"]), np.asarray(sim_run.logs[lab][
                f"{j}_theta_rad"])
            assert th.shape == th_sim.shape
            if sensing == "realistic":
                q = sp.theta_quantum_rad
                assert q > 0.0 and sp.delay_periods == 1
                counts = th / q
                assert np.allclose(counts, np.round(counts), rtol=0.0, atol=1e-6), (lab, j)
                tol = 2.0 * q
            else:
                tol = 1e-9
            assert np.max(np.abs(th - th_sim)) <= tol, (lab, j, np.max(np.abs(th - th_sim)))
        _assert_contact_rows_are_the_simulations(lg, sim_run.logs[lab])


def _assert_contact_rows_are_the_simulations(robot_log, sim_log) -> None:
    """The foot force a row reports is the one the simulation logs on the same row (the
    force on the period that starts at that measurement; it was one row late)."""
    for a in "xyz":
        got, want = (np.asarray(lg[f"contact_f{a}_n"]) for lg in (robot_log, sim_log))
        assert np.array_equal(got, want), (a, np.flatnonzero(got != want)[:5])
    assert any(np.any(np.asarray(sim_log[f"contact_f{a}_n"]) != 0.0)
               for a in "xyz")  # the push happened


def test_limb_sensor_stream_is_the_simulations_sequence():
    """The open-length stream the robot path uses gives, block after block, the draws
    ``limb_noise_sequence`` gives the simulation for the same seed (and a seed's stream
    restarts at every ``start``)."""
    from jointlab.sensing import LimbSensors, LimbSensorStream, limb_noise_sequence

    sv = np.array([[1e-3, 5e-4, 1e-2, 0.1, 0.05, 1.0], [2e-3, 0.0, 2e-2, 0.2, 0.0, 0.0]])
    n = LimbSensorStream.BLOCK * 2 + 7
    rng = np.random.default_rng(3)
    states = [JointState(*rng.standard_normal((3, 2))) for _ in range(n)]
    ref = LimbSensors(sv, limb_noise_sequence(n, 2, 11))
    got = LimbSensorStream(sv, 11)
    ref.start(states[0])
    got.start(states[0])
    first = []
    for k, m in enumerate(states):
        a, b = ref.read(m), got.read(m)
        for f in ("theta", "theta_dot", "tau"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), (k, f)
        first.append(b.theta_dot.copy())
    got.start(states[0])  # a reset: the seed's stream from its start again
    assert all(np.array_equal(got.read(m).theta_dot, first[k])
               for k, m in enumerate(states[:50]))
    other = LimbSensorStream(sv, 12)  # another seed: other noise
    other.start(states[0])
    assert not np.array_equal(other.read(states[0]).theta_dot, first[0])


def test_leg_in_process_with_its_sensors_is_the_simulation():
    """The in-process limb (``--robot inproc://``) applies the joints' sensors as the server
    does: on the lockstep clock its readings are the simulation's (noise, counts, delay);
    the handshake's identity does not depend on the sensors (they are not the dynamics)."""
    from jointlab.hw.identity import identity_of
    from jointlab.hw.limb import limb_driver

    sets = {"duration_s": "1.0", "sensing": "realistic"}
    sim = experiments.run_experiment("leg-stiffness", sets)
    built = experiments.build_cases("leg-stiffness", sets)
    case = built.cases[0]
    res = run_case(case, limb_driver("inproc://", case, 0, None), realtime=LOCKSTEP)
    assert not res.stopped and res.skipped == 0, res.reason
    for j, sp in zip(case.plant.joints, case.plant.joint_sensing, strict=True):
        th = np.asarray(res.log[f"theta.{j}"])
        assert np.allclose(th / sp.theta_quantum_rad, np.round(th / sp.theta_quantum_rad),
                           rtol=0.0, atol=1e-6), j
        err = np.max(np.abs(th - np.asarray(sim.logs[case.label][f"{j}_theta_rad"])))
        assert err <= 2.0 * sp.theta_quantum_rad, (j, err)
    _assert_contact_rows_are_the_simulations(res.log, sim.logs[case.label])
    ideal = experiments.build_cases("leg-stiffness", {**sets, "sensing": "ideal"})
    assert identity_of(ideal.cases[0].plant) == identity_of(case.plant)


def test_driver_refuses_a_limb_of_another_size():
    proc, port = _limb_server("--robot", "sarcos-leg")
    try:
        drv = LimbUdpDriver("127.0.0.1", port, ("a", "b", "c"))
        with pytest.raises(JointlabError, match="serves 2 joints; this run drives 3"):
            drv.start(None, timeout_s=3.0)
        drv.close()
        q = np.array([0.6, 1.2])
        far = LimbUdpDriver("127.0.0.1", port, ("hip_pitch", "knee_pitch"), case=5)
        with pytest.raises(JointlabError, match="no such case"):
            far.start(StartState(q, np.zeros(2), None), timeout_s=3.0)  # type: ignore[arg-type]
        far.close()
        one = UdpDriver("127.0.0.1", port)  # a one-joint client gets no answer it accepts
        with pytest.raises(JointlabError, match="no answer"):
            one.start(None, timeout_s=0.3)
        one.close()
    finally:
        stop_server(proc)


class _Fake:
    """A driver stub: records stops and writes."""

    n_joints = 2
    joints = ("hip_pitch", "knee_pitch")
    meas_fault = None
    latency_s = None
    meas_time_s = None

    def __init__(self):
        self.stops = 0
        self.writes = []

    def held_command(self):
        return np.zeros(2)

    def joint_stopped(self):
        return False

    def stop_reason(self):
        return None

    def stop(self):
        self.stops += 1

    def write(self, u):
        self.writes.append(np.asarray(u).copy())


def _leg_monitor():
    """The leg's monitor on a fake driver, holding still at q: (driver, monitor, q [rad],
    gravity torque [N m], reference)."""
    built = experiments.build_cases("leg-stiffness", {})
    plant = built.cases[0].plant
    drv = _Fake()
    mon = LimbSafetyMonitor(built.cases[0].controller, drv, limb_limits(plant))
    q = np.array([0.6, 1.2])
    ref = Reference(q, np.zeros(2), np.zeros(2), np.zeros(2))
    return drv, mon, q, plant.gravity_torque(q), ref


@pytest.mark.parametrize("field, value, what", [
    ("theta_dot", 50.0, "velocity limit"), ("tau", 1e4, "torque limit"),
    ("theta", float("nan"), "non-finite measurement")])
def test_monitor_names_the_joint_that_broke_a_limit(field, value, what):
    drv, mon, q, tau, ref = _leg_monitor()
    for k in range(3):
        drv.meas_time_s = k * 1e-3
        cmd = mon.cycle(k, JointState(q, np.zeros(2), tau), ref)
        assert not mon.stopped and np.all(np.isfinite(cmd.u))
    bad = {"theta": q.copy(), "theta_dot": np.zeros(2), "tau": tau.copy()}
    bad[field][1] = value
    drv.meas_time_s = 3e-3
    cmd = mon.cycle(3, JointState(bad["theta"], bad["theta_dot"], bad["tau"]), ref)
    assert mon.stopped and drv.stops == 1 and np.all(np.isnan(cmd.u))
    assert mon.reason.startswith("joint knee_pitch: ") and what in mon.reason
    rep = mon.report()
    assert rep["stopped_joint"] == "knee_pitch"
    json.dumps(rep)  # JSON-able
    mon.cycle(4, JointState(q, np.zeros(2), tau), ref)  # latched
    assert drv.stops == 2 and len(drv.writes) == 3


@pytest.mark.parametrize("latencies, what", [
    ((1e-3, float("nan")), "non-finite round trip"),
    ((1e-3,) + (9e-3,) * 5, "the loop would lose its stability margins")])
def test_limb_monitor_times_its_loop_as_the_joint_does(latencies, what):
    """The limb's round-trip check is the single joint's: a non-finite round trip stops at
    once (not counted as one slow sample), a slow loop after ``latency_samples``."""
    drv, mon, q, tau, ref = _leg_monitor()
    for k, lat in enumerate(latencies):
        drv.meas_time_s, drv.latency_s = k * 1e-3, lat
        mon.cycle(k, JointState(q, np.zeros(2), tau), ref)
        assert mon.stopped == (k == len(latencies) - 1), (k, mon.reason)
    assert what in mon.reason and drv.stops == 1


def test_serve_sim_flags_are_checked():
    for args, msg in ((("--plant", "hydraulic-paper", "--robot", "sarcos-leg"), "not both"),
                      (("--plant", "hydraulic-paper", "--experiment", "leg-stiffness"),
                       "--experiment applies to serve-sim --robot"),
                      (("--robot", "sarcos-leg", "--experiment", "leg-quintic"),
                       "case 'single_hip' is a single joint"),
                      (("--robot", "sarcos-leg", "--experiment", "leg-stiffness", "--sensing",
                        "ideal", "--set", "sensing=realistic"),
                       "--set sensing=realistic contradicts --sensing ideal")):
        r = subprocess.run(cli("serve-sim", "--port", "0", "--duration", "0.1", *args),
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_limb_server_refuses_mismatched_scenarios():
    arm = experiments.build_cases("arm-tbvc-contact", {}).cases[0].plant
    leg = experiments.build_cases("leg-stiffness", {}).cases[0].plant
    with pytest.raises(JointlabError, match="drives"):
        LimbServer([Scenario("a", leg), Scenario("b", arm)])
