"""``jointlab sweep NAME --grid KEY=START:STOP:N ... [--perturb KEY=FRACTION ...]
[--samples N] [--seed S] [--backend local|ray] [--address ADDR] --out DIR``."""

from __future__ import annotations

import argparse
import sys
import textwrap
import time
from pathlib import Path


def add_parser(sub) -> None:
    """Add the ``sweep`` subcommand."""
    from jointlab.cli.args import input_file, integer
    from jointlab.sweep import MAX_SEED, MAX_VARIANTS

    p = sub.add_parser("sweep", help="run an experiment over a grid or a Monte Carlo sample",
                       description="Run NAME for every grid point and/or sample; write "
                       "results.parquet, results.csv, plots and summary.json to --out.")
    p.add_argument("name", help="experiment (see jointlab list)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=START:STOP:N",
                   help="a grid axis: N values from START to STOP, or KEY=V1,V2,...")
    p.add_argument("--perturb", action="append", default=[], metavar="KEY=FRACTION",
                   help="draw KEY uniformly in nominal * (1 +- FRACTION) (needs --samples); "
                   "model=K with --set plant=FILE.json: draw the model file's parameters "
                   "from its fit's covariance, standard deviations times K")
    p.add_argument("--samples", type=integer("--samples", 1, MAX_VARIANTS), default=None,
                   help=f"Monte Carlo samples (per grid point; at most {MAX_VARIANTS} variants "
                   "in all)")
    p.add_argument("--seed", type=integer("--seed", 0, MAX_SEED), default=0,
                   help=f"seed of the Monte Carlo draws (an integer in [0, {MAX_SEED}])")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="fixed override for every variant")
    p.add_argument("--gains", type=input_file, default=None, metavar="FILE",
                   help="gains file from jointlab tune for every variant (its experiment and "
                   "plant must match; --set and --grid values override it)")
    p.add_argument("--backend", default="local", choices=("local", "ray"))
    p.add_argument("--address", default=None, help="Ray cluster address (--backend ray); "
                   "default: start a local Ray")
    p.add_argument("--workers", type=integer("--workers", 1, 1024), default=2,
                   help="processes (local) or CPUs of a local Ray (default 2)")
    p.add_argument("--chunk-size", type=integer("--chunk-size", 1, MAX_VARIANTS), default=None,
                   help="variants per task (and per chunk written as it completes)")
    p.add_argument("--no-margins", action="store_true", help="skip the loop margins "
                   "(python-control, ~10 ms a variant) in large Monte Carlo runs")
    p.add_argument("--slow", action="store_true", help="run every variant through the Python "
                   "loop (run_experiment) instead of the compiled one")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)


def _check_light(name: str, sets: dict, grid: list[str]) -> None:
    """The first mistake ``build_variants`` would refuse in --set or a --grid key, in its
    words, from the catalog (``jointlab.experiments.catalog``) before the heavy imports;
    what the catalog cannot tell (or a grid item it does not parse) is left to the build."""
    from jointlab.experiments import catalog

    if not catalog.check_run(name, sets):
        return
    seen = set()
    for item in grid:  # the keys as build_variants checks them: every axis's before the values
        k = item.split("=", 1)[0].strip()
        if "=" not in item or not k or k in seen:
            return
        seen.add(k)
        catalog.check_key(name, k)


def cmd_sweep(args: argparse.Namespace) -> int:
    from jointlab import experiments
    from jointlab.experiments import catalog

    if not (catalog.usable() and args.name in catalog.names()):
        experiments.get(args.name)  # an unknown name before the heavy imports (catalog.json)
    from jointlab.cli.args import parse_sets

    sets = parse_sets(args.set)
    spec = None
    if args.gains is not None:  # the file's gains under the --set values
        from jointlab.experiments.gains import apply_gains, read_gains

        sets = apply_gains(args.name, sets, args.gains)
        rows = read_gains(args.gains).get("spec")
        spec = [r for r in rows if isinstance(r, dict) and {"metric", "op", "bound"} <= set(r)
                and r["op"] in ("<=", ">=")] if isinstance(rows, list) else None
        spec = spec or None
    _check_light(args.name, sets, args.grid)
    from jointlab.files import check_output_dir
    from jointlab.sweep import build_variants, run_sweep
    from jointlab.sweep.output import ChunkWriter, plot, summary, write_summary, write_table

    variants, varying = build_variants(args.name, args.grid, args.perturb, args.samples,
                                       args.seed, sets)
    check_output_dir(args.out)  # before any work
    chunks = ChunkWriter(args.out, args.name, varying)
    t0 = time.perf_counter()
    try:
        df = run_sweep(args.name, variants, backend=args.backend, address=args.address,
                       workers=args.workers, chunk_size=args.chunk_size, fast=not args.slow,
                       margins=not args.no_margins, progress=not args.quiet, keys=varying,
                       on_chunk=chunks)
    except KeyboardInterrupt:
        partial = chunks.partial()
        where = (f"their rows are in {partial[1]} (and .parquet; chunks in {chunks.dir})"
                 if partial else "nothing was written")
        print(f"jointlab: interrupted: {chunks.rows} of {len(variants)} variants done; "
              f"{where}", file=sys.stderr)
        return 130
    wall = time.perf_counter() - t0
    perturbed = {p.split("=", 1)[0].strip() for p in args.perturb}
    perturbed |= {"model_draw"} if "model" in perturbed else set()
    grid_keys = [k for k in varying if k not in perturbed]
    paths = write_table(df, args.out, name=args.name)
    chunks.finish()
    paths += plot(df, args.name, grid_keys, args.samples is not None, args.out)
    s = summary(df, args.name, varying, wall, args.backend, spec=spec)
    paths.append(write_summary(s, args.out))
    print(f"sweep: {args.name}  {s['variants']} variants on {args.backend} in {wall:.1f} s "
          f"({s['variants_per_s']:.0f} variants/s)")
    print(f"  diverged (the simulation blew up): {s['unstable']}")
    for r in s["unstable_listed"]:
        print(f"    variant {r['variant']}: " + ", ".join(f"{k}={v}" for k, v in r.items()
                                                        if k != "variant"))
    if s["linear_unstable"]:
        print(f"  unstable linear loop (closed_loop_stable = 0): {s['linear_unstable']}, "
              f"{s['linear_unstable_not_diverged']} of them bounded in the run (not "
              "diverged)")
        print("  " + textwrap.fill(s["stability_note"], 96, subsequent_indent="    "))
    if s["failed"]:
        print(f"  failed with an error: {s['failed']}")
    for c in s["claims"]:
        print(f"  claim {c['metric']} {c['bounds']}: holds in {c['holds']}/{s['variants']} "
              f"({100 * c['fraction_holds']:.1f} %), broken in {c['broken']}")
    print(f"  all claims hold: {100 * s['fraction_all_claims_hold']:.1f} %")
    if s["constant_metrics"] and len(grid_keys) == 2:
        print("  " + textwrap.fill("one value in every variant (no heat map; in the table): "
                                   + ", ".join(s["constant_metrics"]), 96,
                                   subsequent_indent="    "))
    if s["spec"] is not None:  # the gains file's own spec, which tune designed for
        sp = s["spec"]
        for c in sp["items"]:
            print(f"  spec {c['metric']}{c['op']}{c['bound']:g}: holds in "
                  f"{c['holds']}/{s['variants']} ({100 * c['fraction_holds']:.1f} %)")
        if sp["missing"]:
            print(f"  spec items not in the table (not scored): {', '.join(sp['missing'])}")
        print(f"  the gains file's spec holds: {sp['holds_all']}/{s['variants']} "
              f"({100 * sp['fraction_all_hold']:.1f} %)")
    for p in paths:
        print(f"  wrote {p}")
    return 0
