"""Plants from model files: an identified joint behind the same interface as the built-in ones.

``jointlab identify LOG --save model.json`` writes a model file (``jointlab.ident.model_file``;
the format is documented in docs/identification.md); ``--set plant=model.json`` and
``serve-sim --plant model.json`` load it here (``file_spec``), checked field by field: a bad,
old or corrupt file is one line naming the file and the field.

Structures (the file's ``structure``):

* ``hydraulic-paper``: the paper's discrete 3-state joint (paper 000, Eq. 1) with the numbers
  of the file's ``plant`` section: ``IdentifiedHydraulic``, a ``HydraulicPaper`` (forward-Euler
  one-step map, gravity M g l sin(theta), hard stops) whose period is the paper plant's own
  core ``paper_step``, so the compiled loops and the lanes run it too.

An electric structure adds its loader to ``STRUCTURES`` (family ``electric``).

Delay: a file's ``plant.delay_periods`` (the input delay the fit found: the log's state lags
the command by it) is applied as the plant's sensing delay (the realistic sensing; with
``sensing=ideal`` the plant has no delay, as every ideal plant).

Uncertainty: the plant takes ``model_draw`` (0: the fitted values; n >= 1: the n-th draw
from the fit's covariance, ``numpy.random.default_rng(n)``) and ``model_spread`` (a factor
on the standard deviations), beside the built-in ``*_scale`` options. A draw moves each
plant field by the fitted parameter's relative deviation (``DRAWN``), log-normally, so
that every draw is a physical joint (I, d1, d2, ... > 0; ``ModelFile.drawn``).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from jointlab.errors import JointlabError, shown
from jointlab.params import Param
from jointlab.plants.hydraulic_paper import (
    SARCOS_SENSING,
    SCALE_OPTIONS,
    HydraulicPaper,
    HydraulicPaperParams,
)
from jointlab.sensing import SENSING_OPTION, choose

#: the file format and the version this jointlab writes and reads
FORMAT = "jointlab-model"
VERSION = 1
#: what marks a plant name as a model file
SUFFIX = ".json"
#: the ``plant`` section of a hydraulic-paper file: field -> unit (the ranges are
#: ``HydraulicPaperParams``'s); ``dt_s`` is its ``dt``
HYDRAULIC_FIELDS = {
    "inertia_kgm2": "kg m^2", "mgl_nm": "N m", "d1_per_s": "1/s", "d2_per_s": "1/s",
    "a2d3_nm_per_rad": "N m s/rad", "ak_nm_per_s": "N m/s per model valve unit",
    "valve_ratio": "model valve units per controller unit", "theta_op_rad": "rad",
    "stop_lower_rad": "rad", "stop_upper_rad": "rad", "dt_s": "s"}
#: the input delays [control periods] a model file's plant can apply (``plant.delay_periods``:
#: the sensing's sample-to-controller delay, 0 or 1; a file without it keeps the Sarcos
#: joint's default sensing, one period)
DELAYS_SIMULATED = (0, 1)
#: fitted parameter -> the plant field its relative deviation moves in a draw
DRAWN = {"inertia_kgm2": "inertia_kgm2", "gravity_stiffness_nm_per_rad": "mgl_nm",
         "d1_per_s": "d1_per_s", "d2_per_s": "d2_per_s",
         "a2d3_nm_per_rad": "a2d3_nm_per_rad", "ak_nm_per_s": "ak_nm_per_s"}

MODEL_DRAW = Param("model_draw", 0, "draw of a model file's parameters from the fit's "
                   "covariance (0: the fitted values; n >= 1: the n-th draw) [-]",
                   0, 2**31 - 1, kind="int")
MODEL_SPREAD = Param("model_spread", 1.0, "factor on a model file's standard deviations "
                     "for model_draw [-]", 0.0, 10.0)
#: the options a plant loaded from a model file takes, by family
#: (sensing: the Sarcos joint's sensors, ``hydraulic_paper.SARCOS_SENSING``, or ideal)
FILE_OPTIONS = {"hydraulic": (*SCALE_OPTIONS, MODEL_DRAW, MODEL_SPREAD, SENSING_OPTION)}


def is_model_file(name: str) -> bool:
    """Whether a plant name names a model file (ends in .json)."""
    return str(name).lower().endswith(SUFFIX)


def _fail(name: str, field: str, what: str) -> JointlabError:
    return JointlabError(f"{name}: {field} {what}")


def _number(name: str, field: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _fail(name, field, f"is {shown(v)}; expected a finite number")
    return float(v)


def _vector(name: str, field: str, v: object, n: int) -> list[float]:
    """``v`` as a list of ``n`` finite numbers (a JointlabError names the field)."""
    if not (isinstance(v, list) and len(v) == n):
        raise _fail(name, field, f"is not a list of {n} numbers (is {shown(v)})")
    return [_number(name, f"{field}[{i}]", x) for i, x in enumerate(v)]


def _fitted(name: str, doc: dict) -> None:
    """Check the fitted 3-state model's ``model.A`` (3 x 3), ``model.B`` (3) and
    ``model.offset`` (3, when given): lists of finite numbers."""
    model = _section(name, doc, "model")
    if "A" not in model:
        raise _fail(name, "model.A", "missing [3 x 3 list of rows]")
    a = model["A"]
    if not (isinstance(a, list) and len(a) == 3 and
            all(isinstance(r, list) and len(r) == 3 for r in a)):
        raise _fail(name, "model.A", f"is not a 3 x 3 list of rows (is {shown(a)})")
    for i, row in enumerate(a):
        for j, x in enumerate(row):
            _number(name, f"model.A[{i}][{j}]", x)
    if "B" not in model:
        raise _fail(name, "model.B", "missing [list of 3, model valve units]")
    _vector(name, "model.B", model["B"], 3)
    if "offset" in model:
        _vector(name, "model.offset", model["offset"], 3)


def _section(name: str, doc: dict, field: str) -> dict:
    v = doc.get(field)
    if not isinstance(v, dict):
        raise _fail(name, field, "missing" if v is None else "is not an object")
    return v


@dataclass(frozen=True)
class ModelFile:
    """A checked model file: its name (as given), SHA-256, the document, the family, the
    plant's parameter record, the fitted values and covariance of the ``DRAWN`` parameters."""

    name: str
    sha256: str
    doc: dict
    structure: str
    family: str
    plant_params: HydraulicPaperParams
    values: np.ndarray  # fitted values, in DRAWN's order
    cov: np.ndarray  # their covariance

    @cached_property
    def _root(self) -> np.ndarray:
        """A square root L of the covariance (L L^T = cov; eigen-decomposition, so a
        singular covariance is fine)."""
        w, v = np.linalg.eigh(self.cov)
        return v * np.sqrt(np.clip(w, 0.0, None))

    @cached_property
    def _log_root(self) -> np.ndarray:
        """A square root of the covariance of the parameters' logarithms (the covariance
        over the outer product of the fitted values: the delta method for log)."""
        v = np.where(self.values > 0.0, self.values, 1.0)
        c = self.cov / np.outer(v, v)
        w, vec = np.linalg.eigh(0.5 * (c + c.T))
        return vec * np.sqrt(np.clip(w, 0.0, None))

    def drawn(self, draw: int = 0, spread: float = 1.0) -> HydraulicPaperParams:
        """The plant's parameters of draw ``draw`` (0: as fitted) with the standard deviations
        times ``spread``.

        The draw is log-normal: each parameter's logarithm is normal with the covariance of
        the fit mapped by the delta method (cov_ij / (v_i v_j)), so a positive parameter (I,
        M g l, d1, d2, a^2 d3, a k) stays positive in every draw and its median is the
        fitted value; to first order (small relative standard errors) this is the fit's
        normal distribution. A parameter fitted as 0 (or below) moves additively and is
        clipped at 0."""
        p = self.plant_params
        if draw == 0 or spread == 0.0:
            return p
        z = np.random.default_rng(int(draw)).standard_normal(len(DRAWN))
        dev_log = spread * (self._log_root @ z)
        dev_add = spread * (self._root @ z)
        fields: dict[str, Any] = {}
        for f, v, dl, da in zip(DRAWN.values(), self.values, dev_log, dev_add, strict=True):
            base = float(getattr(p, f))
            fields[f] = base * math.exp(float(dl)) if v > 0.0 else max(base + float(da), 0.0)
        try:
            return replace(p, **fields)
        except JointlabError as e:
            raise JointlabError(f"{self.name}: model_draw={draw} (model_spread={spread:g}) "
                                f"gives {e}") from None


class IdentifiedHydraulic(HydraulicPaper):
    """The paper's joint structure with a model file's numbers (``HydraulicPaper``: its
    period is ``paper_step``, so it runs on every path the paper plant runs on). ``u`` is in
    controller valve units; ``model`` is the file it came from."""

    def __init__(self, model: ModelFile, params: HydraulicPaperParams) -> None:
        super().__init__(params)
        self.name = model.name
        self.model = model


def _hydraulic(name: str, doc: dict) -> tuple[str, HydraulicPaperParams]:
    _fitted(name, doc)
    plant = _section(name, doc, "plant")
    vals: dict[str, Any] = {}
    for k in HYDRAULIC_FIELDS:
        if k not in plant:
            raise _fail(name, f"plant.{k}", f"missing [{HYDRAULIC_FIELDS[k]}]")
        vals[k] = _number(name, f"plant.{k}", plant[k])
    vals["dt"] = vals.pop("dt_s")
    if "delay_periods" in plant:  # the identified input delay, applied by the sensing
        d = plant["delay_periods"]
        if isinstance(d, bool) or not isinstance(d, int) or d not in DELAYS_SIMULATED:
            raise _fail(name, "plant.delay_periods",
                        f"is {shown(d)}; the plants simulate a delay of "
                        f"{' or '.join(str(x) for x in DELAYS_SIMULATED)} control periods")
        vals["sensing"] = replace(SARCOS_SENSING, delay_periods=d)
    try:
        return "hydraulic", HydraulicPaperParams(**vals)
    except JointlabError as e:
        raise JointlabError(f"{name}: plant.{e}") from None


#: structure -> loader (name, document) -> (family, the plant's parameter record)
STRUCTURES: dict[str, Callable[[str, dict], tuple[str, HydraulicPaperParams]]] = {
    "hydraulic-paper": _hydraulic}
#: structure -> the plant class built from it
PLANT_CLASSES = {"hydraulic-paper": IdentifiedHydraulic}


def _uncertainty(name: str, doc: dict) -> tuple[np.ndarray, np.ndarray]:
    pars = _section(name, doc, "parameters")
    values = []
    for k in DRAWN:
        rec = pars.get(k)
        if not isinstance(rec, dict):
            raise _fail(name, f"parameters.{k}", "missing" if rec is None else
                        "is not an object {value, stderr, unit}")
        values.append(_number(name, f"parameters.{k}.value", rec.get("value")))
        se = _number(name, f"parameters.{k}.stderr", rec.get("stderr"))
        if se < 0:
            raise _fail(name, f"parameters.{k}.stderr", f"is {se:g}; expected >= 0")
    cv = _section(name, doc, "covariance")
    names, mat = cv.get("names"), cv.get("matrix")
    if names != list(DRAWN):
        raise _fail(name, "covariance.names", f"is {shown(names)}; expected {list(DRAWN)}")
    n = len(DRAWN)
    if not (isinstance(mat, list) and len(mat) == n and
            all(isinstance(r, list) and len(r) == n for r in mat)):
        raise _fail(name, "covariance.matrix", f"is not a {n} x {n} list of rows")
    c = np.array([[_number(name, "covariance.matrix", x) for x in r] for r in mat])
    scale = float(np.max(np.abs(c))) or 1.0
    if not np.allclose(c, c.T, rtol=1e-9, atol=1e-12 * scale) or \
            float(np.min(np.linalg.eigvalsh(c))) < -1e-9 * scale:
        raise _fail(name, "covariance.matrix", "is not a covariance (symmetric, positive "
                    "semi-definite)")
    return np.array(values), c


def read_model_file(path: str | Path) -> ModelFile:
    """Read and check a model file; every problem is one JointlabError naming the file and
    the field."""
    name = str(path)
    p = Path(path)
    if not p.is_file():
        raise JointlabError(f"plant file {name!r} not found (a model file from jointlab "
                            "identify --save)" if not p.exists() else
                            f"plant file {name!r} is not a file")
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise JointlabError(f"plant file {name!r} cannot be read ({e.strerror})") from None
    try:
        doc = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise JointlabError(f"{name}: not a jointlab model file (not UTF-8 text)") from None
    except json.JSONDecodeError as e:
        raise JointlabError(f"{name}: not a jointlab model file (invalid JSON at line "
                            f"{e.lineno} column {e.colno}: {e.msg})") from None
    return model_from_document(name, doc, hashlib.sha256(raw).hexdigest())


def model_from_document(name: str, doc: object, sha256: str = "") -> ModelFile:
    """Check a model file's parsed JSON (``name``: the file, for the errors); the
    ``ModelFile`` it describes."""
    if not isinstance(doc, dict):
        raise JointlabError(f"{name}: not a jointlab model file (a JSON object expected)")
    if doc.get("format") != FORMAT:
        raise _fail(name, "format", f"is {shown(doc.get('format'))}; expected {FORMAT!r} "
                    "(a file from jointlab identify --save)")
    ver = doc.get("version")
    if isinstance(ver, bool) or not isinstance(ver, int):
        raise _fail(name, "version", f"is {shown(ver)}; expected an integer (this jointlab "
                    f"reads version {VERSION})")
    if ver != VERSION:
        when = "newer" if ver > VERSION else "older"
        raise _fail(name, "version", f"is {ver}, {when} than the version this jointlab reads "
                    f"({VERSION}); " + ("update jointlab" if ver > VERSION else
                                        "identify the log again with --save"))
    structure = doc.get("structure")
    if structure not in STRUCTURES:
        raise _fail(name, "structure", f"is {shown(structure)}; known: "
                    f"{', '.join(STRUCTURES)}")
    family, params = STRUCTURES[structure](name, doc)
    values, cov = _uncertainty(name, doc)
    return ModelFile(name, sha256, doc, structure, family, params, values, cov)


_SPECS: dict = {}


def file_state(name: str) -> tuple | None:
    """What identifies model file ``name``'s content for a cache: (path, name, size, time of
    the last change [ns]); None if it cannot be read."""
    p = Path(name)
    try:
        st = p.stat()
    except OSError:
        return None
    return (str(p.resolve()), name, st.st_size, st.st_mtime_ns)


def file_spec(name: str):
    """The ``PlantSpec`` of model file ``name`` (read once per file state: path, size and
    modification time)."""
    from jointlab.plants import PlantSpec

    key = file_state(name)
    if key is not None and key in _SPECS:
        return _SPECS[key]
    model = read_model_file(name)
    cls = PLANT_CLASSES[model.structure]

    def factory(model_draw: int = 0, model_spread: float = 1.0, sensing: str = "realistic",
                **scales: float):
        p = model.drawn(int(model_draw), float(model_spread)).scaled(**scales)
        if sensing != "realistic":
            p = replace(p, sensing=choose(sensing, p.sensing))
        return cls(model, p)

    data = model.doc.get("data")
    data = data if isinstance(data, dict) else {}
    spec = PlantSpec(name, model.family, factory, FILE_OPTIONS[model.family],
                     f"identified ({model.structure}) from {data.get('file', '?')}")
    if key is not None:
        if len(_SPECS) > 64:
            _SPECS.clear()
        _SPECS[key] = spec
    return spec


__all__ = ["DELAYS_SIMULATED", "DRAWN", "FILE_OPTIONS", "FORMAT", "HYDRAULIC_FIELDS",
           "MODEL_DRAW", "MODEL_SPREAD", "VERSION", "IdentifiedHydraulic", "ModelFile", "file_spec",
           "is_model_file",
           "model_from_document", "read_model_file"]
