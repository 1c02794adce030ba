"""The hydraulic position stack's figures (paper 000, Figs. 17-19) as experiments: the
static stiffness, position steps and the fifth-order trajectory there and back (the torque
servo's figures, Figs. 3-15: ``jointlab.experiments.hydraulic``)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from jointlab.disturbances import TorqueSteps
from jointlab.experiments import register
from jointlab.experiments.hydraulic_common import (
    build_plant,
    controller,
    hydraulic_experiment,
    hydraulic_params,
    sensing_of,
    timeseries_plot,
)
from jointlab.experiments.metrics import (
    rms,
    slope,
    step_floors,
    step_metrics,
)
from jointlab.experiments.spec import Case, Claim, Param
from jointlab.figures import (
    draw_claim,
    plot_timeseries,
)
from jointlab.log import Log
from jointlab.signals import StartState
from jointlab.trajectories import Hold, Quintic, Steps


# -- stiffness (Fig. 17) ------------------------------------------------------------------
def _stiff_build(p: dict) -> list[Case]:
    levels = p["torques_nm"]
    times = tuple(p["segment_s"] * (i + 1) for i in range(len(levels)))
    dist = TorqueSteps(times, levels)
    return [Case("stiffness", build_plant(p), controller(p, position=True),
                 Hold(p["hold_rad"]), p["segment_s"] * (len(levels) + 1), dist,
                 StartState(p["hold_rad"], 0.0))]


def _stiff_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    lg = logs["stiffness"]
    seg = p["segment_s"]
    xs, ys = [], []
    for i in range(len(p["torques_nm"]) + 1):
        w = lg.window(seg * i + 0.6 * seg, seg * (i + 1))
        xs.append(w["theta"].mean())
        ys.append(w["tau_ext"].mean())
    theta, tau_ext = np.array(xs), np.array(ys)
    return {"stiffness_nm_per_rad": slope(theta, tau_ext),
            "max_deflection_rad": float(np.abs(theta - p["hold_rad"]).max())}


def _stiff_plot(p: dict, logs: dict[str, Log], m: dict, out: Path, name: str) -> list[Path]:
    from jointlab.experiments import get

    rows = [["theta", "theta_ref"], ["tau_ext"], ["tau", "tau_des"]]
    c = get(name).claim("stiffness_nm_per_rad")

    def draw(ax):  # the angles a stiffness within the claim's bounds gives
        lg = logs["stiffness"]
        x, te = lg["t"], lg["tau_ext"]
        ax["theta"].fill_between(x, p["hold_rad"] + te / c.lo, p["hold_rad"] + te / c.hi,
                                 color="0.2", alpha=0.15, lw=0,
                                 label=f"claim: stiffness {c.bounds()} N m/rad")
    return [plot_timeseries(logs, rows, out / f"{name}.png",
                            f"{name} ({p['plant']}): "
                            f"{m['stiffness_nm_per_rad']:.0f} N m/rad", marks=draw)]


register(hydraulic_experiment(
    "hyd-stiffness", "External torque on the limb held stiffly by the position controller",
    "000", "Fig. 17",
    hydraulic_params(k_od=1700.0, k_pos=4500.0, k_vel=250.0, extra=(
        Param("hold_rad", 0.5, "held angle [rad]", -0.4, 1.7),
        Param("torques_nm", (50.0, 100.0, 150.0, 0.0, -50.0, -100.0, -150.0, 0.0),
              "external torque levels [N m]", -2000.0, 2000.0, kind="floats"),
        Param("segment_s", 1.0, "time at each level [s]", 0.2, 20.0))),
    _stiff_build, _stiff_metrics, _stiff_plot,
    (Claim("stiffness_nm_per_rad", "stiffness 4600 N m/rad (within 15 %)", 4600.0,
           0.85 * 4600.0, 1.15 * 4600.0),), margins_case="stiffness"))


# -- steps (Fig. 18) ------------------------------------------------------------------------
def _step_build(p: dict) -> list[Case]:
    th0, d, ts = p["start_rad"], p["step_rad"], p["step_at_s"]
    out = []
    for label, sign in (("up", 1.0), ("down", -1.0)):
        ref = Steps((0.0, ts), (th0, th0 + sign * d))
        out.append(Case(label, build_plant(p), controller(p, position=True), ref,
                        ts + p["settle_s"], None, StartState(th0, 0.0)))
    return out


def _step_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    """``step_metrics`` of the up and down steps (their worse without suffix) and their
    floors for the joint's encoder (``step_floors``: overshoot_floor, steady_error_rad_floor,
    rest_jitter_rad; without suffix the floor of the step whose metric is the worse)."""
    th0, d, ts = p["start_rad"], p["step_rad"], p["step_at_s"]
    sp = sensing_of(p)
    q = sp.theta_quantum_rad
    # (the hydraulic plants add no noise of their own: the sensors' is all there is)
    noisy = sp.theta_noise_rad > 0 or sp.theta_dot_noise_rad_s > 0 or sp.tau_noise_nm > 0
    per = {}
    for label, sign in (("up", 1.0), ("down", -1.0)):
        lg = logs[label]
        per[label] = step_metrics(lg["t"], lg["theta"], ts, th0, th0 + sign * d)
        per[label].update(step_floors(lg["t"], lg["theta"], ts, th0, th0 + sign * d, q,
                                      per[label]["settling_time_s"], noisy))
    m = {k: max(per["up"][k], per["down"][k]) for k in per["up"]}
    for k in per["up"]:  # a floor is that of the step whose metric is the worse one
        if k.endswith("_floor"):
            base = k.removesuffix("_floor")
            m[k] = per["up" if per["up"][base] >= per["down"][base] else "down"][k]
    for label in per:
        m.update({f"{k}_{label}": v for k, v in per[label].items()})
    return m


def _step_marks(p, logs, m, claim):
    """t90_s's band after the step, overshoot's bound beyond each target."""
    th0, d, ts = p["start_rad"], p["step_rad"], p["step_at_s"]

    def draw(ax):
        draw_claim(ax["theta"], claim("t90_s"), offset=ts, axis="x",
                   text=f"claim: t90 {claim('t90_s').bounds()} s after the step")
        c = claim("overshoot")
        for sign in (1.0, -1.0):
            draw_claim(ax["theta"], c, scale=sign * d, offset=th0 + sign * d,
                       text=f"claim: overshoot {c.bounds()} of the step" if sign > 0 else
                       "_")
    return draw


register(hydraulic_experiment(
    "hyd-step", "0.1 rad steps up and down with K_pos = 4500, K_vel = 250", "000", "Fig. 18",
    hydraulic_params(k_od=1700.0, k_pos=4500.0, k_vel=250.0, extra=(
        Param("start_rad", 0.5, "start angle [rad]", -0.4, 1.7),
        Param("step_rad", 0.1, "step size [rad] (run up and down)", 1e-4, 1.0),
        Param("step_at_s", 0.2, "step time [s]", 0.0, 10.0),
        Param("settle_s", 1.0, "time after the step [s]", 0.2, 30.0))),
    _step_build, _step_metrics, timeseries_plot(t_max=None, marks=_step_marks),
    (Claim("t90_s", "the move takes just over 100 ms (t90 in 85-125 ms, worst of up/down)",
           0.1, 0.085, 0.125),
     Claim("overshoot", "stable step, no significant overshoot (under 5 %)", None, hi=0.05),
     Claim("steady_error_rad", "stably rests at the desired position (under 1 mrad)", None,
           hi=1e-3)),
    description="Metrics without suffix are the worse of the up and down steps.",
    margins_case="up"))


# -- fifth-order trajectory (Fig. 19) ------------------------------------------------------------
class _ThereAndBack:
    """Quintic theta0 -> theta1, hold, and back; tau_ff = I theta_ddot."""

    def __init__(self, th0: float, th1: float, move: float, pause: float, t0: float,
                 inertia: float) -> None:
        self.a = Quintic(th0, th1, move, t0, inertia)
        self.b = Quintic(th1, th0, move, t0 + move + pause, inertia)
        self.t_b = t0 + move + pause

    def sample(self, t):
        from jointlab.signals import Reference

        t = np.asarray(t, dtype=float)
        ra, rb = self.a.sample(t), self.b.sample(t)
        m = t >= self.t_b
        pick = [np.where(m, getattr(rb, f), getattr(ra, f)) for f in
                ("theta", "theta_dot", "theta_ddot", "tau_ff")]
        return Reference(*pick)


def _quintic_build(p: dict) -> list[Case]:
    nominal = build_plant(p, perturbed=False)
    inertia = p["inertia_kgm2"] if p["inertia_kgm2"] > 0 else nominal.params.inertia_kgm2
    ref = _ThereAndBack(p["from_rad"], p["to_rad"], p["move_s"], p["pause_s"], 0.3, inertia)
    dur = 0.3 + 2 * p["move_s"] + p["pause_s"] + 0.7
    return [Case("quintic", build_plant(p), controller(p, position=True), ref, dur, None,
                 StartState(p["from_rad"], 0.0))]


def _quintic_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    lg = logs["quintic"]
    err = lg["theta_ref"] - lg["theta"]
    sp = sensing_of(p)
    # floors: the encoder's rounding (half a count; rms of a uniform rounding: q / sqrt 12);
    # of tau_des - tau_ff, what the sensors' noise and rounding give through the gains
    q = sp.theta_quantum_rad
    return {"max_tracking_error_rad": float(np.abs(err).max()),
            "max_tracking_error_rad_floor": 0.5 * q,
            "rms_tracking_error_rad": rms(err),
            "rms_tracking_error_rad_floor": q / math.sqrt(12.0),
            "max_abs_tau_ff_nm": float(np.abs(lg["tau_ff"]).max()),
            "rms_tau_des_minus_ff_nm": rms(lg["tau_des"] - lg["tau_ff"]),
            "rms_tau_des_minus_ff_nm_floor": math.hypot(p["k_vel"] * sp.theta_dot_noise_rad_s,
                                                        p["k_pos"] * q / math.sqrt(12.0))}


register(hydraulic_experiment(
    "hyd-quintic", "Fifth-order trajectory -0.3 -> 1.1 rad and back with feed-forward I*acc",
    "000", "Fig. 19",
    hydraulic_params(k_od=1700.0, k_pos=4500.0, k_vel=250.0, extra=(
        Param("from_rad", -0.3, "start angle [rad]", -0.45, 1.75),
        Param("to_rad", 1.1, "end angle [rad]", -0.45, 1.75),
        Param("move_s", 1.0, "duration of each move [s]", 0.05, 30.0),
        Param("pause_s", 1.0, "pause between the moves [s]", 0.0, 30.0),
        Param("inertia_kgm2", 0.0, "inertia for the feed-forward [kg m^2] (0: the plant's "
              "nominal, 4.25)", 0.0, 1000.0))),
    _quintic_build, _quintic_metrics,
    timeseries_plot([["theta", "theta_ref"], ["theta_dot"], ["tau", "tau_des", "tau_ff"], ["u"]]),
    (Claim("rms_tau_des_minus_ff_nm", "desired torque differs from the feed-forward torque "
           "(gravity compensation and the stiff feedback)", None, lo=1.0),)))
