"""Shared wiring of the hydraulic experiments: keys, plant, gravity model, controller stack."""

from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from jointlab.control import (
    FeedForwardTorque,
    GravityCompensation,
    HydraulicTorqueServo,
    OilDampingFF,
    PositionVelocity,
    TorqueSum,
)
from jointlab.control.impedance import K_POS_RANGE, K_VEL_RANGE
from jointlab.control.torque_servo import K_OD_RANGE, K_TORQUE_RANGE
from jointlab.errors import JointlabError
from jointlab.experiments.spec import NOISE_SEED, Experiment, Param
from jointlab.figures import plot_timeseries
from jointlab.log import Log
from jointlab.models import GravityModel
from jointlab.plants import make_plant, option_params, plant_choices
from jointlab.plants.base import HydraulicPlant
from jointlab.plants.hydraulic_paper import HydraulicPaperParams
from jointlab.plants.identified import file_state, is_model_file
from jointlab.sensing import SensingParams

#: the panels of the hydraulic experiments' time series: with a position reference, free
ROWS = [["theta", "theta_ref"], ["theta_dot"], ["tau", "tau_des"], ["u"]]
FREE_ROWS = [["theta"], ["theta_dot"], ["tau", "tau_des"], ["u"]]


def timeseries_plot(rows=ROWS, t_max: float | None = None, marks=None):
    """A time-series plot; ``marks(p, logs, m, claim)`` gives the callable that draws the
    claims on the panels (``plot_timeseries``'s ``marks``), ``claim(metric)`` the
    experiment's claim on a metric."""
    def plot(p: dict, logs: dict[str, Log], m: dict, out: Path, name: str) -> list[Path]:
        from jointlab.experiments import get

        draw = None if marks is None else marks(p, logs, m, get(name).claim)
        return [plot_timeseries(logs, rows, out / f"{name}.png",
                                f"{name} ({p['plant']})", t_max=t_max, marks=draw)]
    return plot


#: the conversion of controller to model valve units, derived from the paper's numbers
DEFAULT_VALVE_RATIO = HydraulicPaperParams.from_paper().valve_ratio
#: the perturbation options (plants' ``PlantSpec.options``) passed only to the true plant
PLANT_OPTIONS = ("mass_scale", "leakage_scale", "valve_gain_scale")
#: a model file's draw from its fit's covariance (``jointlab.plants.identified``), passed
#: only to the true plant like the perturbations
DRAW_OPTIONS = ("model_draw", "model_spread")
#: every plant option the hydraulic experiments offer (valve_ratio: the paper plants only;
#: model_draw, model_spread: model files only; sensing: realistic or ideal,
#: ``jointlab.sensing``)
OFFERED_PLANT_OPTIONS = (*PLANT_OPTIONS, "valve_ratio", *DRAW_OPTIONS, "sensing",
                         "substep_scale")
#: angles over which the controller's gravity model is fitted: those of the holds [rad]
GRAVITY_FIT_RANGE_RAD = (-0.5, 1.3)


def hydraulic_params(k_od: float = 0.0, k_pos: float | None = None,
                     k_vel: float | None = None, gravity: str | None = "closed-loop",
                     seed: bool = False, k_torque: float = 90.0,
                     extra: tuple[Param, ...] = ()) -> tuple[Param, ...]:
    """The keys of one hydraulic experiment, with its defaults: plant, servo gains, the
    plant options, and only what its stack reads: k_pos/k_vel when it has a position loop
    (give their defaults), gravity_model/_error when it compensates gravity (gravity: the
    default model; None: no gravity compensation), seed when its cases take one."""
    keys = [
        Param("plant", "hydraulic-paper", "joint model", kind="str",
              choices=lambda: plant_choices("hydraulic")),
        Param("k_torque", k_torque, "torque servo gain [valve units/N m]", *K_TORQUE_RANGE),
        Param("k_od", k_od, "oil-damping feed-forward K_od [valve units/(rad/s)]",
              *K_OD_RANGE),
    ]
    if (k_pos is None) != (k_vel is None):
        raise ValueError("give both k_pos and k_vel (a position loop) or neither")
    if k_pos is not None:
        keys += [Param("k_pos", k_pos, "position gain K_pos [N m/rad]", *K_POS_RANGE),
                 Param("k_vel", k_vel, "velocity gain K_vel [N m s/rad]", *K_VEL_RANGE)]
    if gravity is not None:
        keys += [Param("gravity_model", gravity, "gravity compensation model: closed-loop (fit "
                       "on the servoed joint, as the paper did), load-cell (true gravity) or "
                       "none", kind="str", choices=("closed-loop", "load-cell", "none")),
                 Param("gravity_model_error", 0.0, "fractional error of the gravity model [-]",
                       -0.9, 9.0)]
    keys += option_params("hydraulic", OFFERED_PLANT_OPTIONS)
    if seed:
        keys.append(NOISE_SEED)
    return tuple(keys) + extra


def hydraulic_experiment(*args: Any, **kw: Any) -> Experiment:
    """An ``Experiment`` that offers the hydraulic plant options (``plant_options``)."""
    return Experiment(*args, **{**kw, "plant_options": OFFERED_PLANT_OPTIONS})


def _plant_kwargs(p: Mapping[str, Any], perturbed: bool) -> dict:
    """The options of p's plant that differ from the nominal (p holds only the options its
    plant takes)."""
    kw: dict = {}
    if "valve_ratio" in p and p["valve_ratio"] != DEFAULT_VALVE_RATIO:
        kw["valve_ratio"] = p["valve_ratio"]
    if p.get("sensing", "realistic") != "realistic":
        kw["sensing"] = p["sensing"]
    if p.get("substep_scale", 1) != 1:  # the true plant and the controller's model alike
        kw["substep_scale"] = p["substep_scale"]
    if perturbed:
        for k in PLANT_OPTIONS:
            if k in p and p[k] != 1.0:
                if k == "leakage_scale" and p[k] == 0.0:
                    kw[k] = 1e-12  # no leakage
                else:
                    kw[k] = p[k]
        if p.get("model_draw", 0):
            kw.update({k: p[k] for k in DRAW_OPTIONS})
    return kw


def build_plant(p: dict, perturbed: bool = True):
    """The true plant (with the perturbations) or the nominal one the controller knows."""
    return make_plant(p["plant"], **_plant_kwargs(p, perturbed))


def hydraulic_plant(p: dict, perturbed: bool = True) -> HydraulicPlant:
    """``build_plant`` typed as what a hydraulic experiment's plant is (``HydraulicPlant``);
    a one-line error for another plant."""
    plant = build_plant(p, perturbed)
    if not isinstance(plant, HydraulicPlant):
        raise JointlabError(f"plant {plant.name!r} is not a hydraulic joint")
    return plant


def sensing_of(p: dict) -> SensingParams:
    """The sensors of p's plant as the run uses them (its ``sensing`` option: the record's,
    or ideal): what the metrics' floors are computed from."""
    return build_plant(p, perturbed=False).sensing


def gravity_model(p: dict) -> GravityModel | None:
    """The controller's gravity model, built on the *nominal* plant.

    closed-loop: the torque *command* that held the limb still in holds with the P servo
    (support torque / servo DC gain at each angle), which is what fitting the paper's hold
    data gives;
    load-cell: the support torque itself. Scaled by 1 + gravity_model_error.
    """
    mode = p["gravity_model"]
    if mode == "none":
        return None
    options = tuple(sorted(_plant_kwargs(p, perturbed=False).items()))
    # a model file's fit is keyed by its content's state too: a rewritten file is refitted
    state = file_state(p["plant"]) if is_model_file(p["plant"]) else None
    model = _fit_gravity(p["plant"], state, options, float(p["k_torque"]), mode)
    return model.scaled(1.0 + p["gravity_model_error"])


@lru_cache(maxsize=512)
def _fit_gravity(plant: str, state: tuple | None, options: tuple, k_torque: float,
                 mode: str) -> GravityModel:
    """The fit behind ``gravity_model`` (cached: batches rebuild it for every variant; state:
    the model file's, part of the key only)."""
    nominal = make_plant(plant, **dict(options))
    th = np.linspace(*GRAVITY_FIT_RANGE_RAD, 60)
    support = np.array([-nominal.gravity_torque(float(x)) for x in th])
    if mode == "closed-loop":
        if not isinstance(nominal, HydraulicPlant):
            raise JointlabError(f"plant {plant!r} cannot give its servo DC gain; use "
                                "gravity_model=load-cell")
        # the servo's gain at each angle (it follows the moment arm of a linkage)
        gains = np.array([nominal.torque_servo_dc_gain(k_torque, float(x)) for x in th])
        support = support / gains
    return GravityModel.fit(th, support, terms=("c_sin", "c_cos", "c0", "c_lin"))


def controller(p: dict, gravity: bool = True, position: bool = False) -> HydraulicTorqueServo:
    """The paper's stack: [PositionVelocity (Fig. 16)] + [gravity (Fig. 7)] + tau_ff into the
    P torque servo with K_od feed-forward (Figs. 2, 10, 13)."""
    laws: list = []
    if position:
        laws.append(PositionVelocity(p["k_pos"], p["k_vel"]))
    else:
        laws.append(FeedForwardTorque())
    g = gravity_model(p) if gravity else None
    if g is not None:
        laws.append(GravityCompensation(g))
    torque = laws[0] if len(laws) == 1 else TorqueSum(tuple(laws))
    ff = (OilDampingFF(p["k_od"]),) if p["k_od"] > 0 else ()
    return HydraulicTorqueServo(p["k_torque"], torque, ff)
