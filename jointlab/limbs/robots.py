"""Robots a limb experiment runs: the shipped models by name, or any URDF with an actuator map.

``robot=armar6-arm`` / ``robot=sarcos-leg``: ``models/<name>.urdf`` and its parameter record
``models/<name>.json`` (link values with their sources, and the ``actuators`` map).
``robot=PATH.urdf``: the user's description; ``actuators=PATH.json`` is then required.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from jointlab.errors import JointlabError
from jointlab.limbs.actuators import Actuator, actuator_map, load_actuator_map, read_json
from jointlab.limbs.chain import LimbPlant
from jointlab.limbs.model import LimbModel
from jointlab.limbs.urdf import Description, read_description

MODELS = Path(__file__).parent / "models"
#: shipped robots: name -> file stem in ``models/``
SHIPPED = {"armar6-arm": "armar6_arm", "sarcos-leg": "sarcos_leg"}


@dataclass(frozen=True)
class Robot:
    """A description, its actuators (joint order) and its parameter record (may be empty)."""

    name: str
    description: Description
    actuators: tuple[Actuator, ...]
    record: dict

    @property
    def joints(self) -> tuple[str, ...]:
        """The driven joints in order."""
        return self.description.joint_names

    def plant(self, **options: Any) -> LimbPlant:
        """The true robot: MuJoCo on the description with the actuators (options:
        ``LimbPlant``'s mass_scale, payload_kg, n_sub)."""
        return LimbPlant(self.description, self.actuators, name=self.name, **options)

    def model(self) -> LimbModel:
        """The controller's model: Pinocchio on the nominal description."""
        return LimbModel(self.description)


def load_robot(robot: str, actuators: str = "") -> Robot:
    """The robot ``robot`` (a shipped name or a .urdf path) with its actuator map
    (``actuators``: a map file; required for a URDF path, optional for a shipped robot)."""
    if robot in SHIPPED:
        stem = MODELS / SHIPPED[robot]
        desc = read_description(stem.with_suffix(".urdf"))
        record = read_json(stem.with_suffix(".json"), "parameter record")
        if not isinstance(record, dict):
            raise JointlabError(f"parameter record of {robot} must be a JSON object")
        acts = (load_actuator_map(actuators, desc.joint_names) if actuators else
                actuator_map(record, desc.joint_names, f"parameter record of {robot}"))
        return Robot(robot, desc, acts, record)
    if not robot.lower().endswith(".urdf"):
        raise JointlabError(f"robot={robot!r}: expected one of {', '.join(SHIPPED)} or a path "
                            "to a .urdf file")
    desc = read_description(robot)
    if not actuators:
        raise JointlabError(f"robot={robot}: a URDF needs an actuator map: --set "
                            "actuators=PATH.json (joint -> family and parameters; see "
                            "docs/limbs.md)")
    return Robot(desc.robot, desc, load_actuator_map(actuators, desc.joint_names), {})
