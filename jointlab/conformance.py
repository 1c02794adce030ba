"""Conformance checks for plants and controllers, in the spirit of Gymnasium's env checker.

``check_plant(name)`` builds a registered plant and drives it with random commands and
external torques from random states; ``check_controller(ctrl)`` steps a controller on random
measurements and references. Each raises ``ConformanceError`` naming the first rule broken:

* outputs (measurements, true state, signals, commands) are finite;
* the same seed and inputs give the same outputs, bit for bit (determinism);
* ``reset`` (plant: to the same state and seed) makes a run repeat exactly;
* units are declared: a plant's ``command_name`` names its unit in brackets, each of its
  ``signals`` has a unit (``jointlab.log.unit_of``), its ``family`` is its registry entry's;
* hydraulic plants (``HydraulicPlant``) give a servo DC gain in (0, 1], a positive K_od that
  cancels their velocity term, ordered stops and a 3-state linear model;
* a controller with explicit state (``ExplicitStateController``) leaves itself unchanged in
  ``update`` and ``step`` is ``update`` with the state held in the object.
"""

from __future__ import annotations

import copy
import math
import re
from typing import Any

import numpy as np

from jointlab.control.base import Controller, ExplicitStateController
from jointlab.errors import JointlabError
from jointlab.log import unit_of
from jointlab.plants import make_plant, plant_spec
from jointlab.plants.base import HydraulicPlant, Plant
from jointlab.signals import JointState, Reference


class ConformanceError(JointlabError):
    """A plant or controller breaks a rule of the interface."""


def _finite(what: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(float(v)):
            raise ConformanceError(f"{what} is not finite: {values}")


def _run_plant(plant: Plant, x0: tuple[float, float], seed: int, u: np.ndarray,
               te: np.ndarray) -> list[tuple]:
    meas = plant.reset(x0[0], x0[1], None, seed=seed)
    out: list[tuple[float, ...]] = [(meas.theta, meas.theta_dot, meas.tau)]
    for k in range(u.size):
        m = plant.step(float(u[k]), float(te[k]))
        s = plant.true_state()
        sig = plant.signals()
        row = (m.theta, m.theta_dot, m.tau, s.theta, s.theta_dot, s.tau, *sig.values())
        _finite(f"{plant.name}: step {k} output", *row)
        out.append(row)
    return out


def check_plant(name: str, n: int = 300, seed: int = 0) -> None:
    """Run the checks above on plant ``name`` (registered, or a model file) with ``n``
    periods of random commands (a fraction of the safety limits' range) and external
    torques [N m]."""
    from jointlab.hw.safety import SafetyLimits

    spec = plant_spec(name)
    a, b = make_plant(name), make_plant(name)
    if a.family != spec.family:
        raise ConformanceError(f"{name}: family {a.family!r}, registered as {spec.family!r}")
    if not re.search(r"\[[^\]]+\]", a.command_name):
        raise ConformanceError(f"{name}: command_name {a.command_name!r} names no [unit]")
    for key in a.signals():
        if not unit_of(key):
            raise ConformanceError(f"{name}: signal {key!r} has no unit (name suffix or "
                                   "jointlab.log.UNITS)")
    rng = np.random.default_rng(seed)
    lim = SafetyLimits.for_plant(a)
    u = rng.uniform(-0.05, 0.05, n) * min(abs(lim.u_min), abs(lim.u_max))
    te = rng.normal(0.0, 5.0, n)
    x0 = (float(rng.uniform(-0.3, 1.0)), float(rng.normal(0.0, 0.2)))
    _finite(f"{name}: gravity torque", a.gravity_torque(x0[0]))
    _finite(f"{name}: safe command", a.safe_command())
    first = _run_plant(a, x0, seed, u, te)
    if _run_plant(b, x0, seed, u, te) != first:
        raise ConformanceError(f"{name}: two plants, the same seed and inputs, differ")
    if _run_plant(a, x0, seed, u, te) != first:
        raise ConformanceError(f"{name}: reset to the same state and seed does not repeat")
    if isinstance(a, HydraulicPlant):
        _check_hydraulic(a)


def _check_hydraulic(p: HydraulicPlant) -> None:
    g = p.torque_servo_dc_gain(90.0)
    if not 0.0 < g <= 1.0:
        raise ConformanceError(f"{p.name}: servo DC gain {g!r} outside (0, 1]")
    k = p.k_od_cancel()
    if not (math.isfinite(k) and k > 0.0):
        raise ConformanceError(f"{p.name}: k_od_cancel {k!r} is not positive")
    lo, hi = p.stops()
    if not lo < hi:
        raise ConformanceError(f"{p.name}: stops ({lo}, {hi}) not ordered")
    if not (math.isfinite(p.valve_ratio) and p.valve_ratio > 0.0):
        raise ConformanceError(f"{p.name}: valve_ratio {p.valve_ratio!r} is not positive")
    sys = p.linearize(0.5)
    A = np.asarray(sys.A)
    if A.shape != (3, 3) or not np.all(np.isfinite(A)) or not np.all(np.isfinite(sys.B)):
        raise ConformanceError(f"{p.name}: linearize gives no finite 3-state model")


def _inputs(rng: np.random.Generator, n: int, joints: int = 0
            ) -> list[tuple[JointState, Reference]]:
    """n random (measurement, reference) pairs: floats, or (joints,) arrays for a limb's
    controller (``joints`` > 0)."""
    if joints == 0:
        return [(JointState(*(float(x) for x in rng.normal(0.0, [0.5, 1.0, 20.0]))),
                 Reference(*(float(x) for x in rng.normal(0.0, [0.5, 1.0, 2.0, 10.0]))))
                for _ in range(n)]
    return [(JointState(*rng.normal(0.0, [[0.5], [1.0], [20.0]], (3, joints))),
             Reference(*rng.normal(0.0, [[0.5], [1.0], [2.0], [10.0]], (4, joints))))
            for _ in range(n)]


def _replay(ctrl: Controller, seq: list) -> list[tuple[Any, Any]]:
    out = []
    for m, r in seq:
        c = ctrl.step(m, r)
        u, td = np.asarray(c.u, float).tolist(), np.asarray(c.tau_des, float).tolist()
        _finite(f"{type(ctrl).__name__}: command", *np.ravel(u), *np.ravel(td))
        out.append((u, td))
    return out


def check_controller(ctrl: Controller, n: int = 300, seed: int = 0) -> None:
    """Run the controller checks above on a copy of ``ctrl`` (the argument is not stepped),
    with ``n`` random measurements and references."""
    seq = _inputs(np.random.default_rng(seed), n, len(getattr(ctrl, "joints", ())))
    a, b = copy.deepcopy(ctrl), copy.deepcopy(ctrl)
    a.reset()
    b.reset()
    first = _replay(a, seq)
    if _replay(b, seq) != first:
        raise ConformanceError(f"{type(ctrl).__name__}: two copies differ on one input")
    a.reset()
    if _replay(a, seq) != first:
        raise ConformanceError(f"{type(ctrl).__name__}: reset does not repeat the run")
    if isinstance(ctrl, ExplicitStateController):
        c = copy.deepcopy(ctrl)
        s = c.initial_state()
        for k, (m, r) in enumerate(seq):
            s1, cmd1 = c.update(s, m, r)
            s2, cmd2 = c.update(s, m, r)
            if (s1, cmd1) != (s2, cmd2):
                raise ConformanceError(f"{type(ctrl).__name__}: update changed the block")
            if (cmd1.u, cmd1.tau_des) != first[k]:
                raise ConformanceError(f"{type(ctrl).__name__}: step is not update's fold "
                                       f"(period {k})")
            s = s1


__all__ = ["ConformanceError", "check_controller", "check_plant"]
