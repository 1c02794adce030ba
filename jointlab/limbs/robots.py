"""Robots a limb experiment runs: the shipped models by name, or any URDF with an actuator map.

``robot=armar6-arm`` / ``robot=sarcos-leg``: the shipped models (``jointlab.limbs.models``:
the URDF and its parameter record with the ``actuators`` map).
``robot=PATH.urdf``: the user's description; ``actuators=PATH.json`` is then required.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

from jointlab.errors import JointlabError
from jointlab.limbs import models
from jointlab.limbs.actuators import Actuator, actuators_of, load_actuator_map
from jointlab.limbs.chain import LimbPlant
from jointlab.limbs.model import ChainModel
from jointlab.limbs.urdf import Description, read_description

#: the shipped robots (``jointlab.limbs.models``)
SHIPPED = tuple(models.MODELS)


@dataclass(frozen=True)
class Robot:
    """A description, its actuators (joint order) and its parameter record (None for a
    user's URDF)."""

    name: str
    description: Description
    actuators: tuple[Actuator, ...]
    record: models.LimbModel | None

    @property
    def joints(self) -> tuple[str, ...]:
        """The driven joints in order."""
        return self.description.joint_names

    def plant(self, **options: Any) -> LimbPlant:
        """The true robot: MuJoCo on the description with the actuators (options:
        ``LimbPlant``'s mass_scale, payload_kg, n_sub, substep_scale)."""
        return LimbPlant(self.description, self.actuators, name=self.name, **options)

    def model(self) -> ChainModel:
        """The controller's model: Pinocchio on the nominal description (one per
        description: its queries keep no state between calls, so cases share it)."""
        return _chain_model(self.description)

    def frame(self, name: str) -> tuple[str, tuple[float, float, float]] | None:
        """A named point of the record (``frames``): (its link, offset [m]); None if none."""
        for f in self.record.frames if self.record is not None else ():
            if f.name == name:
                return f.parent, f.origin_m
        return None


@functools.lru_cache(maxsize=16)
def _chain_model(description: Description) -> ChainModel:
    return ChainModel(description)


def load_robot(robot: str, actuators: str = "") -> Robot:
    """The robot ``robot`` (a shipped name or a .urdf path) with its actuator map
    (``actuators``: a map file; required for a URDF path, optional for a shipped robot)."""
    if robot in models.MODELS:
        rec = models.load_model(robot)
        desc = read_description(rec.urdf_path)
        acts = (load_actuator_map(actuators, desc.joint_names) if actuators else
                actuators_of(rec.actuators, desc.joint_names))
        return Robot(robot, desc, acts, rec)
    if not robot.lower().endswith(".urdf"):
        raise JointlabError(f"robot={robot!r}: expected one of {', '.join(SHIPPED)} or a path "
                            "to a .urdf file")
    desc = read_description(robot)
    if not actuators:
        raise JointlabError(f"robot={robot}: a URDF needs an actuator map: --set "
                            "actuators=PATH.json (joint -> family and parameters; see "
                            "docs/limbs.md)")
    return Robot(desc.robot, desc, load_actuator_map(actuators, desc.joint_names), None)
