"""The MIT mini-cheetah CAN protocol: frame packing with its ranges, the special frames, the
driver against the simulated actuator on an in-process bus (lockstep), malformed frames,
range ends and the actuator's CAN timeout, and hyd-step / tbvc-torque through it against
the simulation."""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest

pytest.importorskip("can")

from bus_util import hyd_case, through_the_bus  # noqa: E402

from jointlab.errors import JointlabError  # noqa: E402
from jointlab.hw import mit_can  # noqa: E402
from jointlab.hw.can_sim import LockstepCanBus  # noqa: E402
from jointlab.hw.cia402 import Units  # noqa: E402
from jointlab.hw.mit_can import LockstepBus, MitDriver  # noqa: E402
from jointlab.hw.mit_frames import (  # noqa: E402
    EXIT,
    ZERO,
    MitRanges,
    from_code,
    message,
    pack_command,
    pack_reply,
    to_code,
    unpack_command,
    unpack_reply,
)
from jointlab.hw.safety import SafetyLimits, SafetyMonitor  # noqa: E402
from jointlab.hw.sim_mit import SimMitActuator, sim_mit_ranges  # noqa: E402
from jointlab.signals import Reference  # noqa: E402

_n = itertools.count()
R = MitRanges()  # the mini cheetah's: 12.5 rad, 65 rad/s, 500, 5, 18 N m


def firmware_float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """The mini-cheetah firmware's float_to_uint (truncating)."""
    return int((x - lo) * float((1 << bits) - 1) / (hi - lo))


def test_codes_round_trip_exactly_and_match_the_firmware_layout():
    rng = np.random.default_rng(1)
    for bits, lo, hi in ((16, -R.p_max, R.p_max), (12, -R.v_max, R.v_max), (12, 0, R.kp_max),
                         (12, 0, R.kd_max), (12, -R.t_max, R.t_max)):
        for c in (0, 1, (1 << bits) - 1, *rng.integers(0, 1 << bits, 50).tolist()):
            x = from_code(c, lo, hi, bits)
            assert to_code(x, lo, hi, bits) == (c, False)
            # the firmware decodes what it encoded from the same value (to within its
            # truncation: one code)
            assert abs(firmware_float_to_uint(x + 1e-9, lo, hi, bits) - c) <= 1
    frame, sat = pack_command(R, 1.0, -2.0, 50.0, 1.0, 3.0)
    assert len(frame) == 8 and sat == 0
    p, v, kp, kd, t = unpack_command(R, frame)
    # bit layout: p 16 | v 12 | kp 12 | kd 12 | t 12, big endian
    cp = frame[0] << 8 | frame[1]
    cv = frame[2] << 4 | frame[3] >> 4
    ct = (frame[6] & 0xF) << 8 | frame[7]
    assert cp == to_code(1.0, -R.p_max, R.p_max, 16)[0]
    assert cv == to_code(-2.0, -R.v_max, R.v_max, 12)[0]
    assert ct == to_code(3.0, -R.t_max, R.t_max, 12)[0]
    step = (2 * R.p_max / 65535, 2 * R.v_max / 4095, R.kp_max / 4095, R.kd_max / 4095,
            2 * R.t_max / 4095)
    for got, want, q in zip((p, v, kp, kd, t), (1.0, -2.0, 50.0, 1.0, 3.0), step, strict=True):
        assert abs(got - want) <= q / 2 + 1e-12
    reply = pack_reply(R, 7, 0.25, -1.5, 2.0)
    node, p, v, tau, _, _ = unpack_reply(R, reply)
    assert len(reply) == 6 and node == 7
    assert abs(p - 0.25) <= step[0] / 2 + 1e-12 and abs(v + 1.5) <= step[1] / 2 + 1e-12
    assert abs(tau - 2.0) <= R.tau_max / 4095 + 1e-12


def test_values_outside_the_ranges_are_saturated_and_counted():
    _, sat = pack_command(R, 20.0, 0.0, 600.0, -1.0, 100.0)
    assert sat == 4
    assert unpack_command(R, pack_command(R, 20.0, 0, 0, 0, 100.0)[0])[0] == R.p_max
    with pytest.raises(JointlabError, match="not finite"):
        pack_command(R, math.nan, 0, 0, 0, 0)
    with pytest.raises(JointlabError, match="t_max"):
        MitRanges(t_max=0.0)
    # one check for both buses' unit records (errors.check_positive): NaN, a bool, a string
    for bad in (math.nan, math.inf, True, "5", -1.0):
        with pytest.raises(JointlabError, match=r"MIT range v_max=.*finite number > 0"):
            MitRanges(v_max=bad)
        with pytest.raises(JointlabError, match=r"^gear_ratio=.*finite number > 0"):
            Units(increments_per_rev=4096, gear_ratio=bad)


def pair(case, ranges: MitRanges | None = None, supervise: bool = False):
    ch = f"test-mit-{next(_n)}"
    rg = ranges or sim_mit_ranges(case.plant)
    sim = SimMitActuator(case.plant, LockstepCanBus(ch), 5, 0, rg, case.disturbance, case.x0,
                         threaded=False)
    sim.supervise = supervise
    drv = MitDriver(LockstepBus(LockstepCanBus(ch), (sim,)), 5, rg, 0,
                    command_name=case.plant.command_name)
    drv.sim = sim
    drv.on_close.append(sim.close)
    return drv, sim


def test_enter_command_reply_and_exit():
    case = hyd_case()
    drv, sim = pair(case)
    try:
        drv.start()
        assert sim.motor_mode and sim.counters["steps"] == 0  # enter answers, no step
        m = drv.read()
        rg = drv.ranges
        assert abs(m.theta - sim.clock.meas.theta) <= rg.p_max / 65535 + 1e-12
        for k in range(20):
            drv.write(100.0 * k)
            m = drv.read()
            assert m is not None and drv.meas_time_s == pytest.approx((k + 1) * 1e-3)
            # the actuator applies exactly the command the driver reports as held
            assert drv.held_command() == unpack_command(
                rg, pack_command(rg, 0, 0, 0, 0, 100.0 * k)[0])[4]
        assert sim.counters["steps"] == 20  # one plant period per command frame
        drv.stop()
        assert not sim.motor_mode and drv.joint_stopped()
        steps = sim.counters["steps"]
        drv.write(500.0)  # ignored until enter motor mode again: latched
        assert sim.counters["steps"] == steps and sim.counters["ignored"] >= 1
    finally:
        drv.close()


def test_zero_is_refused_while_in_motor_mode():
    case = hyd_case()
    drv, sim = pair(case)
    try:
        drv.start()
        drv.bus.send(message(5, ZERO))
        assert sim.counters["ignored"] == 1 and sim._offset == 0.0
        drv.bus.send(message(5, EXIT))
        drv.bus.send(message(5, ZERO))
        assert sim._offset == sim.clock.meas.theta
    finally:
        drv.close()


def test_malformed_and_foreign_frames_are_dropped_and_counted():
    case = hyd_case()
    drv, sim = pair(case)
    try:
        drv.start()
        drv.read()
        other = sim.bus
        other.send(message(0, b"\x05\x00\x00"))                 # 3 bytes
        other.send(message(0, pack_reply(drv.ranges, 9, 0, 0, 0)))  # node 9
        drv.write(0.0)
        assert drv.read() is not None
        assert drv.counters["malformed"] == 1 and drv.counters["other_node"] == 1
        drv.bus.send(message(5, b"\x00" * 7))  # a 7-byte command
        assert sim.counters["malformed"] == 1
    finally:
        drv.stop()
        drv.close()


def test_a_reply_at_the_end_of_its_range_stops_the_joint():
    case = hyd_case()
    tight = MitRanges(p_max=math.pi, v_max=4.0, t_max=5e4, tau_max=20.0)  # the hip holds 31 N m
    drv, sim = pair(case, tight)
    mon = SafetyMonitor(case.controller, drv, SafetyLimits.for_plant(case.plant), 1e-3)
    try:
        drv.start()
        mon.rearm()
        mon.cycle(0, drv.read(), Reference(0.5, 0.0, 0.0, 0.0))
        assert mon.stopped and "torque at the end of its range +-20" in mon.reason
        assert drv.counters["at_range_end"] == 1
    finally:
        drv.close()


def test_the_actuator_times_out_without_commands():
    """The firmware's CAN timeout (20 ms here): no command, motor mode off; the driver,
    without replies, leaves it to the loop's watchdog."""
    case = hyd_case()
    drv, sim = pair(case, supervise=True)
    try:
        drv.start()
        assert drv.read() is not None  # the answer to enter motor mode
        t_end = time.perf_counter() + 5.0
        while sim.motor_mode and time.perf_counter() < t_end:
            time.sleep(0.002)
        assert not sim.motor_mode and sim.counters["timeouts"] == 1
        drv.write(100.0)
        assert drv.read() is None  # no reply out of motor mode (the loop's watchdog counts)
    finally:
        drv.close()


def test_url():
    from jointlab.hw.can_bus import parse_bus_url

    b = parse_bus_url("mit://socketcan/can0?node=1&t_max=12&v_max=45", "mit",
                      extra=("master", "t_max", "v_max"))
    assert mit_can.ranges_from(b, MitRanges()).t_max == 12.0
    case = hyd_case()
    with pytest.raises(JointlabError, match="master=1 must be"):
        mit_can.driver_for("mit://virtual/x?node=1&master=1&sim=1", case)
    with pytest.raises(JointlabError, match="t_max='abc' is not a number"):
        mit_can.driver_for("mit://virtual/x?node=1&t_max=abc&sim=1", case)


# -- the experiments through the actuator ---------------------------------------------------

def _compare(name: str, sets: dict | None = None):
    return through_the_bus(name, sets, lambda c: mit_can.driver_for(
        f"mit://virtual/t{next(_n)}?node=1&sim=1", c))


def test_hyd_step_through_the_actuator_is_the_simulation():
    built, sim, bus = _compare("hyd-step")
    for k in ("t90_s", "settling_time_s"):
        assert bus[k] == pytest.approx(sim[k], rel=0.05), k
    # overshoot (2 mrad) and the steady error (1e-5 rad) are within a few codes of the
    # reply's 16-bit position (2 pi / 65535 = 9.6e-5 rad): compared to that resolution
    q = 2 * math.pi / 65535 / built.params["step_rad"]
    assert abs(bus["overshoot"] - sim["overshoot"]) <= 2 * q
    assert abs(bus["steady_error_rad"] - sim["steady_error_rad"]) <= 2 * math.pi / 65535


def test_tbvc_torque_through_the_actuator_is_the_simulation():
    from test_bus_cia402 import TBVC

    built, sim, bus = _compare("tbvc-torque", TBVC)
    for k in ("contact_force_n", "peak_contact_force_n", "max_kd", "contact_torque_nm",
              "contact_time_s", "contact_excess_torque_nm"):
        assert bus[k] == pytest.approx(sim[k], rel=0.05), k
    # the velocity error (0.002 rad/s rms) is one code of the reply's 12-bit velocity
    # (8 rad/s / 4095 = 0.00195 rad/s): quantisation adds at most code / sqrt(12) rms
    code = 2 * sim_mit_ranges(built.cases[0].plant).v_max / 4095
    assert abs(bus["velocity_rms_error_rad_s"] - sim["velocity_rms_error_rad_s"]) \
        <= code / math.sqrt(12)


def test_run_cli_against_the_simulated_actuator(tmp_path, capsys):
    import json

    from jointlab.cli import main
    from jointlab.log.mcap import read_mcap

    rc = main(["run", "tbvc-torque", "--set", "tau_des_nm=5", "--robot",
               "mit://virtual/cli?node=4&sim=1", "--duration", "0.3", "--json", "--out",
               str(tmp_path), "-q"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc in (0, 1)
    assert out["driver"]["node"] == 4 and out["driver"]["commands"] >= 1
    log, info = read_mcap(tmp_path / f"tbvc-torque_{out['cases'][0]['case']}.mcap")
    assert info["complete"] and len(log["t"]) == out["cases"][0]["cycles"]
