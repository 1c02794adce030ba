"""The shipped limb models (URDF + parameter record) and their typed loader.

Each model is two files here: ``NAME.urdf`` (what MuJoCo and Pinocchio load) and ``NAME.json``,
the parameter record. ``derive.py`` holds the arithmetic from the sources; both files are
written by ``jointlab.limbs.records`` (``python -m jointlab.limbs.records``), which adds the
arm's designed LLTC gains.

Record schema (``"schema": "jointlab-limb-model/1"``), SI units throughout:

- ``links``: ``{name, mass_kg, com_m, inertia_kgm2}``; each value is ``{"value": ...,
  "source": ...}``, the source a key of ``references`` (plus detail) or ``"estimate: how"``.
  ``com_m`` is [x, y, z] in the link frame [m]; ``inertia_kgm2`` is
  ``{ixx, iyy, izz, ixy, ixz, iyz}`` about the centre of mass in link axes [kg m^2].
- ``joints``: ``{name, type, parent, child, origin_m, axis, positive, lower_rad, upper_rad,
  velocity_rad_s, effort_nm}`` (``positive`` says in words what + does).
- ``frames``: named points on a link (contact point, tool, foot): ``{name, parent, origin_m}``.
- ``actuators``: the actuator map, joint -> ``{family, params, source}``. This key alone is
  also the format of a user's actuator map file (``load_actuator_map``). Families:

  * ``electric``: the ARMAR-6 actuator of ``electric-armar6`` (BLDC, current loop,
    strain-wave gear, torque sensor); ``params`` override ``ElectricJointParams`` fields,
    except the ``link_*`` load fields (the chain is the load); optional ``lltc``: the
    joint's own torque-loop gains ``{kp_a_per_nm, ki_a_per_nms, kdt_as_per_nm, source}``;
  * ``hydraulic``: the paper-000 actuator of ``hydraulic-paper``; ``params`` from
    ``HYDRAULIC_KEYS`` (the limb's inertia and M g l come from the chain);
  * ``ideal``: a torque source behind a first-order lag, ``params`` ``time_constant_s`` [s]
    and ``torque_limit_nm`` [N m].
- ``single_joint``: the joint whose single-joint plant this limb reproduces, and where the
  other joints stand for it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from jointlab.errors import JointlabError, check_range, shown
from jointlab.files import check_input, read_json, shown_path
from jointlab.params import did_you_mean

if TYPE_CHECKING:
    from jointlab.plants.electric import ElectricJointParams

HERE = Path(__file__).resolve().parent
SCHEMA = "jointlab-limb-model/1"
#: registry name -> record file of each shipped model
MODELS = {"armar6-arm": "armar6_arm.json", "sarcos-leg": "sarcos_leg.json"}
FAMILIES = ("electric", "hydraulic", "ideal")
#: the ``hydraulic`` family's parameters: HydraulicPaperParams fields (the actuator and the
#: stop contact) plus the joint's viscous friction b [N m s/rad] (the paper's d1 I)
HYDRAULIC_KEYS = ("d2_per_s", "a2d3_nm_per_rad", "ak_nm_per_s", "valve_ratio",
                  "viscous_nms_per_rad", "stop_stiffness_nm_per_rad", "stop_damping_nms_per_rad")
#: the ``ideal`` family's parameters and their ranges
IDEAL_RANGES = {"time_constant_s": (1e-5, 10.0), "torque_limit_nm": (1e-3, 1e5)}
#: an electric joint's optional LLTC gains: kp [A/(N m)], ki [A/(N m s)], kdt [A s/(N m)]
LLTC_KEYS = ("kp_a_per_nm", "ki_a_per_nms", "kdt_as_per_nm")
#: ElectricJointParams fields an actuator map may not set (the chain supplies the load)
ELECTRIC_LOAD_FIELDS = ("link_mass_kg", "link_com_m", "link_inertia_com_kgm2")


@dataclass(frozen=True)
class LinkRecord:
    """One rigid link: mass [kg], centre of mass in the link frame [m], inertia about the
    centre of mass in link axes (3x3) [kg m^2], and each value's source."""

    name: str
    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_kgm2: tuple[tuple[float, float, float], ...]
    sources: Mapping[str, str]


@dataclass(frozen=True)
class JointRecord:
    """One revolute joint: origin in the parent link frame [m], unit axis, limits
    (position [rad], velocity [rad/s], effort [N m]) and each value's source."""

    name: str
    parent: str
    child: str
    origin_m: tuple[float, float, float]
    axis: tuple[float, float, float]
    positive: str
    lower_rad: float
    upper_rad: float
    velocity_rad_s: float
    effort_nm: float
    sources: Mapping[str, str]


@dataclass(frozen=True)
class FrameRecord:
    """A named point fixed on a link: origin in the link frame [m]."""

    name: str
    parent: str
    origin_m: tuple[float, float, float]
    source: str


@dataclass(frozen=True)
class ActuatorSpec:
    """One joint's actuator: family (``FAMILIES``), parameter overrides (SI, named as the
    family's parameter fields) and where they come from."""

    family: str
    params: Mapping[str, float]
    source: str
    #: electric only: the joint's own LLTC gains (``LLTC_KEYS``) and their source; empty:
    #: the elbow's tuned gains scaled by N k_t (``limbs.control.electric_loop``)
    lltc: Mapping[str, float] = field(default_factory=dict)
    lltc_source: str = ""


def electric_params(spec: ActuatorSpec) -> ElectricJointParams:
    """The ``ElectricJointParams`` of an electric entry: its params over the defaults
    (``n_sub`` as an integer; the ``link_*`` fields, which a map may not set, unused). Both
    ``limbs.actuators`` (the typed actuator) and ``derive`` (the LLTC design) take it here."""
    from jointlab.plants.electric import ElectricJointParams

    p: dict[str, Any] = dict(spec.params)
    if "n_sub" in p:
        p["n_sub"] = int(p["n_sub"])
    return ElectricJointParams(**p)


@dataclass(frozen=True)
class LimbModel:
    """A shipped (or user) limb: its URDF, links, joints in chain order, frames, actuator map
    and the single-joint pose it reproduces."""

    name: str
    urdf_path: Path
    summary: str
    gravity_m_s2: float
    links: tuple[LinkRecord, ...]
    joints: tuple[JointRecord, ...]
    frames: tuple[FrameRecord, ...]
    actuators: Mapping[str, ActuatorSpec]
    single_joint: str
    single_joint_plant: str
    other_joints_rad: Mapping[str, float]
    references: Mapping[str, str]

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def total_mass_kg(self) -> float:
        """Mass of all links [kg]."""
        return sum(lk.mass_kg for lk in self.links)

    def link(self, name: str) -> LinkRecord:
        for lk in self.links:
            if lk.name == name:
                return lk
        raise JointlabError(f"{self.name} has no link {name!r}"
                            f"{did_you_mean(name, [lk.name for lk in self.links])}")

    def joint(self, name: str) -> JointRecord:
        for j in self.joints:
            if j.name == name:
                return j
        raise JointlabError(f"{self.name} has no joint {name!r}"
                            f"{did_you_mean(name, self.joint_names)}")

    def single_joint_q(self, theta_rad: float) -> np.ndarray:
        """Joint vector [rad] (chain order) of the single-joint pose with that joint at theta."""
        q = np.array([self.other_joints_rad.get(n, 0.0) for n in self.joint_names], float)
        q[self.joint_names.index(self.single_joint)] = theta_rad
        return q


def _value(entry: Any, where: str) -> tuple[Any, str]:
    if not (isinstance(entry, dict) and "value" in entry and isinstance(entry.get("source"),
                                                                         str)):
        raise JointlabError(f"{where}: expected {{\"value\": ..., \"source\": \"...\"}}, got "
                            f"{shown(entry)}")
    return entry["value"], entry["source"]


def _number(x: Any, where: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise JointlabError(f"{where}: expected a finite number, got {shown(x)}")
    return float(x)


def _vector(x: Any, where: str) -> tuple[float, float, float]:
    if not (isinstance(x, list) and len(x) == 3):
        raise JointlabError(f"{where}: expected [x, y, z], got {shown(x)}")
    a, b, c = (_number(v, where) for v in x)
    return a, b, c


def _link(d: dict, where: str) -> LinkRecord:
    name = str(d.get("name"))
    at = f"{where} link {name!r}"
    mass, s_m = _value(d.get("mass_kg"), f"{at} mass_kg")
    com, s_c = _value(d.get("com_m"), f"{at} com_m")
    ten, s_i = _value(d.get("inertia_kgm2"), f"{at} inertia_kgm2")
    if not isinstance(ten, dict):
        raise JointlabError(f"{at} inertia_kgm2: expected {{ixx, iyy, izz, ixy, ixz, iyz}}")
    t = {k: _number(ten.get(k), f"{at} inertia_kgm2 {k}")
         for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")}
    m = check_range(f"{at} mass_kg", _number(mass, f"{at} mass_kg"), 0.0, 1e4)
    tensor = ((t["ixx"], t["ixy"], t["ixz"]), (t["ixy"], t["iyy"], t["iyz"]),
              (t["ixz"], t["iyz"], t["izz"]))
    ev = np.linalg.eigvalsh(np.array(tensor))
    if ev[0] < -1e-12 or ev[0] + ev[1] < ev[2] * (1 - 1e-9) - 1e-12:
        raise JointlabError(f"{at}: inertia_kgm2 is not a physical inertia (principal moments "
                            f"{ev.round(9).tolist()} must be >= 0 and A + B >= C)")
    return LinkRecord(name, m, _vector(com, f"{at} com_m"), tensor,
                      {"mass_kg": s_m, "com_m": s_c, "inertia_kgm2": s_i})


def _joint(d: dict, where: str) -> JointRecord:
    name = str(d.get("name"))
    at = f"{where} joint {name!r}"
    if d.get("type") != "revolute":
        raise JointlabError(f"{at}: type {shown(d.get('type'))} is not supported; allowed: "
                            "'revolute'")
    vals, srcs = {}, {}
    for k in ("origin_m", "lower_rad", "upper_rad", "velocity_rad_s", "effort_nm"):
        vals[k], srcs[k] = _value(d.get(k), f"{at} {k}")
    lo, hi = (_number(vals[k], f"{at} {k}") for k in ("lower_rad", "upper_rad"))
    if not lo < hi:
        raise JointlabError(f"{at}: lower_rad {lo:g} must be below upper_rad {hi:g}")
    axis = np.array(_vector(d.get("axis"), f"{at} axis"))
    if abs(np.linalg.norm(axis) - 1.0) > 1e-9:
        raise JointlabError(f"{at}: axis {axis.tolist()} must be a unit vector")
    return JointRecord(name, str(d.get("parent")), str(d.get("child")),
                       _vector(vals["origin_m"], f"{at} origin_m"),
                       (float(axis[0]), float(axis[1]), float(axis[2])),
                       str(d.get("positive", "")), lo, hi,
                       check_range(f"{at} velocity_rad_s", vals["velocity_rad_s"], 0.0, 1e4,
                                   lo_open=True),
                       check_range(f"{at} effort_nm", vals["effort_nm"], 0.0, 1e6,
                                   lo_open=True), srcs)


def _electric_check(params: dict[str, float], at: str) -> None:
    from jointlab.plants.electric import ElectricJointParams
    allowed = [f.name for f in fields(ElectricJointParams) if f.name not in ELECTRIC_LOAD_FIELDS]
    for k in params:
        if k not in allowed:
            raise JointlabError(f"{at}: unknown electric parameter {k!r}{did_you_mean(k, allowed)}"
                                f"; allowed: {', '.join(allowed)}")
    kwargs: dict[str, Any] = dict(params)
    ElectricJointParams(**kwargs)  # range checks, one-line errors


def _hydraulic_check(params: dict[str, float], at: str) -> None:
    from jointlab.plants.hydraulic_paper import HydraulicPaperParams
    for k in params:
        if k not in HYDRAULIC_KEYS:
            raise JointlabError(f"{at}: unknown hydraulic parameter {k!r}"
                                f"{did_you_mean(k, HYDRAULIC_KEYS)}; allowed: "
                                f"{', '.join(HYDRAULIC_KEYS)}")
    if "viscous_nms_per_rad" in params:
        check_range(f"{at} viscous_nms_per_rad", params["viscous_nms_per_rad"], 0.0, 1e4)
    fields: dict[str, Any] = {k: v for k, v in params.items() if k != "viscous_nms_per_rad"}
    replace(HydraulicPaperParams.from_paper(), **fields)


def _ideal_check(params: dict[str, float], at: str) -> None:
    for k in IDEAL_RANGES:
        if k not in params:
            raise JointlabError(f"{at}: the ideal family needs {k}; give "
                                f"{', '.join(IDEAL_RANGES)}")
    for k, v in params.items():
        if k not in IDEAL_RANGES:
            raise JointlabError(f"{at}: unknown ideal parameter {k!r}"
                                f"{did_you_mean(k, IDEAL_RANGES)}; allowed: "
                                f"{', '.join(IDEAL_RANGES)}")
        check_range(f"{at} {k}", v, *IDEAL_RANGES[k])


_CHECKS = {"electric": _electric_check, "hydraulic": _hydraulic_check, "ideal": _ideal_check}


#: an lltc entry's design record: the mounted conditions its gains were designed on (the
#: arm's start pose and the poses ``limbs.records`` added), [{theta_rad, payload_kg}]
MOUNT_CONDITIONS = "mount_conditions"


def _mount_conditions(raw: Any, at: str) -> list[tuple[tuple[float, ...], float]]:
    """An lltc entry's ``mount_conditions``: a list (<= 64) of {theta_rad: [rad, ...],
    payload_kg: [kg] in [0, 1000]}; one-line errors."""
    if not isinstance(raw, list) or len(raw) > 64:
        raise JointlabError(f"{at}: expected a list of at most 64 objects "
                            "{theta_rad, payload_kg}")
    out = []
    for k, c in enumerate(raw):
        if not isinstance(c, dict) or set(c) != {"theta_rad", "payload_kg"} or not isinstance(
                c["theta_rad"], list) or not 1 <= len(c["theta_rad"]) <= 64:
            raise JointlabError(f"{at}[{k}]: expected {{theta_rad: [rad, ...] (1-64 angles), "
                                "payload_kg: kg}")
        q = tuple(check_range(f"{at}[{k}] theta_rad", _number(v, f"{at}[{k}] theta_rad"),
                              -1e3, 1e3) for v in c["theta_rad"])
        m = check_range(f"{at}[{k}] payload_kg", _number(c["payload_kg"],
                                                          f"{at}[{k}] payload_kg"), 0.0, 1e3)
        out.append((q, m))
    return out


def mount_conditions(entry: dict) -> list[tuple[tuple[float, ...], float]]:
    """The (theta [rad], payload [kg]) mounted design conditions of a record's actuator
    entry (empty: none recorded)."""
    lltc = entry.get("lltc") or {}
    return _mount_conditions(lltc.get(MOUNT_CONDITIONS, []), "lltc " + MOUNT_CONDITIONS)


def _lltc(raw: Any, family: str, at: str) -> tuple[dict[str, float], str]:
    """An entry's optional ``lltc`` object {kp_a_per_nm, ki_a_per_nms, kdt_as_per_nm, source},
    checked by the loop's own ranges."""
    if raw is None:
        return {}, ""
    if family != "electric" or not isinstance(raw, dict):
        raise JointlabError(f"{at}: lltc must be an object of {', '.join(LLTC_KEYS)} (electric "
                            "joints only)")
    for k in raw:
        if k not in (*LLTC_KEYS, "source", MOUNT_CONDITIONS):
            raise JointlabError(f"{at}: unknown lltc key {k!r}{did_you_mean(k, LLTC_KEYS)}; "
                                f"allowed: {', '.join(LLTC_KEYS)}, source, {MOUNT_CONDITIONS}")
    _mount_conditions(raw.get(MOUNT_CONDITIONS, []), f"{at} lltc {MOUNT_CONDITIONS}")
    missing = [k for k in LLTC_KEYS if k not in raw]
    if missing:
        raise JointlabError(f"{at}: lltc needs {', '.join(missing)}")
    from jointlab.control.lltc import KDT_RANGE, KI_RANGE, KP_RANGE
    gains = {k: check_range(f"{at} lltc {k}", _number(raw[k], f"{at} lltc {k}"), *r)
             for k, r in zip(LLTC_KEYS, (KP_RANGE, KI_RANGE, KDT_RANGE), strict=True)}
    return gains, str(raw.get("source", ""))


def parse_actuator_map(data: Any, joint_names: tuple[str, ...], where: str = "actuator map"
                       ) -> dict[str, ActuatorSpec]:
    """The actuator map ``{joint: {family, params, source}}`` checked against the limb's joints:
    every joint needs one, unknown joints, families and parameters are one-line errors."""
    if not isinstance(data, dict):
        raise JointlabError(f"{where}: expected an object joint -> actuator, got {shown(data)}")
    for j in data:
        if j not in joint_names:
            raise JointlabError(f"{where}: no joint {j!r} in the limb"
                                f"{did_you_mean(j, joint_names)}; joints: "
                                f"{', '.join(joint_names)}")
    out = {}
    for j in joint_names:
        if j not in data:
            raise JointlabError(f"{where}: joint {j!r} has no actuator; give it one of the "
                                f"families {', '.join(FAMILIES)}")
        a, at = data[j], f"{where} joint {j!r}"
        fam = a.get("family") if isinstance(a, dict) else None
        if fam not in FAMILIES:
            raise JointlabError(f"{at}: family {shown(fam)} is not one of {', '.join(FAMILIES)}")
        raw = a.get("params", {})
        if not isinstance(raw, dict):
            raise JointlabError(f"{at}: params must be an object name -> number")
        params = {str(k): _number(v, f"{at} {k}") for k, v in raw.items()}
        _CHECKS[fam](params, at)
        gains, gsrc = _lltc(a.get("lltc"), fam, at)
        out[j] = ActuatorSpec(fam, params, str(a.get("source", "")), gains, gsrc)
    return out


def _read_json(path: Path, what: str) -> Any:
    check_input(path, what)
    return read_json(path, what)


def load_actuator_map(path: str | Path, joint_names: tuple[str, ...]) -> dict[str, ActuatorSpec]:
    """A user's actuator map file: JSON ``{"actuators": {joint: {family, params, source}}}``
    (a shipped record is one too)."""
    p = Path(path)
    data = _read_json(p, "actuator map")
    if not (isinstance(data, dict) and "actuators" in data):
        raise JointlabError(f"actuator map {shown_path(p.name)}: expected an object with key "
                            "'actuators'")
    return parse_actuator_map(data["actuators"], joint_names, f"actuator map {p.name}")


def load_record(path: str | Path) -> LimbModel:
    """A limb record (``NAME.json``; its URDF is named by its ``urdf`` key, beside it)."""
    p = Path(path)
    d = _read_json(p, "limb record")
    where = p.name
    if not isinstance(d, dict) or d.get("schema") != SCHEMA:
        raise JointlabError(f"{where}: schema must be {SCHEMA!r}")
    links = tuple(_link(x, where) for x in d.get("links", []))
    joints = tuple(_joint(x, where) for x in d.get("joints", []))
    if not joints:
        raise JointlabError(f"{where}: no joints")
    names = tuple(j.name for j in joints)
    frames = tuple(FrameRecord(str(f["name"]), str(f["parent"]),
                               _vector(_value(f["origin_m"], where)[0], f"{where} frame"),
                               _value(f["origin_m"], where)[1]) for f in d.get("frames", []))
    sj = d.get("single_joint", {})
    if sj.get("joint") not in names:
        raise JointlabError(f"{where}: single_joint.joint must be one of {', '.join(names)}")
    return LimbModel(
        name=str(d.get("name")), urdf_path=p.parent / str(d.get("urdf")),
        summary=str(d.get("summary", "")),
        gravity_m_s2=check_range(f"{where} gravity_m_s2",
                                 _number(d.get("gravity_m_s2"), where), 0.0, 100.0),
        links=links, joints=joints, frames=frames,
        actuators=parse_actuator_map(d.get("actuators"), names, f"{where} actuators"),
        single_joint=sj["joint"], single_joint_plant=str(sj.get("plant")),
        other_joints_rad={str(k): _number(v, where)
                          for k, v in sj.get("other_joints_rad", {}).items()},
        references=dict(d.get("references", {})))


@cache
def load_model(name: str) -> LimbModel:
    """A shipped model by registry name (``MODELS``)."""
    if name not in MODELS:
        raise JointlabError(f"no limb model {name!r}{did_you_mean(name, MODELS)}; available: "
                            f"{', '.join(MODELS)}")
    return load_record(HERE / MODELS[name])


__all__ = ["FAMILIES", "HYDRAULIC_KEYS", "IDEAL_RANGES", "LLTC_KEYS", "MODELS", "ActuatorSpec",
           "FrameRecord", "JointRecord", "LimbModel", "LinkRecord", "load_actuator_map",
           "load_model", "load_record", "parse_actuator_map"]
