"""``jointlab run NAME --robot URL``: an experiment's controller on a driver, in real time.

Each of the experiment's cases (run one after the other) gives the controller, the
reference, the duration and, for the simulated joints, the plant and start state.
``--robot inproc://`` runs that plant in this process (with the case's disturbance);
``--robot udp://HOST:PORT`` talks to a joint server (``jointlab serve-sim`` or a robot's),
HMAC-signed with ``--key-file``; ``--robot canopen://...`` a CiA 402 drive over CANopen
(``jointlab.hw.canopen_driver``), ``--robot mit://...`` an MIT-protocol actuator
(``jointlab.hw.mit_can``), each also simulated in this process with ``&sim=1``;
``--take-over`` takes the joint from another controller's
live session (which is then stopped), ``--max-latency-ms`` sets the round-trip limit. The
run streams its log to ``NAME_LABEL.mcap`` per case (in ``--out``, default the current
folder), prints a summary (the last case's loop statistics and the experiment's metrics) or
one JSON object, and exits 1 with a one-line reason if the safety monitor stopped the joint.
SIGTERM, SIGHUP and SIGINT stop the joint (STOP sent), close the log, print one line and
exit 128 + the signal's number.

A limb experiment's cases (``jointlab.limbs`` plants) run the same way on the limb's
drivers and safety monitor (``jointlab.hw.limb``, ``jointlab.hw.limb_safety``): all joints
in one packet, case i asking ``serve-sim --robot ... --experiment`` for its scenario i.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from jointlab.errors import JointlabError, check_range, json_safe
from jointlab.files import check_output_file, is_input, shown_path, write_text
from jointlab.hw.driver import Driver, InProcessDriver
from jointlab.hw.limb import is_limb, limb_driver, sim_columns, warm_up
from jointlab.hw.limb_safety import LimbLimits, LimbSafetyMonitor, limb_limits
from jointlab.hw.loop import LoopConfig, LoopResult, StopSignals, run_loop
from jointlab.hw.realtime import check as realtime_check
from jointlab.hw.safety import SafetyLimits, SafetyMonitor
from jointlab.live import LiveView, Tee, run_sinks
from jointlab.log.mcap import McapLogWriter
from jointlab.log.ros2 import joint_names

#: exit code of a run the safety monitor stopped
EXIT_STOPPED = 1


def make_driver(url: str, case, key_file=None, faults=None, take_over: bool = False,
                index: int = 0) -> Driver:
    """The driver named by ``url`` for this case (inproc:// uses the case's own plant);
    take_over: open the session even if another controller holds the joint (udp only);
    index: the case's number in its experiment (a limb server's scenario)."""
    from jointlab.hw.protocol import load_key
    from jointlab.hw.udp import UdpDriver, parse_udp_url

    if url in ("inproc://", "inproc"):
        for flag, given in (("--key-file", key_file is not None), ("--take-over", take_over)):
            if given:
                raise JointlabError(f"{flag} applies to --robot udp://HOST:PORT only")
        if is_limb(case.plant):
            return limb_driver(url, case, index, None)
        return InProcessDriver(case.plant, case.disturbance)
    if url.startswith(("canopen://", "mit://")):
        for flag, given in (("--key-file", key_file is not None), ("--take-over", take_over)):
            if given:
                raise JointlabError(f"{flag} applies to --robot udp://HOST:PORT only")
        if is_limb(case.plant):
            raise JointlabError(f"--robot {url}: a CAN bus drives one joint; "
                                f"{case.plant.name} is a limb")
        from jointlab.hw import canopen_driver, mit_can

        mod = canopen_driver if url.startswith("canopen://") else mit_can
        return mod.driver_for(url, case)
    if is_limb(case.plant):
        return limb_driver(url, case, index, load_key(key_file), faults, take_over)
    from jointlab.hw.identity import identity_of

    host, port = parse_udp_url(url)
    return UdpDriver(host, port, load_key(key_file), faults=faults,
                     command_name=case.plant.command_name, take_over=take_over,
                     identity=identity_of(case.plant))


def plant_joints(plant) -> tuple[str, ...]:
    """The joints a plant drives (a limb's in order; a single joint: its name)."""
    return tuple(plant.joints) if is_limb(plant) else joint_names(plant)


def default_limits(plant, max_latency_ms: float | None = None) -> SafetyLimits | LimbLimits:
    """The safety limits of a plant (``SafetyLimits.for_plant``; a limb: ``limb_limits``),
    with the round-trip limit [ms] if given."""
    loop = SafetyLimits() if is_limb(plant) else SafetyLimits.for_plant(plant)
    if max_latency_ms is not None:
        loop = dataclasses.replace(loop, max_round_trip_s=max_latency_ms * 1e-3)
    return limb_limits(plant, loop) if is_limb(plant) else loop


def plant_meta(plant) -> dict:
    """What ``jointlab identify`` needs from the log's plant model: a hydraulic joint's
    ``valve_ratio`` (model valve units per logged controller unit), as the simulated
    logs carry it."""
    from jointlab.plants.base import HydraulicPlant

    if isinstance(plant, HydraulicPlant):
        return {"valve_ratio": float(plant.valve_ratio), "u_units": "controller valve units"}
    return {}


def run_case(case, driver: Driver, duration: float | None = None,
             limits: SafetyLimits | LimbLimits | None = None, mcap_path: str | Path | None = None,
             config: LoopConfig | None = None, meta: dict | None = None,
             controller=None, realtime: dict | None = None,
             signals: StopSignals | None = None, sinks: Sequence = (),
             on_start: Callable[[], None] | None = None) -> LoopResult:
    """Run one experiment case's controller and reference against ``driver``.

    duration [s] defaults to the case's; limits default to ``SafetyLimits.for_plant``;
    controller (default the case's) lets tests wrap it; realtime: ``LoopConfig``'s
    rt_priority / cpus / lock_memory when no config is given. The MCAP log, if a path is
    given, is closed (complete) before returning. signals: the caller's ``StopSignals``;
    without one, SIGTERM / SIGHUP / SIGINT during the run stop the joint and, once the log
    is closed, are raised again for the caller's own handlers (by default: the process ends).
    sinks: more receivers of the loop's rows (``jointlab.live``: a ``LiveView``, ``Progress``);
    each one's ``begin`` is called first (with the log's start time, so their stamps agree).
    The log is published (renamed to ``mcap_path``) once the joint answered the handshake,
    then ``on_start`` is called: a run refused there leaves the previous log as it was.
    """
    dur = case.duration if duration is None else check_range("duration", duration, 0.0, 1e6,
                                                             lo_open=True)
    period = case.control_period or case.plant.dt
    check_cycles(dur, period)
    cfg = config or LoopConfig(period_s=period, **(realtime or {}))
    lim = limits or default_limits(case.plant)
    ctrl = controller or case.controller
    if is_limb(case.plant):
        warm_up(case, ctrl)  # compiled cores compiled now, not in the first cycles
    monitor = LimbSafetyMonitor(ctrl, driver, lim, cfg.period_s) \
        if isinstance(lim, LimbLimits) else SafetyMonitor(ctrl, driver, lim, cfg.period_s)
    logger = None
    own = signals is None
    sig = StopSignals() if signals is None else signals
    with sig if own else contextlib.nullcontext():
        try:
            if mcap_path is not None:
                logger = McapLogWriter(mcap_path, {"case": case.label,
                                                   "plant": case.plant.name,
                                                   "driver": type(driver).__name__,
                                                   "control_period_s": cfg.period_s,
                                                   **plant_meta(case.plant),
                                                   **(meta or {})},
                                       joints=plant_joints(case.plant), publish_now=False)
                if getattr(driver, "take_over", False):
                    logger.event(0.0, "take-over: this run took the joint over from any "
                                      "controller that held it")
            start_ns = logger.start_ns if logger is not None else time.time_ns()
            for s in sinks:
                s.begin(case.label, dur, start_ns)
            rows = Tee(*(x for x in (logger, *sinks) if x is not None)) if sinks else logger
            log_ = logger

            def started() -> None:
                if log_ is not None:
                    log_.publish()
                note = getattr(driver, "model_note", None)
                if note:
                    print(f"jointlab: {note}", file=sys.stderr)
                    if log_ is not None:
                        log_.event(0.0, note)
                if on_start is not None:
                    on_start()

            res = run_loop(driver, monitor, case.reference, dur, case.x0, cfg, rows,
                           signals=sig, on_start=started)
        finally:
            if logger is not None:
                stats = logger.close()
            driver.close()
    if own and sig.signum is not None:
        signal.raise_signal(sig.signum)  # the joint is stopped, the log closed
    if logger is not None:
        res.logger = stats
    if is_limb(case.plant):  # the experiments' metrics read simulate_limb's columns
        res.log.columns.update(sim_columns(res.log, case.plant.joints))
    if hasattr(driver, "sim_log_columns"):  # a simulated CAN device: its disturbance
        res.log.columns.update(driver.sim_log_columns(res.log))
    res.log.meta.update({"case": case.label, "plant": case.plant.name,
                         **plant_meta(case.plant)})
    return res


def check_cycles(duration: float, period: float) -> int:
    """The cycles of a case of ``duration`` [s] at ``period`` [s]; JointlabError beyond
    ``MAX_STEPS`` (the loop holds every cycle's row and reference in memory)."""
    from jointlab.simulate import MAX_STEPS

    n = int(round(duration / period))
    if n > MAX_STEPS:
        raise JointlabError(f"--duration {duration:g} s is {n} cycles of {period:g} s; a robot "
                            f"run's case is limited to {MAX_STEPS} cycles "
                            f"({MAX_STEPS * period:g} s)")
    return n


def log_paths(out_dir: Path, experiment: str, label: str) -> tuple[Path, Path]:
    """A case's MCAP log and stop report: ``NAME_LABEL.mcap``, ``NAME_LABEL.stop.json``."""
    mcap = out_dir / f"{experiment}_{label}.mcap"
    return mcap, mcap.with_suffix(".stop.json")


def run_on_robot(args, sets: dict) -> int:
    """The CLI entry: see the module docstring. Runs the experiment's cases one after the
    other (each from its own start state), stops at the first safety stop, and computes the
    experiment's metrics once every case ran. Returns the exit code."""
    from jointlab import experiments

    built = experiments.build_cases(args.name, sets)
    exp, cases = built.experiment, built.cases
    out_dir = Path(args.out) if getattr(args, "out", None) else Path.cwd()
    told = [bool(getattr(args, "out", None))]

    def tell_where() -> None:  # once the joint answered: an error before it stays one line
        if not told[0]:
            told[0] = True
            print(f"jointlab: writing the run's logs in {shown_path(out_dir)} (--out DIR "
                  f"to choose)", file=sys.stderr)
    for case in cases:  # too long, a folder or an input there: before the joint moves
        dur = getattr(args, "duration", None)
        check_cycles(case.duration if dur is None else
                     check_range("--duration", dur, 0.0, 1e6, lo_open=True),
                     case.control_period or case.plant.dt)
        for path in log_paths(out_dir, exp.name, case.label):
            check_output_file(path, "--out")
    priority: int = getattr(args, "rt_priority", 0)
    cpus: tuple[int, ...] = tuple(getattr(args, "cpu", ()))
    rt = {"rt_priority": priority, "cpus": cpus,
          "lock_memory": bool(getattr(args, "lock_memory", False)),
          "lockstep": getattr(args, "clock", None) == "lockstep"}
    realtime_check(priority, cpus)  # before the first case connects
    take_over = bool(getattr(args, "take_over", False))
    max_latency_ms = getattr(args, "max_latency_ms", None)
    t0 = time.perf_counter()
    logs, per_case = {}, []
    period = cases[0].control_period or cases[0].plant.dt
    with StopSignals() as sig, run_sinks(args, exp.name, plant_joints(cases[0].plant),
                                         period) as sinks:
        try:
            for i, case in enumerate(cases):
                mcap_path, report = log_paths(out_dir, exp.name, case.label)
                # only the first case takes over: the later ones follow this run's own
                driver = make_driver(args.robot, case, getattr(args, "key_file", None),
                                     take_over=take_over and i == 0, index=i)
                lim = default_limits(case.plant, max_latency_ms)
                res = run_case(case, driver, getattr(args, "duration", None), limits=lim,
                               mcap_path=mcap_path,
                               meta={"experiment": exp.name, "robot": args.robot},
                               realtime=rt, signals=sig, sinks=sinks, on_start=tell_where)
                per_case.append({"case": case.label, "mcap": str(mcap_path), **res.summary()})
                if not res.stopped and not is_input(report):
                    # the new log replaced the one the old report told of
                    with contextlib.suppress(FileNotFoundError):
                        report.unlink()
                logs[case.label] = res.log
                if res.stopped or sig.signum is not None:
                    break
        except JointlabError as e:
            if sig.signum is None:
                raise
            print(f"jointlab: stopped: {sig.name} received ({e})", file=sys.stderr)
            return 128 + sig.signum
        live = [s.stats() for s in sinks if isinstance(s, LiveView)]
    wall = time.perf_counter() - t0
    metrics: dict = {}
    if not res.stopped:
        try:
            metrics = built.metrics(logs)
        except (KeyError, JointlabError, ValueError, IndexError):
            metrics = {}  # e.g. a --duration too short for the experiment's metrics
    out = {"experiment": exp.name, "case": case.label, "robot": args.robot,
           "cases_in_experiment": len(cases), "wall_s": wall, "mcap": str(mcap_path),
           **res.summary(), "metrics": metrics, "cases": per_case}
    if live:
        out["live"] = live[0]
    if res.stopped:
        write_text(report, json.dumps(json_safe({**out, "last_cycles":
                                                 res.safety["last_cycles"]}),
                                      indent=1, default=str))
        out["stop_report"] = str(report)
    try:
        if getattr(args, "json", False):
            print(json.dumps(json_safe(out), default=str), flush=True)
        else:
            _print_summary(out)
    except OSError:  # e.g. the terminal hung up (SIGHUP): the log and report are written
        if sig.signum is None:
            raise
    if res.stopped:
        print(f"jointlab: stopped: {res.reason}", file=sys.stderr)
        return 128 + sig.signum if sig.signum is not None else EXIT_STOPPED
    if sig.signum is not None:  # it came after the last cycle: the joint is stopped anyway
        print(f"jointlab: stopped: {sig.reason}", file=sys.stderr)
        return 128 + sig.signum
    return 0


def _print_summary(out: dict) -> None:
    lat, comp = out["lateness"], out["compute"]
    for c in out["cases"]:
        print(f"{out['experiment']} [{c['case']}] on {out['robot']}: {c['cycles']} cycles, "
              f"{c['overruns']} overruns, {c['skipped_cycles']} skipped")
    print("  lateness_s  p50 {p50_s:.3g}  p99 {p99_s:.3g}  p99.9 {p999_s:.3g}  max {max_s:.3g}"
          .format(**lat))
    print("  compute_s   p50 {p50_s:.3g}  p99 {p99_s:.3g}  p99.9 {p999_s:.3g}  max {max_s:.3g}"
          .format(**comp))
    rt = out.get("realtime") or {}
    if rt:
        print(f"  loop thread: {rt['policy']} priority {rt['priority']}, cpus "
              f"{','.join(map(str, rt['cpus']))}, memory locked: {rt['memory_locked']}")
    for k, v in out["metrics"].items():
        print(f"  {k} = {v:.6g}")
    logs = [c["mcap"] for c in out["cases"]] or [out["mcap"]]
    for path in logs:  # every case's log, not only the last
        print(f"  wrote {path}")
    if out.get("stop_report"):
        print(f"  stop report (last cycles): {out['stop_report']}")
