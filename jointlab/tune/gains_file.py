"""The gains file ``jointlab tune --out FILE`` writes and ``jointlab run NAME --gains FILE``
(simulated or ``--robot``) reads.

A JSON object, version ``VERSION``::

    {"format": "jointlab-gains", "version": 1,
     "experiment": "hyd-step", "plant": "hydraulic-paper",
     "gains": {"k_pos": {"value": 21628.0, "unit": "N m/rad"}, ...},   # tuned and fixed
     "tuned": ["k_torque", "k_od", "k_pos", "k_vel"],
     "settings": {...},          # the other --set keys the design was made with
     "spec": [{"metric": "t90_s", "op": "<=", "bound": 0.08, "default": false,
               "achieved": 0.046, "slack": 0.425, "holds": true}, ...],
     "margins": {"torque_loop_phase_margin_deg": 71.1, ...},   # null: never crosses
     "robust": {"perturb": {"mass_scale": 0.1}, "samples": 64, "holds": true, ...} | null,
     "created_by": "jointlab 0.1.0 tune", "wall_s": 3.1}

``run --gains`` refuses a file of another experiment or plant by name, and values given
with ``--set`` override the file's. A gains file sets gains only: the keys ``tune`` designs
(``gain_keys``: the hydraulic stack's k_torque, k_od, k_pos, k_vel; TBVC's kp, ki, kdt,
kd_ref, kd_max); any other key (a step size, a start angle, a duration) is refused by name,
so that a file cannot move the joint further than the run's own settings.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from jointlab import __version__, experiments
from jointlab.errors import JointlabError, json_safe, shown
from jointlab.files import check_input, read_json, shown_path, write_text
from jointlab.tune.design import Outcome

FORMAT = "jointlab-gains"
VERSION = 1


def gains_document(out: Outcome) -> dict:
    """The gains file's content for a tune outcome."""
    exp = experiments.get(out.experiment)
    gains = {k: {"value": float(v), "unit": exp.param(k).unit}
             for k, v in {**out.fixed, **out.gains}.items()}
    settings = {k: v for k, v in out.sets.items() if k not in gains}
    robust = None if out.robust is None else {"perturb": out.perturb, **out.robust}
    return json_safe({"format": FORMAT, "version": VERSION, "experiment": out.experiment,
                      "plant": out.plant, "gains": gains, "tuned": list(out.gains),
                      "settings": settings, "spec": out.rows(), "margins": out.margins,
                      "robust": robust, "created_by": f"jointlab {__version__} tune",
                      "wall_s": round(out.wall_s, 3)})


def write_gains(path: str | Path, out: Outcome) -> Path:
    """Write the gains file of ``out`` to ``path`` (atomically)."""
    return write_text(path, json.dumps(gains_document(out), indent=2) + "\n")


def read_gains(path: str | Path) -> dict:
    """A gains file, checked: format, version, experiment, plant and finite gain values."""
    p = check_input(path, "gains file")
    doc = read_json(p, "gains file")
    name = shown_path(p.name)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise JointlabError(f"gains file {name}: not a jointlab gains file (format "
                            f"{FORMAT!r} expected)")
    if type(doc.get("version")) is not int or doc.get("version") != VERSION:
        raise JointlabError(f"gains file {name}: version {shown(doc.get('version'))} is not "
                            f"supported; this jointlab reads version {VERSION}")
    gains = doc.get("gains")
    if not isinstance(doc.get("experiment"), str) or not isinstance(doc.get("plant"), str) \
            or not isinstance(gains, dict) or not gains:
        raise JointlabError(f"gains file {name}: needs 'experiment', 'plant' and 'gains'")
    for k, g in gains.items():
        v = g.get("value") if isinstance(g, dict) else None
        try:
            finite = isinstance(v, (int, float)) and not isinstance(v, bool) and \
                math.isfinite(float(v))
        except OverflowError:  # an integer beyond any float, e.g. 10**400
            finite = False
        if not finite:
            raise JointlabError(f"gains file {name}: gain {shown(k)} needs a finite 'value'")
    return doc


def gain_keys(name: str) -> tuple[str, ...]:
    """The keys a gains file of experiment ``name`` may set: the gains ``tune`` designs
    (``jointlab.tune.problem.make_problem``); JointlabError for an experiment tune cannot
    design."""
    from jointlab.tune.problem import family_of

    exp = experiments.get(name)
    keys = {p.name for p in exp.params}
    if family_of(exp) == "hydraulic":
        return ("k_torque", "k_od") + (("k_pos", "k_vel") if "k_pos" in keys else ())
    return ("kp", "ki", "kdt", "kd_ref", "kd_max")


def apply_gains(name: str, sets: Mapping[str, Any], path: str | Path) -> dict[str, Any]:
    """``sets`` with the gains of the file at ``path`` under them (a --set value wins); a
    file made for another experiment or plant is refused, naming both."""
    doc = read_gains(path)
    fname = shown_path(Path(path).name)
    if doc["experiment"] != name:
        raise JointlabError(f"gains file {fname} is for experiment {doc['experiment']!r}, "
                            f"not {name!r}; tune {name} for its own gains")
    exp = experiments.get(name)
    plant = str(sets.get("plant", exp.param("plant").default)) \
        if any(p.name == "plant" for p in exp.params) else ""
    if doc["plant"] != plant:
        raise JointlabError(f"gains file {fname} is for plant {doc['plant']!r}, not "
                            f"{plant!r}; give --set plant={doc['plant']} or tune for "
                            f"{plant!r}")
    out = {k: g["value"] for k, g in doc["gains"].items()}
    allowed = gain_keys(name)
    bad = [k for k in out if k not in allowed]
    if bad:
        more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
        raise JointlabError(f"gains file {fname} sets "
                            f"{', '.join(shown(k, 40) for k in bad[:5])}{more}: "
                            f"not gains; a gains file of {name} may set "
                            f"{', '.join(allowed)} (give other keys with --set)")
    out.update(sets)
    return out


__all__ = ["FORMAT", "VERSION", "apply_gains", "gain_keys", "gains_document", "read_gains",
           "write_gains"]
