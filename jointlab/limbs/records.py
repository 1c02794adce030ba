"""The shipped limb models' files: ``limbs.models.derive``'s records with the arm's LLTC gains
designed on the plant, written next to the records' module.

``python -m jointlab.limbs.records`` rewrites ``armar6_arm.{urdf,json}`` and
``sarcos_leg.{urdf,json}`` in ``jointlab/limbs/models/``; ``--check`` only compares (a test
does the same). The gains need the limb plant (a joint alone on the arm's compliant mounting
is the limb plant's linearisation, ``oscillation.mounted_joint_matrices``), so they are
designed here, above the plant, and not in the records' module the plant reads.

Each electric joint's design conditions (``design.lltc``): the joint alone on a rigid base at
both ends of its link inertia M_ii over random configurations inside the limits, with and
without the payload (``design.lltc.inertia_range``), and the joint alone on ARMAR-6's
compliant mounting (``oscillation.ARMAR6_MOUNT``, a labelled estimate) at the arm's start pose
``ARM_START_RAD`` with and without the payload, and at the mounted poses the design adds:
friction removed, the sensing delay in. The mount's share of the inertia moves with the pose,
so the gains are checked on ``CHECK_POSES`` random configurations with both payloads; while
one of them has a constraint index above 1 + ``ADD_TOL``, the worst is added to the
conditions and the joint designed again (a cutting-plane loop, at most ``MAX_ADDED``). The
conditions it ends with are written in the record (the lltc entry's ``mount_conditions``), so
the derivation check (``check_lltc``) rebuilds the same problem on any machine and checks the
gains to ``check_design``'s tolerances, and the check poses to ``ADD_TOL``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from jointlab.design.lltc import (
    DM_MIN_PERIODS,
    GM_MIN_DB,
    PAYLOAD_KG,
    PM_MIN_DEG,
    Problem,
    check_design,
    configurations,
    constraint_index,
    design,
    inertia_range,
    limb_problem,
)
from jointlab.errors import JointlabError
from jointlab.files import write_text
from jointlab.limbs import oscillation as osc
from jointlab.limbs.actuators import ElectricActuator, actuators_of
from jointlab.limbs.models import (
    MOUNT_CONDITIONS,
    electric_params,
    mount_conditions,
    parse_actuator_map,
)
from jointlab.limbs.models.derive import HERE, arm_record, leg_record
from jointlab.limbs.models.urdf_text import to_urdf
from jointlab.limbs.urdf import parse_description

#: the arm's start pose [rad] (the limb experiments' default, ``experiments.limbs``): upper
#: arm forward and out, elbow bent, inside every limit after a 1 rad move; the mounting's
#: design pose
ARM_START_RAD = (0.0, 0.4, 0.3, 0.0, 1.0, 0.0, 0.0, 0.0)


#: the mounted check: random configurations (``design.lltc.configurations``, seed
#: ``CHECK_SEED``), each with both payloads; a pose is added while its constraint index
#: exceeds 1 + ADD_TOL, at most MAX_ADDED per joint
CHECK_POSES, CHECK_SEED = 24, 1
ADD_TOL = 1e-3
MAX_ADDED = 8

Condition = tuple[tuple[float, ...], float]  # (theta [rad], payload [kg])


class _Arm:
    """A record's limb as the design needs it: description, actuators, parameters, inertia
    ranges, electric joints, and each mounted condition's plant matrices once made."""

    def __init__(self, rec: dict, urdf_text: str) -> None:
        self.names = tuple(j["name"] for j in rec["joints"])
        self.specs = parse_actuator_map(rec["actuators"], self.names)
        self.acts = actuators_of(self.specs, self.names)
        self.desc = parse_description(urdf_text, HERE / rec["urdf"], rec["urdf"])
        self.ranges = inertia_range(urdf_text)
        self.text = urdf_text
        self.electric = [i for i, a in enumerate(self.acts) if isinstance(a, ElectricActuator)]
        self._mats: dict = {}
        self._damping: dict = {}  # mount -> its damping [N m s/rad] at the start pose

    def matrices(self, i: int, cond: Condition, mount: osc.Mount
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Joint i alone on ``mount`` at the condition (theta [rad], payload [kg])."""
        key = (i, cond, mount)
        if key not in self._mats:
            if mount not in self._damping:
                self._damping[mount] = osc.mount_damping(self.desc, mount,
                                                         np.asarray(ARM_START_RAD))
            self._mats[key] = osc.mounted_joint_matrices(
                self.desc, self.acts, i, np.asarray(cond[0], float), mount, cond[1],
                damping_nms_per_rad=self._damping[mount])
        return self._mats[key]

    def problem(self, i: int, conds: list[Condition],
                mount: osc.Mount | None = osc.ARMAR6_MOUNT) -> Problem:
        extra = () if mount is None else tuple(self.matrices(i, c, mount) for c in conds)
        return limb_problem(electric_params(self.specs[self.names[i]]), self.ranges[i], extra)

    def pose_problem(self, i: int, cond: Condition) -> Problem:
        """Joint i alone on the mounting at ``cond``, without the rigid-base conditions."""
        return Problem(electric_params(self.specs[self.names[i]]), (), (),
                       extra=(self.matrices(i, cond, osc.ARMAR6_MOUNT),))

    def checks(self) -> list[Condition]:
        return [(tuple(float(v) for v in q), float(m))
                for q in configurations(self.text, CHECK_POSES, CHECK_SEED) for m in PAYLOAD_KG]


def start_conditions() -> list[Condition]:
    """The mounted conditions every joint starts with: the start pose, each payload."""
    return [(tuple(ARM_START_RAD), float(m)) for m in PAYLOAD_KG]


def _worst_check(arm: _Arm, i: int, gains: tuple[float, float, float],
                 done: list[Condition]) -> tuple[float, Condition | None]:
    """The largest constraint index of ``gains`` over the check poses not in ``done`` (each
    pose's own: the rigid-base conditions are the design's)."""
    worst, at = -math.inf, None
    for c in arm.checks():
        if c in done:
            continue
        v = constraint_index(arm.pose_problem(i, c), *gains)
        if v > worst:
            worst, at = v, c
    return worst, at


def design_joint(arm: _Arm, i: int) -> tuple[tuple[float, float, float], list[Condition]]:
    """Joint i's gains (kp, ki, kdt) and the mounted conditions they were designed on (the
    cutting-plane loop of the module docstring)."""
    conds = start_conditions()
    for _ in range(MAX_ADDED + 1):
        d = design(arm.problem(i, conds))
        gains = (d.kp, d.ki, d.kdt)
        worst, at = _worst_check(arm, i, gains, conds)
        if at is None or worst <= 1.0 + ADD_TOL:
            return gains, conds
        if len(conds) - len(start_conditions()) >= MAX_ADDED:
            break
        conds = [*conds, at]
    raise JointlabError(f"{arm.names[i]}: after {MAX_ADDED} added mounted poses a check pose "
                        f"still has a constraint index of {worst:.4f} > 1 + {ADD_TOL:g}")


def joint_problems(rec: dict, urdf_text: str, mount: osc.Mount | None = osc.ARMAR6_MOUNT
                   ) -> dict[str, Problem]:
    """{joint: its LLTC design problem} for the record's electric joints: the rigid base over
    its inertia range and, unless ``mount`` is None, alone on ``mount`` at the record's
    ``mount_conditions`` (none recorded: ``start_conditions``)."""
    arm = _Arm(rec, urdf_text)
    return {arm.names[i]: arm.problem(
        i, mount_conditions(rec["actuators"][arm.names[i]]) or start_conditions(), mount)
        for i in arm.electric}


def with_lltc(rec: dict, urdf_text: str,
              gains: dict[str, tuple[float, float, float]] | None = None,
              conditions: dict[str, list[Condition]] | None = None) -> dict:
    """The record with each electric joint's own LLTC gains and their mounted conditions,
    designed by ``design_joint``. ``gains`` and ``conditions``: {joint: ...} to write
    instead of designing them (``check_lltc`` checks those against the design to its
    stated tolerances)."""
    arm = _Arm(rec, urdf_text)
    m = osc.ARMAR6_MOUNT
    acts = {}
    for i, name in enumerate(arm.names):
        entry = dict(rec["actuators"][name])
        if i in arm.electric:
            if gains is None:
                (kp, ki, kdt), conds = design_joint(arm, i)
            else:
                (kp, ki, kdt), conds = gains[name], (conditions or {})[name]
            lo, hi = arm.ranges[i]
            entry["lltc"] = {
                "kp_a_per_nm": float(kp), "ki_a_per_nms": float(ki),
                "kdt_as_per_nm": float(kdt),
                "source": f"designed by jointlab.design.lltc through jointlab.limbs.records (the "
                          f"largest ki with max |S| <= 1.8, max |T| <= 1.25 and the delay "
                          f"small-gain index <= 1 for 2.5 periods; required GM >= "
                          f"{GM_MIN_DB:g} dB, PM >= {PM_MIN_DEG:g} deg, delay margin >= "
                          f"{DM_MIN_PERIODS:g} periods): the joint alone with link inertia "
                          f"{lo:.4g} .. {hi:.4g} kg m^2 (payload {PAYLOAD_KG[0]:g} .. "
                          f"{PAYLOAD_KG[1]:g} kg) on a rigid base, and alone on the compliant "
                          f"mounting ({m.stiffness_nm_per_rad:g} N m/rad, {m.inertia_kgm2:g} "
                          f"kg m^2, {m.damping_ratio:g} of critical; an estimate) at the "
                          f"mount_conditions (the start pose, then the worst of "
                          f"{CHECK_POSES} random poses while one is over the constraints); "
                          f"Coulomb friction removed, the one-period sensing delay in; "
                          f"margins: docs/limbs.md",
                MOUNT_CONDITIONS: [{"theta_rad": [float(v) for v in q], "payload_kg": float(w)}
                                   for q, w in conds]}
        acts[name] = entry
    return {**rec, "actuators": acts}


def _committed() -> dict:
    return json.loads((HERE / "armar6_arm.json").read_text(encoding="utf-8"))


def committed_lltc() -> dict[str, tuple[float, float, float]]:
    """The LLTC gains of the committed arm record: {joint: (kp, ki, kdt)}."""
    return {n: (e["lltc"]["kp_a_per_nm"], e["lltc"]["ki_a_per_nms"], e["lltc"]["kdt_as_per_nm"])
            for n, e in _committed()["actuators"].items() if "lltc" in e}


def committed_conditions() -> dict[str, list[Condition]]:
    """The mounted design conditions of the committed arm record: {joint: [(theta, m)]}."""
    return {n: mount_conditions(e) for n, e in _committed()["actuators"].items()
            if "lltc" in e}


def committed_problems() -> dict[str, Problem]:
    """``joint_problems`` of the committed arm record (its recorded mounted conditions)."""
    return joint_problems(_committed(), to_urdf(arm_record()))


def check_lltc(gains: dict[str, tuple[float, float, float]] | None = None,
               conditions: dict[str, list[Condition]] | None = None) -> list[str]:
    """What is wrong with the arm's LLTC gains and mounted conditions (default: the
    committed ones) as the design's answer, per joint: ``design.lltc.check_design`` on the
    conditions (the margins, the constraint at its bound, no better neighbouring shape),
    the start conditions among them, and every check pose within 1 + ``ADD_TOL``; empty:
    they are the derivation on this machine."""
    gains = committed_lltc() if gains is None else gains
    conditions = committed_conditions() if conditions is None else conditions
    rec = arm_record()
    arm = _Arm(rec, to_urdf(rec))
    out = []
    for i in arm.electric:
        name = arm.names[i]
        conds = conditions[name]
        if conds[:len(start_conditions())] != start_conditions():
            out.append(f"{name}: the mounted conditions do not start with the start pose")
        out += [f"{name}: {m}" for m in check_design(arm.problem(i, conds), *gains[name])]
        worst, at = _worst_check(arm, i, gains[name], conds)
        if worst > 1.0 + ADD_TOL:
            out.append(f"{name}: the check pose {at} has a constraint index {worst:.4f} > 1 + "
                       f"{ADD_TOL:g}")
    return out


def outputs(lltc: dict[str, tuple[float, float, float]] | None = None,
            conditions: dict[str, list[Condition]] | None = None) -> dict[str, str]:
    """File name -> text of every shipped model file (``lltc``, ``conditions``: the arm's
    LLTC gains and mounted conditions to write instead of designing them, see
    ``with_lltc``)."""
    files = {}
    arm = arm_record()
    for rec in (with_lltc(arm, to_urdf(arm), lltc, conditions), leg_record()):
        files[rec["urdf"]] = to_urdf(rec)
        files[rec["urdf"].replace(".urdf", ".json")] = json.dumps(rec, indent=1) + "\n"
    return files


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only compare, write nothing")
    args = ap.parse_args(argv)
    if args.check:  # the committed LLTC gains checked to the design's tolerances
        stale = [n for n, t in outputs(committed_lltc(), committed_conditions()).items()
                 if not (HERE / n).exists() or (HERE / n).read_text(encoding="utf-8") != t]
        wrong = check_lltc()
        print("stale: " + ", ".join(stale + wrong) if stale or wrong else "up to date")
        return 1 if stale or wrong else 0
    files = outputs()
    for name, text in files.items():
        write_text(HERE / name, text)
    print(f"wrote {len(files)} files")
    return 0


if __name__ == "__main__":
    sys.exit(main())
