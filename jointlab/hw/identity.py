"""What a joint is, as the handshake tells it: family, command unit, joints, model.

A controller built for one joint must never drive another: valve commands of +-50,000
controller units sent into an input that takes motor current in A, or N m sent to hydraulic
valves. The joint server's ``CHALLENGE`` / ``LCHALLENGE`` (``jointlab.hw.protocol``)
therefore carries a ``JointIdentity``:

* ``digest``: SHA-256 (first 16 bytes) of the joint's family, command unit, joint names and
  per-joint families (a limb: ``electric`` / ``hydraulic`` / ``ideal`` per joint, with their
  command units);
* ``model``: SHA-256 (first 16 bytes) of the simulated model's dynamics (its parameter record
  without its sensors, noise and seeds; a limb: its URDF text and actuator records); all
  zeros where the joint server has no model (a robot's own joint server). A different model
  of the same joint is told (a note in the log and on stderr), not refused: a controller
  built on an identified model (``--set plant=model.json``) meets the joint's own dynamics,
  as it does on the robot;
* ``label``: a short text (``name: family, command``) for the one-line refusal.

The client (``UdpDriver``) compares the offer with the identity of the plant its run was
built for (``identity_of``) before it sends ``RESET`` / ``ARM``; another joint is one
JointlabError line naming both, and the joint is never armed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from jointlab.errors import JointlabError

#: bytes of each digest in the packet
DIGEST_BYTES = 16
#: bytes of the label in the packet (UTF-8, NUL padded, cut at a character boundary)
LABEL_BYTES = 96
NO_MODEL = bytes(DIGEST_BYTES)
#: a limb joint's command by its actuator family
LIMB_COMMANDS = {"electric": "motor current set point [A]",
                 "hydraulic": "valve command [controller units]",
                 "ideal": "joint torque [N m]"}
#: parameter-record fields left out of the model digest: the sensors are not the dynamics
#: (a run may read the same joint through ideal or realistic sensors)
_SKIP = ("sensing", "noise", "seed")


@dataclass(frozen=True)
class JointIdentity:
    """What a joint is: its name (for messages), family, command unit, joint names, their
    families (one per joint) and the model digest (``NO_MODEL``: unknown)."""

    name: str
    family: str
    command: str
    joints: tuple[str, ...]
    families: tuple[str, ...]
    model: bytes = NO_MODEL

    @property
    def digest(self) -> bytes:
        """The digest of everything but the model and the name."""
        doc = json.dumps([self.family, self.command, list(self.joints), list(self.families)])
        return hashlib.sha256(doc.encode()).digest()[:DIGEST_BYTES]

    @property
    def label(self) -> str:
        """``name: family, command`` (a limb: its joints and their families)."""
        if self.family == "limb":
            per = ", ".join(f"{j} {f}" for j, f in zip(self.joints, self.families, strict=True))
            return f"{self.name}: limb of {len(self.joints)} joints ({per})"
        return f"{self.name}: {self.family}, {self.command}"

    def packed(self) -> tuple[bytes, bytes, bytes]:
        """(digest, model digest, label bytes) for the CHALLENGE payload."""
        return self.digest, self.model, pack_label(self.label)


def pack_label(text: str) -> bytes:
    """``text`` as at most ``LABEL_BYTES`` UTF-8 bytes, cut at a character boundary."""
    raw = text.encode("utf-8")[:LABEL_BYTES]
    return raw.decode("utf-8", "ignore").encode("utf-8")


def unpack_label(raw: bytes) -> str:
    """A label read from a packet (NUL padding removed; undecodable bytes replaced)."""
    return raw.rstrip(b"\0").decode("utf-8", "replace")


def _canon(x: Any) -> Any:
    """A JSON-able, deterministic form of a parameter record (floats as their repr)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _canon(getattr(x, f.name)) for f in dataclasses.fields(x)
                if not any(s in f.name for s in _SKIP)}
    if isinstance(x, np.ndarray):
        return _canon(x.tolist())
    if isinstance(x, (bool, int, str)) or x is None:
        return x
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return repr(v) if math.isfinite(v) else str(v)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, dict):
        return {str(k): _canon(v) for k, v in sorted(x.items(), key=lambda kv: str(kv[0]))}
    if isinstance(x, (list, tuple)):
        return [_canon(v) for v in x]
    return type(x).__name__  # (an object with no record: its kind only)


def model_digest(record: Any) -> bytes:
    """SHA-256 (first ``DIGEST_BYTES``) of a model's canonical form."""
    doc = json.dumps(_canon(record), sort_keys=True)
    return hashlib.sha256(doc.encode()).digest()[:DIGEST_BYTES]


def identity_of(plant: Any) -> JointIdentity:
    """The identity of a registered plant or a limb plant (``jointlab.limbs``)."""
    if getattr(plant, "family", "") == "limb":
        joints = tuple(plant.joints)
        fams = tuple(str(getattr(a, "family", "?")) for a in plant.actuators)
        desc = getattr(plant, "description", None)
        record = {"urdf": getattr(desc, "text", None), "actuators": list(plant.actuators),
                  "dt": float(plant.dt)}
        return JointIdentity(str(plant.name), "limb", "per joint: " + ", ".join(
            LIMB_COMMANDS.get(f, f) for f in fams), joints, fams, model_digest(record))
    from jointlab.log.ros2 import joint_names

    fam = str(getattr(plant, "family", "generic"))
    names = joint_names(plant)
    record = {"kind": type(plant).__name__, "dt": float(plant.dt),
              "params": getattr(plant, "params", None)}
    return JointIdentity(str(plant.name), fam, str(plant.command_name), names,
                         (fam,) * len(names), model_digest(record))


def check_offer(expected: JointIdentity, digest: bytes, model: bytes, label: bytes,
                where: str) -> str | None:
    """Raise a one-line JointlabError if the joint at ``where`` is another joint than
    ``expected`` (another family, command unit, joint names or per-joint families). A joint
    of the same kind whose model differs (both model digests known) is not refused: that is
    what a controller built on an identified model meets on its robot; the returned note
    says so (None: the same model, or one side knows none)."""
    theirs = unpack_label(label)
    if digest != expected.digest:
        raise JointlabError(f"the joint at {where} is {theirs}; this run was built for "
                            f"{expected.label}: refusing to drive it (family, command unit "
                            f"or joints differ)")
    if model != NO_MODEL and expected.model != NO_MODEL and model != expected.model:
        return (f"note: the joint at {where} ({theirs}) simulates another model than this "
                f"run's {expected.name} (model digest {model.hex()[:12]} vs "
                f"{expected.model.hex()[:12]}): the controller meets a joint it was not "
                f"built on, as on a robot")
    return None


__all__ = ["JointIdentity", "NO_MODEL", "check_offer", "identity_of", "model_digest"]
