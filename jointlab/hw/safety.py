"""The safety monitor: a wrapper around any controller and driver, on by default.

Each cycle ``SafetyMonitor.cycle(k, meas, ref)`` checks the measurement, runs the controller,
checks and limits its command and writes it to the driver. On any violation it *stops the
joint in the same cycle* (``driver.stop()``: the actuator's declared safe stop) and latches:
every later cycle re-sends the stop, whatever the controller or the measurements do, until
``rearm()`` is called explicitly.

Stops: a NaN or infinite value anywhere (the measurement, its sensor time, any field the
driver reports broken in ``meas_fault``, the command, the consistency integral); a joint angle
outside [theta_min, theta_max] or a speed above theta_dot_max; a measurement that stops
arriving for more than ``watchdog_cycles`` cycles (the last command is held until then); a
round trip above ``max_round_trip_s`` on ``latency_samples`` measurements in a row (the
loop losing its margins); theta and theta_dot that disagree (a stuck or failed sensor:
theta moves by other than the integral of theta_dot over ``consistency_cycles``), a sensor
time that does not advance, or one that jumps on every sample so the check could not run;
the joint reporting its own safe stop, or the driver that its session ended (taken over by
another controller, say); an exception in the controller (or, via ``trip``, anywhere in the
loop). Every comparison is written so that a NaN fails it. Commands are saturated to
[u_min, u_max] and rate-limited to du_max per cycle, the first one from the command the joint
is applying (``driver.held_command()``: its safe command after the handshake) (counted, not
stops). The last ``history`` cycles are kept for the error report.

Safe stops by actuator family (``Plant.safe_command``):

* hydraulic: the valve centred (u = 0). No oil flows into or out of the chambers, so the
  trapped oil holds the limb where it is; the torque then bleeds away through leakage
  (d2 ~ 18 /s for the paper's joint, a time constant of ~55 ms), after which the limb sinks
  slowly under gravity until the hard stop. It does not hold a heavy limb up for long.
* electric: zero motor current (u = 0 A). The motor produces no torque; the limb is back-driven
  by gravity through the gear's friction. A brake, where fitted, is the robot's own matter.
"""

from __future__ import annotations

import math
import time
import traceback
from collections import deque
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

from jointlab.errors import JointlabError, check_range
from jointlab.signals import Command, JointState, Reference

if TYPE_CHECKING:
    from jointlab.plants.base import Plant


@dataclass(frozen=True)
class SafetyLimits:
    """Limits in SI / command units. ``consistency_cycles = 0`` disables the sensor check."""

    u_min: float = -5.0e4           # [command units]
    u_max: float = 5.0e4            # [command units]
    du_max: float = 5.0e4           # largest command change per cycle [command units]
    theta_min: float = -math.pi     # [rad]
    theta_max: float = math.pi      # [rad]
    theta_dot_max: float = 10.0     # [rad/s]
    watchdog_cycles: int = 20       # cycles the last command is held without a measurement
    consistency_cycles: int = 50    # window of the theta / theta_dot consistency check
    consistency_tol_rad: float = 0.01  # allowed disagreement over that window [rad]
    max_round_trip_s: float = 4e-3  # command -> acknowledging measurement, where measured [s]
    latency_samples: int = 5        # ... exceeded on this many measurements in a row: stop

    def __post_init__(self) -> None:
        if not self.u_min < self.u_max:
            raise JointlabError(f"u_min={self.u_min!r} must be below u_max={self.u_max!r}")
        if not self.theta_min < self.theta_max:
            raise JointlabError(f"theta_min={self.theta_min!r} must be below "
                                f"theta_max={self.theta_max!r}")
        check_range("du_max", self.du_max, 0.0, math.inf, lo_open=True, hi_open=True)
        check_range("theta_dot_max", self.theta_dot_max, 0.0, math.inf, lo_open=True)
        check_range("watchdog_cycles", self.watchdog_cycles, 1, 10000)
        check_range("consistency_cycles", self.consistency_cycles, 0, 100000)
        check_range("consistency_tol_rad", self.consistency_tol_rad, 0.0, 100.0, lo_open=True)
        check_range("max_round_trip_s", self.max_round_trip_s, 0.0, 1.0, lo_open=True)
        check_range("latency_samples", self.latency_samples, 1, 1000)

    @classmethod
    def for_plant(cls, plant: Plant) -> SafetyLimits:
        """Defaults for a plant's actuator family, inside its hard stops where it has them.

        hydraulic: |u| <= 5e4 controller valve units and 5e4 per cycle (the paper's 0.1 rad
        step asks 4.05e4 in one cycle: K_pos 4500 x 0.1 rad x K_torque 90), 10 rad/s;
        electric: |u| <= 50 A and 50 A per cycle, 20 rad/s. A lab sets its own.
        """
        from jointlab.plants.base import HydraulicPlant

        kw: dict = {}
        if plant.family == "electric":
            kw.update(u_min=-50.0, u_max=50.0, du_max=50.0, theta_dot_max=20.0)
        if isinstance(plant, HydraulicPlant):
            lo, hi = plant.stops()
            kw.update(theta_min=float(lo) - 0.05, theta_max=float(hi) + 0.05)
        return cls(**kw)


#: a gap between measurements longer than this many periods restarts the consistency window
MAX_GAP_PERIODS = 3.5
#: ... but on this many measurements in a row it is a stop (the check could never run)
MAX_GAPS_IN_ROW = 5


class SafetyMonitor:
    """Runs ``controller`` on ``driver`` within ``limits``; see the module docstring."""

    def __init__(self, controller, driver, limits: SafetyLimits | None = None,
                 period_s: float = 1e-3, history: int = 50) -> None:
        self.controller = controller
        self.driver = driver
        self.limits = limits or SafetyLimits()
        self.period_s = float(period_s)
        self.history: deque = deque(maxlen=history)
        self.rearm()
        self.stops = 0

    # -- state -------------------------------------------------------------------------
    def rearm(self) -> None:
        """Clear a latched stop and the watchdog; the controller is reset."""
        self.stopped = False
        self.reason: str | None = None
        self.stop_cycle: int | None = None
        self.stop_time: float | None = None
        self.stale = 0
        self.t_last_fresh = time.perf_counter()
        self._initial_command()
        self.saturated = 0
        self.rate_limited = 0
        self.held = 0
        self.compute_s = 0.0
        self._th: deque = deque()
        self._om: deque = deque()
        self._om_sum = 0.0
        self._prev: tuple[float, float] | None = None
        self._t_sensor: float | None = None
        self._gaps = 0
        self._slow = 0  # measurements in a row with a round trip above the limit
        self.max_latency_s = 0.0
        self._lockstep = False
        self.controller.reset()

    def _initial_command(self) -> None:
        """``u_last`` and ``tau_des_last`` at (re)arming: the first command is rate-limited
        from what the joint is doing (its held command; 0 if none)."""
        held = self.driver.held_command()
        self.u_last = float(held) if held is not None and math.isfinite(held) else 0.0
        self.tau_des_last = 0.0

    def trip(self, reason: str, k: int | None = None) -> None:
        """Stop the joint now and latch (the first reason is kept)."""
        if not self.stopped:
            self.stopped = True
            self.reason = reason
            self.stop_cycle = k
            self.stop_time = time.perf_counter()
            self.stops += 1
        self.u_last = math.nan
        try:
            self.driver.stop()
        except Exception as e:  # noqa: BLE001 - the stop must not raise out of the loop
            self.reason = f"{self.reason}; and driver.stop failed: {e!r}"

    def lockstep(self, wait_s: float) -> None:
        """The joint runs on the lockstep clock (``LoopConfig.lockstep``): the round trip is
        not checked (it measures the machine, not the joint: the plant waits for each
        command), and the watchdog stops when a cycle's ``wait_s`` [s] passed without an
        answer. Call after ``rearm``."""
        self._lockstep = True
        self._lockstep_wait_s = float(wait_s)

    def trip_exception(self, where: str, exc: BaseException, k: int | None = None) -> None:
        """Stop for an exception raised in the loop (kept with its traceback's last line)."""
        tb = traceback.extract_tb(exc.__traceback__)
        at = f" at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno}" if tb else ""
        self.trip(f"exception in {where}: {type(exc).__name__}: {exc}{at}", k)

    # -- one cycle ---------------------------------------------------------------------
    def _timing(self, k: int, meas, t: float):
        """The loop's timing checks of one measurement at sensor time ``t`` [s]: the round
        trip (non-finite: a stop at once; above the limit on ``latency_samples`` in a row)
        and the sensor time advancing; the stop's command, or None."""
        lim = self.limits
        lat = None if self._lockstep else self.driver.latency_s
        if lat is not None:
            if not math.isfinite(lat):
                return self._stop(k, meas, f"non-finite round trip {lat!r} s")
            self.max_latency_s = max(self.max_latency_s, lat)
            self._slow = self._slow + 1 if lat > lim.max_round_trip_s else 0
            if self._slow >= lim.latency_samples:
                return self._stop(k, meas, f"round trip {lat * 1e3:.2f} ms above the latency "
                                           f"limit {lim.max_round_trip_s * 1e3:g} ms on "
                                           f"{self._slow} measurements in a row: the loop "
                                           f"would lose its stability margins")
        if self._t_sensor is not None and not t > self._t_sensor:
            return self._stop(k, meas, f"sensor time did not advance ({t!r} s after "
                                       f"{self._t_sensor!r} s): a stuck or replayed "
                                       f"measurement")
        self._t_sensor = t
        return None

    def _gap_stop(self, k: int, meas):
        return self._stop(k, meas, f"sensor time jumped by more than {MAX_GAP_PERIODS:g} "
                                   f"periods on {self._gaps} measurements in a row: the "
                                   f"consistency check cannot run")

    def cycle(self, k: int, meas: JointState | None, ref: Reference) -> Command:
        """Check, compute, limit and write one cycle's command; returns what was written
        (u NaN while stopped: the driver is in its safe stop)."""
        lim = self.limits
        gated = self._gate(k, meas)
        if gated is not None:
            return gated
        assert meas is not None
        th, om, tau = meas.theta, meas.theta_dot, meas.tau
        if not (math.isfinite(th) and math.isfinite(om) and math.isfinite(tau)):
            return self._stop(k, meas, f"non-finite measurement (theta={th!r}, "
                                       f"theta_dot={om!r}, tau={tau!r})")
        fault = self.driver.meas_fault
        if fault:
            return self._stop(k, meas, f"bad measurement: {fault}")
        t_meas = self.driver.meas_time_s
        t = k * self.period_s if t_meas is None else t_meas
        if not math.isfinite(t):
            return self._stop(k, meas, f"non-finite sensor time {t!r} s in the measurement")
        if not lim.theta_min <= th <= lim.theta_max:
            return self._stop(k, meas, f"theta={th:.4g} rad outside the position limits "
                                       f"[{lim.theta_min:g}, {lim.theta_max:g}] rad")
        if not abs(om) <= lim.theta_dot_max:
            return self._stop(k, meas, f"|theta_dot|={abs(om):.4g} rad/s above the velocity "
                                       f"limit {lim.theta_dot_max:g} rad/s")
        timing = self._timing(k, meas, t)
        if timing is not None:
            return timing
        if lim.consistency_cycles:
            err = self._consistency(th, om, t)
            if not err <= lim.consistency_tol_rad:
                return self._stop(k, meas, f"sensor inconsistency: theta moved {err:.3g} rad "
                                           f"other than the integral of theta_dot over "
                                           f"{lim.consistency_cycles} cycles (stuck or failed "
                                           f"sensor)")
            if self._gaps >= MAX_GAPS_IN_ROW:
                return self._gap_stop(k, meas)
        t0 = time.perf_counter()
        try:
            cmd = self.controller.step(meas, ref)
            u, tau_des = float(cmd.u), float(cmd.tau_des)
        except Exception as e:  # noqa: BLE001 - any controller fault stops the joint
            self.trip_exception("controller.step", e, k)
            self._record(k, meas, "exception")
            return Command(math.nan, math.nan)
        finally:
            self.compute_s = time.perf_counter() - t0
        if not (math.isfinite(u) and math.isfinite(tau_des)):
            return self._stop(k, meas, f"non-finite command (u={u!r}, tau_des={tau_des!r})")
        if u > lim.u_max or u < lim.u_min:
            u = min(max(u, lim.u_min), lim.u_max)
            self.saturated += 1
        u_prev = self.u_last if math.isfinite(self.u_last) else 0.0
        if abs(u - u_prev) > lim.du_max:  # from the first cycle on: from the held command
            u = u_prev + math.copysign(lim.du_max, u - u_prev)
            self.rate_limited += 1
        self.driver.write(u)
        self.u_last, self.tau_des_last = u, tau_des
        self._record(k, meas, "")
        return Command(u, tau_des)

    #: what the joint server drives and what a stop does, in the stop reasons
    _DRIVEN = "the joint"
    _ALL_STOPPED = "the joint was stopped"

    def _gate(self, k: int, meas: JointState | None) -> Command | None:
        """The start of a cycle: the command while stopped, on the driver's own stop, or
        without a measurement (the held command, or the watchdog's stop); None with a fresh
        measurement, which the cycle then checks."""
        lim = self.limits
        self.compute_s = 0.0
        if self.stopped:
            self._record(k, meas, "stopped")
            self.driver.stop()
            return self._nan()
        if self.driver.joint_stopped():
            return self._stop(k, meas, self.driver.stop_reason() or
                              f"{self._DRIVEN} reports its safe stop (its own watchdog or a "
                              "stop request)")
        if meas is None:
            # (the consistency window goes on: the sensor time says how long the gap was)
            self.stale += 1
            late = time.perf_counter() - self.t_last_fresh
            if not (self.stale <= lim.watchdog_cycles and
                    late <= (lim.watchdog_cycles + 1.5) * self.period_s) or self._lockstep:
                cyc = "cycle" if self.stale == 1 else "cycles"
                limit = f"the limit: {self._lockstep_wait_s:g} s on the lockstep clock" \
                    if self._lockstep else f"the limit: {lim.watchdog_cycles} periods of " \
                    f"{self.period_s * 1e3:g} ms"
                self.trip(f"watchdog: no measurement for {late * 1e3:.1f} ms ({self.stale} "
                          f"{cyc} without one; {limit}); {self._ALL_STOPPED}", k)
                self._record(k, meas, "watchdog")
                return self._nan()
            self.held += 1
            self.driver.write(self.u_last)
            self._record(k, meas, "held")
            return Command(self.u_last, self.tau_des_last)
        self.stale = 0
        self.t_last_fresh = time.perf_counter()
        return None

    def _nan(self) -> Command:
        """The command of a stopped joint: NaN (the driver is in its safe stop)."""
        return Command(math.nan, math.nan)

    def _stop(self, k: int, meas, reason: str) -> Command:
        self.trip(reason, k)
        self._record(k, meas, "stop")
        return self._nan()

    def _consistency(self, th: float, om: float, t: float) -> float:
        """|theta change - integral of theta_dot| over the last n intervals [rad].

        t: the measurement's time [s] (the sensor's clock where the driver gives it), so a
        skipped sample does not count as a disagreement; theta_dot is integrated by
        trapezoids, and a gap over ``MAX_GAP_PERIODS`` restarts the window."""
        n = self.limits.consistency_cycles
        if self._prev is not None and t - self._prev[1] > MAX_GAP_PERIODS * self.period_s:
            self._reset_window()  # a gap (a stall): the integral across it means nothing
            self._gaps += 1
        elif self._prev is not None:
            self._gaps = 0
        if self._prev is not None:
            om_p, t_p = self._prev
            inc = 0.5 * (om_p + om) * (t - t_p)  # trapezoid
            self._om.append(inc)
            self._om_sum += inc
            if len(self._om) > n:
                self._om_sum -= self._om.popleft()
        self._prev = (om, t)
        self._th.append(th)
        if len(self._th) > n + 1:
            self._th.popleft()
        # checked from the second sample on (a window that keeps restarting after stalls must
        # still catch a stuck sensor), over at most n intervals
        return abs((self._th[-1] - self._th[0]) - self._om_sum)

    def _reset_window(self) -> None:
        self._th.clear()
        self._om.clear()
        self._om_sum = 0.0
        self._prev = None

    def _record(self, k: int, meas: JointState | None, event: str) -> None:
        self.history.append((k, meas.theta if meas else None, meas.theta_dot if meas else None,
                             meas.tau if meas else None, self.u_last, self.tau_des_last, event))

    # -- report ------------------------------------------------------------------------
    def report(self) -> dict:
        """Stop state, counters and the last cycles (JSON-able; NaN written as null)."""
        keys = ("cycle", "theta", "theta_dot", "tau", "u", "tau_des", "event")
        last = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                 for k, v in zip(keys, row, strict=True)} for row in self.history]
        return {"stopped": self.stopped, "reason": self.reason, "stop_cycle": self.stop_cycle,
                "saturated_cycles": self.saturated, "rate_limited_cycles": self.rate_limited,
                "held_cycles": self.held, "max_round_trip_s": self.max_latency_s,
                "limits": asdict(self.limits), "last_cycles": last}
