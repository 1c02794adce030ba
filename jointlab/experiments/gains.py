"""A gains file read for a run: ``jointlab run NAME --gains FILE`` (simulated or
``--robot``) and ``jointlab sweep --gains FILE`` read the file that ``jointlab tune --out
FILE`` writes (``jointlab.tune.gains_file``, which holds its layout); this half sits below
the commands so that every command reads it alike.

``read_gains`` checks the format, version, experiment, plant and finite gain values;
``apply_gains`` puts the file's gains under a run's ``--set`` values, refusing a file of
another experiment or plant by name and any key that is not a gain (``gain_keys``: the keys
``tune`` designs, by the experiment's family, ``family_of``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from jointlab import experiments
from jointlab.errors import JointlabError, shown
from jointlab.experiments.spec import Experiment
from jointlab.files import check_input, read_json, shown_path
from jointlab.params import RENAMED, unknown_key

FORMAT = "jointlab-gains"
VERSION = 1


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


def family_of(exp: Experiment) -> str:
    """"hydraulic" or "electric" from the experiment's keys; others (and the ``ident-*``
    experiments, whose metrics are model fits, not control performance) cannot be tuned."""
    fam = _family(exp)
    if fam is None:
        tunable = [n for n in experiments.names() if _family(experiments.get(n))]
        raise JointlabError(f"{exp.name} cannot be tuned (tune designs the gains of the "
                            f"hydraulic stack or of TBVC's LLTC against control metrics); "
                            f"tunable experiments: {', '.join(tunable)}")
    return fam


def _family(exp: Experiment) -> str | None:
    keys = {p.name for p in exp.params}
    if exp.name.startswith("ident-"):
        return None
    if "k_torque" in keys:
        return "hydraulic"
    if {"kp", "ki", "kd_max"} <= keys:
        return "electric"
    return None


def gain_keys(name: str) -> tuple[str, ...]:
    """The keys a gains file of experiment ``name`` may set: the gains ``tune`` designs
    (``jointlab.tune.problem.make_problem``); JointlabError for an experiment tune cannot
    design."""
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
    keys = [p.name for p in exp.params]
    for k in bad:
        if any(new in keys for new in RENAMED.get(k, ())):  # an old name: say the new one
            raise JointlabError(f"gains file {fname}: {unknown_key(k, name, keys)}")
    if bad:
        more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
        raise JointlabError(f"gains file {fname} sets "
                            f"{', '.join(shown(k, 40) for k in bad[:5])}{more}: "
                            f"not gains; a gains file of {name} may set "
                            f"{', '.join(allowed)} (give other keys with --set)")
    out.update(sets)
    return out


__all__ = ["FORMAT", "VERSION", "apply_gains", "family_of", "gain_keys", "read_gains"]
