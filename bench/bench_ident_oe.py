"""Benchmark: the identification methods side by side on the same logs (default sensing).

For ident-valve and ident-torque (hydraulic-paper) and hyd-bode (hydraulic-physical), seeds
0 and 1, the experiment's default record (40 s, fit on the first 75 %): the parameter
errors [%] against the plant's linearisation at theta_op and the fit time [s] of

- ``ls``: plain least squares, no delay;
- ``iv``: instrumental variables (instruments 3 samples back), no delay: the old
  ``jointlab identify``;
- ``iv_delay1``: the same with a one-sample input delay;
- ``oe_paper``: output error, the paper's six parameters, delay estimated among 0-3;
- ``oe_a20``: output error with the torque row's angle term a20 too;
- ``oe``: ``jointlab identify``'s default: a20 kept where significant (3 sigma);
- ``oe_lowpass10``: ``oe`` weighing the band below 10 Hz (hyd-bode's default fit);
- ``n4sid``: a subspace fit (``nfoursid``'s PO-MOESP, order 3, delay chosen among 0-3 by
  the free run's likelihood), read in the measured state's coordinates;
- ``n4sid_two_stage``: the same from the command's part that the logged excitation
  explains (``u_exc``, ident-torque's ``tau_ff``), the closed-loop remedy.

Beside the errors: the held-out fit below 10 Hz [%] of theta_dot and tau (free run), or
``diverges`` where the fitted model is unstable.

Then the timing target: ``oe`` on an 8 s ident-valve log (all of it fitted), against the
``iv`` fit of the same log (target <= 20 s on 2 cores). Prints one JSON object.
``--quick``: seed 0 only; ``--only=m1,m2``: those methods only.
"""

from __future__ import annotations

import json
import sys
import time

from jointlab.errors import JointlabError
from jointlab.experiments import run_experiment
from jointlab.experiments.ident import model_form, true_params
from jointlab.ident.logs import load_log
from jointlab.ident.output_error import fit_output_error
from jointlab.ident.structured import fit_structured
from jointlab.ident.subspace import fit_n4sid

NAMES = ("inertia_kgm2", "gravity_stiffness_nm_per_rad", "d1_per_s", "d2_per_s",
         "a2d3_nm_per_rad", "ak_nm_per_s")
LOGS = (("ident-valve", "hydraulic-paper"), ("ident-torque", "hydraulic-paper"),
        ("hyd-bode", "hydraulic-physical"))


def _methods(form: str, reference: str):
    return {
        "ls": lambda r: fit_structured(r, lag=0, form=form),
        "iv": lambda r: fit_structured(r, form=form),
        "iv_delay1": lambda r: fit_structured(r, form=form, delay=1),
        "oe_paper": lambda r: fit_output_error(r, form=form, tau_theta=False).model,
        "oe_a20": lambda r: fit_output_error(r, form=form, tau_theta=True).model,
        "oe": lambda r: fit_output_error(r, form=form).model,
        "oe_lowpass10": lambda r: fit_output_error(r, form=form, lowpass_hz=10.0).model,
        "n4sid": lambda r: fit_n4sid(r, form=form).model,
        "n4sid_two_stage": lambda r: fit_n4sid(r, form=form, reference=reference).model,
    }


def _errors(m, truth: dict) -> dict:
    err = {k: round(100.0 * (m.params[k] / truth[k] - 1.0), 3) for k in NAMES}
    se = {k: round(100.0 * m.stderr[k] / abs(truth[k]), 3) for k in NAMES}
    return {"error_pct": err, "stderr_pct": se,
            "worst_pct": max(abs(v) for v in err.values()), "delay": m.delay}


def compare(seeds: tuple[int, ...], only: tuple[str, ...] = ()) -> list[dict]:
    rows = []
    for name, plant in LOGS:
        for seed in seeds:
            res = run_experiment(name, {"plant": plant, "seed": seed}, plots=False)
            p = res.params
            rec = load_log(next(iter(res.logs.values())))
            truth = true_params(p)
            fit, held = rec.split(p["fit_fraction"])
            ref = "tau_ff" if name == "ident-torque" else "u_exc"
            for meth, f in _methods(model_form(p), ref).items():
                if only and meth not in only:
                    continue
                t0 = time.perf_counter()
                try:
                    m = f(fit)
                except JointlabError as e:
                    rows.append({"log": name, "seed": seed, "method": meth, "failed": str(e)})
                    continue
                dt = time.perf_counter() - t0
                try:
                    fp = {k: round(v, 1) for k, v in m.fit_percent(held, 10.0).items()}
                except JointlabError:
                    fp = "diverges"
                rows.append({"log": name, "plant": plant, "seed": seed, "method": meth,
                             "seconds": round(dt, 3), **_errors(m, truth),
                             "fit_percent_below_10hz": fp})
    return rows


def timing() -> dict:
    res = run_experiment("ident-valve", {"plant": "hydraulic-paper", "duration_s": 8.0},
                         plots=False)
    rec = load_log(res.logs["valve"])
    fit_output_error(rec.slice(0, 500), 1)  # the compiled kernels loaded
    t0 = time.perf_counter()
    iv = fit_structured(rec)
    t_iv = time.perf_counter() - t0
    t0 = time.perf_counter()
    oe = fit_output_error(rec)
    t_oe = time.perf_counter() - t0
    truth = true_params(res.params)
    return {"samples": len(rec), "iv_seconds": round(t_iv, 3), "oe_seconds": round(t_oe, 3),
            "oe_nfev": oe.nfev, "target_s": 20.0, "meets_target": t_oe <= 20.0,
            "iv_worst_pct": _errors(iv, truth)["worst_pct"],
            "oe_worst_pct": _errors(oe.model, truth)["worst_pct"], "oe_delay": oe.delay}


def main() -> None:
    seeds = (0,) if "--quick" in sys.argv else (0, 1)
    only = tuple(a.split("=", 1)[1].split(",") for a in sys.argv if a.startswith("--only="))
    print(json.dumps({"benchmark": "identification_methods", "timing_8s": timing(),
                      "methods": compare(seeds, only[0] if only else ())}))


if __name__ == "__main__":
    main()
