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
``ARM_START_RAD``, with and without the payload; friction removed, the sensing delay in.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from jointlab.design.lltc import (
    DM_MIN_PERIODS,
    GM_MIN_DB,
    PAYLOAD_KG,
    PM_MIN_DEG,
    Problem,
    check_design,
    design,
    inertia_range,
    limb_problem,
)
from jointlab.files import write_text
from jointlab.limbs import oscillation as osc
from jointlab.limbs.actuators import ElectricActuator, actuators_of
from jointlab.limbs.models import electric_params, parse_actuator_map
from jointlab.limbs.models.derive import HERE, arm_record, leg_record
from jointlab.limbs.models.urdf_text import to_urdf
from jointlab.limbs.urdf import parse_description

#: the arm's start pose [rad] (the limb experiments' default, ``experiments.limbs``): upper
#: arm forward and out, elbow bent, inside every limit after a 1 rad move; the mounting's
#: design pose
ARM_START_RAD = (0.0, 0.4, 0.3, 0.0, 1.0, 0.0, 0.0, 0.0)


def joint_problems(rec: dict, urdf_text: str, mount: osc.Mount | None = osc.ARMAR6_MOUNT,
                   pose_rad: tuple[float, ...] = ARM_START_RAD) -> dict[str, Problem]:
    """{joint: its LLTC design problem} for the record's electric joints: the rigid base over
    its inertia range (``limb_problem``) and, unless ``mount`` is None, alone on ``mount`` at
    ``pose_rad`` [rad] with each payload of ``PAYLOAD_KG`` [kg]."""
    names = tuple(j["name"] for j in rec["joints"])
    specs = parse_actuator_map(rec["actuators"], names)
    acts = actuators_of(specs, names)
    desc = parse_description(urdf_text, HERE / rec["urdf"], rec["urdf"])
    q0 = np.asarray(pose_rad, float)
    out = {}
    for i, (name, rng) in enumerate(zip(names, inertia_range(urdf_text), strict=True)):
        a = acts[i]
        if not isinstance(a, ElectricActuator):
            continue
        extra = () if mount is None else tuple(
            osc.mounted_joint_matrices(desc, acts, i, q0, mount, m) for m in PAYLOAD_KG)
        out[name] = limb_problem(electric_params(specs[name]), rng, extra)
    return out


def with_lltc(rec: dict, urdf_text: str,
              gains: dict[str, tuple[float, float, float]] | None = None) -> dict:
    """The record with each electric joint's own LLTC gains, designed by ``design.lltc`` on
    ``joint_problems``. ``gains``: {joint: (kp, ki, kdt)} to write instead of designing them
    (``check_lltc`` checks those against the design to its stated tolerances)."""
    problems = joint_problems(rec, urdf_text)
    rngs = dict(zip((j["name"] for j in rec["joints"]), inertia_range(urdf_text),
                    strict=True))
    m = osc.ARMAR6_MOUNT
    acts = {}
    for name, entry0 in rec["actuators"].items():
        entry = dict(entry0)
        if name in problems:
            if gains is None:
                d = design(problems[name])
                kp, ki, kdt = d.kp, d.ki, d.kdt
            else:
                kp, ki, kdt = gains[name]
            lo, hi = rngs[name]
            entry["lltc"] = {
                "kp_a_per_nm": float(kp), "ki_a_per_nms": float(ki),
                "kdt_as_per_nm": float(kdt),
                "source": f"designed by jointlab.design.lltc (the largest ki with max |S| "
                          f"<= 1.8, max |T| <= 1.25 and the delay small-gain index <= 1 for "
                          f"2.5 periods; required GM >= {GM_MIN_DB:g} dB, PM >= "
                          f"{PM_MIN_DEG:g} deg, delay margin >= {DM_MIN_PERIODS:g} periods): the "
                          f"joint alone with link inertia {lo:.4g} .. {hi:.4g} kg m^2 (payload "
                          f"{PAYLOAD_KG[0]:g} .. {PAYLOAD_KG[1]:g} kg) on a rigid base, and "
                          f"alone on the compliant mounting ({m.stiffness_nm_per_rad:g} N m/rad, "
                          f"{m.inertia_kgm2:g} kg m^2, {m.damping_ratio:g} of critical; an "
                          f"estimate) at the start pose with both payloads; Coulomb friction "
                          f"removed, the one-period sensing delay in; margins: docs/limbs.md"}
        acts[name] = entry
    return {**rec, "actuators": acts}


def committed_lltc() -> dict[str, tuple[float, float, float]]:
    """The LLTC gains of the committed arm record: {joint: (kp, ki, kdt)}."""
    rec = json.loads((HERE / "armar6_arm.json").read_text(encoding="utf-8"))
    return {n: (e["lltc"]["kp_a_per_nm"], e["lltc"]["ki_a_per_nms"], e["lltc"]["kdt_as_per_nm"])
            for n, e in rec["actuators"].items() if "lltc" in e}


def check_lltc(gains: dict[str, tuple[float, float, float]] | None = None) -> list[str]:
    """What is wrong with the arm's LLTC gains (default: the committed ones) as the design's
    answer, per joint (``design.lltc.check_design``: the margins, the constraint at its
    bound, no better neighbouring shape); empty: they are the derivation on this machine."""
    gains = committed_lltc() if gains is None else gains
    arm = arm_record()
    out = []
    for name, pr in joint_problems(arm, to_urdf(arm)).items():
        out += [f"{name}: {m}" for m in check_design(pr, *gains[name])]
    return out


def outputs(lltc: dict[str, tuple[float, float, float]] | None = None) -> dict[str, str]:
    """File name -> text of every shipped model file (``lltc``: the arm's LLTC gains to
    write instead of designing them, see ``with_lltc``)."""
    files = {}
    arm = arm_record()
    for rec in (with_lltc(arm, to_urdf(arm), lltc), leg_record()):
        files[rec["urdf"]] = to_urdf(rec)
        files[rec["urdf"].replace(".urdf", ".json")] = json.dumps(rec, indent=1) + "\n"
    return files


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only compare, write nothing")
    args = ap.parse_args(argv)
    if args.check:  # the committed LLTC gains checked to the design's tolerances
        stale = [n for n, t in outputs(committed_lltc()).items()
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
