"""Torque-Based Velocity Control on the ARMAR-6 elbow (paper 001) as experiments.

tbvc-velocity (Fig. 3), tbvc-torque (Fig. 4a), tbvc-session (Fig. 4b) and
tbvc-naive-vs-proposed (Eqs. 6, 7). Every case starts from rest; the free motion is the time
from release until the forearm first touches the blocking hand; the velocity error is taken
over that motion after its first 0.5 s; "at rest against the hand" is from 0.7 s after the
first touch to the end.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from jointlab.contact import ISO_HAND_FORCE_LIMIT_N, HandBlock, PersonPush, force_on_hand
from jointlab.control import laws
from jointlab.control.gravity import GravityCompensation
from jointlab.control.lltc import (
    DEFAULT_KD_REF_NMS_PER_RAD,
    DEFAULT_KDT_AS_PER_NM,
    DEFAULT_KI_A_PER_NMS,
    DEFAULT_KP_A_PER_NM,
    KD_REF_RANGE,
    KDT_RANGE,
    KI_RANGE,
    KP_RANGE,
    PITorqueLoop,
)
from jointlab.control.tbvc import DEFAULT_KD_MAX, DEFAULT_OMEGA_EPS, KD_MAX_RANGE, MODES, TBVC
from jointlab.disturbances import Sum
from jointlab.errors import JointlabError
from jointlab.experiments import register
from jointlab.experiments.metrics import noise_max_floor, rms
from jointlab.experiments.spec import NOISE_SEED, Case, Claim, Experiment, Param
from jointlab.figures import (
    case_colours,
    case_legend,
    draw_claim,
    envelope,
    plot_timeseries,
    save_figure,
)
from jointlab.log import Log
from jointlab.models import GravityModel
from jointlab.plants import make_plant, option_params, plant_choices
from jointlab.signals import Reference, StartState

FREE_SKIP_S = 0.5  # start of the free motion left out of the velocity error [s]
SETTLE_S = 0.7  # time after the first touch before "at rest against the hand" [s]
ROWS = [["theta_dot", "theta_dot_ref"], ["theta"], ["tau", "tau_des"], ["tau_ext"], ["u"]]


class VelocityTorque:
    """TBVC inputs as a reference: omega_des = theta_dot [rad/s], tau_des = tau_ff [N m]."""

    def __init__(self, omega_des: float, tau_des: float) -> None:
        self.omega_des, self.tau_des = float(omega_des), float(tau_des)

    def sample(self, t):
        z = np.zeros_like(np.asarray(t, dtype=float))
        return Reference(z, z + self.omega_des, z, z + self.tau_des)


#: the plant options the TBVC experiments offer (the plant's ``PlantSpec.options``)
PLANT_OPTIONS = ("mass_scale", "friction_scale", "sensing", "substep_scale")


def _keys(omega, tau, angle, gme=0.0, mode: str | None = "proposed",
          extra=()) -> tuple[Param, ...]:
    """The keys of a TBVC experiment; mode None: no mode key (the experiment runs both)."""
    kind_w = "floats" if isinstance(omega, tuple) else "float"
    kind_t = "floats" if isinstance(tau, tuple) else "float"
    modes = () if mode is None else (
        Param("mode", mode, "TBVC k_d law: proposed (Eq. 3) or naive (Eq. 2)", kind="str",
              choices=MODES),)
    return (
        Param("plant", "electric-armar6", "joint model", kind="str",
              choices=lambda: plant_choices("electric")),
        Param("omega_des_rad_s", omega, "desired velocity [rad/s]", -3.0, 3.0, kind=kind_w),
        Param("tau_des_nm", tau, "desired torque magnitude [N m] (its sign follows "
              "omega_des_rad_s)", 0.0, 40.0, kind=kind_t),
        *modes,
        Param("gravity_model_error", gme, "fractional error of the gravity model: 0.2 means "
              "its torque is 20 % high [-]", -0.9, 9.0),
        Param("contact_angle_rad", angle, "angle where the hand blocks the forearm [rad]",
              0.05, 2.5),
        Param("kd_max", DEFAULT_KD_MAX, "cap on k_d [N m s/rad]", *KD_MAX_RANGE),
        Param("kp", DEFAULT_KP_A_PER_NM, "LLTC proportional gain [A/(N m)]", *KP_RANGE),
        Param("ki", DEFAULT_KI_A_PER_NMS, "LLTC integral gain [A/(N m s)]", *KI_RANGE),
        Param("kd_ref", DEFAULT_KD_REF_NMS_PER_RAD, "k_d-adaptive LLTC: gains / (1 + k_d / "
              "kd_ref) [N m s/rad]", *KD_REF_RANGE),
        Param("kdt", DEFAULT_KDT_AS_PER_NM, "LLTC torque-rate damping [A s/(N m)] (0: the "
              "paper's plain PI)", *KDT_RANGE),
        *option_params("electric", PLANT_OPTIONS),
        Param("lever_arm_m", 0.25, "where the hand touches the forearm, from the elbow [m]",
              0.05, 0.6),
        Param("hand_stiffness_n_per_m", 75e3, "hand spring constant [N/m] (ISO/TS 15066: 75 "
              "N/mm)", 1e3, 1e7),
        Param("hold_s", 1.5, "time simulated after the expected touch [s]", 0.8, 30.0),
        NOISE_SEED,
    ) + extra


def _experiment(*args, **kw) -> Experiment:
    """An ``Experiment`` that offers the TBVC plant options (``plant_options``)."""
    return Experiment(*args, **{**kw, "plant_options": PLANT_OPTIONS})


def _list(v) -> tuple[float, ...]:
    return tuple(v) if isinstance(v, tuple) else (float(v),)


def build_plant(p: dict, perturbed: bool = True):
    """The true plant (with mass and friction scales) or the nominal one."""
    if not perturbed:
        return make_plant(p["plant"])
    return make_plant(p["plant"], **{k: p[k] for k in PLANT_OPTIONS if k in p})


def gravity_model(p: dict) -> GravityModel:
    """Gravity support model fitted on the nominal plant, times 1 + gravity_model_error."""
    nominal = build_plant(p, perturbed=False)
    th = np.linspace(-0.5, 2.6, 40)
    support = np.array([-nominal.gravity_torque(float(x)) for x in th])
    return GravityModel.fit(th, support).scaled(1.0 + p["gravity_model_error"])


def controller(p: dict, mode: str | None = None) -> TBVC:
    """TBVC (mode from p unless given) with gravity compensation and the adaptive LLTC."""
    nominal = build_plant(p, perturbed=False)
    prm = nominal.params
    loop = PITorqueLoop(p["kp"], p["ki"], prm.current_max_a, nominal.dt, p["kd_ref"],
                        1.0 / prm.torque_per_amp_nm_per_a, p["kdt"])
    return TBVC(GravityCompensation(gravity_model(p)), loop, mode or p["mode"], p["kd_max"],
                DEFAULT_OMEGA_EPS)


def _hand(p: dict, omega: float) -> HandBlock:
    """The blocking hand at contact_angle_rad (mirrored to -contact_angle_rad when the arm moves
    the other way), resisting motion past it."""
    s = 1.0 if omega >= 0 else -1.0
    return HandBlock(lever_arm_m=p["lever_arm_m"], stiffness_n_per_m=p["hand_stiffness_n_per_m"],
                     angle_rad=s * p["contact_angle_rad"], direction=s)


def _label(omega: float, tau: float, mode: str | None = None) -> str:
    s = f"w{omega:g}_t{tau:g}"
    return f"{s}_{mode}" if mode else s


def _free_case(p: dict, omega: float, tau: float, mode: str | None = None) -> Case:
    if omega == 0:
        raise JointlabError("omega_des_rad_s=0 is not valid here: these experiments move the arm; "
                            "allowed [-3, 3] without 0")
    travel = abs(p["contact_angle_rad"]) / abs(omega)
    dur = 1.25 * travel + 0.3 + p["hold_s"]
    return Case(_label(omega, tau, mode), build_plant(p), controller(p, mode),
                VelocityTorque(omega, tau), dur, _hand(p, omega), StartState(0.0, 0.0),
                seed=p["seed"])


# -- metrics -------------------------------------------------------------------------------
def kd_from_log(p: dict, lg: Log, mode: str | None = None) -> np.ndarray:
    """The k_d [N m s/rad] the controller used each period, recomputed from the logged
    measurement and reference with the same law (``laws.tbvc_kd``)."""
    model = gravity_model(p)
    tau_s = laws.tbvc_signed_tau_des(lg["tau_ff"], lg["theta_dot_ref"], DEFAULT_OMEGA_EPS)
    tau_set = model(lg["theta"]) + tau_s
    proposed = 1.0 if (mode or p["mode"]) == "proposed" else 0.0
    return laws.tbvc_kd(proposed, tau_s, tau_set, lg["tau"], lg["theta_dot_ref"], p["kd_max"])


def motion_metrics(p: dict, lg: Log, t_release: float = 0.0, mode: str | None = None) -> dict:
    """Free-motion velocity error and contact numbers of one log (SI units in the keys).

    contact_torque_error_ratio: |contact torque - (gravity + tau_des)| / max(0.5 N m, 5 % of
    gravity + tau_des) [-]; <= 1 is the issue's tolerance.
    """
    t, om, te = lg["t"], lg["theta_dot"], lg["tau_ext"]
    w = float(lg["theta_dot_ref"][-1])
    after = np.nonzero((t >= t_release) & (te != 0.0))[0]
    t_c = float(t[after[0]]) if after.size else math.nan
    m = (t >= t_release + FREE_SKIP_S) & (t < (t_c if after.size else t[-1]))
    err = rms(om[m] - w) if m.any() else math.nan
    # the floor of the error: the velocity sensor's noise alone (its rms is its std)
    sigma = build_plant(p).sensing.theta_dot_noise_rad_s
    out = {"velocity_rms_error_rad_s": err, "velocity_rms_error_rel": err / abs(w),
           "velocity_rms_error_rad_s_floor": sigma,
           "velocity_rms_error_rel_floor": sigma / abs(w), "contact_time_s": t_c}
    rest = (t >= t_c + SETTLE_S) if after.size else np.zeros_like(t, dtype=bool)
    if rest.sum() > 10:
        plant = build_plant(p)
        tau_c = float(lg["tau"][rest].mean())
        grav = -plant.gravity_torque(float(lg["theta"][rest].mean()))
        target = grav + math.copysign(abs(float(lg["tau_ff"][-1])), w)
        out.update(contact_torque_nm=tau_c, gravity_torque_nm=grav,
                   contact_excess_torque_nm=tau_c - grav,
                   contact_torque_error_ratio=abs(tau_c - target) / max(0.5, 0.05 * abs(target)),
                   contact_force_n=float(force_on_hand(te[rest], p["lever_arm_m"]).mean()),
                   peak_contact_force_n=float(force_on_hand(te[t >= t_c], p["lever_arm_m"])
                                              .max()),
                   contact_velocity_rad_s=float(np.abs(om[rest]).max()),
                   contact_velocity_rad_s_floor=noise_max_floor(sigma, int(rest.sum())))
    else:
        out.update(contact_torque_nm=math.nan, gravity_torque_nm=math.nan,
                   contact_excess_torque_nm=math.nan, contact_torque_error_ratio=math.nan,
                   contact_force_n=math.nan,
                   peak_contact_force_n=math.nan, contact_velocity_rad_s=math.nan,
                   contact_velocity_rad_s_floor=math.nan)
    out["max_kd"] = float(kd_from_log(p, lg, mode).max())
    return out


def _combine(per: dict[str, dict], p: dict) -> dict[str, float]:
    """Worst case over the cases plus every case's metrics with its label as a suffix."""
    vals = list(per.values())

    def worst(k: str, fn=max) -> float:
        xs = [v[k] for v in vals]
        return math.nan if any(math.isnan(x) for x in xs) else float(fn(xs))

    out = {k: worst(k) for k in ("velocity_rms_error_rad_s", "velocity_rms_error_rel",
                                 "peak_contact_force_n", "contact_force_n", "max_kd",
                                 "contact_torque_error_ratio")}
    for k in ("velocity_rms_error_rad_s", "velocity_rms_error_rel"):  # the worse case's floor
        if not math.isnan(out[k]):
            worse = int(np.argmax([v[k] for v in vals]))
            out[f"{k}_floor"] = vals[worse][f"{k}_floor"]
    if len(per) == 1:
        out.update(next(iter(per.values())))
    else:
        for label, v in per.items():
            out.update({f"{k}_{label}": x for k, x in v.items()})
    return out


def _force_marks(p: dict, name: str):
    """The hand-force claims (peak force at the lever arm, N) as +- torque bounds on the
    tau_ext panel; the velocity claim around omega_des for a single case."""
    from jointlab.experiments import get

    exp = get(name.removesuffix("-traces"))
    arm = p["lever_arm_m"]

    def draw(ax):
        for c in exp.claims:
            if c.metric.endswith("force_n"):
                draw_claim(ax["tau_ext"], c, scale=arm, symmetric=True,
                           text=f"claim: {c.metric} {c.bounds()} N (x {arm:g} m lever arm)")
    return draw


def _plot(p: dict, logs: dict[str, Log], m: dict, out: Path, name: str) -> list[Path]:
    return [plot_timeseries(logs, ROWS, out / f"{name}.png", f"{name} ({p['plant']}, "
                            f"mode={p['mode']}, gravity model error "
                            f"{p['gravity_model_error']:+.0%})", marks=_force_marks(p, name))]


def _grid_plot(p: dict, logs: dict[str, Log], m: dict, out: Path, name: str) -> list[Path]:
    """Per case: theta_dot / omega_des, and the measured torque minus the true gravity torque
    (~0 in free motion, tau_des at rest on the hand)."""
    import matplotlib.pyplot as plt

    from jointlab.experiments import get

    exp = get(name)
    plant = build_plant(p)
    colours = case_colours(logs)
    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for label, lg in logs.items():
        w = float(lg["theta_dot_ref"][-1])
        grav = -np.array([plant.gravity_torque(float(x)) for x in lg["theta"]])
        ax[0].plot(*envelope(lg["t"], lg["theta_dot"] / w), lw=0.9, color=colours[label])
        ax[1].plot(*envelope(lg["t"], lg["tau"] - grav), lw=0.9, color=colours[label])
    ax[0].axhline(1.0, color="k", ls="--", lw=0.8, label="omega_des")
    c = exp.claim("velocity_rms_error_rel")
    draw_claim(ax[0], c, offset=1.0, symmetric=True,
               text=f"claim: rms error {c.bounds()} of omega_des (free motion)")
    if any(k.metric == "contact_torque_error_ratio" for k in exp.claims):
        for i, t in enumerate(sorted({abs(float(lg["tau_ff"][-1])) for lg in logs.values()})):
            ax[1].axhline(t, color="0.2", ls="-.", lw=0.8,
                          label="claim: at rest tau - gravity = tau_des (within max(0.5 N m, "
                                "5 %))" if i == 0 else None)
    ax[0].set_ylabel("theta_dot / omega_des [-]")
    ax[1].set_ylabel("tau - gravity support [N m]")
    ax[1].set_xlabel("t [s] (released at 0; the drop is the hand)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=6, loc="upper right")
    case_legend(fig, colours, title="case: w omega_des\n[rad/s], t tau_des\n[N m]")
    fig.suptitle(f"{name} ({p['plant']}, mode={p['mode']}, gravity model error "
                 f"{p['gravity_model_error']:+.0%}): worst rms velocity error "
                 f"{m['velocity_rms_error_rel']:.1%}", fontsize=9)
    path = save_figure(fig, out / f"{name}.png")
    return [path, *_plot(p, logs, m, out, f"{name}-traces")]


# -- tbvc-velocity and tbvc-torque (Figs. 3, 4a) --------------------------------------------
def _grid_build(p: dict) -> list[Case]:
    return [_free_case(p, w, t) for w, t in itertools.product(_list(p["omega_des_rad_s"]),
                                                               _list(p["tau_des_nm"]))]


def _grid_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    return _combine({k: motion_metrics(p, lg) for k, lg in logs.items()}, p)


_VEL_CLAIM = Claim("velocity_rms_error_rel", "free motion: the velocity holds omega_des (we "
                   "read: within 5 % rms, worst case, after the first 0.5 s)", None, hi=0.05,
                   why="the default sensors' one-period delay: the LLTC's gains were designed "
                   "on a delay-free loop, and at tau_des = 1 N m the forearm loses omega_des "
                   "(the 10 N m cases hold it within 0.7 %); with sensing=ideal it holds "
                   "(0.045); quantisation and velocity noise alone change nothing "
                   "(docs/sensing.md)")
register(_experiment(
    "tbvc-velocity", "Released extended, the elbow bends at omega_des and is stopped by a hand",
    "001", "Fig. 3",
    _keys((0.1, 0.3, 0.6, 1.0), (1.0, 5.0, 10.0), 1.3),
    _grid_build, _grid_metrics, _grid_plot,
    (_VEL_CLAIM,
     Claim("contact_torque_error_ratio", "at rest on the hand the joint applies gravity + "
           "tau_des (we read: within max(0.5 N m, 5 %))", None, hi=1.0,
           why="the same delayed LLTC: the tau_des = 1 N m cases do not come to rest on the "
           "hand, so there is no contact torque to compare (docs/sensing.md)")),
    description="One case per omega_des_rad_s x tau_des_nm (the paper's Fig. 3 is tau_des = "
                "5 N m; the default adds 1 and 10 N m). Metrics without a suffix are the worst "
                "case, tau_des = 1 N m at omega_des = 1 rad/s (docs/electric.md)."))

register(_experiment(
    "tbvc-torque", "omega_des = 0.3 rad/s, tau_des = 3, 5, 10 N m: torque at rest on the hand",
    "001", "Fig. 4a",
    _keys(0.3, (3.0, 5.0, 10.0), 0.9),
    _grid_build, _grid_metrics, _grid_plot,
    (Claim("contact_torque_error_ratio", "at rest: measured torque = |tau_grav| + tau_des (we "
           "read: within max(0.5 N m, 5 %), all three)", None, hi=1.0),
     Claim("peak_contact_force_n", "safe for the hand: under the ISO/TS 15066 quasi-static "
           "limit of 140 N (peak, all three)", ISO_HAND_FORCE_LIMIT_N,
           hi=ISO_HAND_FORCE_LIMIT_N),
     Claim("velocity_rms_error_rel", "during the free motion the torque matches gravity and "
           "the velocity holds (within 5 % rms)", None, hi=0.05))))


# -- tbvc-session (Fig. 4b) ----------------------------------------------------------------
def _session_build(p: dict) -> list[Case]:
    w, tau = float(p["omega_des_rad_s"]), float(p["tau_des_nm"])
    if not (w > 0 and p["pushed_to_rad"] < p["start_rad"] < p["contact_angle_rad"]):
        raise JointlabError("tbvc-session needs omega_des_rad_s > 0 (allowed (0, 3]) and "
                            "pushed_to_rad < start_rad < contact_angle_rad")
    push = PersonPush(lever_arm_m=p["lever_arm_m"], stiffness_n_per_m=p["hand_stiffness_n_per_m"],
                      from_rad=p["start_rad"], to_rad=p["pushed_to_rad"],
                      speed_rad_s=p["push_speed_rad_s"], t_start_s=0.2, release_s=p["release_s"])
    travel = abs(p["contact_angle_rad"] - p["pushed_to_rad"]) / abs(w)
    dur = p["release_s"] + 1.25 * travel + 0.3 + p["hold_s"]
    return [Case("session", build_plant(p), controller(p), VelocityTorque(w, tau), dur,
                 Sum((push, _hand(p, w))), StartState(p["start_rad"], 0.0),
                 seed=p["seed"])]


def _session_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    lg = logs["session"]
    t = lg["t"]
    m = motion_metrics(p, lg, t_release=p["release_s"])
    push = (t >= 0.2) & (t < p["release_s"])
    f = force_on_hand(lg["tau_ext"][push], p["lever_arm_m"])
    back = (t >= 0.2) & (t < 0.2 + abs(p["start_rad"] - p["pushed_to_rad"])
                         / p["push_speed_rad_s"])
    m.update(backdrive_force_n=float(f.mean()), backdrive_peak_force_n=float(f.max()),
             backdrive_velocity_rad_s=float(lg["theta_dot"][back].mean()),
             backdrive_travel_rad=float(p["start_rad"] - lg["theta"][push].min()),
             contact_excess_error_nm=abs(m["contact_excess_torque_nm"] - float(p["tau_des_nm"])))
    return m


register(_experiment(
    "tbvc-session", "Pushed back into the extended position against its motion, released, "
    "bends, is stopped by the hand, holds", "001", "Fig. 4b",
    _keys(0.5, 10.0, 0.9, extra=(
        Param("start_rad", 0.6, "angle where the person takes the forearm [rad]", 0.0, 2.5),
        Param("pushed_to_rad", 0.0, "angle the person pushes it back to [rad]", -0.5, 2.5),
        Param("push_speed_rad_s", 0.3, "speed of the person's push [rad/s]", 0.01, 3.0),
        Param("release_s", 3.0, "when the person lets go [s]", 0.5, 30.0))),
    _session_build, _session_metrics, _plot,
    (Claim("contact_excess_torque_nm", "stopped: torque 0.4 x 25 N m = 10 N m above gravity "
           "compensation (tau_des = 10 N m; we read within 0.5 N m)", 10.0, 9.5, 10.5),
     Claim("backdrive_travel_rad", "compliantly back-driven against its motion (we read: the "
           "arm follows the push, at least 90 % of its 0.6 rad)", None, lo=0.54),
     Claim("velocity_rms_error_rel", "on release it bends at omega_des again (within 5 % rms)",
           None, hi=0.05),
     Claim("backdrive_peak_force_n", "the push needs no more than a hand may take (under 140 "
           "N, our reading)", None, hi=ISO_HAND_FORCE_LIMIT_N)),
    description="A person (a hand, 75 N/mm, at the lever arm) takes the forearm at start_rad, "
                "pushes it to pushed_to_rad, lets go at release_s; the arm bends at omega_des "
                "until a second hand blocks it at contact_angle_rad."))


# -- tbvc-naive-vs-proposed (Eqs. 6, 7) ----------------------------------------------------
def _nvp_build(p: dict) -> list[Case]:
    return [_free_case(p, w, t, mode) for w, t in itertools.product(_list(p["omega_des_rad_s"]),
                                                                     _list(p["tau_des_nm"]))
            for mode in MODES]


def eq7_velocity(p: dict, theta: np.ndarray, omega_des: float, tau_des: float) -> np.ndarray:
    """Steady free-motion velocity [rad/s] of the naive mode from Eq. 7 with tau_err = 0:
    tau_des (1 - w / w_des) + (tau_gm - tau_grav) - tau_dyn = 0, tau_dyn the link friction
    c + b w behind the sensor (sign of w_des)."""
    plant = build_plant(p)
    prm = plant.params
    s = 1.0 if omega_des > 0 else -1.0
    dg = gravity_model(p)(theta) + np.array([plant.gravity_torque(float(x)) for x in theta])
    c, b = prm.link_coulomb_nm, prm.link_viscous_nms_per_rad
    td = abs(tau_des)
    return omega_des * (td + s * dg - c) / (td + b * abs(omega_des))


def _nvp_metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    out: dict[str, float] = {}
    ratios, prop, naive = [], [], []
    for w, t in itertools.product(_list(p["omega_des_rad_s"]), _list(p["tau_des_nm"])):
        mp = motion_metrics(p, logs[_label(w, t, "proposed")], mode="proposed")
        lg = logs[_label(w, t, "naive")]
        mn = motion_metrics(p, lg, mode="naive")
        tt = lg["t"]
        sel = (tt >= FREE_SKIP_S) & (tt < (mn["contact_time_s"] if not
                                           math.isnan(mn["contact_time_s"]) else tt[-1]))
        pred = rms(eq7_velocity(p, lg["theta"][sel], w, t) - w)
        ratios.append(mn["velocity_rms_error_rad_s"] / mp["velocity_rms_error_rad_s"])
        prop.append(mp["velocity_rms_error_rel"])
        naive.append(mn["velocity_rms_error_rel"])
        lab = _label(w, t)
        out.update({f"velocity_rms_error_rad_s_proposed_{lab}": mp["velocity_rms_error_rad_s"],
                    f"velocity_rms_error_rad_s_naive_{lab}": mn["velocity_rms_error_rad_s"],
                    f"eq7_velocity_rms_error_rad_s_{lab}": pred,
                    f"max_kd_proposed_{lab}": mp["max_kd"], f"max_kd_naive_{lab}": mn["max_kd"]})
    head = {"velocity_error_ratio": float(min(ratios)),
            "velocity_rms_error_rel_proposed": float(max(prop)),
            "velocity_rms_error_rel_naive": float(min(naive))}
    if len(ratios) == 1:
        lab = _label(_list(p["omega_des_rad_s"])[0], _list(p["tau_des_nm"])[0])
        head.update(velocity_rms_error_rad_s_proposed=out[f"velocity_rms_error_rad_s_proposed_{lab}"],
                    velocity_rms_error_rad_s_naive=out[f"velocity_rms_error_rad_s_naive_{lab}"],
                    eq7_velocity_rms_error_rad_s=out[f"eq7_velocity_rms_error_rad_s_{lab}"])
    return {**head, **out}


def _nvp_plot(p: dict, logs: dict[str, Log], m: dict, out: Path, name: str) -> list[Path]:
    import matplotlib.pyplot as plt

    from jointlab.experiments import get

    claim = get(name).claim("velocity_rms_error_rel_proposed")
    combos = list(itertools.product(_list(p["omega_des_rad_s"]), _list(p["tau_des_nm"])))
    fig, axes = plt.subplots(len(combos), 2, figsize=(10, 3.2 * len(combos)), squeeze=False)
    for row, (w, t) in zip(axes, combos, strict=True):
        for mode, color in (("proposed", "tab:blue"), ("naive", "tab:red")):
            lg = logs[_label(w, t, mode)]
            row[0].plot(*envelope(lg["t"], lg["theta_dot"]), color=color, lw=1, label=mode)
            row[1].plot(*envelope(lg["t"], kd_from_log(p, lg, mode)), color=color, lw=1,
                        label=mode)
        lg = logs[_label(w, t, "naive")]
        row[0].plot(*envelope(lg["t"], eq7_velocity(p, lg["theta"], w, t)), "k:", lw=1,
                    label="Eq. 7 prediction (naive)")
        row[0].axhline(w, color="gray", ls="--", lw=0.8, label="omega_des")
        draw_claim(row[0], claim, scale=abs(w), offset=w, symmetric=True,
                   text=f"claim (proposed): rms error {claim.bounds()} of omega_des")
        row[0].set_ylabel("theta_dot [rad/s]")
        row[1].set_ylabel("k_d [N m s/rad]")
        row[0].set_title(f"omega_des={w:g} rad/s, tau_des={t:g} N m", fontsize=9)
        for a in row:
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
            a.set_xlabel("t [s]")
    fig.suptitle(f"{name}: gravity model error {p['gravity_model_error']:+.0%},"
                 f" friction x{p['friction_scale']:g}. Naive: tau_gm - tau_grav - tau_dyn stays"
                 " in tau_err (Eq. 7); proposed: scaled by (1 - w/w_des) (Eq. 6)", fontsize=8)
    return [save_figure(fig, out / f"{name}.png")]


register(_experiment(
    "tbvc-naive-vs-proposed", "Naive (Eq. 2) and proposed (Eq. 3) k_d side by side with a 20 % "
    "gravity model error and unmodelled friction", "001", "Eqs. 6-7",
    _keys((0.3,), (5.0,), 1.3, gme=0.2, mode=None),
    _nvp_build, _nvp_metrics, _nvp_plot,
    (Claim("velocity_error_ratio", "the naive mode's velocity error is at least 3x the "
           "proposed mode's (Eqs. 6, 7)", None, lo=3.0),
     Claim("velocity_rms_error_rel_proposed", "the proposed mode holds omega_des despite the "
           "model error (within 5 % rms)", None, hi=0.05)),
    description="Both modes per omega_des_rad_s x tau_des_nm. eq7_* is the naive velocity "
                "error that Eq. 7 predicts from the plant's true gravity and link friction."))
