"""Identification experiments: excite a joint under control and log it for ``jointlab
identify`` (``jointlab run ident-valve --out DIR`` then ``jointlab identify DIR/...csv``).

- ident-valve: an excitation added to the valve command [controller valve units] of a joint
  held at theta_op by the paper's stack (position loop + gravity compensation + P servo);
  the injected signal is logged as column ``u_exc`` for the closed-loop estimate.
- ident-torque: the excitation in the torque reference tau_ff [N m] of the same stack.
- ident-holds: holds at many positions (gravity model, servo DC gain).
- ident-drop: the limb released under the P servo at tau_des = 0 (K_od, inertia).

Every log gets meta ``valve_ratio`` (model valve units per logged unit of u) and
``k_torque``, which ``jointlab identify`` reads. Metrics are the identified values beside
the plant's (its linearisation at theta_op where it has one).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jointlab.excitation import KINDS, make_excitation
from jointlab.experiments import register
from jointlab.experiments.hydraulic_common import (
    build_plant,
    controller,
    hydraulic_experiment,
    hydraulic_params,
    hydraulic_plant,
)
from jointlab.experiments.spec import Case, Claim, Param
from jointlab.figures import plot_timeseries
from jointlab.ident.logs import load_log
from jointlab.ident.output_error import OEResult, fit_output_error
from jointlab.ident.static import fit_gravity, fit_inertia, fit_kod
from jointlab.ident.structured import (
    StructuredModel,
    fit_structured,
    params_from_continuous,
    params_from_matrices,
)
from jointlab.log import Log
from jointlab.plants.base import HydraulicPlant, Plant
from jointlab.signals import Command, JointState, StartState
from jointlab.trajectories import Hold, Steps


class ValveInjection:
    """Adds ``values[k]`` [controller valve units] to the inner controller's valve command
    at its k-th step (one step per control period; reset restarts at k = 0)."""

    def __init__(self, inner, values: np.ndarray) -> None:
        self.inner = inner
        self.values = np.asarray(values, dtype=float)
        self._k = 0

    def reset(self) -> None:
        self.inner.reset()
        self._k = 0

    def step(self, meas, ref) -> Command:
        c = self.inner.step(meas, ref)
        v = self.values[self._k] if self._k < self.values.size else 0.0
        self._k += 1
        return Command(c.u + float(v), c.tau_des)


def excitation_params(amplitude: float, duration: float = 40.0, f_hi: float = 40.0,
                      k_torque: float = 5.0, torque: bool = False) -> tuple[Param, ...]:
    """The keys of the excitation experiments (also used by hyd-bode); k_torque is the P
    servo's default gain (soft, so that a valve excitation is not servoed away). The
    excitation's peak is ``amplitude_valve`` [controller valve units] on the valve command,
    ``amplitude_nm`` [N m] on the torque reference (``torque``)."""
    peak = Param("amplitude_nm", amplitude, "excitation peak on the torque reference [N m]",
                 0.0, 1e5) if torque else \
        Param("amplitude_valve", amplitude, "excitation peak on the valve command, in "
              "controller valve units [valve units]", 0.0, 1e5)
    return hydraulic_params(k_pos=200.0, k_vel=20.0, seed=True, k_torque=k_torque, extra=(
        Param("excitation", "multisine", "excitation signal", kind="str", choices=KINDS),
        peak,
        Param("f_lo_hz", 0.2, "lowest excited frequency [Hz]", 0.01, 100.0),
        Param("f_hi_hz", f_hi, "highest excited frequency [Hz]", 0.1, 400.0),
        Param("duration_s", duration, "record length [s]", 2.0, 600.0),
        Param("theta_op_rad", 0.5, "operating point held by the position loop [rad]", -0.4,
              1.7),
        Param("theta_noise_rad", 1e-4, "angle sensor noise std [rad]", 0.0, 0.1),
        Param("tau_noise_nm", 0.5, "torque sensor noise std [N m]", 0.0, 100.0),
        Param("fit_fraction", 0.75, "share of the record used for fitting; the rest is held "
              "out [-]", 0.1, 0.95),
    ))


def noisy_plant(p: dict):
    """The true plant with the sensor noise of ``p``."""
    plant = build_plant(p)
    plant.set_sensor_noise(p["theta_noise_rad"], 0.0, p["tau_noise_nm"])
    return plant


def excitation(p: dict):
    """The excitation signal of ``p`` (held angle theta_op): its peak ``amplitude_nm`` [N m]
    on the torque reference, else ``amplitude_valve`` [valve units] on the valve command."""
    peak = p["amplitude_nm"] if "amplitude_nm" in p else p["amplitude_valve"]
    return make_excitation(p["excitation"], peak, p["f_lo_hz"], p["f_hi_hz"],
                           p["duration_s"], theta=p["theta_op_rad"])


def valve_case(p: dict, label: str = "valve") -> Case:
    """The stack holding theta_op with the excitation added to its valve command."""
    exc = excitation(p)
    plant = noisy_plant(p)
    n = int(round(p["duration_s"] / plant.dt))
    v = exc.values(np.arange(n) * plant.dt)
    ctl = ValveInjection(controller(p, gravity=True, position=True), v)
    return Case(label, plant, ctl, Hold(p["theta_op_rad"]), p["duration_s"], None,
                StartState(p["theta_op_rad"], 0.0), seed=p["seed"])


def plant_valve_ratio(plant: Plant) -> float:
    """Model valve units per controller unit for this plant: a hydraulic plant's own
    ``valve_ratio``, else 1."""
    return float(plant.valve_ratio) if isinstance(plant, HydraulicPlant) else 1.0


def annotate(p: dict, lg: Log, plant, valve_signal=None) -> Log:
    """Add meta valve_ratio / k_torque and the injected valve signal ``u_exc`` to a log
    (in place; run before the logs are written)."""
    lg.meta["valve_ratio"] = plant_valve_ratio(plant)
    lg.meta["k_torque"] = float(p["k_torque"])
    lg.meta["u_units"] = "controller valve units"
    if valve_signal is not None and "u_exc" not in lg:
        lg.columns["u_exc"] = valve_signal.values(lg["t"])
    return lg


def true_params(p: dict) -> dict[str, float]:
    """The true plant's physical parameters at theta_op, from its linearisation (in the
    paper's form, continuous, where the plant gives one)."""
    plant = hydraulic_plant(p)
    if plant.model_form == "continuous":
        a, b = plant.paper_form(p["theta_op_rad"], continuous=True)
        return params_from_continuous(a, b, p["theta_op_rad"])
    sys = plant.linearize(p["theta_op_rad"])
    vr = float(plant.valve_ratio)
    return params_from_matrices(sys.A, np.asarray(sys.B).ravel() / vr, sys.dt,
                                p["theta_op_rad"])


def model_form(p: dict) -> str:
    """'continuous' for plants that are continuous (they give a continuous paper form),
    'euler' for the paper's discrete plants."""
    return hydraulic_plant(p).model_form


#: the last few output-error fits, by log (metrics and plots of one run share one fit)
_FITS: list[tuple[Log, tuple[float, float | None], str, OEResult]] = []


def fitted(p: dict, lg: Log) -> OEResult:
    """The output-error fit (delay chosen from the data) of the first fit_fraction of
    ``lg`` (computed once per log)."""
    form = model_form(p)
    lp = float(p.get("fit_lowpass_hz", 0.0)) or None  # hyd-bode's fit band (0: none)
    for lg2, ff, f2, r in _FITS:
        if lg2 is lg and ff == (p["fit_fraction"], lp) and f2 == form:
            return r
    fit, _ = load_log(lg).split(p["fit_fraction"])
    r = fit_output_error(fit, form=form, lowpass_hz=lp)
    _FITS.append((lg, (p["fit_fraction"], lp), form, r))
    del _FITS[:-4]
    return r


def _param_errors(m: StructuredModel, truth: dict, prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in m.params.items():
        out[f"{prefix}{k}"] = v
        out[f"{prefix}{k}_stderr"] = m.stderr[k]
        out[f"{prefix}{k}_error_pct"] = 100.0 * (v / truth[k] - 1.0)
    out[f"{prefix}max_abs_param_error_pct"] = max(
        abs(out[f"{prefix}{k}_error_pct"]) for k in m.params if k != "mgl_nm")
    return out


def model_metrics(p: dict, lg: Log) -> dict[str, float]:
    """Output-error fit (with the input delay estimated) on the first fit_fraction, fit
    percent on the rest, errors vs truth; the equation-error (IV) fit without a delay beside
    it (``ee_*``)."""
    rec = load_log(lg)
    fit, held = rec.split(p["fit_fraction"])
    r = fitted(p, lg)
    m = r.model
    truth = true_params(p)
    out = _param_errors(m, truth)
    out["delay_samples"] = float(r.delay)
    out["tau_theta_nm_per_rad_s"] = r.tau_theta["a20_nm_per_rad_s"]
    out["tau_theta_stderr"] = r.tau_theta["a20_stderr"]
    out["tau_theta_kept"] = float(r.tau_theta["kept"])
    out["fit_time_s"] = r.seconds
    for k, v in m.fit_percent(held).items():
        out[f"fit_percent_{k}"] = v
    for k, v in m.fit_percent(held, 10.0).items():
        out[f"fit_percent_{k}_below_10hz"] = v
    out["k_od_cancel"] = m.k_od_cancel
    ee = fit_structured(fit, form=model_form(p))
    out["ee_max_abs_param_error_pct"] = _param_errors(ee, truth)["max_abs_param_error_pct"]
    return out


def _plot(p: dict, logs: dict[str, Log], m: dict, out: Path, name: str) -> list[Path]:
    rows = [["theta", "theta_ref"], ["theta_dot"], ["tau", "tau_des"], ["u"]]
    return [plot_timeseries(logs, rows, out / f"{name}.png", f"{name} ({p['plant']})",
                            t_max=min(10.0, p.get("duration_s", 10.0)))]


def _plot_fit(p: dict, logs: dict[str, Log], m: dict, out: Path, name: str) -> list[Path]:
    """The time series and the fit's free run over the record with its residuals."""
    from jointlab.ident.plots import plot_free_run

    paths = _plot(p, logs, m, out, name)
    for lg in logs.values():
        rec = load_log(lg)
        n_fit = len(rec.split(p["fit_fraction"])[0])
        paths.append(plot_free_run(fitted(p, lg).model, rec, n_fit, out / f"{name}_fit.png",
                                   f"{name} ({p['plant']})"))
    return paths


# -- ident-valve / ident-torque --------------------------------------------------------------
def _valve_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    lg = logs["valve"]
    annotate(p, lg, build_plant(p), excitation(p))
    return model_metrics(p, lg)


_STRUCT_CLAIMS = (
    Claim("max_abs_param_error_pct", "the identified model reproduces the joint's parameters "
          "(we read: every one within 10 % of the linearisation)", None, hi=10.0),
    Claim("fit_percent_tau_below_10hz", "the model fits the data very well to about 10 Hz "
          "(we read: held-out torque fit >= 90 %)", None, lo=90.0),
    Claim("fit_percent_theta_dot_below_10hz", "... and the velocity (held-out fit >= 90 %)",
          None, lo=90.0),
)

register(hydraulic_experiment(
    "ident-valve", "Identification: excitation on the valve command of the held joint", "000",
    "Sec. II", excitation_params(300.0), lambda p: [valve_case(p)], _valve_metrics,
    _plot_fit, _STRUCT_CLAIMS,
    description="Position loop + gravity + soft P servo hold theta_op; a multisine (or chirp, "
                "PRBS) is added to the valve command and logged as u_exc. Fits the paper's "
                "structured model on the first part and scores it on the rest."))


def _torque_build(p: dict) -> list[Case]:
    return [Case("torque", noisy_plant(p), controller(p, gravity=True, position=True),
                 excitation(p), p["duration_s"], None,
                 StartState(p["theta_op_rad"], 0.0), seed=p["seed"])]


def _torque_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    lg = logs["torque"]
    annotate(p, lg, build_plant(p))
    return model_metrics(p, lg)


register(hydraulic_experiment(
    "ident-torque", "Identification: excitation on the torque reference of the held joint",
    "000", "Sec. II", excitation_params(30.0, k_torque=90.0, torque=True), _torque_build,
    _torque_metrics, _plot_fit, _STRUCT_CLAIMS,
    description="As ident-valve but the excitation [N m] goes into tau_ff of the full stack "
                "with the paper's K_torque = 90 (the logged tau_ff is the excitation)."))


# -- ident-holds -----------------------------------------------------------------------------
def _holds_build(p: dict) -> list[Case]:
    th = np.linspace(p["theta_lo_rad"], p["theta_hi_rad"], int(p["holds"]))
    times = tuple(float(i * p["hold_s"]) for i in range(th.size))
    plant = noisy_plant(p)
    return [Case("holds", plant, controller(p, gravity=True, position=True),
                 Steps(times, tuple(float(x) for x in th)), p["hold_s"] * th.size, None,
                 StartState(float(th[0])), seed=p["seed"])]


def _holds_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    lg = logs["holds"]
    plant = build_plant(p)
    annotate(p, lg, plant)
    g = fit_gravity(load_log(lg))
    ths = np.linspace(-0.4, 1.6, 9)
    support = np.array([-plant.gravity_torque(float(x)) for x in ths])
    err = float(np.max(np.abs(g.model(ths) - support)) / np.max(np.abs(support)))
    m = {"c_sin_nm": g.model.c_sin, "c_cos_nm": g.model.c_cos, "c0_nm": g.model.c0,
         "holds_found": float(g.hold_theta_rad.size), "rms_residual_nm": g.rms_residual_nm,
         "max_model_error_pct": 100.0 * err}
    if g.servo_dc_gain is not None:
        m["servo_dc_gain"] = g.servo_dc_gain
        if isinstance(plant, HydraulicPlant):
            m["servo_dc_gain_true"] = float(plant.torque_servo_dc_gain(p["k_torque"]))
    return m


register(hydraulic_experiment(
    "ident-holds", "Identification: the limb held still at many positions", "000",
    "Sec. III-A", hydraulic_params(k_pos=300.0, k_vel=30.0, seed=True, extra=(
        Param("holds", 12, "number of hold positions", 4, 100, kind="int"),
        Param("theta_lo_rad", -0.35, "first hold [rad]", -0.45, 1.7),
        Param("theta_hi_rad", 1.5, "last hold [rad]", -0.45, 1.7),
        Param("hold_s", 3.0, "time at each position [s]", 1.5, 60.0),
        Param("theta_noise_rad", 1e-4, "angle sensor noise std [rad]", 0.0, 0.1),
        Param("tau_noise_nm", 0.5, "torque sensor noise std [N m]", 0.0, 100.0))),
    _holds_build, _holds_metrics, _plot,
    (Claim("max_model_error_pct", "a gravity model fitted to holds at various positions "
           "(we read: within 2 % of the true support torque)", None, hi=2.0),),
    description="Steps of the position set point; the support torque at each hold gives the "
                "gravity model c_sin sin + c_cos cos + c0 (jointlab identify --kind gravity)."))


# -- ident-drop ------------------------------------------------------------------------------
def _drop_build(p: dict) -> list[Case]:
    return [Case("drop", noisy_plant(p), controller(p, gravity=False), Hold(),
                 p["duration_s"], None, JointState(p["release_rad"], 0.0, 0.0),
                 seed=p["seed"])]


def _drop_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    lg = logs["drop"]
    plant = hydraulic_plant(p)
    annotate(p, lg, plant)
    rec = load_log(lg)
    gain = float(plant.torque_servo_dc_gain(p["k_torque"]))
    k = fit_kod(rec, p["k_torque"], gain)
    inertia = fit_inertia(rec)
    m = {"k_od": k.k_od, "k_od_stderr": k.k_od_stderr, "k_od_simple": k.k_od_simple,
         "inertia_stderr_kgm2": inertia.inertia_stderr,
         "k_od_no_leakage": k.k_od * k.servo_dc_gain,
         "inertia_kgm2": inertia.inertia_kgm2, "viscous_nms_per_rad":
         inertia.viscous_nms_per_rad, "c_sin_nm": inertia.gravity.c_sin}
    m["k_od_cancel_at_theta_op"] = float(plant.k_od_cancel())
    m["k_od_true"] = _swing_k_od(plant, rec) if plant.model_form == "continuous" \
        else m["k_od_cancel_at_theta_op"]
    m["k_od_error_pct"] = 100.0 * (k.k_od / m["k_od_true"] - 1.0)
    m["inertia_error_pct"] = 100.0 * (inertia.inertia_kgm2 / plant.inertia_kgm2 - 1.0)
    return m


def _swing_k_od(plant: HydraulicPlant, rec) -> float:
    """The K_od that cancels the velocity term where the limb swung (a plant whose linkage
    makes it depend on the angle), weighted by theta_dot^2 [controller units per rad/s]."""
    vr = plant_valve_ratio(plant)
    grid = np.linspace(rec.theta.min(), rec.theta.max(), 15)
    local = []
    for th in grid:
        a, b = plant.paper_form(float(th), continuous=True)
        local.append(-a[2, 1] / (b[2] * vr))
    w = rec.theta_dot ** 2
    return float(np.sum(np.interp(rec.theta, grid, local) * w) / np.sum(w))


register(hydraulic_experiment(
    "ident-drop", "Identification: drop under the P servo at tau_des = 0 (K_od, inertia)",
    "000", "Fig. 9", hydraulic_params(gravity=None, seed=True, extra=(
        Param("release_rad", -0.45, "release angle [rad]", -0.46, 1.7),
        Param("duration_s", 6.0, "record length [s]", 1.0, 120.0),
        Param("theta_noise_rad", 1e-4, "angle sensor noise std [rad]", 0.0, 0.1),
        Param("tau_noise_nm", 0.5, "torque sensor noise std [N m]", 0.0, 100.0))),
    _drop_build, _drop_metrics, _plot,
    (Claim("k_od_error_pct", "K_od determined from the drop data (we read: within 2 % of "
           "the K_od that cancels the velocity term where the limb swung, velocity-weighted; "
           "1760 for the paper's model)", None, -2.0, 2.0),),
    description="K_od = alpha K / (lambda g) from the torque dynamics during the swing "
                "(g: the servo DC gain, here the plant's); the paper's simplified regression "
                "u = K_od theta_dot is k_od_simple. The swing also gives the inertia."))

__all__ = ["ValveInjection", "annotate", "excitation", "excitation_params", "fitted",
           "model_metrics",
           "model_form", "true_params", "valve_case"]
