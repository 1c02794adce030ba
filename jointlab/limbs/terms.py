"""What a limb's per-joint laws read of the whole limb: chain terms and their elements.

``ChainTerm`` is a vector torque law over the limb (``jointlab.limbs.control`` has the chain
gravity and feed-forwards); ``JointTerm(term, j)`` is its element j as one joint's torque law;
``joint_references`` splits a limb's reference into per-joint floats. Both the per-joint
path (``jointlab.limbs.control``) and the joint-array path (``jointlab.limbs.vector``) use them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jointlab.signals import JointState, Reference


class ChainTerm:
    """A vector torque law over the limb: ``update(meas, ref)`` computes it (joint axis
    first) once a period; ``value`` holds the last result [N m]."""

    value: np.ndarray

    def update(self, meas: JointState, ref: Reference) -> None:
        raise NotImplementedError


@dataclass(frozen=True)
class JointTerm:
    """Element ``joint`` of a chain term, as one joint's torque law [N m]."""

    term: ChainTerm
    joint: int

    def torque(self, meas: JointState, ref: Reference) -> float:
        return float(self.term.value[self.joint])


def joint_references(ref: Reference, n: int) -> list[list[float]]:
    """theta, theta_dot, theta_ddot, tau_ff of ``ref`` as n floats each (scalars broadcast)."""
    return [x.tolist() if isinstance(x, np.ndarray) and x.shape == (n,) else
            np.broadcast_to(np.asarray(x, float), (n,)).tolist()
            for x in (ref.theta, ref.theta_dot, ref.theta_ddot, ref.tau_ff)]
