"""``jointlab list [-v]``, ``jointlab run NAME [--set KEY=VALUE ...] [--robot URL] ...`` and
``jointlab reproduce [--out DIR]``: the experiments' commands.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path

from jointlab.cli.args import add_live_arguments, cpu_list, input_file, number, parse_sets
from jointlab.errors import JointlabError
from jointlab.files import check_output_dir


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return ",".join(_fmt(x) for x in v)
    return str(v)


def cmd_list(args: argparse.Namespace) -> int:
    """The experiments (``-v``: with their keys) and plants, from the generated catalog
    (``jointlab.experiments.catalog``): no experiment module is imported."""
    from jointlab.experiments import catalog

    for line in catalog.listing(args.verbose):
        print(line)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from jointlab.experiments import catalog

    sets = parse_sets(args.set)
    if args.gains is not None:  # the file's gains under the --set values
        from jointlab.experiments.gains import apply_gains

        sets = apply_gains(args.name, sets, args.gains)
    if args.robot:
        if args.key_file is not None and str(args.robot).startswith("udp://"):
            from jointlab.files import check_input

            check_input(args.key_file, "--key-file")  # missing, a folder, unreadable
        catalog.check_run(args.name, sets)  # a mistake's line without the heavy imports
        hw = importlib.import_module("jointlab.hw.runner")
        if args.out is not None:  # before the joint moves
            check_output_dir(args.out)
        return hw.run_on_robot(args, sets)
    for flag, given in (("--rt-priority", args.rt_priority), ("--cpu", args.cpu),
                        ("--lock-memory", args.lock_memory), ("--take-over", args.take_over),
                        ("--max-latency-ms", args.max_latency_ms is not None),
                        ("--clock", args.clock is not None),
                        ("--quiet", args.quiet)):
        if given:
            raise JointlabError(f"{flag} applies to the real-time loop: add --robot URL")
    catalog.check_run(args.name, sets)  # a mistake's line without the heavy imports
    from jointlab import experiments

    t0 = time.perf_counter()
    built = experiments.build_cases(args.name, sets)  # every mistake and the size first
    if args.out is not None:
        check_output_dir(args.out)
    live = None
    if args.live is not None:  # before the work: a refused address is told at once
        from jointlab.live import open_live
        from jointlab.log.ros2 import joint_names

        case = built.cases[0]
        live = open_live(args.live, joint_names(case.plant),
                         case.control_period or case.plant.dt, args.live_allow_remote)
    try:
        res = experiments.run_built(built, out_dir=args.out)
        res.wall_s = time.perf_counter() - t0
        _print_result(res, args.json)
        if live is not None:
            _replay(live, res.logs)
    finally:
        if live is not None:
            live.close()
    return 0


def _replay(live, logs: dict) -> None:
    """--live on a simulated run: once a client subscribes, play the logs in real time."""
    from jointlab.live import replay

    print(f"live view: waiting for a client on {live.url} (Ctrl-C to end)", file=sys.stderr,
          flush=True)
    while not live.subscribed():
        time.sleep(0.05)
    total = sum(float(lg["t"][-1]) for lg in logs.values() if len(lg))
    print(f"live view: playing {len(logs)} case(s), {total:.1f} s, in real time",
          file=sys.stderr, flush=True)
    replay(live, logs)


def _print_result(res, as_json: bool) -> None:
    if as_json:
        print(json.dumps(res.to_json()))
    else:
        print(f"experiment: {res.experiment}  ({res.wall_s:.2f} s)")
        for k, v in res.metrics.items():
            print(f"  {k} = {_fmt(v)}")
        for c in res.claims:
            print(f"  claim {c['metric']} {c['bounds']}: {'holds' if c['holds'] else 'FAILS'}")
        for a in res.artifacts:
            print(f"  wrote {a}")
    sys.stdout.flush()  # before a live replay waits


def cmd_reproduce(args: argparse.Namespace) -> int:
    from jointlab.plants import plant_choices
    from jointlab.reproduce import claim_summary, reproduce

    hyd = plant_choices("hydraulic")
    for f in args.plant:  # a bad file: one line, before any run
        if f not in hyd:
            raise JointlabError(f"--plant {f!r}: not a hydraulic plant; expected "
                                f"{', '.join(hyd)}, {hyd.also}")
    check_output_dir(args.out)
    path = reproduce(Path(args.out), progress=not args.quiet, keep_runs=args.keep_runs,
                     plants=tuple(args.plant), ideal=not args.no_ideal)
    claims = json.loads((Path(args.out) / "claims.json").read_text())
    for line in claim_summary(claims):
        print(line)
    print(f"report: {path}")
    return 0


def add_parser(sub) -> None:
    """Add the ``list``, ``run`` and ``reproduce`` subcommands."""
    p = sub.add_parser("list", help="list experiments and plants")
    p.add_argument("-v", "--verbose", action="store_true", help="show every --set key")
    p.set_defaults(func=cmd_list)
    p = sub.add_parser("run", help="run one experiment")
    p.add_argument("name", help="the experiment to run, e.g. hyd-step (jointlab list shows "
                                "them all, list -v their --set keys)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter")
    p.add_argument("--out", type=Path, default=None, help="write logs, plots, metrics here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--gains", type=input_file, default=None, metavar="FILE",
                   help="gains file from jointlab tune (its experiment and plant must match; "
                        "--set values override it)")
    p.add_argument("--robot", default=None, metavar="URL",
                   help="run on a robot driver instead of simulating, e.g. udp://127.0.0.1:9870, "
                        "inproc://, canopen://socketcan/can0?node=3 (a CiA 402 drive), "
                        "mit://socketcan/can0?node=1 (an MIT-protocol actuator); "
                        "...virtual/sim?node=1&sim=1: a simulated one in this process")
    p.add_argument("--key-file", default=None, type=Path, help="HMAC key for --robot udp://")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default=None,
                   help="with --robot: realtime (default: 1 kHz deadlines, for timing work) "
                        "or lockstep (a simulated joint's plant advances one period per "
                        "command: a slow machine slows the run, never breaks it; serve-sim "
                        "--clock lockstep on the other side)")
    p.add_argument("--take-over", action="store_true",
                   help="with --robot udp://: take the joint from another controller that "
                        "holds it (that controller is stopped; the server logs it)")
    p.add_argument("--max-latency-ms", default=None, metavar="MS",
                   type=number("--max-latency-ms", 0.0, 1000.0, lo_open=True),
                   help="with --robot: stop if the command round trip stays above MS "
                        "(default 4; allowed (0, 1000])")
    p.add_argument("--duration", type=float, default=None,
                   help="with --robot: seconds to run (default: the experiment's)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="with --robot: run the loop's thread SCHED_FIFO at priority N (1-99; "
                        "needs CAP_SYS_NICE or an rtprio limit)")
    p.add_argument("--cpu", type=cpu_list, default=(), metavar="LIST",
                   help="with --robot: pin the loop's thread to these CPUs, e.g. 1 or 2,3")
    p.add_argument("--lock-memory", action="store_true",
                   help="with --robot: lock the process's memory (mlockall) for the run")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="with --robot: no progress line on stderr (one every 5 s when "
                        "stderr is a terminal)")
    add_live_arguments(p, "the joint's signals (with --robot: as the loop runs, >= 100 Hz; "
                          "simulated: played back in real time once a client connects)")
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("reproduce", help="run every experiment and write the report")
    p.add_argument("--out", default="report", help="report folder (default ./report)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.add_argument("--keep-runs", action="store_true",
                   help="also keep every run's logs (CSV, ~170 MB) in OUT/runs")
    p.add_argument("--plant", action="append", default=[], metavar="PLANT",
                   help="add a variant of every hyd-* experiment on this hydraulic plant "
                        "(a registered one or a model file FILE.json); repeatable")
    p.add_argument("--no-ideal", action="store_true",
                   help="leave out the claims' second column (every run again with "
                        "--set sensing=ideal, without figures; with it a reproduce takes "
                        "about 1.35x as long)")
    p.set_defaults(func=cmd_reproduce)
