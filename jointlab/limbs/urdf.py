"""Read and check a robot description (URDF) before MuJoCo and Pinocchio compile it.

Both compilers accept descriptions the limb plant cannot run (a moving link without mass, a
prismatic or floating joint) or fail on them with messages about their own internals. This
module checks what the limb needs and says, in one line, what is wrong and where.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jointlab.errors import JointlabError, check_range
from jointlab.files import check_input, read_error, shown_path

#: joint types a limb plant drives (one actuator each); fixed joints are welded
DRIVEN_TYPES = ("revolute", "continuous")
#: smallest mass [kg] and principal inertia [kg m^2] of a moving link
MIN_MASS_KG = 1e-6
MIN_INERTIA_KGM2 = 1e-9
#: the most driven joints of a limb (a limb packet carries at most this many joints)
MAX_DRIVEN_JOINTS = 64
#: the largest joint limit magnitude [rad] (1000 rad is about 160 turns; a joint that turns
#: further is continuous)
MAX_LIMIT_RAD = 1000.0


@dataclass(frozen=True)
class JointInfo:
    """A driven joint of the description: its name, child link, limits [rad] (None for a
    continuous joint) and effort limit [N m] (None if the URDF gives none)."""

    name: str
    child: str
    lower_rad: float | None
    upper_rad: float | None
    effort_nm: float | None


@dataclass(frozen=True)
class Description:
    """A checked URDF: its path, robot name, driven joints in file order and the XML text.

    ``springs``: passive joints of the text that no actuator drives, (name, stiffness
    [N m/rad]) each (their damping is the URDF's ``<dynamics damping>``); the limb plant
    gives MuJoCo the stiffness (e.g. a compliant mounting, ``limbs.oscillation.mounted``).
    """

    path: Path
    robot: str
    joints: tuple[JointInfo, ...]
    text: str
    springs: tuple[tuple[str, float], ...] = ()

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The driven joints' names in file order."""
        return tuple(j.name for j in self.joints)


def _float(el: ET.Element, attr: str, where: str, lo: float = -math.inf,
           hi: float = math.inf, allowed: str = "") -> float:
    """The attribute ``attr`` of ``el`` as a finite number in [lo, hi] (``allowed`` says
    the range in words); a JointlabError names ``where``, the attribute and the range."""
    if attr not in el.attrib:
        raise JointlabError(f"{where}: attribute {attr!r} is missing")
    raw = el.attrib[attr]
    rng = allowed or ("a finite number" if lo == -math.inf and hi == math.inf else
                      f"[{lo:g}, {hi:g}]")
    try:
        v = float(raw)
    except ValueError:
        raise JointlabError(f"{where}: {attr}={raw!r} is not a number; allowed: {rng}"
                            ) from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise JointlabError(f"{where}: {attr}={raw!r} is out of range; allowed: {rng}")
    return v


def _vector(el: ET.Element | None, attr: str, where: str, default: str,
            nonzero: bool = False) -> tuple[float, float, float]:
    """The three finite numbers of ``el``'s ``attr`` (``default`` when absent); with
    ``nonzero`` they must not all be 0 (an axis)."""
    raw = default if el is None else el.attrib.get(attr, default)
    rng = "three finite numbers" + (", not all 0" if nonzero else "")
    try:
        v = tuple(float(x) for x in raw.split())
    except ValueError:
        v = ()
    if len(v) != 3 or not all(math.isfinite(x) for x in v) or (
            nonzero and not any(v)):
        raise JointlabError(f"{where}: {attr}={raw!r} is out of range; allowed: {rng}")
    return v[0], v[1], v[2]


def _check_inertial(link: ET.Element, name: str, where: str) -> None:
    inertial = link.find("inertial")
    if inertial is None:
        raise JointlabError(f"{where}: link {name!r} moves (a joint drives it) but has no "
                            "<inertial>: give its mass, centre of mass and inertia")
    mass = inertial.find("mass")
    inertia = inertial.find("inertia")
    if mass is None or inertia is None:
        raise JointlabError(f"{where}: link {name!r}: <inertial> needs <mass> and <inertia>")
    _vector(inertial.find("origin"), "xyz", f"{where}: link {name!r} inertial origin",
            "0 0 0")
    _vector(inertial.find("origin"), "rpy", f"{where}: link {name!r} inertial origin",
            "0 0 0")
    m = _float(mass, "value", f"{where}: link {name!r} mass")
    if m < MIN_MASS_KG:
        raise JointlabError(f"{where}: link {name!r} mass={m:g} kg is out of range; "
                            f"allowed [{MIN_MASS_KG:g}, inf) for a moving link")
    diag = [_float(inertia, k, f"{where}: link {name!r} inertia") for k in
            ("ixx", "iyy", "izz")]
    if min(diag) < MIN_INERTIA_KGM2:
        raise JointlabError(f"{where}: link {name!r} inertia ixx, iyy, izz = "
                            f"{', '.join(f'{d:g}' for d in diag)} kg m^2; each must be >= "
                            f"{MIN_INERTIA_KGM2:g} for a moving link")
    for k in ("ixy", "ixz", "iyz"):
        if k in inertia.attrib:
            _float(inertia, k, f"{where}: link {name!r} inertia")


def read_description(path: str | Path) -> Description:
    """Read and check the URDF at ``path``: a JointlabError names a missing file, bad XML,
    more than ``MAX_DRIVEN_JOINTS`` driven joints (counted before anything else is checked),
    an unsupported joint type, a ``<mimic>`` joint, a driven joint without limits, limits
    beyond +-``MAX_LIMIT_RAD``, an effort [N m] or velocity [rad/s] limit, damping or
    friction that is not a finite number >= 0, an axis or origin that is not three finite
    numbers (an axis not all zero), or a moving link without mass or inertia."""
    p = check_input(path, "robot description")
    where = shown_path(p)
    if p.suffix.lower() != ".urdf":
        raise JointlabError(f"robot={where}: expected a .urdf file")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise read_error(p, e, "robot description") from None
    return parse_description(text, p, where)


def parse_description(text: str, path: Path, where: str | None = None) -> Description:
    """``read_description``'s checks on the URDF ``text`` (of the file ``path``; ``where``:
    how errors name it, default the path)."""
    p = Path(path)
    where = str(p) if where is None else where
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise JointlabError(f"{where}: not valid XML ({e})") from None
    if root.tag != "robot":
        raise JointlabError(f"{where}: the root element is <{root.tag}>, expected <robot>")
    links = {el.attrib.get("name", ""): el for el in root.findall("link")}
    # the joint count first: a description of thousands of joints is refused before any
    # per-joint check, and long before MuJoCo or Pinocchio would compile it
    n_driven = sum(el.attrib.get("type") != "fixed" for el in root.findall("joint"))
    if n_driven > MAX_DRIVEN_JOINTS:
        raise JointlabError(f"{where}: {n_driven} driven joints (non-fixed) is out of range; "
                            f"allowed [1, {MAX_DRIVEN_JOINTS}]")
    joints = []
    for el in root.findall("joint"):
        name = el.attrib.get("name", "?")
        kind = el.attrib.get("type", "?")
        child_el = el.find("child")
        child = child_el.attrib.get("link", "") if child_el is not None else ""
        mimic = el.find("mimic")
        if mimic is not None:
            raise JointlabError(
                f"{where}: joint {name!r} mimics joint {mimic.attrib.get('joint', '?')!r} "
                "(<mimic>): coupled joints are not supported (MuJoCo would couple them by an "
                "equality constraint, Pinocchio ignores it, so the two would disagree); drive "
                "the joint with its own actuator or make it fixed")
        for k in ("xyz", "rpy"):
            _vector(el.find("origin"), k, f"{where}: joint {name!r} origin", "0 0 0")
        if kind == "fixed":
            continue
        if kind not in DRIVEN_TYPES:
            raise JointlabError(f"{where}: joint {name!r} has type {kind!r}; supported: "
                                f"{', '.join(DRIVEN_TYPES)} (driven) and fixed")
        if child not in links:
            raise JointlabError(f"{where}: joint {name!r} names child link {child!r}, which "
                                "the file does not define")
        lower = upper = effort = None
        lim = el.find("limit")
        if kind == "revolute":
            if lim is None:
                raise JointlabError(f"{where}: revolute joint {name!r} has no <limit>: give "
                                    "lower and upper [rad] (the plant's stops)")
            lower = _float(lim, "lower", f"{where}: joint {name!r} limit", -MAX_LIMIT_RAD,
                           MAX_LIMIT_RAD, f"[{-MAX_LIMIT_RAD:g}, {MAX_LIMIT_RAD:g}] rad")
            upper = _float(lim, "upper", f"{where}: joint {name!r} limit", -MAX_LIMIT_RAD,
                           MAX_LIMIT_RAD, f"[{-MAX_LIMIT_RAD:g}, {MAX_LIMIT_RAD:g}] rad")
            if not lower < upper:
                raise JointlabError(f"{where}: joint {name!r}: limit lower={lower:g} rad must "
                                    f"be below upper={upper:g} rad")
        if lim is not None and "effort" in lim.attrib:
            effort = _float(lim, "effort", f"{where}: joint {name!r} limit", 0.0,
                            allowed="a finite number >= 0 [N m]")
        if lim is not None and "velocity" in lim.attrib:
            _float(lim, "velocity", f"{where}: joint {name!r} limit", 0.0,
                   allowed="a finite number >= 0 [rad/s]")
        _vector(el.find("axis"), "xyz", f"{where}: joint {name!r} axis", "1 0 0",
                nonzero=True)
        dyn = el.find("dynamics")
        for k in ("damping", "friction"):
            if dyn is not None and k in dyn.attrib:
                _float(dyn, k, f"{where}: joint {name!r} dynamics", 0.0,
                       allowed="a finite number >= 0")
        joints.append(JointInfo(name, child, lower, upper, effort))
    if not joints:
        raise JointlabError(f"{where}: no revolute or continuous joint to drive")
    # the link each driven joint moves needs its own mass and inertia
    for j in joints:
        _check_inertial(links[j.child], j.child, where)
    return Description(p, root.attrib.get("name", p.stem), tuple(joints), text)


def add_point_mass(description: Description, mass_kg: float, link: str | None = None
                   ) -> Description:
    """The description with a point mass of ``mass_kg`` [kg] fixed at the frame origin of
    ``link`` (default: the last driven joint's child link), as a link of its own on a fixed
    joint: where ``LimbPlant``'s payload_kg and ``design.lltc.inertia_range`` put a payload,
    and it stays there when joints are welded (``lock_joints``)."""
    check_range("payload_kg", mass_kg, 0.0, 1e3, lo_open=True)
    target = description.joints[-1].child if link is None else link
    root = ET.fromstring(description.text)
    names = {lk.attrib.get("name") for lk in root.findall("link")} | {
        j.attrib.get("name") for j in root.findall("joint")}
    if target not in names:
        raise JointlabError(f"add_point_mass: no link {target!r} in {description.robot}")
    name = "point_mass"
    while name in names or f"{name}_fix" in names:  # a name of its own
        name += "_"
    body = ET.SubElement(root, "link", name=name)
    inertial = ET.SubElement(body, "inertial")
    ET.SubElement(inertial, "origin", xyz="0 0 0", rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=repr(float(mass_kg)))
    ET.SubElement(inertial, "inertia", ixx="1e-9", iyy="1e-9", izz="1e-9", ixy="0", ixz="0",
                  iyz="0")
    fix = ET.SubElement(root, "joint", name=f"{name}_fix", type="fixed")
    ET.SubElement(fix, "parent", link=target)
    ET.SubElement(fix, "child", link=name)
    ET.SubElement(fix, "origin", xyz="0 0 0", rpy="0 0 0")
    return Description(description.path, description.robot, description.joints,
                       ET.tostring(root, encoding="unicode"), description.springs)


def lock_joints(description: Description, theta: dict[str, float]) -> Description:
    """The description with the joints named in ``theta`` welded at those angles [rad]
    (each becomes a fixed joint whose origin holds the rotation about its axis): the limb a
    joint sees when the others are locked."""
    from scipy.spatial.transform import Rotation

    root = ET.fromstring(description.text)
    for el in root.findall("joint"):
        name = el.attrib.get("name", "")
        if name not in theta:
            continue
        axis_el = el.find("axis")
        axis = np.array([float(v) for v in (axis_el.attrib.get("xyz", "1 0 0") if axis_el
                                            is not None else "1 0 0").split()])
        origin = el.find("origin")
        if origin is None:
            origin = ET.SubElement(el, "origin")
        rpy = [float(v) for v in origin.attrib.get("rpy", "0 0 0").split()]
        r = Rotation.from_euler("xyz", rpy) * Rotation.from_rotvec(
            axis / np.linalg.norm(axis) * float(theta[name]))
        origin.set("rpy", " ".join(repr(float(v)) for v in r.as_euler("xyz")))
        el.set("type", "fixed")
        for tag in ("axis", "limit", "dynamics"):
            for sub in el.findall(tag):
                el.remove(sub)
    text = ET.tostring(root, encoding="unicode")
    joints = tuple(j for j in description.joints if j.name not in theta)
    return Description(description.path, description.robot, joints, text,
                       description.springs)
