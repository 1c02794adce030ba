"""A limb's description compiled by MuJoCo (``jointlab.limbs.chain.LimbPlant``'s links):
``compile_mujoco`` (a fresh copy of a compile cached per text, ``cached_compile``, with the
project's compiler options and a small arena, ``ARENA``) and the per-thread MjData of the
rigid-body queries (``scratch_data``; ``QUERY``: per thread, the compiles the plants' model
queries use).
"""

from __future__ import annotations

import copy
import functools
import re
import threading

import mujoco

from jointlab.errors import JointlabError
from jointlab.limbs.urdf import Description

#: MuJoCo compiler options for a URDF: keep every link a body (contact points on links
#: welded by fixed joints), no visuals, inertias as given
_COMPILER = ('<mujoco><compiler discardvisual="true" fusestatic="false" '
             'balanceinertia="false" strippath="true"/></mujoco>')


def compile_mujoco(description: Description) -> mujoco.MjModel:
    """The description compiled by MuJoCo (errors as one line naming the file). A URDF
    without its own ``<mujoco>`` block gets ``_COMPILER``'s options. A fresh copy each call
    (the compile is cached per text: a sweep builds one plant per variant)."""
    return copy.copy(cached_compile(description.robot, description.text, description.springs))


#: MuJoCo's arena for a limb's MjData, unless its URDF sizes it: with MuJoCo's default (13.6
#: MB for the arm) a sweep chunk of 256 arm plants held ~3.5 GB; a limb with its joint limits
#: needs a few kB (the arm driven past every limit at once: tests/test_limbs.py)
ARENA = "1M"


@functools.lru_cache(maxsize=16)
def cached_compile(robot: str, text: str, springs: tuple[tuple[str, float], ...] = ()
              ) -> mujoco.MjModel:
    if "<mujoco" not in text:
        text = re.sub(r"(<robot\b[^>]*>)", r"\1" + _COMPILER, text, count=1)
    if "<size" not in text:  # into the (first) <mujoco> block
        text = re.sub(r"(<mujoco\b[^>]*>)", r'\1<size memory="' + ARENA + '"/>', text,
                      count=1)
    try:
        m = mujoco.MjModel.from_xml_string(text)
    except ValueError as e:
        msg = " ".join(str(e).split())
        raise JointlabError(f"MuJoCo cannot compile {robot}: {msg}") from None
    for name, k in springs:  # passive joints: MuJoCo's spring about qpos0 (URDF has none)
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise JointlabError(f"{robot}: no joint {name!r} for a spring")
        m.jnt_stiffness[j] = float(k)
    return m


_SCRATCH = threading.local()
#: per thread and description: a copy of the compile and the plant whose masses it holds
QUERY = threading.local()


def scratch_data(description: Description, m: mujoco.MjModel) -> mujoco.MjData:
    """The MjData of the rigid-body queries for the plants of one description, one per
    thread (allocating MuJoCo's arena, 13 MB for the arm, cost a sweep 0.45 ms a plant). A
    copy of one compile has that compile's sizes whatever its masses; each query sets every
    input it reads (qpos, qvel) and copies its result out, so plants can share it."""
    cache = _SCRATCH.__dict__.setdefault("data", {})
    key = (description.robot, description.text)
    d = cache.get(key)
    if d is None:
        if len(cache) >= 16:
            cache.clear()
        d = cache[key] = mujoco.MjData(m)
    return d
