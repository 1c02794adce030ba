"""``jointlab run NAME --robot URL``: an experiment's controller on a driver, in real time.

Each of the experiment's cases (run one after the other) gives the controller, the
reference, the duration and, for the simulated joints, the plant and start state.
``--robot inproc://`` runs that plant in this process (with the case's disturbance);
``--robot udp://HOST:PORT`` talks to a joint server (``jointlab serve-sim`` or a robot's),
HMAC-signed with ``--key-file``. The run streams its
log to ``NAME_LABEL.mcap`` per case (in ``--out``, default the current folder), prints a
summary (the last case's loop statistics and the experiment's metrics) or
one JSON object, and exits 1 with a one-line reason if the safety monitor stopped the joint.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from jointlab.errors import JointlabError, check_range, json_safe
from jointlab.hw.driver import Driver, InProcessDriver
from jointlab.hw.loop import LoopConfig, LoopResult, run_loop
from jointlab.hw.mcap_log import McapLogWriter
from jointlab.hw.realtime import check as realtime_check
from jointlab.hw.safety import SafetyLimits, SafetyMonitor

#: exit code of a run the safety monitor stopped
EXIT_STOPPED = 1


def make_driver(url: str, case, key_file=None, faults=None) -> Driver:
    """The driver named by ``url`` for this case (inproc:// uses the case's own plant)."""
    from jointlab.hw.protocol import load_key
    from jointlab.hw.udp import UdpDriver, parse_udp_url

    if url in ("inproc://", "inproc"):
        if key_file is not None:
            raise JointlabError("--key-file applies to --robot udp://HOST:PORT only")
        return InProcessDriver(case.plant, case.disturbance)
    host, port = parse_udp_url(url)
    return UdpDriver(host, port, load_key(key_file), faults=faults,
                     command_name=case.plant.command_name)


def run_case(case, driver: Driver, duration: float | None = None,
             limits: SafetyLimits | None = None, mcap_path: str | Path | None = None,
             config: LoopConfig | None = None, meta: dict | None = None,
             controller=None, realtime: dict | None = None) -> LoopResult:
    """Run one experiment case's controller and reference against ``driver``.

    duration [s] defaults to the case's; limits default to ``SafetyLimits.for_plant``;
    controller (default the case's) lets tests wrap it; realtime: ``LoopConfig``'s
    rt_priority / cpus / lock_memory when no config is given. The MCAP log, if a path is
    given, is closed (complete) before returning.
    """
    dur = case.duration if duration is None else check_range("duration", duration, 0.0, 1e6,
                                                             lo_open=True)
    period = case.control_period or case.plant.dt
    cfg = config or LoopConfig(period_s=period, **(realtime or {}))
    lim = limits or SafetyLimits.for_plant(case.plant)
    monitor = SafetyMonitor(controller or case.controller, driver, lim, cfg.period_s)
    logger = None
    if mcap_path is not None:
        logger = McapLogWriter(mcap_path, {"case": case.label, "plant": case.plant.name,
                                           "driver": type(driver).__name__,
                                           "control_period_s": cfg.period_s, **(meta or {})})
    try:
        res = run_loop(driver, monitor, case.reference, dur, case.x0, cfg, logger)
    finally:
        if logger is not None:
            stats = logger.close()
        driver.close()
    if logger is not None:
        res.logger = stats
    res.log.meta.update({"case": case.label, "plant": case.plant.name})
    return res


def run_on_robot(args, sets: dict) -> int:
    """The CLI entry: see the module docstring. Runs the experiment's cases one after the
    other (each from its own start state), stops at the first safety stop, and computes the
    experiment's metrics once every case ran. Returns the exit code."""
    from jointlab import experiments

    built = experiments.build_cases(args.name, sets)
    exp, cases = built.experiment, built.cases
    out_dir = Path(args.out) if getattr(args, "out", None) else Path.cwd()
    priority: int = getattr(args, "rt_priority", 0)
    cpus: tuple[int, ...] = tuple(getattr(args, "cpu", ()))
    rt = {"rt_priority": priority, "cpus": cpus,
          "lock_memory": bool(getattr(args, "lock_memory", False))}
    realtime_check(priority, cpus)  # before the first case connects
    t0 = time.perf_counter()
    logs, per_case = {}, []
    for case in cases:
        mcap_path = out_dir / f"{exp.name}_{case.label}.mcap"
        driver = make_driver(args.robot, case, getattr(args, "key_file", None))
        res = run_case(case, driver, getattr(args, "duration", None), mcap_path=mcap_path,
                       meta={"experiment": exp.name, "robot": args.robot}, realtime=rt)
        per_case.append({"case": case.label, "mcap": str(mcap_path), **res.summary()})
        logs[case.label] = res.log
        if res.stopped:
            break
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
    if res.stopped:
        report = mcap_path.with_suffix(".stop.json")
        report.write_text(json.dumps(json_safe({**out, "last_cycles": res.safety["last_cycles"]}),
                                     indent=1, default=str))
        out["stop_report"] = str(report)
    if getattr(args, "json", False):
        print(json.dumps(json_safe(out), default=str))
    else:
        _print_summary(out)
    if res.stopped:
        print(f"jointlab: stopped: {res.reason}", file=sys.stderr)
        return EXIT_STOPPED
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
    print(f"  log: {out['mcap']}")
    if out.get("stop_report"):
        print(f"  stop report (last cycles): {out['stop_report']}")
