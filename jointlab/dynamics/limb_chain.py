"""The true robot's ``rbd.Chain`` of a limb plant, its structure cached per model structure.

A sweep over ``mass_scale`` / ``payload_kg`` builds one plant a variant whose MjModel differs
from the last one only in its masses (``body_mass``, ``body_inertia``, ``body_ipos``) and
the link damping that ``LimbPlant`` sets (``dof_damping``). ``chain_of(m)`` reads the rest
of what ``rbd.chain_from_mujoco`` reads once per distinct structure (the key holds every
such array of the model, byte for byte, and its options: a model that differs in any of
them gets its own full ``chain_from_mujoco``) and recomputes only the masses, centres of
mass, inertias and damping, with ``chain_from_mujoco``'s own operations in its order, so the
chain is the one ``chain_from_mujoco`` gives, bit for bit
(tests/test_limb_batch.py). Each chain gets its own copies of the cached arrays (a job's
arrays are its own to change, as a test of the kernel's divergence check does).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from jointlab.dynamics import rbd
from jointlab.dynamics.rbd_chain import inertia_axes, link_masses

#: the MjModel arrays and scalars that fix a chain's structure (all that
#: ``rbd.chain_from_mujoco`` reads but the masses and the damping)
_ARRAYS = ("jnt_type", "jnt_dofadr", "jnt_qposadr", "jnt_stiffness", "dof_frictionloss",
           "body_gravcomp", "geom_contype", "geom_conaffinity", "body_parentid", "body_quat",
           "body_pos", "body_jntnum", "body_jntadr", "body_iquat", "jnt_axis", "jnt_pos",
           "qpos0", "dof_armature", "jnt_limited", "jnt_range")
_SIZES = ("nq", "nv", "njnt", "nbody", "neq", "ntendon", "nu")
_OPTIONS = ("integrator", "density", "viscosity", "disableflags")
#: the chain's fields read from the cached structure (copied into each chain)
_SHARED = tuple(f for f in rbd.Chain._fields
                if f not in ("mass", "com", "inertia", "damping", "implicit"))
#: most structures kept (a sweep has one; the cache is cleared beyond this)
MAX_STRUCTURES = 32


class _Structure:
    """What a chain's masses need of its structure: the chain (its frame table) and each
    body's inertia axes in its link."""

    def __init__(self, m: mujoco.MjModel, ch: rbd.Chain) -> None:
        self.base = ch
        self.rb = inertia_axes(m, ch.body_rot)
        dis = int(m.opt.disableflags)
        self.no_damper = bool(dis & mujoco.mjtDisableBit.mjDSBL_DAMPER)
        self.no_eulerdamp = bool(dis & mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
        self.same: dict[Any, bool] = {}  # same_kinematics with other chains, by their key


_CACHE: dict[tuple, _Structure] = {}


def structure_key(m: mujoco.MjModel) -> tuple:
    """The key of m's chain structure: its sizes, options and structural arrays' bytes."""
    arrays = [np.ascontiguousarray(getattr(m, a)) for a in _ARRAYS]
    arrays += [m.opt.wind, m.opt.gravity]
    return (tuple(int(getattr(m, s)) for s in _SIZES),
            tuple(float(getattr(m.opt, o)) for o in _OPTIONS),
            b"".join(a.tobytes() for a in arrays), tuple(a.dtype.str for a in arrays))


def _entry(m: mujoco.MjModel) -> tuple[tuple, _Structure]:
    """(key, structure), the structure made by a full ``chain_from_mujoco`` if new."""
    key = structure_key(m)
    s = _CACHE.get(key)
    if s is None:
        if len(_CACHE) >= MAX_STRUCTURES:
            _CACHE.clear()
        s = _CACHE[key] = _Structure(m, rbd.chain_from_mujoco(m))
    return key, s


def chain_of(m: mujoco.MjModel) -> tuple[rbd.Chain, tuple]:
    """``rbd.chain_from_mujoco(m)`` (a JointlabError for what it does not model) and m's
    structure key; the structure read once per key, the masses [kg], centres of mass [m],
    inertias [kg m^2] and damping [N m s/rad] from m each call."""
    key, s = _entry(m)
    n = m.njnt
    # chain_from_mujoco's own function (bit for bit the same chain)
    mass, com, inertia = link_masses(m, s.base.body_link, s.base.body_pos, s.base.body_rot,
                                     s.rb)
    damping = np.zeros(n) if s.no_damper else m.dof_damping.copy()
    implicit = np.zeros(n) if s.no_eulerdamp else damping.copy()
    own = {f: getattr(s.base, f).copy() for f in _SHARED}  # a job's arrays are its own
    return s.base._replace(mass=mass, com=com, inertia=inertia, damping=damping,
                           implicit=implicit, **own), key


def same_kinematics(a: rbd.Chain, key_a: tuple, b: rbd.Chain, key_b: Any) -> bool:
    """``rbd.same_kinematics(a, b)``, kept per pair of keys (a's structure key from
    ``chain_of``; b's any key that fixes b's kinematics, e.g. its description's text)."""
    s = _CACHE.get(key_a)
    if s is None:
        return rbd.same_kinematics(a, b)
    same = s.same.get(key_b)
    if same is None:
        same = s.same[key_b] = rbd.same_kinematics(a, b)
    return same
