"""The real-time loop: a controller at 1 kHz against a driver, on a deadline schedule.

Cycle k has the absolute deadline ``t_start + k * period``: the loop sleeps until
``spin_s`` before it, then spins on ``time.perf_counter`` (no drift, no accumulated sleep
error). A cycle that finishes after the next deadline is an overrun; deadlines that have
already passed are skipped (counted), never run late in a burst. Per cycle it records the
lateness (wake-up minus deadline [s]) and the controller's compute time [s].

During the run garbage collection is disabled (after ``gc.freeze()`` of what exists) and the
interpreter's thread switch interval is shortened so the log writer thread cannot hold the
GIL across a deadline; rows go to the MCAP writer through a non-blocking queue. Asked for,
the loop's thread runs SCHED_FIFO, pinned to CPUs, with the process's memory locked
(``jointlab.hw.realtime``), all undone at the end.
"""

from __future__ import annotations

import gc
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from jointlab.errors import JointlabError, check_range
from jointlab.hw import realtime
from jointlab.hw.driver import Driver
from jointlab.hw.safety import SafetyMonitor
from jointlab.log import Log
from jointlab.log.mcap import FIELDS
from jointlab.log.ros2 import Layout
from jointlab.signals import JointState, Reference, Start


@dataclass(frozen=True)
class LoopConfig:
    """period_s: control period [s]; spin_s: busy-wait before each deadline [s]; read_wait_s:
    how long a cycle waits for a measurement that is not there yet [s]; phase_s: first
    deadline after the driver's first measurement [s]; switch_interval_s: the interpreter's
    thread switch interval during the run [s]; rt_priority: SCHED_FIFO priority of the
    loop's thread (1..99; 0: the normal policy); cpus: CPUs to pin it to (empty: any);
    lock_memory: mlockall the process for the run (no page faults in a cycle); lockstep:
    the simulated joint's lockstep clock (``jointlab.hw.driver``: its plant advances one
    period per command): at most real time, but no skipped cycles (a late cycle moves the
    deadlines on), each cycle waits up to ``lockstep_wait_s`` [s] for the measurement that
    answers the last command, so a slow machine slows the run and never breaks it (for the
    robot path's logic, tests and CI; timing work needs the real-time clock)."""

    period_s: float = 1e-3
    spin_s: float = 5e-5
    read_wait_s: float = 2e-4
    phase_s: float = 2e-4
    switch_interval_s: float = 1e-4
    gc_off: bool = True
    rt_priority: int = 0
    cpus: tuple[int, ...] = ()
    lock_memory: bool = False
    lockstep: bool = False
    lockstep_wait_s: float = 5.0
    #: how long the handshake waits for the joint's answer [s] (a loaded machine starts a
    #: joint server's process slowly)
    start_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        check_range("lockstep_wait_s", self.lockstep_wait_s, 1e-3, 60.0)
        check_range("start_timeout_s", self.start_timeout_s, 1e-3, 600.0)
        check_range("period_s", self.period_s, 1e-5, 1.0)
        check_range("spin_s", self.spin_s, 0.0, self.period_s)
        check_range("read_wait_s", self.read_wait_s, 0.0, self.period_s)
        check_range("phase_s", self.phase_s, 0.0, self.period_s)
        check_range("switch_interval_s", self.switch_interval_s, 1e-6, 0.1)
        realtime.check(self.rt_priority, self.cpus)


def percentiles(x: np.ndarray) -> dict[str, float]:
    """p50, p99, p99.9 and max of x [s], keys suffixed _s (NaN when empty)."""
    x = np.asarray(x, dtype=float)
    if not x.size:
        return {"p50_s": math.nan, "p99_s": math.nan, "p999_s": math.nan, "max_s": math.nan}
    p = np.percentile(x, [50, 99, 99.9])
    return {"p50_s": float(p[0]), "p99_s": float(p[1]), "p999_s": float(p[2]),
            "max_s": float(x.max())}


#: the contact sensor's columns of a limb's rows, after its ``Layout`` columns (force [N],
#: point [m]; the driver's ``contact``), not in the MCAP messages
CONTACT_LOG = ("contact_fx_n", "contact_fy_n", "contact_fz_n", "contact_x_m", "contact_y_m",
               "contact_z_m")


def limb_row(t: float, last: JointState, cmd, r: Reference, lateness: float, compute: float,
             fresh: bool, stopped: bool, meas_time, applied, contact) -> np.ndarray:
    """One cycle of a limb: its ``Layout`` columns, then ``CONTACT_LOG``."""
    n = len(np.atleast_1d(last.theta))
    nan = np.full(n, math.nan)
    td, u = (nan, nan) if cmd is None else (cmd.tau_des, cmd.u)
    return np.concatenate(([t], last.theta, last.theta_dot, last.tau, td, u, r.theta,
                           r.theta_dot, r.tau_ff,
                           [lateness, compute, float(fresh), float(stopped),
                            math.nan if meas_time is None else meas_time],
                           nan if applied is None else applied, contact))


def wait_until(deadline: float, spin_s: float) -> float:
    """Sleep until ``spin_s`` before ``deadline`` (perf_counter seconds), spin to it; returns
    the wake-up time."""
    now = time.perf_counter()
    if deadline - now > spin_s:
        time.sleep(deadline - now - spin_s)
    now = time.perf_counter()
    while now < deadline:
        now = time.perf_counter()
    return now


def next_cycle(k: int, end: float, t0: float, period: float, n: int) -> tuple[int, int, int]:
    """After cycle k, which finished at ``end`` (perf_counter s; deadlines t0 + k period):
    (the next cycle to run, 1 if k overran the next deadline else 0, deadlines skipped).
    A deadline already passed is skipped, never run late."""
    k += 1
    if end <= t0 + k * period:
        return k, 0, 0
    k_next = int(math.ceil((end - t0) / period))
    if k_next > k:
        return k_next, 1, min(k_next, n) - k
    return k, 1, 0


class StopSignals:
    """SIGTERM, SIGHUP and SIGINT as a request to stop the joint, for a ``with`` block.

    The handler only notes the first signal (``signum``); ``run_loop`` sees it at its next
    cycle, stops the joint (the driver's STOP, re-sent while it winds down) and ends, so
    the log is closed and the caller can report and exit. Installed only in the main thread
    (Python delivers signals there); elsewhere the block changes nothing.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}

    def _handle(self, signum: int, frame: object) -> None:
        if self.signum is None:
            self.signum = signum

    @property
    def name(self) -> str:
        """The signal's name (e.g. SIGTERM); empty while none arrived."""
        return "" if self.signum is None else signal.Signals(self.signum).name

    @property
    def reason(self) -> str:
        """The stop reason for the safety monitor."""
        return f"{self.name} received: the joint was stopped on request"


@dataclass
class LoopResult:
    """A run: its Log (one row per executed cycle), stats and the safety report."""

    log: Log
    cycles: int
    overruns: int
    skipped: int
    lateness: dict
    compute: dict
    safety: dict
    driver: dict = field(default_factory=dict)
    logger: dict | None = None
    stopped_at_s: float | None = None
    last_fresh_to_stop_s: float | None = None
    realtime: dict = field(default_factory=dict)

    @property
    def stopped(self) -> bool:
        return bool(self.safety.get("stopped"))

    @property
    def reason(self) -> str | None:
        return self.safety.get("reason")

    def summary(self) -> dict:
        """JSON-able summary (lateness / compute time in s)."""
        return {"cycles": self.cycles, "overruns": self.overruns, "skipped_cycles": self.skipped,
                "lateness": self.lateness, "compute": self.compute,
                "stopped": self.stopped, "reason": self.reason,
                "stopped_at_s": self.stopped_at_s,
                "last_measurement_to_stop_s": self.last_fresh_to_stop_s,
                "safety": {k: v for k, v in self.safety.items() if k != "last_cycles"},
                "driver": self.driver, "log": self.logger, "realtime": self.realtime}


def run_loop(driver: Driver, monitor: SafetyMonitor, reference, duration: float,
             x0: Start | None = None, config: LoopConfig | None = None,
             logger=None, stop_after_stop_s: float = 0.05,
             signals: StopSignals | None = None,
             on_start: Callable[[], None] | None = None) -> LoopResult:
    """Run ``monitor`` (controller + safety) on ``driver`` for ``duration`` [s].

    reference: object with ``sample(t_array) -> Reference`` (sampled once, before the run);
    x0: the simulated joint's start state (real joints ignore it); logger: an
    ``McapLogWriter`` (or None); signals: a ``StopSignals`` whose signal stops the joint at
    the next cycle; on_start: called once the joint answered the handshake, before the first
    cycle (a robot run publishes its log there: a refused run leaves the old one). After a
    safety stop the loop keeps re-sending the stop for
    ``stop_after_stop_s`` [s] and ends. The driver is stopped at the end in every case.
    The log has one row per executed cycle (columns ``jointlab.log.mcap.FIELDS``); a row without a
    new measurement repeats the last one with fresh = 0; while stopped u and tau_des are NaN.
    """
    cfg = config or LoopConfig()
    check_range("duration", duration, 0.0, 1e6, lo_open=True)
    T = cfg.period_s
    n = int(round(duration / T))
    if n < 1:
        raise JointlabError(f"duration={duration:g} s is shorter than one period {T:g} s")
    t = np.arange(n) * T
    ref = reference.sample(t)
    nj = int(getattr(driver, "n_joints", 1))  # a limb's driver: (nj,) arrays
    shape = t.shape if nj == 1 else (nj, n)
    arrs = [np.broadcast_to(np.asarray(getattr(ref, f), dtype=float), shape)
            for f in ("theta", "theta_dot", "theta_ddot", "tau_ff")]
    if not all(np.all(np.isfinite(a)) for a in arrs):
        raise JointlabError("reference contains NaN or inf")
    if nj == 1:
        refs = [Reference(a, b, c, d) for a, b, c, d in
                zip(*(a.tolist() for a in arrs), strict=True)]
        names: tuple[str, ...] = FIELDS
    else:
        ref_cols = [np.ascontiguousarray(a.T) for a in arrs]
        refs = [Reference(*(c[k] for c in ref_cols)) for k in range(n)]
        layout = Layout(tuple(driver.joints))  # type: ignore[attr-defined]
        names = layout.columns + CONTACT_LOG
        n_pushed = len(layout.columns)
    buf = np.full((n, len(names)), np.nan)
    ran = np.zeros(n, dtype=bool)
    overruns = skipped = 0
    stop_k: int | None = None
    last_fresh_t = None
    fresh_to_stop = None
    nan = math.nan
    push = logger.push if logger is not None else None

    last = JointState(nan, nan, nan) if nj == 1 else \
        JointState(*(np.full(nj, nan) for _ in range(3)))  # type: ignore[arg-type]
    # before anything else changes: a refusal leaves the process as it was
    restore_rt = realtime.apply(cfg.rt_priority, cfg.cpus, cfg.lock_memory)
    rt = {**realtime.state(), "memory_locked": cfg.lock_memory}
    old_switch = sys.getswitchinterval()
    gc_was = gc.isenabled()
    if cfg.gc_off:  # before the joint is armed: a full collection can take tens of ms
        gc.collect()
        gc.freeze()
        gc.disable()
    k = 0
    try:
        d: Driver | None = driver
        while cfg.lockstep and d is not None:  # (a wrapper's inner driver too: faults)
            d.lockstep = True
            d = getattr(d, "inner", None)
        t_first = driver.start(x0, timeout_s=cfg.start_timeout_s)
        if on_start is not None:
            on_start()
        monitor.rearm()  # after the handshake: the watchdog counts from the first measurement
        if cfg.lockstep:
            monitor.lockstep(cfg.lockstep_wait_s)
        sys.setswitchinterval(cfg.switch_interval_s)
        t0 = t_first + cfg.phase_s
        read_wait = cfg.lockstep_wait_s if cfg.lockstep else cfg.read_wait_s
        while k < n:
            if cfg.lockstep:  # at most real time; late: no cycle skipped, the clock moved on
                now = time.perf_counter()
                if now > t0 + k * T:
                    t0 = now - k * T
                deadline = t0 + k * T
                wake = wait_until(deadline, cfg.spin_s) if deadline > now else now
            else:
                deadline = t0 + k * T
                wake = wait_until(deadline, cfg.spin_s)
            meas = None
            if signals is not None and signals.signum is not None and not monitor.stopped:
                monitor.trip(signals.reason, k)
            applied = nan
            held = None
            try:
                meas = driver.read(read_wait)
                held = driver.held_command()  # what drove the joint to this measurement
                applied = nan if held is None else (float(held) if nj == 1 else held)
                cmd = monitor.cycle(k, meas, refs[k])
            except Exception as e:  # noqa: BLE001 - any fault in the loop stops the joint
                monitor.trip_exception("the loop", e, k)
                cmd = None
            fresh = meas is not None
            if meas is not None:
                last_fresh_t = wake
                last = meas
            if monitor.stopped and stop_k is None:
                stop_k = k
                fresh_to_stop = (time.perf_counter() - last_fresh_t) if last_fresh_t \
                    else None
                if logger is not None:
                    logger.event(k * T, monitor.reason or "stopped")
            r = refs[k]
            if nj > 1:
                lrow = limb_row(k * T, last, cmd, r, wake - deadline, monitor.compute_s, fresh,
                                monitor.stopped, driver.meas_time_s,
                                None if held is None else applied,
                                driver.contact)  # type: ignore[attr-defined]
                buf[k] = lrow
                ran[k] = True
                if push is not None:
                    push(tuple(lrow[:n_pushed].tolist()))
                if stop_k is not None and (k - stop_k) * T >= stop_after_stop_s:
                    break
                if cfg.lockstep:
                    k += 1
                    continue
                k, over, skip = next_cycle(k, time.perf_counter(), t0, T, n)
                overruns += over
                skipped += skip
                continue
            row = (k * T,
                   last.theta, last.theta_dot, last.tau,
                   cmd.tau_des if cmd is not None else nan, cmd.u if cmd is not None else nan,
                   r.theta, r.theta_dot, r.tau_ff, wake - deadline, monitor.compute_s,
                   1.0 if fresh else 0.0, 1.0 if monitor.stopped else 0.0,
                   nan if driver.meas_time_s is None else driver.meas_time_s, applied)
            buf[k] = row
            ran[k] = True
            if push is not None:
                push(row)
            if stop_k is not None and (k - stop_k) * T >= stop_after_stop_s:
                break
            if cfg.lockstep:
                k += 1
                continue
            k, over, skip = next_cycle(k, time.perf_counter(), t0, T, n)
            overruns += over
            skipped += skip
    finally:
        sys.setswitchinterval(old_switch)
        restore_rt()
        if cfg.gc_off:
            gc.unfreeze()
            if gc_was:
                gc.enable()
        try:
            driver.stop()
        except Exception as e:  # noqa: BLE001
            if not monitor.stopped:
                monitor.trip_exception("driver.stop", e, k)
    rows = buf[ran]
    cols = {nm: rows[:, i].copy() for i, nm in enumerate(names)}
    log = Log(cols, {"driver": type(driver).__name__, "control_period_s": T,
                     "command": driver.command_name})
    live = rows[:, names.index("stopped")] == 0
    comp = rows[live & (rows[:, names.index("fresh")] == 1), names.index("compute_s")]
    return LoopResult(log=log, cycles=int(ran.sum()), overruns=overruns, skipped=skipped,
                      lateness=percentiles(rows[:, names.index("lateness_s")]),
                      compute=percentiles(comp), safety=monitor.report(),
                      driver=driver.stats(),
                      stopped_at_s=None if stop_k is None else stop_k * T,
                      last_fresh_to_stop_s=fresh_to_stop, realtime=rt)
