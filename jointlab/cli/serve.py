"""``jointlab serve-sim --plant NAME | --robot NAME|PATH.urdf | --bus URL ...``: a simulated joint
or limb served over UDP (or a CAN bus) for the robot path."""

from __future__ import annotations

import argparse


def cmd_serve_sim(args: argparse.Namespace) -> int:
    from jointlab.errors import JointlabError
    from jointlab.hw.protocol import load_key

    if getattr(args, "bus", None) is not None:  # a simulated device on a CAN bus
        from jointlab.hw.bus_sim import serve_bus

        if args.plant is None or args.robot is not None:
            raise JointlabError("serve-sim --bus URL serves one joint: give --plant NAME")
        serve_bus(args.bus, args.plant, args.duration, args.sensing or "realistic",
                  args.start_rad)
        return 0
    if (args.plant is None) == (args.robot is None):
        raise JointlabError("serve-sim: give --plant NAME (one joint) or --robot NAME|PATH.urdf "
                            "(a limb), not both")
    if args.robot is None:
        for flag, given in (("--actuators", args.actuators), ("--experiment", args.experiment),
                            ("--set", args.set)):
            if given:
                raise JointlabError(f"{flag} applies to serve-sim --robot only")
    else:
        from jointlab.hw.limb import serve_limb

        if args.live is not None:
            raise JointlabError("--live applies to serve-sim --plant only (a limb's live view "
                                "comes from jointlab run --robot ... --live)")
        scenarios = limb_scenarios(args.robot, args.actuators, args.experiment, args.set,
                                   args.sensing)
        serve_limb(scenarios, args.host, args.port, load_key(args.key_file), args.duration,
                   watchdog_s=args.watchdog_ms * 1e-3, name=args.robot,
                   lockstep=args.clock == "lockstep")
        return 0
    key = load_key(args.key_file)
    from jointlab.experiments import catalog

    catalog.check_plant(args.plant)  # a misspelled plant without the heavy imports
    from jointlab.hw.server import serve_sim

    serve_sim(args.plant, args.host, args.port, key, args.duration,
              watchdog_s=args.watchdog_ms * 1e-3, live=args.live,
              live_allow_remote=args.live_allow_remote, sensing=args.sensing or "realistic",
              lockstep=args.clock == "lockstep")
    return 0


def limb_scenarios(robot: str, actuators: str | None, experiment: str | None,
                   sets: list[str] | None, sensing: str | None = None) -> list:
    """What ``serve-sim --robot`` serves: the bare limb (no disturbance), or every case of
    ``experiment`` (built with ``--set`` and this robot) with its disturbance and seed, in
    the experiment's order (the client's ``LRESET`` names the case by its index). sensing:
    the joints' sensors (``--sensing``; None: realistic, or the experiment's
    ``--set sensing=``)."""
    from jointlab.cli.args import parse_sets
    from jointlab.errors import JointlabError
    from jointlab.hw.limb import Scenario, is_limb

    kv = parse_sets(sets)
    if experiment is None:
        if kv:
            raise JointlabError("--set applies to serve-sim --robot with --experiment only")
        from jointlab.limbs.robots import load_robot

        return [Scenario("limb", load_robot(robot, actuators or "").plant(
            sensing=sensing or "realistic"))]
    from jointlab import experiments

    for key, val in (("robot", robot), ("actuators", actuators), ("sensing", sensing)):
        if val and kv.get(key, val) != val:
            raise JointlabError(f"--set {key}={kv[key]} contradicts --{key} {val}")
        if val:
            kv[key] = val
    built = experiments.build_cases(experiment, kv)
    out = []
    for c in built.cases:
        if not is_limb(c.plant):
            raise JointlabError(f"{experiment}: case {c.label!r} is a single joint "
                                f"({c.plant.name}); a limb server serves limb cases only "
                                f"(e.g. --set compare_single=false, on both sides)")
        out.append(Scenario(c.label, c.plant, c.disturbance, c.seed))
    return out


def add_parser(sub) -> None:
    """Add ``serve-sim`` to the jointlab CLI."""
    from jointlab.cli.args import add_live_arguments, input_file
    from jointlab.errors import JointlabError
    from jointlab.params import SENSING_CHOICES

    def port(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            v = -1
        if not 0 <= v <= 65535:
            raise argparse.ArgumentTypeError(f"{s!r} is not a port in [0, 65535]")
        return v

    def seconds(s: str) -> float:
        from jointlab.errors import check_range

        try:
            return check_range("--duration", s, 0.0, 1e7, lo_open=True)
        except JointlabError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    def millis(s: str) -> float:
        from jointlab.errors import check_range

        try:
            return check_range("--watchdog-ms", s, 1.0, 6e4)
        except JointlabError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    p = sub.add_parser("serve-sim", help="serve a simulated joint over UDP, in real time")
    p.add_argument("--plant", default=None, help="registered plant (see jointlab list) or a "
                   "model file FILE.json (jointlab identify --save)")
    p.add_argument("--robot", default=None, help="serve a limb instead: armar6-arm, "
                   "sarcos-leg, or PATH.urdf (with --actuators)")
    p.add_argument("--actuators", default=None, help="with --robot PATH.urdf: the actuator "
                   "map (JSON)")
    p.add_argument("--experiment", default=None, help="with --robot: serve this limb "
                   "experiment's cases, their disturbances (hands, forces) acting on the "
                   "simulated limb here")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="with --experiment: override a parameter (as jointlab run's)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1; others need --key-file)")
    p.add_argument("--port", type=port, default=9870, help="UDP port (default 9870; 0: any)")
    p.add_argument("--key-file", type=input_file, default=None,
                   help="HMAC-SHA256 key (>= 16 bytes)")
    p.add_argument("--duration", type=seconds, default=None,
                   help="stop after this many seconds (default: until SIGTERM / Ctrl-C)")
    p.add_argument("--watchdog-ms", type=millis, default=20.0,
                   help="the joint's own watchdog: safe stop after this long without a "
                        "command [ms] (default 20; allowed [1, 60000])")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime (default: the plant steps with the wall clock, for timing "
                        "work) or lockstep (one plant period per command: a slow machine "
                        "slows the run, never breaks it; for tests, examples and CI)")
    add_live_arguments(p, "the simulated joint's state (>= 100 Hz)")
    p.add_argument("--sensing", choices=SENSING_CHOICES, default=None,
                   help="the simulated joint's (with --robot: every joint's) sensors: "
                        "realistic (the plant record's quantisation, noise, one-period "
                        "delay; default) or ideal (with --experiment: as --set sensing=)")
    p.add_argument("--bus", default=None, metavar="URL",
                   help="serve the plant as a simulated device on a CAN bus instead of UDP: "
                        "canopen://INTERFACE/CHANNEL?node=N (a CiA 402 drive) or "
                        "mit://INTERFACE/CHANNEL?node=N (an MIT-protocol actuator), e.g. "
                        "canopen://udp_multicast/239.74.163.2?node=1 or "
                        "canopen://socketcan/vcan0?node=1")
    p.add_argument("--start-rad", type=float, default=0.0,
                   help="with --bus: the joint's start angle [rad] (default 0)")
    p.set_defaults(func=cmd_serve_sim)
