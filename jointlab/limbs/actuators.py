"""The actuator of each joint of a limb, typed, from an actuator map.

The map's format and its checks are ``jointlab.limbs.models`` (``parse_actuator_map``,
``load_actuator_map``: joint -> ``{family, params, source}``); this module turns each checked
entry into the parameters of the single-joint plant whose core drives the joint:

* ``electric``: ``ElectricJointParams`` (the ``link_*`` fields unused: the chain is the load);
* ``hydraulic``: ``HydraulicPaperParams`` over ``from_paper()`` (inertia and M g l unused)
  and the joint's viscous friction b [N m s/rad] (``viscous_nms_per_rad``, default the
  paper's d1 I);
* ``ideal``: a torque source behind a first-order lag (``time_constant_s`` [s],
  ``torque_limit_nm`` [N m]); its command is the torque [N m].

``sensing_of`` gives each joint's sensors (``jointlab.sensing.SensingParams``): the maps
state none, so a joint gets its family's single-joint record: electric the ARMAR-6 elbow's
(``electric.ARMAR6_SENSING``: 19-bit output encoder, velocity noise from the motor encoder,
scaled by 160 / the joint's gear ratio, the elbow's torque ADC count), hydraulic the Sarcos
hip's (``hydraulic_paper.SARCOS_SENSING``), ideal the elbow's too (a torque source has no
sensor of its own to take them from; our choice). Every record has the one-period delay.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from jointlab.errors import check_range
from jointlab.limbs import models
from jointlab.limbs.models import ActuatorSpec
from jointlab.plants.electric import ARMAR6_SENSING, ElectricJointParams
from jointlab.plants.hydraulic_paper import SARCOS_SENSING, HydraulicPaperParams
from jointlab.sensing import SensingParams, choose

#: the gear ratio the ARMAR-6 record's velocity noise is stated for (the elbow's 1:160)
ELBOW_GEAR_RATIO = 160.0


@dataclass(frozen=True)
class ElectricActuator:
    """An ARMAR-6 actuator (``ElectricJointParams``; the link fields unused)."""

    params: ElectricJointParams
    family: str = "electric"
    #: the joint's own LLTC gains (kp [A/(N m)], ki [A/(N m s)], kdt [A s/(N m)]); None: the
    #: elbow's scaled by N k_t
    lltc: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class HydraulicActuator:
    """The paper's identified hydraulic actuator (``HydraulicPaperParams``; inertia and M g l
    unused: the links come from the URDF) and the joint's viscous friction [N m s/rad]."""

    params: HydraulicPaperParams
    viscous_nms_per_rad: float
    family: str = "hydraulic"


@dataclass(frozen=True)
class IdealActuator:
    """A torque source: tau' = (clip(u) - tau) / time_constant_s [N m/s], |u| <= torque_limit_nm."""

    time_constant_s: float = 0.002
    torque_limit_nm: float = 100.0
    family: str = "ideal"

    def __post_init__(self) -> None:
        for k, (lo, hi) in models.IDEAL_RANGES.items():
            check_range(k, getattr(self, k), lo, hi)


Actuator = ElectricActuator | HydraulicActuator | IdealActuator


def actuator_of(spec: ActuatorSpec) -> Actuator:
    """The typed actuator of one checked map entry."""
    if spec.family == "electric":
        gains = tuple(spec.lltc[k] for k in models.LLTC_KEYS) if spec.lltc else None
        return ElectricActuator(models.electric_params(spec), lltc=gains)  # type: ignore[arg-type]
    p: dict[str, Any] = dict(spec.params)
    if spec.family == "hydraulic":
        base = HydraulicPaperParams.from_paper()
        b = p.pop("viscous_nms_per_rad", base.viscous_nms_per_rad)
        return HydraulicActuator(replace(base, **p), float(b))
    return IdealActuator(**p)


def sensing_of(actuator: Actuator) -> SensingParams:
    """The joint's realistic sensors: its family's single-joint record (module docstring);
    an electric joint's velocity noise [rad/s] is the elbow's 0.002 times 160 / its gear
    ratio (one motor-encoder count per period seen through its own gear)."""
    if isinstance(actuator, HydraulicActuator):
        return SARCOS_SENSING
    if isinstance(actuator, ElectricActuator):
        n = actuator.params.gear_ratio
        if n == ELBOW_GEAR_RATIO:
            return ARMAR6_SENSING
        return replace(ARMAR6_SENSING, theta_dot_noise_rad_s=(
            ARMAR6_SENSING.theta_dot_noise_rad_s * ELBOW_GEAR_RATIO / n))
    return ARMAR6_SENSING


def limb_sensing(actuators: tuple[Actuator, ...], sensing: str) -> tuple[SensingParams, ...]:
    """Each joint's sensors for a ``sensing`` option value (realistic: ``sensing_of``;
    ideal: none); a one-line error naming the key otherwise."""
    return tuple(choose(sensing, sensing_of(a)) for a in actuators)


def actuators_of(specs: Mapping[str, ActuatorSpec], joints: tuple[str, ...]
                 ) -> tuple[Actuator, ...]:
    """The actuators of ``joints`` in that order."""
    return tuple(actuator_of(specs[j]) for j in joints)


def actuator_map(data: Any, joints: tuple[str, ...], where: str) -> tuple[Actuator, ...]:
    """The actuators of ``joints`` from a parsed map (``{"actuators": {...}}`` or the bare
    joint -> entry object), checked by ``models.parse_actuator_map``."""
    if isinstance(data, dict) and "actuators" in data:
        data = data["actuators"]
    return actuators_of(models.parse_actuator_map(data, joints, where), joints)


def load_actuator_map(path: str | Path, joints: tuple[str, ...]) -> tuple[Actuator, ...]:
    """The actuators of ``joints`` from the map file at ``path``."""
    return actuators_of(models.load_actuator_map(path, joints), joints)
