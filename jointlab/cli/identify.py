"""``jointlab identify LOG.csv|LOG.mcap [--kind model|gravity|kod] [--json] [--out DIR]``.

Input: a CSV with a header and at least t, theta, theta_dot, tau, u (SI units, uniformly
sampled; other columns are ignored unless used: tau_ext, tau_des, u_exc), or a robot log
(``run --robot``: its MCAP file or CSV export), read on its fresh samples with its gaps
(``jointlab.ident.logs``; what was dropped is reported under ``data``). ``u`` is converted
to the model's valve units by ``--valve-ratio R`` (model units per logged unit) or the log's
meta ``valve_ratio``; for model and kod a log with neither is an error (never a silent 1).
Bad logs give one line on stderr and exit 2 (``jointlab.cli``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from jointlab.errors import JointlabError, json_safe

KINDS = ("model", "gravity", "kod", "electric")


def _model(rec, args) -> dict:
    from jointlab.ident.arx import fit_state_space
    from jointlab.ident.output_error import DEFAULT_DELAYS, fit_output_error
    from jointlab.ident.structured import fit_structured

    fit, held = rec.split(args.fit_fraction, name="--fit-fraction")
    extra: dict = {}
    if args.method == "oe":
        delays = DEFAULT_DELAYS if args.delay is None else args.delay
        r = fit_output_error(fit, delays, form=args.form)
        m = r.model
        extra = {"delay_costs": {str(k): v for k, v in r.costs.items()},
                 "delay_estimated": args.delay is None, "fit_time_s": r.seconds,
                 "tau_theta": r.tau_theta,
                 "start_params": r.start_params}
    else:
        m = fit_structured(fit, form=args.form, delay=args.delay or 0)
    fp = {f"{k}_pct": v for k, v in m.fit_percent(held).items()}
    fp.update({f"{k}_below_{args.band_hz:g}hz_pct": v
               for k, v in m.fit_percent(held, args.band_hz).items()})
    ss = fit_state_space(fit)
    out = {"method": m.method, "delay_samples": m.delay, "delay_s": m.delay * m.dt, **extra,
           "A": m.A.tolist(), "B": m.B.tolist(), "params": m.params, "stderr": m.stderr,
           "fit_percent": fp, "k_od_cancel": m.k_od_cancel, "valve_ratio": m.valve_ratio,
           "theta_op_rad": m.theta_op_rad, "form": m.form, "dt_s": m.dt, "offset": m.c.tolist(),
           "samples_fit": len(fit), "samples_held_out": len(held),
           "unstructured": {"A": ss.A.tolist(), "B": ss.B.tolist(),
                            "fit_percent": {f"{k}_pct": v for k, v in
                                            ss.fit_percent(held).items()}}}
    if args.save is not None:
        out["_fitted"] = (m, fit)  # for --save, once the data report is in
    if args.out is not None:
        try:
            from jointlab.ident.plots import plot_free_run

            out["artifacts"] = _bode(rec, m, args) + [str(plot_free_run(
                m, rec, len(fit), Path(args.out) / "identify_fit.png", args.log.name))]
        except JointlabError as e:  # the fit stands; only the plots could not be made
            out["artifacts"] = []
            out["plots_skipped"] = str(e)
    return out


def _bode(rec, m, args) -> list[str]:
    from jointlab.figures import use_agg
    from jointlab.ident.frequency import frequency_response

    use_agg()
    ref = "u_exc" if "u_exc" in rec.extra else None
    kw = {"segment_s": args.segment_s, "window": args.window}
    if args.window == "boxcar":
        kw["overlap"] = 0.0
    paths = []
    for out, idx in (("tau", 2), ("theta_dot", 1)):
        fr = frequency_response(rec, out, reference=ref, **kw)
        p = fr.save_plot(Path(args.out) / f"identify_{out}.png",
                         f"u -> {out} ({fr.method})", {"fitted model": m.statespace()}, idx)
        paths.append(str(p))
    return paths


def _gravity(rec, args) -> dict:
    from jointlab.ident.static import fit_gravity

    return fit_gravity(rec, still_rad_s=args.still_rad_s, min_hold_s=args.min_hold_s).to_json()


def _kod(rec, args) -> dict:
    from jointlab.ident.logs import meta_number
    from jointlab.ident.static import fit_inertia, fit_kod

    k = args.k_torque if args.k_torque is not None else rec.meta.get("k_torque")
    if k is None:
        raise JointlabError("--kind kod needs the servo gain: pass --k-torque K (valve units "
                            "per N m) or log meta k_torque")
    if args.k_torque is None:
        k = meta_number(args.log.name, "k_torque", k, 0.0, 1e6, lo_open=True)
    gain = args.servo_dc_gain
    if args.model is not None:
        if gain is not None:
            raise JointlabError("--kind kod: give --model or --servo-dc-gain, not both")
        from jointlab.ident.static import servo_dc_gain
        from jointlab.plants.identified import read_model_file

        pp = read_model_file(args.model).plant_params
        gain = servo_dc_gain(pp.d2_per_s, pp.ak_nm_per_s, pp.valve_ratio, float(k))
    out = fit_kod(rec, float(k), gain).to_json()
    if args.model is not None:
        out["servo_dc_gain_source"] = f"the model {args.model.name} (d2, a k, valve ratio)"
    elif gain is None:
        out["servo_dc_gain_source"] = "none given: assumed 1"
    else:
        out["servo_dc_gain_source"] = "--servo-dc-gain"

    out["inertia"] = fit_inertia(rec).to_json()
    return out


def cmd_identify(args: argparse.Namespace) -> int:
    from jointlab.files import check_input, check_output_dir, check_output_file, write_text
    from jointlab.ident.logs import load_log

    for path in args.log:
        check_input(path, "log file")
    if args.out is not None:  # before any work
        check_output_dir(args.out)
    if args.save is not None:
        if args.kind != "model":
            raise JointlabError(f"--save writes a model file of --kind model, not {args.kind}")
        check_output_file(args.save, "--save", inputs=list(args.log))
    if getattr(args, "model", None) is not None and args.kind != "kod":
        raise JointlabError(f"--model is for --kind kod (the servo DC gain), not {args.kind}")
    if args.kind == "electric":
        from jointlab.ident.electric import identify_electric

        out = identify_electric(args.log, args.valve_ratio, args.period_s)
    else:
        if len(args.log) != 1:
            raise JointlabError(f"--kind {args.kind} takes one log, got {len(args.log)} "
                                f"(several logs: --kind electric)")
        args.log = args.log[0]
        rec = load_log(args.log, valve_ratio=args.valve_ratio,
                       need_valve_ratio=args.kind != "gravity", period_s=args.period_s)
        out = {"model": _model, "gravity": _gravity, "kod": _kod}[args.kind](rec, args)
        out["data"] = _data(rec, args.kind)
    if args.save is not None:
        from jointlab.ident.model_file import save_from_cli

        out["model_file"] = save_from_cli(args, out.pop("_fitted"), out)
    if args.out is not None:
        write_text(Path(args.out) / f"identify_{args.kind}.json",
                   json.dumps(json_safe(out), indent=2))
    out = _finite(out)
    if args.json:
        print(json.dumps(json_safe(out)))
    else:
        _print(out)
    return 0


def _data(rec, kind: str) -> dict:
    """What the fit was given: samples, period, and for a robot log what was dropped."""
    d: dict = {"samples": len(rec), "dt_s": rec.dt, "uniform": rec.uniform}
    if rec.dropped is not None:
        d.update(rec.dropped)
        if kind == "model":
            d["transitions_fitted"] = int(rec.transitions(0).size)
    return d


def _finite(v):
    """NaN / inf (e.g. the fit percent of a constant signal) as null: JSON stays valid."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _print(d: dict, indent: str = "") -> None:
    for k, v in d.items():
        if isinstance(v, dict):
            print(f"{indent}{k}:")
            _print(v, indent + "  ")
        elif isinstance(v, float):
            print(f"{indent}{k} = {v:.6g}")
        else:
            print(f"{indent}{k} = {v}")


def int_in(name: str, lo: int, hi: int):
    """An argparse type: an integer in [lo, hi] (else a one-line error naming ``name``)."""
    def conv(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} expects an integer, got {text!r}"
                                             ) from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name}={v} is out of range [{lo}, {hi}]")
        return v
    return conv


def add_parser(subparsers) -> None:
    """Add ``identify`` to the jointlab CLI."""
    from jointlab.cli.args import number
    p = subparsers.add_parser("identify", help="fit models from a logged CSV or robot MCAP log")
    p.add_argument("log", type=Path, nargs="+",
                   help="CSV log (t, theta, theta_dot, tau, u, ...) or a robot run's MCAP "
                        "log; --kind electric takes several (e.g. ident-elec's two)")
    p.add_argument("--kind", choices=KINDS, default="model",
                   help="model: the paper's structured model; gravity: from holds; "
                        "kod: K_od (and inertia) from a drop; electric: the electric joint "
                        "(u the current set point [A]) from ident-elec-* logs")
    p.add_argument("--period-s", type=number("--period-s", 0.0, 1.0, lo_open=True),
                   default=None,
                   help="robot logs: the joint's control period [s] (default: the log's "
                        "meta control_period_s; a robot log with neither is an error)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, default=None, help="write JSON (and Bode plots) here")
    p.add_argument("--valve-ratio",
                   type=number("--valve-ratio", 0.0, 1e6, lo_open=True), default=None,
                   help="model valve units per logged unit of u (default: the log's meta "
                        "valve_ratio; model and kod refuse a log without either)")
    p.add_argument("--form", choices=("euler", "continuous"), default="euler",
                   help="model: euler = the paper's one-step map (default); continuous = "
                        "continuous-time parameters, zero-order hold")
    p.add_argument("--method", choices=("oe", "iv"), default="oe",
                   help="model: oe = output error (the model simulated from u against all "
                        "three measured states; default), iv = equation error with "
                        "instrumental variables (the output error's start)")
    p.add_argument("--delay", type=int_in("--delay", 0, 50), default=None,
                   help="model: input delay [samples] (default: oe estimates it from the "
                        "data among 0-3, iv uses 0)")
    p.add_argument("--fit-fraction",
                   type=number("--fit-fraction", 0.0, 1.0, lo_open=True, hi_open=True),
                   default=0.75,
                   help="share of the record fitted; the rest scores the fit (default 0.75)")
    p.add_argument("--band-hz", type=number("--band-hz", 0.0, 1e6, lo_open=True), default=10.0,
                   help="band of the low-passed fit percent [Hz] (default 10)")
    p.add_argument("--segment-s", type=number("--segment-s", 0.0, 1e6, lo_open=True), default=5.0,
                   help="model --out: Welch segment for the Bode plots [s] (a multisine's "
                        "period, with --window boxcar, is leakage-free)")
    p.add_argument("--window", choices=("hann", "boxcar"), default="hann",
                   help="model --out: Welch window for the Bode plots")
    p.add_argument("--k-torque", type=number("--k-torque", 0.0, 1e6, lo_open=True), default=None,
                   help="kod: P servo gain [logged valve units per N m] (default: log meta)")
    p.add_argument("--servo-dc-gain",
                   type=number("--servo-dc-gain", 0.0, 1.0, lo_open=True), default=None,
                   help="kod: tau / tau_des of the servo at rest, from --kind gravity "
                        "(default: from --model, else 1: no leakage)")
    p.add_argument("--model", type=Path, default=None, metavar="MODEL.json",
                   help="kod: a model file of the joint (identify --save): its leakage d2, "
                        "valve gain a k and valve ratio give the servo DC gain")
    p.add_argument("--still-rad-s",
                   type=number("--still-rad-s", 0.0, 100.0, lo_open=True), default=0.01,
                   help="gravity: |theta_dot| below this counts as still [rad/s]")
    p.add_argument("--min-hold-s", type=number("--min-hold-s", 0.0, 1e5, lo_open=True), default=1.0,
                   help="gravity: shortest hold [s]")
    # --save's arguments here, not in ident.model_file: that module loads the fit's and the
    # plants' modules (scipy.signal, numba), which --help and a usage error do not need
    p.add_argument("--save", type=Path, default=None, metavar="MODEL.json",
                   help="model: write the fitted model as a model file, usable as "
                        "--set plant=MODEL.json and serve-sim --plant MODEL.json")
    p.add_argument("--stops-rad", type=_stops, default=None, metavar="LO,HI",
                   help="--save: the joint's hard stops [rad] (default: the paper joint's "
                        "range, -0.464,1.8 in docs/identification.md; not identified)")
    p.set_defaults(func=cmd_identify)


def _stops(text: str) -> tuple[float, float]:
    """``--stops-rad LO,HI`` [rad], -pi <= LO < HI <= pi."""
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--stops-rad expects LO,HI in rad, got {text!r}"
                                         ) from None
    if not (-math.pi <= lo < hi <= math.pi):
        raise argparse.ArgumentTypeError(f"--stops-rad {text!r}: need -pi <= LO < HI <= pi")
    return lo, hi
