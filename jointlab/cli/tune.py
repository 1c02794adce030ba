"""``jointlab tune NAME --spec METRIC<=BOUND ... [--perturb KEY=FRACTION ...] [--samples N]
[--seed S] [--set KEY=VALUE ...] [--out GAINS.json] [--json]``.

``--json`` prints the gains file's content plus ``values`` (each gain under its column name
with its unit, ``k_pos_nm_per_rad``), ``met``, ``ok``, ``tradeoff``, ``gains_file``.
Exit codes: 0 the spec is met (and holds on every Monte Carlo draw); 1 it is not (the
closest trade-off is printed; no gains file is written); 2 a usage mistake (one line).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

#: Monte Carlo draws of the robust check by default
DEFAULT_SAMPLES = 64


def add_parser(sub) -> None:
    """Add the ``tune`` subcommand."""
    from jointlab.cli.args import integer
    from jointlab.sweep import MAX_SEED

    p = sub.add_parser("tune", help="design an experiment's gains to a specification",
                       description="Design the controller gains of NAME so that every --spec "
                       "holds (with gain margin >= 6 dB and phase margin >= 45 deg on every "
                       "loop unless a --spec on those metrics says otherwise), robustly over "
                       "--perturb; verify and write a gains file for run --gains.")
    p.add_argument("name", help="experiment (hyd-step, hyd-stiffness, tbvc-torque, ...)")
    p.add_argument("--spec", action="append", default=[], metavar="METRIC<=BOUND",
                   help="a requirement on a metric, e.g. t90_s<=0.08, "
                        "stiffness_nm_per_rad>=3000")
    p.add_argument("--perturb", action="append", default=[], metavar="KEY=FRACTION",
                   help="robust over KEY in nominal * (1 +- FRACTION), as jointlab sweep "
                        "--perturb; checked by Monte Carlo")
    p.add_argument("--samples", type=integer("--samples", 1, 10_000), default=DEFAULT_SAMPLES,
                   help=f"Monte Carlo draws with --perturb (default {DEFAULT_SAMPLES})")
    p.add_argument("--seed", type=integer("--seed", 0, MAX_SEED), default=0,
                   help="seed of the search and of the Monte Carlo draws")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="hold a key (a gain given here is not tuned)")
    p.add_argument("--generations", type=integer("--generations", 1, 1000), default=None,
                   help="generations of the search (default 30 hydraulic, 12 electric); "
                        "fewer for plants the compiled path does not run (~0.4 s a variant)")
    p.add_argument("--out", type=Path, default=None, metavar="GAINS.json",
                   help="write the gains file here (only when the spec is met)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_tune)


def cmd_tune(args: argparse.Namespace) -> int:
    from jointlab import experiments

    experiments.get(args.name)  # an unknown name before the heavy imports (catalog.json)
    from jointlab.cli.args import parse_sets
    from jointlab.files import check_output_file
    from jointlab.sweep import parse_perturb
    from jointlab.tune import parse_spec, tune
    from jointlab.tune.gains_file import gains_document, write_gains

    specs = [parse_spec(s) for s in args.spec]
    sets = parse_sets(args.set)
    perturb = dict(parse_perturb(x) for x in args.perturb)
    if args.out is not None:
        check_output_file(args.out, "--out")  # before any work
    out = tune(args.name, specs, sets, perturb, args.samples, args.seed, args.generations)
    wrote = None
    if out.ok and args.out is not None:
        wrote = write_gains(args.out, out)
    if args.json:
        doc = gains_document(out)
        exp = experiments.get(args.name)
        doc.update(values={exp.param(k).column: g["value"] for k, g in doc["gains"].items()},
                   met=out.met, ok=out.ok, tradeoff=out.tradeoff,
                   gains_file=None if wrote is None else str(wrote), evaluations=out.evaluations)
        print(json.dumps(doc))
    else:
        _print(out, wrote, args.out)
    return 0 if out.ok else 1


def _v(x: float) -> str:
    if isinstance(x, float) and math.isinf(x):
        return "inf (never crosses)" if x > 0 else "-inf"
    return f"{x:.4g}"


def _print(out, wrote: Path | None, asked: Path | None) -> None:
    from jointlab import experiments

    exp = experiments.get(out.experiment)
    print(f"tune: {out.experiment} on {out.plant}  ({out.wall_s:.1f} s, {out.evaluations} "
          f"variants evaluated)")  # (a repeated variant is evaluated, not simulated again)
    print("gains:" if out.met else "gains (the design nearest the spec; it is not met):")
    for k, v in out.gains.items():
        print(f"  {exp.param(k).column} = {v:.5g}   (start {out.start[k]:.5g})")
    for k, v in out.fixed.items():
        print(f"  {exp.param(k).column} = {v:.5g}   (held by --set)")
    print("spec:")
    for r in out.rows():
        tag = " (default)" if r["default"] else ""
        print(f"  {r['metric']} {r['op']} {r['bound']:g}{tag}: {_v(r['achieved'])}  "
              f"{'holds' if r['holds'] else 'FAILS'}")
    hz = [f"{k} = {_v(v)}" for k, v in out.margins.items() if k.endswith("_hz")]
    if hz:
        print("  crossovers: " + ", ".join(hz))
    other = [f"{k} = {_v(v)}" for k, v in out.margins.items()
             if k.endswith(("_modulus_margin", "_noise_nm"))]
    if other:
        print("  also: " + ", ".join(other))
    if out.robust is not None:
        from jointlab.sweep import MODEL_KEY

        pert = ", ".join(f"the model file's fit x {f:g} standard deviations" if k == MODEL_KEY
                         else f"{k} +-{100 * f:g} %" for k, f in out.perturb.items())
        r = out.robust
        print(f"robust ({r['samples']} Monte Carlo draws of {pert}): every spec holds in "
              f"{r['all_hold_in']}/{r['samples']}")
        for s in r["specs"]:
            if s["holds_in"] < s["samples"]:
                draw = ", ".join(f"{k}={v:g}" for k, v in s["worst_draw"].items())
                print(f"  {s['metric']} {s['op']} {s['bound']:g} FAILS in "
                      f"{s['samples'] - s['holds_in']} draws; worst {_v(s['worst'])} at {draw}")
    if out.tradeoff:
        print(f"not met: {out.tradeoff}")
    elif not out.ok:
        print("not met: the nominal design meets the spec, the perturbed plants do not "
              "(see above); narrow --perturb or relax the spec")
    if wrote is not None:
        print(f"wrote {wrote}")
    elif asked is not None:
        print(f"no gains file written ({asked}): the spec is not met")
