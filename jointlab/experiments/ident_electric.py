"""Identification experiments for the electric joint (``electric-armar6``): excite it under
control and log it for ``jointlab identify --kind electric`` (docs/identification.md).

- ident-elec-sweep: slow constant-velocity passes over a wide angle range at several speeds,
  both ways (friction on both sides of the sensor, gravity m g l, N k_t);
- ident-elec-multisine: a multisine (or chirp, PRBS) in the torque feed-forward [N m] while
  the position reference moves one way at pass_speed_rad_s (so the motor never reverses and
  its Coulomb friction stays a constant torque; 0 holds theta_start), up to past the gear
  mode (inertias, N k_t, gear stiffness from the frequency response current -> torque);
- ident-elec: both cases, one fit over both logs (every parameter).

The joint is held and moved by a position/velocity loop with gravity compensation whose
torque goes to the motor as the static feed-forward current k_ff tau_des; the PI torque loop
is open by default (kp = ki = kdt = 0), so the current set point u carries no torque-sensor
noise and the least squares on tau are unbiased. The excitation is the reference's tau_ff
[N m], which the robot path logs too, so a ``--robot`` run identifies from its MCAP file.
Metrics are the identified values beside the true plant's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jointlab.control.base import TorqueSum
from jointlab.control.gravity import GravityCompensation
from jointlab.control.impedance import PositionVelocity
from jointlab.control.lltc import KDT_RANGE, KI_RANGE, KP_RANGE, LowLevelTorqueControl, PITorqueLoop
from jointlab.errors import JointlabError
from jointlab.excitation import KINDS, make_excitation
from jointlab.experiments import register
from jointlab.experiments.spec import NOISE_SEED, Case, Claim, Experiment, Param
from jointlab.experiments.tbvc import gravity_model
from jointlab.figures import plot_timeseries
from jointlab.ident.electric import fit_electric
from jointlab.ident.logs import load_log
from jointlab.log import Log
from jointlab.plants import make_plant, option_params, plant_names
from jointlab.plants.electric import GRAVITY, ElectricArmar6, ElectricJointParams
from jointlab.signals import Reference, StartState
from jointlab.trajectories import VelocityPasses

#: the plant options these experiments offer (all of ``electric-armar6``'s)
PLANT_OPTIONS = ("mass_scale", "friction_scale", "stiffness_scale", "torque_noise_nm",
                 "sensing", "substep_scale")
ROWS = [["theta", "theta_ref"], ["theta_dot", "theta_dot_ref"], ["tau", "tau_des"], ["u"]]


class TorqueExcitation:
    """The excitation's signal as tau_ff [N m] on a position reference that starts at
    ``theta0`` [rad] and moves at ``speed`` [rad/s] (0: holds theta0)."""

    def __init__(self, exc, theta0: float, speed: float = 0.0) -> None:
        self.exc, self.theta0, self.speed = exc, float(theta0), float(speed)

    def sample(self, t):
        t = np.asarray(t, dtype=float)
        v = self.exc.values(t)
        z = np.zeros_like(v)
        if t.ndim == 0:
            return Reference(self.theta0 + self.speed * float(t), self.speed, 0.0, float(v))
        return Reference(self.theta0 + self.speed * t, z + self.speed, z, v)


def _keys(extra: tuple[Param, ...]) -> tuple[Param, ...]:
    return (
        Param("plant", "electric-armar6", "joint model", kind="str",
              choices=lambda: plant_names("electric")),
        *option_params("electric", PLANT_OPTIONS),
        Param("k_pos", 60.0, "position gain of the hold / sweep [N m/rad]", 0.0, 1e4),
        Param("k_vel", 4.0, "velocity gain [N m s/rad]", 0.0, 1e3),
        Param("kp", 0.0, "PI torque loop proportional gain [A/(N m)] (0: open; the current "
              "is the feed-forward alone, free of sensor noise)", *KP_RANGE),
        Param("ki", 0.0, "PI torque loop integral gain [A/(N m s)]", *KI_RANGE),
        Param("kdt", 0.0, "torque-rate damping [A s/(N m)]", *KDT_RANGE),
        NOISE_SEED,
    ) + extra


SWEEP_KEYS = (
    Param("theta_lo_rad", -0.3, "lower end of the passes [rad]", -2.5, 2.5),
    Param("theta_hi_rad", 1.6, "upper end of the passes [rad]", -2.5, 2.5),
    Param("speeds_rad_s", (0.15, 0.4, 0.8), "speeds of the passes [rad/s]", 0.01, 3.0,
          kind="floats"),
    Param("accel_rad_s2", 3.0, "acceleration at the ends of a pass [rad/s^2]", 0.1, 100.0),
)
MULTISINE_KEYS = (
    Param("theta_start_rad", -0.2, "angle where the excitation starts [rad]", -2.5, 2.5),
    Param("pass_speed_rad_s", 0.15, "speed of the position reference during the excitation "
          "[rad/s] (0: held at theta_start; moving one way, the motor never reverses and "
          "its Coulomb friction stays a constant torque)", -3.0, 3.0),
    Param("excitation", "multisine", "excitation signal", kind="str", choices=KINDS),
    Param("amplitude_nm", 3.0, "excitation peak in tau_ff [N m]", 0.0, 60.0),
    Param("f_lo_hz", 1.0, "lowest excited frequency [Hz]", 0.01, 100.0),
    Param("f_hi_hz", 100.0, "highest excited frequency [Hz] (past the gear mode, ~45 Hz)",
          0.1, 400.0),
    Param("duration_s", 12.0, "record length [s]", 2.0, 600.0),
)


def build_plant(p: dict) -> ElectricArmar6:
    """The true plant of ``p`` (with its options); a one-line error for another family."""
    plant = make_plant(p["plant"], **{k: p[k] for k in PLANT_OPTIONS if k in p})
    if not isinstance(plant, ElectricArmar6):
        raise JointlabError(f"plant {plant.name!r} is not an electric joint")
    return plant


def controller(p: dict) -> LowLevelTorqueControl:
    """Position/velocity loop + gravity compensation (both on the nominal plant) into the
    static current feed-forward, the PI torque loop with the gains of ``p``."""
    nominal = make_plant(p["plant"])
    assert isinstance(nominal, ElectricArmar6)
    prm = nominal.params
    gm = gravity_model({"plant": p["plant"], "gravity_model_error": 0.0})
    loop = PITorqueLoop(p["kp"], p["ki"], prm.current_max_a, nominal.dt,
                        k_ff=1.0 / prm.torque_per_amp_nm_per_a, kdt=p["kdt"])
    law = TorqueSum((GravityCompensation(gm), PositionVelocity(p["k_pos"], p["k_vel"])))
    return LowLevelTorqueControl(loop, law)


def sweep_case(p: dict) -> Case:
    """The passes of ``p`` from rest at theta_lo."""
    plant = build_plant(p)
    ref = VelocityPasses(p["theta_lo_rad"], p["theta_hi_rad"], tuple(p["speeds_rad_s"]),
                         p["accel_rad_s2"], dt=plant.dt)
    return Case("sweep", plant, controller(p), ref, ref.duration, None,
                StartState(p["theta_lo_rad"], 0.0), seed=p["seed"])


def multisine_case(p: dict) -> Case:
    """The excitation of ``p`` in tau_ff about theta_op."""
    exc = make_excitation(p["excitation"], p["amplitude_nm"], p["f_lo_hz"], p["f_hi_hz"],
                          p["duration_s"])
    return Case("multisine", build_plant(p), controller(p),
                TorqueExcitation(exc, p["theta_start_rad"], p["pass_speed_rad_s"]),
                p["duration_s"], None, StartState(p["theta_start_rad"], p["pass_speed_rad_s"]),
                seed=p["seed"])


def true_values(prm: ElectricJointParams) -> dict[str, float]:
    """The plant's values of the identified parameters (names as ``fit_electric``'s)."""
    return {"torque_per_amp_nm_per_a": prm.torque_per_amp_nm_per_a,
            "link_inertia_kgm2": prm.link_inertia_kgm2,
            "motor_inertia_kgm2": prm.motor_inertia_out_kgm2,
            "link_viscous_nms_per_rad": prm.link_viscous_nms_per_rad,
            "link_coulomb_nm": prm.link_coulomb_nm,
            "motor_viscous_nms_per_rad": prm.motor_viscous_nms_per_rad,
            "motor_coulomb_nm": prm.motor_coulomb_nm, "mgl_nm": prm.mgl_nm,
            "mass_com_kgm": prm.mgl_nm / GRAVITY,
            "gear_stiffness_nm_per_rad": prm.gear_stiffness_nm_per_rad,
            "gear_damping_nms_per_rad": prm.gear_damping_nms_per_rad}


#: the parameters issue 13 asks for within 5 % (``max_abs_error_pct``); the gear damping and
#: the motor inertia are reported beside them
CLAIMED = ("torque_per_amp_nm_per_a", "link_inertia_kgm2", "link_viscous_nms_per_rad",
           "link_coulomb_nm", "motor_viscous_nms_per_rad", "motor_coulomb_nm", "mass_com_kgm",
           "gear_stiffness_nm_per_rad")


def _metrics(p: dict, logs: dict[str, Log]) -> dict[str, float]:
    fit = fit_electric([load_log(logs[k], need_valve_ratio=False) for k in sorted(logs)])
    truth = true_values(build_plant(p).params)
    out: dict[str, float] = {}
    worst = 0.0
    for e in fit.estimates:
        out[e.name] = e.value
        out[f"{e.name}_stderr"] = e.stderr
        if e.name in truth:
            out[f"{e.name}_true"] = truth[e.name]
            err = 100.0 * (e.value / truth[e.name] - 1.0)
            out[f"{e.name}_error_pct"] = err
            if e.name in CLAIMED:
                worst = max(worst, abs(err))
    out["max_abs_error_pct"] = worst
    return out


def _plot(p: dict, logs: dict[str, Log], m: dict, out: Path, name: str) -> list[Path]:
    return [plot_timeseries(logs, ROWS, out / f"{name}.png", f"{name} ({p['plant']})",
                            t_max=30.0)]


def _experiment(name: str, title: str, keys: tuple[Param, ...], build, claims, description
                ) -> Experiment:
    return register(Experiment(name, title, "001", "Sec. 2.1", _keys(keys), build, _metrics,
                               _plot, claims, description, plant_options=PLANT_OPTIONS))


_CLAIM = (Claim("max_abs_error_pct", "the electric joint's parameters are recovered from "
                "its logs (we read: N k_t, link inertia, viscous and Coulomb friction on "
                "both sides, m l and the gear stiffness each within 5 % of the plant's, "
                "issue 13)", None, hi=5.0),)

_experiment("ident-elec-sweep", "Identification: slow velocity passes of the electric joint",
            SWEEP_KEYS, lambda p: [sweep_case(p)], (),
            "Constant-velocity passes over theta_lo..theta_hi at each speed, both ways: "
            "friction (motor and link side), gravity m g l, N k_t (jointlab identify --kind "
            "electric).")
_experiment("ident-elec-multisine", "Identification: torque multisine on the electric joint "
            "moving one way", MULTISINE_KEYS, lambda p: [multisine_case(p)], (),
            "A multisine in tau_ff while the position reference moves one way (the motor "
            "never reverses), up to past the gear mode: link and motor "
            "inertia, N k_t, gear stiffness from the frequency response current -> torque.")
_experiment("ident-elec", "Identification: every parameter of the electric joint",
            SWEEP_KEYS + MULTISINE_KEYS, lambda p: [sweep_case(p), multisine_case(p)], _CLAIM,
            "ident-elec-sweep and ident-elec-multisine, one fit over both logs.")

__all__ = ["TorqueExcitation", "controller", "multisine_case", "sweep_case"]
