"""The hydraulic joint's figures (paper 000) as experiments."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from jointlab.disturbances import Hand, TorqueSteps, hold_at, sine_path
from jointlab.experiments import register
from jointlab.experiments.hydraulic_common import (
    FREE_ROWS,
    build_plant,
    controller,
    gravity_model,
    hydraulic_experiment,
    hydraulic_params,
    hydraulic_plant,
    sensing_of,
    timeseries_plot,
)
from jointlab.experiments.metrics import (
    STILLNESS_WINDOW_S,
    angle_velocity,
    angle_velocity_floor,
    at_floor,
    noise_max_floor,
    rms,
    slope,
    stillness_metrics,
)
from jointlab.experiments.spec import Case, Claim, Experiment, Param
from jointlab.figures import (
    case_colours,
    case_legend,
    draw_bounds,
    draw_claim,
    envelope,
    save_figure,
)
from jointlab.log import Log
from jointlab.plants.hydraulic_paper import PAPER_K_OD_OPTIMUM, PAPER_STOP_RAD
from jointlab.signals import JointState, StartState
from jointlab.trajectories import Hold


def _rms_marks(p, logs, m, claim):
    """rms_torque_nm: its bound at +- on the torque panel."""
    return lambda ax: draw_claim(ax["tau"], claim("rms_torque_nm"), symmetric=True,
                                 text=f"claim on rms tau: {claim('rms_torque_nm').bounds()} "
                                      "N m")


# -- back-driving (Figs. 3, 4) -----------------------------------------------------------
def _backdrive_build(p: dict) -> list[Case]:
    path = sine_path(p["center_rad"], p["amplitude_rad"], p["freq_hz"], t_ramp=1.0 / p["freq_hz"])
    hand = Hand(path, stiffness=p["hand_stiffness_nm_per_rad"], damping=200.0)
    th0, om0 = path(0.0)
    return [Case("backdrive", build_plant(p), controller(p, gravity=False), Hold(),
                 p["cycles"] / p["freq_hz"] + 1.0 / p["freq_hz"], hand,
                 JointState(th0, om0, 0.0))]


def _backdrive_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    lg = logs["backdrive"]
    lg = lg.window(1.0 / p["freq_hz"], np.inf)  # after the ease-in cycle
    sp = sensing_of(p)
    # floors: what the load cell reads of a zero torque (rms: the noise's std with the
    # rounding's q / sqrt 12; max: its largest draw and half a count)
    return {"rms_torque_nm": rms(lg["tau"]),
            "rms_torque_nm_floor": math.hypot(sp.tau_noise_nm,
                                              sp.tau_quantum_nm / math.sqrt(12.0)),
            "max_abs_torque_nm": float(np.abs(lg["tau"]).max()),
            "max_abs_torque_nm_floor": noise_max_floor(sp.tau_noise_nm, len(lg))
            + 0.5 * sp.tau_quantum_nm,
            "rms_velocity_rad_s": rms(lg["theta_dot"]),
            "torque_per_velocity_nms_per_rad": -slope(lg["theta_dot"], lg["tau"])}


def _backdrive(name: str, fig: str, amp: float, freq: float, claim: Claim) -> Experiment:
    return hydraulic_experiment(
        name, f"Limb back-driven {'slowly' if freq < 0.5 else 'quickly'} by a hand, torque "
        "servo at tau_des = 0", "000", fig,
        hydraulic_params(gravity=None, extra=(
            Param("amplitude_rad", amp, "hand motion amplitude [rad]", 0.0, 1.0),
            Param("freq_hz", freq, "hand motion frequency [Hz]", 0.01, 5.0),
            Param("center_rad", 0.35, "hand motion centre [rad]", -0.4, 1.5),
            Param("cycles", 2.0, "cycles measured [-]", 0.5, 20.0),
            Param("hand_stiffness_nm_per_rad", 3000.0, "hand grip stiffness [N m/rad]", 10.0,
                  1e6))),
        _backdrive_build, _backdrive_metrics, timeseries_plot(FREE_ROWS + [["tau_ext"]],
                                                    marks=_rms_marks), (claim,),
        description="A hand (spring-damper on a sine path) moves the limb; the servo tries "
                    "to keep the joint torque at zero. rms_torque_nm measures how well.")


register(_backdrive("hyd-backdrive-slow", "Fig. 3", 0.5, 0.1, Claim(
    "rms_torque_nm", "slow back-driving: torque stays very close to zero (we read: rms "
    "under 10 % of M g l)", None, hi=6.5)))
register(_backdrive("hyd-backdrive-fast", "Fig. 4", 0.5, 1.0, Claim(
    "rms_torque_nm", "fast back-driving: the servo cannot keep the torque at zero (we read: "
    "rms over 5x the slow case's bound)", None, lo=20.0)))


# -- gravity holds (Figs. 7, 8) ------------------------------------------------------------
def _hold_build(p: dict) -> list[Case]:
    cases = []
    for i, th in enumerate(p["positions_rad"]):
        hand = Hand(hold_at(th), stiffness=3000.0, damping=200.0, release_s=p["settle_s"])
        cases.append(Case(f"hold{i}", build_plant(p), controller(p), Hold(),
                          p["settle_s"] + p["hold_s"], hand, StartState(th, 0.0)))
    return cases


def _hold_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    """The holds after release, worst over the positions: max_abs_velocity_rad_s, the
    velocity sensor's largest reading (its floor: the velocity noise's largest draw);
    stillness from the encoder angle as a lab reads it (``stillness_metrics``): the drift
    over the hold (floor one count) and the velocity over STILLNESS_WINDOW_S (floor one
    count over the window); max_torque_minus_desired_nm."""
    sp = sensing_of(p)
    vmax, drift, wvel, terr, n, win = 0.0, 0.0, 0.0, 0.0, 0, STILLNESS_WINDOW_S
    for lg in logs.values():
        w = lg.window(p["settle_s"], np.inf)
        vmax = max(vmax, float(np.abs(w["theta_dot"]).max()))
        still = stillness_metrics(w["t"], w["theta"], sp.theta_quantum_rad)
        drift = max(drift, still["drift_rad"])
        wvel = max(wvel, still["window_velocity_rad_s"])
        win = min(win, still["window_s"])  # a hold shorter than the window: its span
        terr = max(terr, float(np.abs(w["tau"] - w["tau_des"]).max()))
        n += len(w)
    return {"max_abs_velocity_rad_s": vmax,
            "max_abs_velocity_rad_s_floor": noise_max_floor(sp.theta_dot_noise_rad_s, n),
            "max_drift_rad": drift, "max_drift_rad_floor": sp.theta_quantum_rad,
            "max_window_velocity_rad_s": wvel,
            "max_window_velocity_rad_s_floor": angle_velocity_floor(sp.theta_quantum_rad, win),
            "stillness_window_s": win,
            "max_torque_minus_desired_nm": terr}


def _hold_plot(p: dict, logs: dict[str, Log], m: dict, out: Path, name: str) -> list[Path]:
    """Left: torque against angle (desired and measured); right: the encoder angle's
    velocity over STILLNESS_WINDOW_S after release against the claim's bound. The drift is
    written as a number, against its floor (one count of the joint's encoder)."""
    import matplotlib.pyplot as plt

    from jointlab.experiments import get

    colours = case_colours(logs)
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for lab, lg in logs.items():
        w = lg.window(p["settle_s"], np.inf)
        k = max(1, len(w) // 100)  # 100 points a hold show it (the SVG stays small)
        ax[0].plot(w["theta"][::k], w["tau_des"][::k], "o", color=colours[lab], ms=5,
                   mfc="none")
        ax[0].plot(w["theta"][::k], w["tau"][::k], ".", color=colours[lab], ms=2)
        v = angle_velocity(w["t"], w["theta"], m["stillness_window_s"])
        ax[1].plot(*envelope(w["t"][:len(v)] - p["settle_s"], v), color=colours[lab], lw=1.0)
    draw_claim(ax[1], get(name).claim("max_window_velocity_rad_s"), symmetric=True)
    drift = m["max_drift_rad"]
    floor = m["max_drift_rad_floor"]
    note = (f": at its floor, one encoder count ({floor:.2g} rad)"
            if at_floor(drift, floor) and floor > 0 else "")
    ax[1].set_title(f"max drift {drift:.3g} rad{note}", fontsize=8)
    ax[0].plot([], [], "ko", mfc="none", ms=5, label="tau_des (circles)")
    ax[0].plot([], [], "k.", label="tau measured (dots)")
    ax[0].set_xlabel("theta [rad]")
    ax[0].set_ylabel("torque [N m]")
    ax[1].set_xlabel("t after release [s]")
    ax[1].set_ylabel(f"encoder angle's velocity over {m['stillness_window_s']:g} s [rad/s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=6, loc="lower right")
    case_legend(fig, {f"{th:g} rad": colours[f"hold{i}"] for i, th in
                      enumerate(p["positions_rad"])}, title="held at")
    fig.suptitle(f"{name} ({p['plant']}, gravity_model={p['gravity_model']})", fontsize=9)
    return [save_figure(fig, out / f"{name}.png")]


register(hydraulic_experiment(
    "hyd-gravity-hold", "Limb placed at several positions, gravity compensation holds it",
    "000", "Figs. 7-8",
    hydraulic_params(extra=(
        Param("positions_rad", (-0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2),
              "hold positions [rad]", -0.46, 1.79, kind="floats"),
        Param("hold_s", 2.0, "hold duration after release [s]", 0.1, 60.0),
        Param("settle_s", 0.5, "time the hand holds the limb before letting go [s]", 0.01, 10.0),
    )),
    _hold_build, _hold_metrics, _hold_plot,
    (Claim("max_window_velocity_rad_s", "the leg remains almost motionless (|theta_dot| < "
           "0.01 rad/s; we read the encoder angle's change over 0.1 s)", None, hi=0.01),),
    description="Each position: a hand holds the limb for settle_s, lets go, and we watch "
                "hold_s seconds."))


# -- drops (Figs. 9, 11, 12) ---------------------------------------------------------------
def _drop_build(p: dict) -> list[Case]:
    x0 = JointState(p["release_rad"], 0.0, 0.0)
    cases = [Case("drop", build_plant(p), controller(p, gravity=False), Hold(), p["duration_s"],
                  None, x0)]
    if p["k_od"] > 0:
        q = dict(p, k_od=0.0)
        cases.append(Case("no_kod", build_plant(q), controller(q, gravity=False), Hold(),
                          p["duration_s"], None, x0))
    return cases


#: |theta_dot| [rad/s] below which a drop's swing is over (swing_time_s)
SWING_BELOW_RAD_S = 0.05


#: the window [s] of the encoder-angle velocity the swing time reads (``angle_velocity``):
#: its floor, one count over it, 0.0048 rad/s, a tenth of SWING_BELOW_RAD_S
SWING_WINDOW_S = 0.02


def swing_time(lg: Log) -> float:
    """Time [s] after which the encoder angle's velocity over SWING_WINDOW_S (at each
    window's centre) stays below SWING_BELOW_RAD_S: as a lab reads the swing, from the
    angle. (The velocity sensor's 0.01 rad/s noise reaches 0.05 rad/s in 20 s of samples:
    read from it, the drop's swing ended at a noise spike, 1.715 s instead of 1.52.)"""
    v = angle_velocity(lg["t"], lg["theta"], SWING_WINDOW_S)
    k = len(lg) - len(v)
    t = lg["t"]
    mid = 0.5 * (t[:len(v)] + t[k:])
    above = np.nonzero(np.abs(v) >= SWING_BELOW_RAD_S)[0]
    if not above.size:
        return 0.0
    i = int(above[-1])
    return float(mid[i] - t[0]) if i + 1 < len(v) else float(t[-1] - t[0])


def _drop_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    def one(lg: Log) -> tuple[float, float, float]:
        return (float(np.abs(lg["tau"]).max()), swing_time(lg),
                float(np.abs(lg["theta_dot"]).max()))

    peak, swing, vmax = one(logs["drop"])
    sp = sensing_of(p)
    # the largest |tau| the load cell reads of nothing: its noise's largest draw over the
    # run and half a count
    tau_floor = (noise_max_floor(sp.tau_noise_nm, len(logs["drop"]))
                 + 0.5 * sp.tau_quantum_nm)
    m = {"peak_abs_torque_nm": peak, "peak_abs_torque_nm_floor": tau_floor,
         "swing_time_s": swing, "peak_velocity_rad_s": vmax,
         "k_od_cancel": hydraulic_plant(p, perturbed=False).k_od_cancel(),
         "swing_dies_out": float(swing < p["duration_s"] - 0.5)}
    if "no_kod" in logs:
        peak0, swing0, _ = one(logs["no_kod"])
        m.update(peak_torque_ratio=peak / peak0, peak_torque_ratio_floor=tau_floor / peak0,
                 swing_time_ratio=swing / max(swing0, 1e-9))
    return m


def _swing_marks(p, logs, m, claim):
    """swing_time_s: the time bound, and the 0.05 rad/s the swing time is measured to."""
    def draw(ax):
        c = claim("swing_time_s")
        draw_bounds(ax["theta_dot"], -SWING_BELOW_RAD_S, SWING_BELOW_RAD_S,
                    f"the angle's velocity over {SWING_WINDOW_S * 1e3:g} ms below "
                    f"{SWING_BELOW_RAD_S:g} rad/s ends the swing")
        draw_claim(ax["theta_dot"], c, axis="x", text=f"claim: swing over by {c.hi:g} s")
    return draw


def _peak_marks(p, logs, m, claim):
    """peak_torque_ratio: the drop's torque bound, the ratio times the no-K_od peak."""
    c = claim("peak_torque_ratio")
    peak0 = float(np.abs(logs["no_kod"]["tau"]).max()) if "no_kod" in logs else None
    if peak0 is None:
        return None
    return lambda ax: draw_claim(ax["tau"], c, scale=peak0, symmetric=True,
                                 text=f"claim: peak |tau| {c.bounds()} x no-K_od peak")


_DROP_KEYS = (Param("release_rad", -0.45, "release angle [rad]", -0.46, 1.7),
              Param("duration_s", 20.0, "duration [s]", 1.0, 120.0))
register(hydraulic_experiment(
    "hyd-drop", "Limb dropped from -0.45 rad, torque servo at tau_des = 0", "000", "Fig. 9",
    hydraulic_params(gravity=None, extra=_DROP_KEYS), _drop_build,
    _drop_metrics, timeseries_plot(FREE_ROWS, t_max=4.0, marks=_swing_marks),
    (Claim("swing_time_s", "the limb does not swing freely and quickly damps out (we read: "
           "within 3 s)", None, hi=3.0),)))
register(hydraulic_experiment(
    "hyd-drop-ff", "Drop with oil-damping feed-forward K_od = 1700", "000", "Figs. 10-12",
    hydraulic_params(k_od=1700.0, gravity=None, extra=_DROP_KEYS),
    _drop_build, _drop_metrics, timeseries_plot(FREE_ROWS, marks=_peak_marks),
    (Claim("k_od_cancel", "computed optimum K_od = 1760 (within 2 %)", PAPER_K_OD_OPTIMUM,
           0.98 * PAPER_K_OD_OPTIMUM, 1.02 * PAPER_K_OD_OPTIMUM),
     Claim("peak_torque_ratio", "torque is lower than without K_od (at most a fifth)", None,
           hi=0.2),
     Claim("swing_time_ratio", "the limb keeps swinging (at least 3x longer)", None, lo=3.0),
     Claim("swing_dies_out", "K_od = 1700 below the optimum: the energy eventually damps out",
           1.0, lo=1.0)),
    description="Runs the drop with the given K_od and, for reference, without it."))


# -- push and hard stop (Figs. 13-15) --------------------------------------------------------
def _push_build(p: dict) -> list[Case]:
    t0 = p["push_at_s"]
    push = TorqueSteps((t0, t0 + p["push_s"]), (p["push_nm"], 0.0))
    return [Case("push", build_plant(p), controller(p), Hold(), p["duration_s"], push,
                 StartState(p["start_rad"], 0.0))]


def _push_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    lg = logs["push"]
    after = lg.window(p["push_at_s"] + p["push_s"], np.inf)
    v = after["theta_dot"]
    i_pk = int(np.argmax(np.abs(v)))
    vpk = float(v[i_pk])
    tail = np.abs(v[i_pk:])
    below = np.nonzero(tail < abs(vpk) / np.e)[0]
    tau_decay = float(after["t"][i_pk + below[0]] - after["t"][i_pk]) if below.size else np.inf
    th = lg["theta"]
    # final_velocity_rad_s: one sample of the velocity sensor (floor: its noise's largest
    # draw, ``noise_max_floor`` of one sample, 2.8 std)
    return {"peak_velocity_rad_s": vpk, "velocity_decay_time_s": tau_decay,
            "final_velocity_rad_s": float(v[-1]),
            "final_velocity_rad_s_floor": noise_max_floor(
                sensing_of(p).theta_dot_noise_rad_s, 1),
            "travel_rad": float(th[-1] - th[0]),
            "min_theta_rad": float(th.min()), "max_theta_rad": float(th.max())}


def _stop_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    m = _push_metrics(p, logs)
    lg = logs["push"]
    th, v = lg["theta"], lg["theta_dot"]
    hit = np.nonzero(th <= PAPER_STOP_RAD)[0]
    if hit.size:
        i = hit[0]
        j = i + int(np.argmax(th[i:] > PAPER_STOP_RAD)) if np.any(th[i:] > PAPER_STOP_RAD) else i
        v_in = float(v[max(i - 1, 0)])
        v_out = float(v[j:j + 20].max()) if j > i else 0.0
        m.update(impact_velocity_rad_s=v_in, rebound_velocity_rad_s=v_out,
                 restitution=v_out / abs(v_in) if v_in else 0.0,
                 comes_back_rad=float(th[j:].max() - PAPER_STOP_RAD) if j > i else 0.0)
    else:
        m.update(impact_velocity_rad_s=0.0, rebound_velocity_rad_s=0.0, restitution=0.0,
                 comes_back_rad=0.0)
    m["overshoot_past_stop_rad"] = float(max(0.0, PAPER_STOP_RAD - th.min()))
    return m


def _stop_marks(p, logs, m, claim):
    """min_theta_rad's band and comes_back_rad's line (off the stop) on the angle panel."""
    def draw(ax):
        draw_claim(ax["theta"], claim("min_theta_rad"))
        draw_claim(ax["theta"], claim("comes_back_rad"), offset=PAPER_STOP_RAD,
                   text=f"claim: back {claim('comes_back_rad').bounds()} rad off the stop")
    return draw


_PUSH_ROWS = [["theta"], ["theta_dot"], ["tau", "tau_des"], ["tau_ext"]]
register(hydraulic_experiment(
    "hyd-push", "Limb pushed forward under gravity + oil-damping compensation", "000",
    "Figs. 13-14",
    hydraulic_params(k_od=1700.0, extra=(
        Param("start_rad", 0.0, "start angle [rad]", -0.46, 1.7),
        Param("push_nm", 20.0, "push torque [N m]", -500.0, 500.0),
        Param("push_s", 0.2, "push duration [s]", 0.001, 5.0),
        Param("push_at_s", 0.5, "push start [s]", 0.0, 10.0),
        Param("duration_s", 6.0, "duration [s]", 1.0, 60.0))),
    _push_build, _push_metrics,
    timeseries_plot(_PUSH_ROWS, marks=lambda p, logs, m, claim: lambda ax:
                    draw_claim(ax["theta_dot"], claim("final_velocity_rad_s"))),
    (Claim("final_velocity_rad_s", "after the push the velocity damps out (K_od below the "
           "optimum): we read final |theta_dot| < 10 % of the peak", None, -0.1, 0.1),),
    description="The claim's bound is 10 % of the default push's ~0.9 rad/s peak."))
register(hydraulic_experiment(
    "hyd-hard-stop", "Limb pushed backward into the hard stop at -0.464 rad", "000", "Fig. 15",
    hydraulic_params(k_od=1700.0, extra=(
        Param("start_rad", 0.3, "start angle [rad]", -0.46, 1.7),
        Param("push_nm", -35.0, "push torque [N m]", -500.0, 500.0),
        Param("push_s", 0.25, "push duration [s]", 0.001, 5.0),
        Param("push_at_s", 0.3, "push start [s]", 0.0, 10.0),
        Param("duration_s", 3.0, "duration [s]", 1.0, 60.0))),
    _push_build, _stop_metrics, timeseries_plot(_PUSH_ROWS, marks=_stop_marks),
    (Claim("min_theta_rad", "the limb hits the metal stop at -0.464 rad (we allow 10 mrad "
           "past it)", PAPER_STOP_RAD, PAPER_STOP_RAD - 0.010, PAPER_STOP_RAD + 0.002),
     Claim("comes_back_rad", "and bounces back cleanly (we read: > 20 mrad off the stop)",
           None, lo=0.02))))


__all__ = ["gravity_model"]
