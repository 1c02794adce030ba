"""hyd-bode: the frequency response of valve command to torque and velocity (paper 000,
Figs. 5-6), estimated from an excited joint, with the structured model fitted to the same
record and the paper's printed model beside it.

The stand-in robot is the plant ``hydraulic-physical`` where it is registered (else
``hydraulic-paper``; any hydraulic plant via ``--set plant=...``). The joint is held at
theta_op by the position loop + gravity compensation + a soft P servo, and a Schroeder
multisine is added to the valve command; the closed-loop estimate G = S_ry / S_ru (r the
injected signal) avoids the bias that the loop's sensor noise gives the plain H1. Responses
are per *model* valve unit (the unit of the paper's printed B).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import control
import numpy as np

from jointlab.experiments import register
from jointlab.experiments.hydraulic_common import build_plant, hydraulic_experiment
from jointlab.experiments.ident import (
    annotate,
    excitation,
    excitation_params,
    fitted,
    model_metrics,
    true_params,
    valve_case,
)
from jointlab.experiments.spec import Claim, Param
from jointlab.ident.frequency import (
    FrequencyResponse,
    fit_structured_response,
    frequency_response,
    model_response,
)
from jointlab.ident.logs import load_log
from jointlab.log import Log
from jointlab.plants import plant_names
from jointlab.plants.hydraulic_paper import PAPER_A, PAPER_B, PAPER_T

DEFAULT_PLANT = "hydraulic-physical" if "hydraulic-physical" in plant_names() \
    else "hydraulic-paper"
#: the paper's printed model, input in model valve units, outputs [theta, theta_dot, tau]
PAPER_SYS = control.ss(PAPER_A, PAPER_B.reshape(3, 1), np.eye(3), np.zeros((3, 1)), PAPER_T)
OUTPUTS = (("tau", 2, "Fig. 5"), ("theta_dot", 1, "Fig. 6"))


def _params():
    ps = excitation_params(300.0, duration=40.0, f_hi=40.0)
    ps = tuple(replace(q, default=DEFAULT_PLANT) if q.name == "plant" else q for q in ps)
    # the time-domain fit weighs the band the paper claims the model for (to ~10 Hz): above
    # it the physical plant's valve (250 Hz) and fractional delay, which the 3-state
    # structure lacks, biased d1 by -3.4 % on average (seeds 0-4, 40 s; docs)
    return ps + (Param("fit_lowpass_hz", 10.0, "low-pass of the output-error fit's "
                       "residuals [Hz] (0: none, every frequency weighed alike)", 0.0, 400.0),)


def responses(p: dict, lg: Log) -> dict[str, FrequencyResponse]:
    """The closed-loop estimates u -> tau and u -> theta_dot from the log."""
    rec = load_log(lg)
    exc = excitation(p)
    kw: dict = {"f_max_hz": p["f_hi_hz"]}
    if hasattr(exc, "period_s"):  # multisine: one period a segment, leakage-free
        kw.update(segment_s=exc.period_s, window="boxcar", overlap=0.0)
    t_settle = 2.0  # drop the start-up transient
    rec = rec.slice(int(round(t_settle / rec.dt)), len(rec))
    return {n: frequency_response(rec, n, reference="u_exc", **kw) for n, _, _ in OUTPUTS}


def _peak_hz(f: np.ndarray, mag: np.ndarray, lo: float = 1.0, hi: float = 20.0) -> float:
    m = (f >= lo) & (f <= hi)
    return float(f[m][np.argmax(mag[m])]) if np.any(m) else float("nan")


def _rms_db(fr: FrequencyResponse, sys, idx: int, f_max: float = 10.0) -> float:
    m = fr.reliable & (fr.frequency_hz <= f_max)
    if not np.any(m):
        return float("nan")
    h = model_response(sys, fr.frequency_hz[m], idx)
    return float(np.sqrt(np.mean((20 * np.log10(np.abs(fr.response[m] / h))) ** 2)))


def _metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    lg = logs["bode"]
    annotate(p, lg, build_plant(p), excitation(p))
    m = model_metrics(p, lg)
    sys_fit = fitted(p, lg).model.statespace()
    frs = responses(p, lg)
    for name, idx, _ in OUTPUTS:
        fr = frs[name]
        ok = fr.reliable
        m[f"coherent_fraction_{name}"] = float(np.mean(ok))
        m[f"frf_fit_rms_db_{name}_below_10hz"] = _rms_db(fr, sys_fit, idx)
        m[f"frf_paper_rms_db_{name}_below_10hz"] = _rms_db(fr, PAPER_SYS, idx)
    # the structure and an input delay fitted to the responses themselves (from the
    # time-domain fit), beside the time-domain fit's errors
    r = fitted(p, lg)
    rec = load_log(lg)
    ff = fit_structured_response(frs["tau"], frs["theta_dot"], r.model.params, rec.dt,
                                 r.model.theta_op_rad, f_max_hz=min(20.0, p["f_hi_hz"]),
                                 delay_s=r.delay * rec.dt)
    truth = true_params(p)
    errs = {k: 100.0 * (ff.params[k] / truth[k] - 1.0) for k in truth if k != "mgl_nm"}
    for k, v in errs.items():
        m[f"frf_{k}_error_pct"] = v
        m[f"frf_{k}_stderr_pct"] = 100.0 * ff.stderr[k] / abs(truth[k])
    m["frf_max_abs_param_error_pct"] = max(abs(v) for v in errs.values())
    m["frf_delay_s"] = ff.delay_s
    m["frf_delay_stderr_s"] = ff.delay_stderr_s
    fr = frs["tau"]
    m["resonance_hz"] = _peak_hz(fr.frequency_hz[fr.reliable], fr.magnitude[fr.reliable])
    f = np.geomspace(1.0, 20.0, 400)
    m["resonance_hz_paper_model"] = _peak_hz(f, np.abs(model_response(PAPER_SYS, f, 2)))
    m["resonance_hz_fitted_model"] = _peak_hz(f, np.abs(model_response(sys_fit, f, 2)))
    return m


def _plot(p: dict, logs: dict[str, Log], m: dict, out: Path, name: str) -> list[Path]:
    lg = logs["bode"]
    sys_fit = fitted(p, lg).model.statespace()
    paths = []
    frs = responses(p, lg)
    from jointlab.experiments import get
    from jointlab.figures import draw_claim

    res = get(name).claim("resonance_hz")
    for output, idx, fig in OUTPUTS:
        fr = frs[output]
        unit = "N m" if output == "tau" else "rad/s"

        def marks(axes, output=output):
            if output == "tau":  # where the resonance claim is judged
                draw_claim(axes[0], res, axis="x",
                           text=f"claim: peak of |tau/u| in {res.bounds()} Hz")
        paths.append(fr.save_plot(
            out / f"{name}_{output}.png",
            f"after {fig}: valve command -> {output} [{unit} per model valve unit] "
            f"({p['plant']})",
            {"fitted model": sys_fit, "paper's model": PAPER_SYS}, idx, marks=marks))
    from jointlab.ident.plots import plot_free_run

    rec = load_log(lg)
    paths.append(plot_free_run(fitted(p, lg).model, rec, len(rec.split(p["fit_fraction"])[0]),
                               out / f"{name}_fit.png", f"{name} ({p['plant']})"))
    return paths


register(hydraulic_experiment(
    "hyd-bode", "Bode plots of valve command to torque and velocity, data vs models", "000",
    "Figs. 5-6", _params(), lambda p: [valve_case(p, "bode")], _metrics, _plot,
    (Claim("resonance_hz", "a marked increase in the valve command's effect at around 5 Hz "
           "(we read: peak of |tau/u| between 4 and 6 Hz)", 5.0, 4.0, 6.0),
     Claim("fit_percent_tau_below_10hz", "the model fits the data very well to about 10 Hz "
           "(we read: held-out torque fit >= 90 %)", None, lo=90.0),
     Claim("fit_percent_theta_dot_below_10hz", "... and velocity (held-out fit >= 90 %)",
           None, lo=90.0),
     Claim("max_abs_param_error_pct", "the identified physical parameters (we read: each "
           "within 10 % of the plant's linearisation at theta_op)", None, hi=10.0),
     Claim("frf_fit_rms_db_tau_below_10hz", "model and data Bode plots agree to 10 Hz (we "
           "read: rms difference under 1 dB where coherence >= 0.9)", None, hi=1.0)),
    description="Multisine on the valve command of the held joint; closed-loop frequency "
                "response estimates (grey crosses: coherence < 0.9), the structured model "
                "fitted on the first 75 % (scored on the rest) and the paper's model."))
