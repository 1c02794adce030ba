"""``jointlab identify LOG --save model.json``: the fitted model as a versioned model file.

The file (format ``jointlab-model``, ``version`` 1; described in docs/identification.md) holds
the structure (``hydraulic-paper``), what the fit gave (the discrete A, B and offset of the
paper's 3-state form, the physical parameters with standard errors and units, their
covariance, the fit percent), the plant it makes (``plant``: the numbers
``jointlab.plants.identified`` simulates), and where it came from (the log's name and
SHA-256, samples used and dropped, the fit fraction, the command, the date). Reading it is
``jointlab.plants.identified.read_model_file``; a file this module writes is read back and
checked before it is written.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import shlex
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from jointlab.errors import JointlabError, json_safe
from jointlab.plants.hydraulic_paper import PAPER_STOP_RAD, HydraulicPaperParams
from jointlab.plants.identified import (
    DELAYS_SIMULATED,
    DRAWN,
    FORMAT,
    HYDRAULIC_FIELDS,
    VERSION,
    model_from_document,
    read_model_file,
)

if TYPE_CHECKING:  # the fit's modules (scipy.signal, numba) load when a fit is saved, not
    # when the CLI's parser adds --save
    from jointlab.ident.logs import Record
    from jointlab.ident.structured import StructuredModel

#: units of the fitted parameters (``PARAM_NAMES``)
PARAM_UNITS = {"inertia_kgm2": "kg m^2", "gravity_stiffness_nm_per_rad": "N m/rad",
               "mgl_nm": "N m", "d1_per_s": "1/s", "d2_per_s": "1/s",
               "a2d3_nm_per_rad": "N m s/rad", "ak_nm_per_s": "N m/s per model valve unit"}
#: the paper joint's range of motion, the default stops of a model file [rad]
DEFAULT_STOPS_RAD = (PAPER_STOP_RAD, HydraulicPaperParams.stop_upper_rad)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def plant_section(m: StructuredModel, stops: tuple[float, float]) -> dict:
    """The numbers of the plant a fit makes: the paper's Euler structure, its parameters
    read off the fitted discrete A, B (the fitted ones for ``form=euler``; for the continuous
    form those of its zero-order-hold matrices read the same way)."""
    from jointlab.ident.structured import params_from_matrices

    p = params_from_matrices(m.A, m.B, m.dt, m.theta_op_rad)
    out = {k: float(p[k]) for k in ("inertia_kgm2", "mgl_nm", "d1_per_s", "d2_per_s",
                                    "a2d3_nm_per_rad", "ak_nm_per_s")}
    out.update(valve_ratio=float(m.valve_ratio), theta_op_rad=float(m.theta_op_rad),
               stop_lower_rad=float(stops[0]), stop_upper_rad=float(stops[1]),
               dt_s=float(f"{m.dt:.9g}"))  # a CSV's t gives 1 ms as 0.99999999999989 ms
    assert set(out) == set(HYDRAULIC_FIELDS)
    if m.delay not in DELAYS_SIMULATED:
        raise JointlabError(f"the fit found an input delay of {m.delay} samples; a model "
                            f"file's plant applies {' or '.join(map(str, DELAYS_SIMULATED))} "
                            "(as its sensing delay): pass --delay to fix it")
    out["delay_periods"] = int(m.delay)
    return out


def model_document(m: StructuredModel, rec: Record, log: Path, fit_percent: dict,
                   data: dict, fit_fraction: float, command: str,
                   stops: tuple[float, float] | None = None) -> dict:
    """The model file's JSON document for fit ``m`` of ``rec`` (read from ``log``)."""
    from jointlab.ident.structured import PARAM_NAMES

    if m.cov is None:
        raise JointlabError("the fit gives no covariance; cannot save the model")
    source = "default: the paper joint's range (not identified)" if stops is None \
        else "given (--stops-rad)"
    stops = DEFAULT_STOPS_RAD if stops is None else stops
    idx = [PARAM_NAMES.index(k) for k in DRAWN]
    cov = np.asarray(m.cov)[np.ix_(idx, idx)]
    return json_safe({
        "format": FORMAT, "version": VERSION, "structure": "hydraulic-paper",
        "description": "the paper's (000, Eq. 1) discrete model x' = A x + B u + offset over "
                       "x = [theta_rad, theta_dot_rad_s, tau_nm], u in model valve units "
                       "(u_model = valve_ratio u_controller); 'plant' is the joint jointlab "
                       "simulates from it (forward-Euler map, gravity mgl_nm sin(theta), hard "
                       "stops); see docs/identification.md",
        "created_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "model": {"form": m.form, "dt_s": m.dt, "theta_op_rad": m.theta_op_rad,
                  "valve_ratio": m.valve_ratio,
                  "state": ["theta_rad", "theta_dot_rad_s", "tau_nm"],
                  "input": "u [model valve units]", "A": m.A.tolist(), "B": m.B.tolist(),
                  "delay_samples": int(m.delay),
                  "offset": m.c.tolist(),
                  "k_od_cancel_valve_per_rad_s": m.k_od_cancel,
                  "not_simulated": "A[2][0], the torque row's angle term (fitted where "
                                   "significant): the plant has the paper's structure"
                  if m.A[2, 0] != 0.0 else "",
                  "residual_std": dict(m.residual_std)},
        "parameters": {k: {"value": m.params[k], "stderr": m.stderr[k],
                           "unit": PARAM_UNITS[k]} for k in PARAM_NAMES},
        "covariance": {"names": list(DRAWN), "matrix": cov.tolist(),
                       "note": "delta method on each row's IV covariance; the velocity and "
                               "torque rows are fitted apart (uncorrelated across rows)"
                       if m.method.startswith(("instrumental", "least")) else
                       "output error: Gauss-Newton covariance with the residuals' "
                       "autocovariance (Newey-West), delta method to the parameters"},
        "plant": plant_section(m, stops),
        "stops_source": source,
        "fit": {"fit_percent": fit_percent, "fit_fraction": fit_fraction,
                "method": m.method, "delay_samples": int(m.delay)},
        "data": {"file": log.name, "sha256": _sha256(log), "samples_fit": len(rec),
                 **data, "command": command},
    })


def save_model(path: Path, doc: dict) -> Path:
    """Write ``doc`` to ``path`` (atomically), after checking that it reads back as a
    plant (a fit whose numbers are no joint, e.g. a negative damping, is refused here)."""
    from jointlab.files import write_text

    text = json.dumps(doc, indent=2)
    try:
        model_from_document(path.name, json.loads(text))
    except JointlabError as e:
        raise JointlabError(f"--save: the fitted model is no plant ({e})") from None
    out = write_text(path, text)
    read_model_file(out)  # as every reader will see it
    return out


def save_from_cli(args: argparse.Namespace, fitted: tuple[StructuredModel, Record], out: dict
                  ) -> str:
    """``identify --save``: the document of this run (the model and the record it was fitted
    on, the identify output), written; returns the path written."""
    m, fit = fitted
    argv = getattr(args, "argv", None)
    command = "jointlab " + shlex.join(argv) if argv is not None else "jointlab identify"
    data = {k: v for k, v in out["data"].items()}
    data["samples_held_out"] = out.get("samples_held_out")
    doc = model_document(m, fit, args.log, out["fit_percent"], data, args.fit_fraction,
                         command, args.stops_rad)
    return str(save_model(args.save, doc))


__all__ = ["DEFAULT_STOPS_RAD", "PARAM_UNITS", "model_document",
           "plant_section", "save_from_cli", "save_model"]
