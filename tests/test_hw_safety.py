"""SafetyMonitor: every stop happens in the cycle of the fault and stays latched."""

from __future__ import annotations

import math

import pytest

from jointlab.control import HydraulicTorqueServo, PositionVelocity
from jointlab.errors import JointlabError
from jointlab.hw.driver import Driver
from jointlab.hw.safety import SafetyLimits, SafetyMonitor
from jointlab.plants import make_plant
from jointlab.signals import Command, JointState, Reference

REF = Reference(0.5, 0.0, 0.0, 0.0)
OK = JointState(0.5, 0.0, 10.0)


class FakeDriver(Driver):
    """Records what the monitor writes; no clock."""

    def __init__(self) -> None:
        self.writes: list[float] = []
        self.stops = 0
        self.stopped = False

    def start(self, x0=None, timeout_s=1.0) -> float:
        return 0.0

    def read(self, wait_s=0.0):
        return None

    def write(self, u: float) -> None:
        assert math.isfinite(u), "a non-finite command reached the driver"
        assert not self.stopped, "a command reached a stopped joint"
        self.writes.append(u)

    def stop(self) -> None:
        self.stops += 1
        self.stopped = True


class Const:
    """A controller returning a fixed command (or raising)."""

    def __init__(self, u: float = 1.0, raise_at: int | None = None) -> None:
        self.u, self.raise_at, self.k = u, raise_at, 0

    def reset(self) -> None:
        self.k = 0

    def step(self, meas, ref) -> Command:
        self.k += 1
        if self.raise_at is not None and self.k > self.raise_at:
            raise RuntimeError("boom")
        return Command(self.u, 2.0)


def monitor(ctrl=None, **lim) -> tuple[SafetyMonitor, FakeDriver]:
    d = FakeDriver()
    return SafetyMonitor(ctrl or Const(), d, SafetyLimits(**lim)), d


@pytest.mark.parametrize("channel", ["theta", "theta_dot", "tau"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_measurement_stops_in_same_cycle_and_latches(channel, bad):
    m, d = monitor()
    for k in range(5):
        m.cycle(k, OK, REF)
    vals = {"theta": 0.5, "theta_dot": 0.0, "tau": 10.0, channel: bad}
    cmd = m.cycle(5, JointState(**vals), REF)
    assert m.stopped and m.stop_cycle == 5 and d.stops == 1 and len(d.writes) == 5
    assert math.isnan(cmd.u) and "non-finite measurement" in m.reason
    for k in range(6, 50):  # later valid measurements and commands move nothing
        m.cycle(k, OK, REF)
    assert len(d.writes) == 5 and m.stopped and m.stop_cycle == 5
    assert d.stops == 1 + 44  # the stop is re-sent every cycle while latched


@pytest.mark.parametrize("field", ["u", "tau_des"])
def test_nonfinite_command_stops_in_same_cycle(field):
    class Bad(Const):
        def step(self, meas, ref):
            c = super().step(meas, ref)
            if self.k == 3:
                return Command(math.nan, 1.0) if field == "u" else Command(1.0, math.inf)
            return c

    m, d = monitor(Bad())
    for k in range(10):
        m.cycle(k, OK, REF)
    assert m.stop_cycle == 2 and len(d.writes) == 2 and "non-finite command" in m.reason


def test_rearm_is_explicit():
    m, d = monitor()
    m.cycle(0, JointState(math.nan, 0, 0), REF)
    m.cycle(1, OK, REF)
    assert m.stopped and not d.writes
    m.rearm()
    d.stopped = False
    m.cycle(2, OK, REF)
    assert not m.stopped and d.writes == [1.0]


def test_watchdog_holds_last_command_n_cycles_then_stops():
    m, d = monitor(watchdog_cycles=20)
    m.cycle(0, OK, REF)
    for k in range(1, 21):
        m.cycle(k, None, REF)
        assert not m.stopped
    assert d.writes == [1.0] * 21  # 1 computed + 20 held
    m.cycle(21, None, REF)
    assert m.stopped and m.stop_cycle == 21 and "watchdog" in m.reason
    m.cycle(22, OK, REF)
    assert m.stopped and len(d.writes) == 21


def test_fresh_measurement_resets_watchdog():
    # (a measurement only every 5th cycle leaves the consistency check no window to run in,
    # itself a stop: see test_a_sensor_clock_that_always_jumps_is_a_stop; off here)
    m, d = monitor(watchdog_cycles=5, consistency_cycles=0)
    for k in range(40):
        m.cycle(k, None if k % 5 else OK, REF)  # 4 missing in a row, never 6
    assert not m.stopped and m.held == 32


def test_position_and_velocity_limits():
    m, _ = monitor(theta_min=-0.4, theta_max=1.0)
    m.cycle(0, JointState(1.01, 0.0, 0.0), REF)
    assert m.stopped and "position limits" in m.reason
    m, _ = monitor(theta_dot_max=2.0)
    m.cycle(0, JointState(0.0, -2.5, 0.0), REF)
    assert m.stopped and "velocity limit" in m.reason


def test_saturation_and_rate_limit():
    m, d = monitor(Const(u=100.0), u_min=-10.0, u_max=50.0, du_max=20.0)
    for k in range(5):
        m.cycle(k, OK, REF)
    # the first command is rate-limited from what the joint applies (0 here: unknown)
    assert d.writes == [20.0, 40.0, 50.0, 50.0, 50.0]
    m, d = monitor(Const(u=-100.0), u_min=-50.0, u_max=50.0, du_max=20.0)
    m.u_last = 0.0
    for k in range(1, 6):
        m.cycle(k, OK, REF)
    assert d.writes == [-20.0, -40.0, -50.0, -50.0, -50.0]
    assert m.rate_limited == 2 and m.saturated == 5 and not m.stopped


def test_exception_in_controller_stops_and_keeps_history():
    m, d = monitor(Const(raise_at=60))
    for k in range(100):
        m.cycle(k, OK, REF)
    assert m.stopped and m.stop_cycle == 60 and "RuntimeError: boom" in m.reason
    rep = m.report()
    assert len(rep["last_cycles"]) == 50
    assert rep["last_cycles"][0]["cycle"] == 50 and rep["last_cycles"][-1]["cycle"] == 99


def test_consistency_check_catches_stuck_sensor_not_real_motion():
    """A real step of the paper's joint passes; theta frozen while theta_dot says it moves
    trips the check, within (tol / speed) of the freeze."""
    plant = make_plant("hydraulic-paper")
    ctrl = HydraulicTorqueServo(90.0, PositionVelocity(4500.0, 250.0))
    m, _ = monitor(ctrl, consistency_cycles=50, consistency_tol_rad=0.01)
    meas = plant.reset(0.5, 0.0, None)
    ref = Reference(0.6, 0.0, 0.0, 0.0)
    frozen = None
    for k in range(400):
        cmd = m.cycle(k, meas if frozen is None else frozen, ref)
        assert not m.stopped, m.reason
        meas = plant.step(cmd.u)
        if k == 60:
            break
    frozen = meas  # theta_dot ~ 1 rad/s at 60 ms into the step
    assert abs(frozen.theta_dot) > 0.5
    for k in range(61, 200):
        cmd = m.cycle(k, JointState(frozen.theta, meas.theta_dot, meas.tau), ref)
        if m.stopped:
            break
        meas = plant.step(cmd.u)
    assert m.stopped and "sensor inconsistency" in m.reason
    assert m.stop_cycle - 60 <= 0.01 / 0.5 / 1e-3 + 1


def test_joint_reporting_its_stop_stops_the_monitor():
    m, d = monitor()
    m.cycle(0, OK, REF)
    d.stopped = True
    d.joint_stopped = lambda: True
    m.cycle(1, OK, REF)
    assert m.stopped and "reports its safe stop" in m.reason


def test_limits_validation_and_family_defaults():
    with pytest.raises(JointlabError, match="u_min"):
        SafetyLimits(u_min=1.0, u_max=0.0)
    with pytest.raises(JointlabError, match="watchdog_cycles"):
        SafetyLimits(watchdog_cycles=0)
    lim = SafetyLimits.for_plant(make_plant("hydraulic-paper"))
    assert lim.theta_min == pytest.approx(-0.464 - 0.05) and lim.u_max >= 40500.0
    assert make_plant("hydraulic-paper").safe_command() == 0.0


def test_a_stall_during_motion_is_not_a_sensor_fault():
    """The loop stalls 20 ms mid-step while the joint moves on (the sensor clock jumps): the
    consistency window restarts instead of tripping on the integral across the gap."""
    plant = make_plant("hydraulic-paper")
    ctrl = HydraulicTorqueServo(90.0, PositionVelocity(4500.0, 250.0))
    m, d = monitor(ctrl)
    meas = plant.reset(0.5, 0.0, None)
    ref = Reference(0.6, 0.0, 0.0, 0.0)
    steps = 0
    for k in range(300):
        d.meas_time_s = steps * 1e-3
        cmd = m.cycle(k, meas, ref)
        assert not m.stopped, m.reason
        for _ in range(20 if k == 40 else 1):  # the stall: 20 plant periods on a held command
            meas = plant.step(cmd.u)
            steps += 1
    assert m.held == 0
