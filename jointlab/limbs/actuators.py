"""The actuator map: which actuator drives each joint of a limb, with its parameters.

A map is JSON (a file, or the ``actuators`` section of a shipped model's parameter record)::

    {"actuators": {
        "elbow":    {"family": "electric", "params": {"gear_ratio": 160}},
        "hip":      {"family": "hydraulic", "params": {}},
        "wrist":    {"family": "ideal", "params": {"time_constant_s": 0.002,
                                                   "torque_max_nm": 20}}}}

Families (the same actuator cores as the single-joint plants):

* ``electric``: the ARMAR-6 actuator of ``electric-armar6`` (current loop, BLDC, strain-wave
  gear compliance, torque sensor); ``params`` are fields of ``ElectricJointParams`` (its
  ``link_*`` fields are the single joint's forearm: a limb's links come from the URDF);
* ``hydraulic``: the paper's identified hip actuator of ``hydraulic-paper`` (torque state,
  leakage, valve, the oil's velocity term, viscous friction); ``params`` are fields of
  ``HydraulicPaperParams`` over ``from_paper()``, or ``torque_scale`` [-]: a joint scaled from
  the hip (valve gain a k and velocity term a^2 d3 times the scale, as a piston of s times
  the area at the same lever gives; friction b times the scale);
* ``ideal``: a torque source with a first-order lag: ``time_constant_s`` [s] and
  ``torque_max_nm`` [N m]; its command u is the torque [N m].

A value may be a number or ``{"value": number, "source": "..."}`` (the parameter records
say where each number comes from).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from jointlab.errors import JointlabError, check_range, shown
from jointlab.files import check_input, read_error, shown_path
from jointlab.params import did_you_mean
from jointlab.plants.electric import ElectricJointParams
from jointlab.plants.hydraulic_paper import HydraulicPaperParams

FAMILIES = ("electric", "hydraulic", "ideal")
#: allowed torque_scale of a hydraulic joint scaled from the paper's hip [-]
TORQUE_SCALE_RANGE = (0.05, 20.0)


@dataclass(frozen=True)
class ElectricActuator:
    """An ARMAR-6 actuator (``ElectricJointParams``; the link fields unused)."""

    params: ElectricJointParams
    family: str = "electric"


@dataclass(frozen=True)
class HydraulicActuator:
    """The paper's identified hydraulic actuator (``HydraulicPaperParams``; inertia and M g l
    unused: the links come from the URDF)."""

    params: HydraulicPaperParams
    torque_scale: float = 1.0
    family: str = "hydraulic"


@dataclass(frozen=True)
class IdealActuator:
    """A torque source: tau' = (clip(u) - tau) / time_constant_s [N m/s], |u| <= torque_max_nm."""

    time_constant_s: float = 0.002
    torque_max_nm: float = 100.0
    family: str = "ideal"

    def __post_init__(self) -> None:
        check_range("time_constant_s", self.time_constant_s, 1e-5, 10.0)
        check_range("torque_max_nm", self.torque_max_nm, 0.0, 1e5, lo_open=True)


Actuator = ElectricActuator | HydraulicActuator | IdealActuator


def _number(v: Any, where: str) -> Any:
    if isinstance(v, dict):
        if "value" not in v:
            raise JointlabError(f"{where}: expected a number or {{\"value\": number, ...}}")
        v = v["value"]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise JointlabError(f"{where}={shown(v)}: expected a finite number")
    return v


def _params(raw: Any, allowed: list[str], where: str) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise JointlabError(f"{where}: 'params' must be an object of name: number")
    out = {}
    for k, v in raw.items():
        if k not in allowed:
            raise JointlabError(f"{where}: unknown parameter {shown(k)}{did_you_mean(k, allowed)}"
                                f"; valid: {', '.join(allowed)}")
        out[k] = _number(v, f"{where}.{k}")
    return out


def actuator_from_entry(entry: Any, where: str) -> Actuator:
    """One map entry ({"family": ..., "params": {...}}) as an actuator; errors name ``where``."""
    if not isinstance(entry, dict) or "family" not in entry:
        raise JointlabError(f"{where}: expected {{\"family\": one of {', '.join(FAMILIES)}, "
                            "\"params\": {...}}")
    fam = entry["family"]
    raw = entry.get("params", {})
    if fam == "electric":
        names = [f.name for f in fields(ElectricJointParams)]
        p = _params(raw, names, where)
        if "n_sub" in p:
            p["n_sub"] = int(p["n_sub"])
        return ElectricActuator(ElectricJointParams(**p))
    if fam == "hydraulic":
        names = [f.name for f in fields(HydraulicPaperParams)] + ["torque_scale"]
        p = _params(raw, names, where)
        s = check_range(f"{where}.torque_scale", p.pop("torque_scale", 1.0),
                        *TORQUE_SCALE_RANGE)
        base = HydraulicPaperParams.from_paper()
        base = replace(base, ak_nm_per_s=base.ak_nm_per_s * s,
                       a2d3_nm_per_rad=base.a2d3_nm_per_rad * s,
                       d1_per_s=base.d1_per_s * s)  # b = d1 I scales with s (I unchanged)
        return HydraulicActuator(replace(base, **p), s)
    if fam == "ideal":
        p = _params(raw, ["time_constant_s", "torque_max_nm"], where)
        return IdealActuator(**p)
    raise JointlabError(f"{where}: family={shown(fam)} is not known; expected one of "
                        f"{', '.join(FAMILIES)}")


def actuator_map(data: Any, joints: tuple[str, ...], where: str) -> tuple[Actuator, ...]:
    """The actuators of ``joints`` (in that order) from a parsed map (``{"actuators": {...}}``
    or the bare joint -> entry object). Every joint needs an entry and every entry a joint."""
    if isinstance(data, dict) and "actuators" in data:
        data = data["actuators"]
    if not isinstance(data, dict):
        raise JointlabError(f"{where}: expected an object of joint name: actuator entry")
    missing = [j for j in joints if j not in data]
    if missing:
        raise JointlabError(f"{where}: no actuator for joint(s) {', '.join(missing)}; every "
                            f"driven joint needs one (joints: {', '.join(joints)})")
    extra = [k for k in data if k not in joints]
    if extra:
        raise JointlabError(f"{where}: actuator for {', '.join(map(repr, extra))}, which is "
                            f"no driven joint of the robot{did_you_mean(extra[0], joints)}; "
                            f"joints: {', '.join(joints)}")
    return tuple(actuator_from_entry(data[j], f"{where}: joint {j!r}") for j in joints)


def read_json(path: str | Path, what: str) -> Any:
    """The parsed JSON file at ``path`` (errors name it and ``what``)."""
    p = check_input(path, what)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise read_error(p, e, what) from None
    except json.JSONDecodeError as e:
        raise JointlabError(f"{what} {shown_path(p)}: not valid JSON ({e})") from None


def load_actuator_map(path: str | Path, joints: tuple[str, ...]) -> tuple[Actuator, ...]:
    """The actuators of ``joints`` from the map file at ``path``."""
    return actuator_map(read_json(path, "actuator map"), joints,
                        f"actuator map {shown_path(Path(path))}")
