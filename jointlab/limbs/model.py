"""The controller's own model of a limb: Pinocchio on the nominal description.

It is never the plant: the plant is MuJoCo on the true robot (``jointlab.limbs.chain``), whose
masses may differ (``mass_scale``, a payload). What the controller computes from this model,
g(q), M(q) q_ddot, J(q)^T F, is what a controller on the robot would compute from its URDF.
Joint vectors follow the description's driven joints in file order (rad, rad/s, N m).
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
import pinocchio as pin

from jointlab.errors import JointlabError
from jointlab.limbs.urdf import Description


class ChainModel:
    """Rigid-body model of a description (Pinocchio), joint vectors in its joint order."""

    def __init__(self, description: Description) -> None:
        self.description = description
        self.model = pin.buildModelFromXML(description.text)
        self.data = self.model.createData()
        ids = []
        for name in description.joint_names:
            if not self.model.existJointName(name):
                raise JointlabError(f"Pinocchio's model of {description.robot} has no joint "
                                    f"{name!r}")
            ids.append(self.model.getJointId(name))
        joints = [self.model.joints[i] for i in ids]
        self._iq = np.array([j.idx_q for j in joints])
        self._iv = np.array([j.idx_v for j in joints])
        self._nq2 = np.array([j.nq == 2 for j in joints])  # continuous: (cos, sin)
        self._any_nq2 = bool(self._nq2.any())
        if self.model.nv != len(ids):
            raise JointlabError(f"{description.robot}: Pinocchio counts {self.model.nv} "
                                f"degrees of freedom, the description {len(ids)} driven joints")

    def __repr__(self) -> str:
        return f"ChainModel({self.description.robot!r}, joints={self.description.joint_names})"

    @property
    def n_joints(self) -> int:
        """Number of driven joints."""
        return len(self._iv)

    def _q(self, theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=float)
        q = np.zeros(self.model.nq)
        if not self._any_nq2:  # revolute joints only: q is theta
            q[self._iq] = theta
            return q
        q[self._iq] = np.where(self._nq2, np.cos(theta), theta)
        if self._nq2.any():
            q[self._iq[self._nq2] + 1] = np.sin(theta[self._nq2])
        return q

    def _v(self, x: np.ndarray) -> np.ndarray:
        v = np.zeros(self.model.nv)
        v[self._iv] = x
        return v

    def gravity(self, theta: np.ndarray) -> np.ndarray:
        """g(q): the joint torques that hold the limb still at theta [N m]."""
        return np.asarray(pin.computeGeneralizedGravity(self.model, self.data,
                                                        self._q(theta)))[self._iv]

    def mass_matrix(self, theta: np.ndarray) -> np.ndarray:
        """M(q) [kg m^2] (symmetric, joint order)."""
        M = pin.crba(self.model, self.data, self._q(theta))
        M = np.triu(M) + np.triu(M, 1).T
        return np.asarray(M)[np.ix_(self._iv, self._iv)]

    def inverse_dynamics(self, theta: np.ndarray, theta_dot: np.ndarray,
                         theta_ddot: np.ndarray) -> np.ndarray:
        """M(q) q_ddot + C(q, q_dot) q_dot + g(q) [N m] (RNEA)."""
        return np.asarray(pin.rnea(self.model, self.data, self._q(theta), self._v(theta_dot),
                                   self._v(theta_ddot)))[self._iv]

    def forward_dynamics(self, theta: np.ndarray, theta_dot: np.ndarray,
                         tau: np.ndarray) -> np.ndarray:
        """q_ddot [rad/s^2] under the joint torques tau [N m] (ABA)."""
        return np.asarray(pin.aba(self.model, self.data, self._q(theta), self._v(theta_dot),
                                  self._v(tau)))[self._iv]

    @cached_property
    def _frames(self) -> dict[str, int]:
        return {f.name: i for i, f in enumerate(self.model.frames)
                if f.type == pin.FrameType.BODY}

    def _frame(self, link: str) -> int:
        try:
            return self._frames[link]
        except KeyError:
            raise JointlabError(f"{self.description.robot} has no link {link!r}; links: "
                                f"{', '.join(self._frames)}") from None

    def joint_com(self, joint: str) -> np.ndarray:
        """Centre of mass [m] of what ``joint`` carries directly (its child link and the
        links welded to it), in the child link's frame."""
        return np.asarray(self.model.inertias[self.model.getJointId(joint)].lever).copy()

    def point(self, link: str, offset: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """World position [m] of the point ``offset`` [m] in ``link``'s frame at theta."""
        fid = self._frame(link)
        pin.framesForwardKinematics(self.model, self.data, self._q(theta))
        oMf = self.data.oMf[fid]
        return np.asarray(oMf.rotation @ np.asarray(offset, float) + oMf.translation)

    def jacobian(self, link: str, offset: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """The 3 x n linear Jacobian [m/rad] of that point, world axes (d point / d theta):
        the first three rows of ``wrench_jacobian``."""
        return self.wrench_jacobian(link, offset, theta)[:3]

    def wrench_jacobian(self, link: str, offset: np.ndarray, theta: np.ndarray
                        ) -> np.ndarray:
        """The 6 x n Jacobian of that point, world axes: rows 0-2 its linear velocity
        [m/rad] (``jacobian``), rows 3-5 the link's angular velocity [rad/rad]. A wrench
        w = (F [N], M [N m] about the point) on the link gives the joint torques J^T w."""
        fid = self._frame(link)
        q = self._q(theta)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.framesForwardKinematics(self.model, self.data, q)
        J = np.asarray(pin.getFrameJacobian(self.model, self.data, fid,
                                            pin.LOCAL_WORLD_ALIGNED)).reshape(6, self.model.nv)
        r = self.data.oMf[fid].rotation @ np.asarray(offset, float)
        out = np.vstack([J[:3] - pin.skew(r) @ J[3:], J[3:]])
        return np.asarray(out)[:, self._iv]
