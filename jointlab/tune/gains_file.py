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

This module writes the file; it is read (``read_gains``, ``gain_keys``, ``apply_gains``) by
``jointlab.experiments.gains``, below the commands that read it (``run``, ``sweep``).
"""

from __future__ import annotations

import json
from pathlib import Path

from jointlab import __version__, experiments
from jointlab.errors import json_safe
from jointlab.experiments.gains import FORMAT, VERSION
from jointlab.files import write_text
from jointlab.tune.design import Outcome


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


__all__ = ["gains_document", "write_gains"]
