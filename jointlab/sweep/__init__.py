"""Sweeps: a grid or a Monte Carlo sample over any ``--set`` key of an experiment.

``grid_values`` and ``sample_variants`` turn ``KEY=START:STOP:N`` and ``KEY=FRACTION`` into
variants (dicts of ``--set`` overrides); ``run_sweep`` runs them on a backend (``local``:
processes on this machine; ``ray``: Ray tasks on a cluster or a local Ray) and returns the
table of ``jointlab.batch.run_batch``, the same for every backend.

Monte Carlo: each perturbed key is drawn uniformly in nominal * (1 +- FRACTION), nominal
being the ``--set`` value or the experiment's default, from ``numpy.random.default_rng(seed)``
(one draw per sample for all keys, in the order given). With a grid too, every grid point
gets the same samples (common random numbers).

``--perturb model=K`` (a plant from a model file, ``--set plant=FILE.json``): each sample
draws the model's parameters from the fit's covariance with the standard deviations times
K: it gets ``model_draw`` (an integer from the same generator, after the other keys' draws)
and ``model_spread`` = K, the plant options that make that draw
(``jointlab.plants.identified``); ``--set model_draw=N`` reruns one sample alone.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

from jointlab.errors import JointlabError, shown

if TYPE_CHECKING:  # pandas and the experiments load when a sweep runs, not for --help
    import pandas as pd

#: most variants in one sweep (grid points x samples): ~1 kB each in memory, minutes to hours
MAX_VARIANTS = 1_000_000
#: largest Monte Carlo seed (numpy takes any non-negative integer; this is 2**63 - 1)
MAX_SEED = 2**63 - 1
#: ``--perturb model=K``: draw a model file's parameters from its fit (see the module doc)
MODEL_KEY = "model"


def parse_grid(item: str) -> tuple[str, str]:
    """``KEY=SPEC`` -> (key, spec)."""
    if "=" not in item or not item.split("=", 1)[0].strip():
        raise JointlabError("--grid expects KEY=START:STOP:N or KEY=V1,V2,..., got "
                            f"{shown(item)}")
    k, v = item.split("=", 1)
    return k.strip(), v.strip()


def grid_values(name: str, key: str, spec: str) -> list[Any]:
    """Values of one grid axis: ``START:STOP:N`` (N points, ends included) or ``V1,V2,...``;
    each checked against the key's allowed range."""
    import numpy as np  # (the module is imported by the command's parser)

    from jointlab import experiments

    par = experiments.get(name).param(key)
    if ":" in spec:
        parts = spec.split(":")
        try:
            start, stop, n = float(parts[0]), float(parts[1]), int(parts[2])
        except (ValueError, IndexError):
            raise JointlabError(f"--grid {key}={shown(spec)}: expected START:STOP:N with N "
                                "an integer >= 1") from None
        if len(parts) != 3 or n < 1 or not (math.isfinite(start) and math.isfinite(stop)):
            raise JointlabError(f"--grid {key}={shown(spec)}: expected START:STOP:N with "
                                "finite START, STOP and an integer N >= 1")
        if n > MAX_VARIANTS:
            raise JointlabError(f"--grid {key}: N={n} points; a sweep takes at most "
                                f"{MAX_VARIANTS} variants")
        if par.kind not in ("float", "int"):
            raise JointlabError(f"--grid {key}: a START:STOP:N range needs a numeric key; "
                                f"{key} is {par.allowed()}; list the values instead")
        raw: list[Any] = list(np.linspace(start, stop, n))
        if par.kind == "int":
            raw = sorted({int(round(x)) for x in raw})
    else:
        raw = [s.strip() for s in spec.split(",") if s.strip()]
        if not raw:
            raise JointlabError(f"--grid {key}: no values")
        if len(raw) > MAX_VARIANTS:
            raise JointlabError(f"--grid {key}: {len(raw)} values; a sweep takes at most "
                                f"{MAX_VARIANTS} variants")
    return [par.parse(float(x) if isinstance(x, np.floating) else x) for x in raw]


def parse_perturb(item: str) -> tuple[str, float]:
    """``KEY=FRACTION`` -> (key, fraction in [0, 10])."""
    if "=" not in item:
        raise JointlabError("--perturb expects KEY=FRACTION (e.g. mass_scale=0.2), got "
                            f"{shown(item)}")
    k, v = item.split("=", 1)
    k = shown(k.strip()).strip("'")
    try:
        f = float(v)
    except ValueError:
        raise JointlabError(f"--perturb {k}: FRACTION={shown(v)} is not a number") from None
    if not (math.isfinite(f) and 0.0 <= f <= 10.0):
        raise JointlabError(f"--perturb {k}={shown(v)}: FRACTION must be in [0, 10]")
    return k.strip(), f


def sample_variants(name: str, perturb: Mapping[str, float], samples: int, seed: int,
                    base: Mapping[str, Any] | None = None) -> list[dict[str, float]]:
    """``samples`` draws of the perturbed keys, each uniform in nominal * (1 +- fraction)."""
    import numpy as np  # (the module is imported by the command's parser)

    if samples < 1 or samples > MAX_VARIANTS:
        raise JointlabError(f"--samples={samples} is out of range; allowed [1, {MAX_VARIANTS}]")
    if not 0 <= seed <= MAX_SEED:
        raise JointlabError(f"--seed={seed} is out of range; allowed [0, {MAX_SEED}]")
    from jointlab import experiments

    exp = experiments.get(name)
    resolved = exp.resolve(dict(base or {}))
    spread = perturb.get(MODEL_KEY)
    if spread is not None and "model_draw" not in resolved:
        raise JointlabError(f"--perturb {MODEL_KEY}={spread:g} draws a model file's "
                            f"parameters: it needs --set plant=FILE.json (plant "
                            f"{resolved.get('plant', 'of ' + name)!r} has no fit to draw from)")
    keys = [k for k in perturb if k != MODEL_KEY]
    nominal = []
    for k in keys:
        par = exp.param(k)
        if k not in resolved:  # a plant option the chosen plant does not take: resolve says so
            exp.resolve({**dict(base or {}), k: par.default})
        if par.kind != "float":
            raise JointlabError(f"--perturb {k}: only float keys can be perturbed ({k} is "
                                f"{par.allowed()})")
        v = float(resolved[k])
        f = perturb[k]
        if v == 0.0:
            raise JointlabError(f"--perturb {k}: its nominal value is 0, a fraction of it is "
                                "0; set a non-zero value with --set or use --grid")
        lo, hi = sorted((v * (1 - f), v * (1 + f)))
        if lo < par.lo or hi > par.hi:
            raise JointlabError(f"--perturb {k}={f:g}: {v:g} * (1 +- {f:g}) spans "
                                f"[{lo:g}, {hi:g}], outside the allowed [{par.lo:g}, {par.hi:g}]")
        nominal.append(v)
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.0, 1.0, size=(samples, len(keys)))
    vals = np.asarray(nominal) * (1.0 + u * np.asarray([perturb[k] for k in keys]))
    out: list[dict] = [{k: float(x) for k, x in zip(keys, row, strict=True)} for row in vals]
    if spread is not None:  # after the uniform draws: the other keys' values stay the same
        for row, d in zip(out, rng.integers(1, 2**31 - 1, size=samples), strict=True):
            row.update(model_draw=int(d), model_spread=float(spread))
    return out


def build_variants(name: str, grid: Sequence[str] = (), perturb: Sequence[str] = (),
                   samples: int | None = None, seed: int = 0,
                   sets: Mapping[str, Any] | None = None) -> tuple[list[dict], list[str]]:
    """Variants from the CLI's --grid, --perturb, --samples, --seed and --set; and the keys
    that vary (grid keys, then perturbed keys)."""
    from jointlab import experiments

    exp = experiments.get(name)
    sets = dict(sets or {})
    exp.resolve(sets)
    specs: dict[str, str] = {}
    for item in grid:  # every axis's key before any axis's values
        k, spec = parse_grid(item)
        if k in specs:
            raise JointlabError(f"--grid {k} given twice")
        exp.param(k)  # an unknown key raises listing the valid ones
        specs[k] = spec
    axes = {k: grid_values(name, k, spec) for k, spec in specs.items()}
    pert = dict(parse_perturb(x) for x in perturb)
    if set(pert) & set(axes):
        raise JointlabError(f"{sorted(set(pert) & set(axes))[0]} is both in --grid and --perturb")
    if pert and samples is None:
        raise JointlabError("--perturb needs --samples N")
    if samples is not None and not pert:
        raise JointlabError("--samples needs at least one --perturb KEY=FRACTION")
    if not axes and not pert:
        raise JointlabError("give at least one --grid KEY=START:STOP:N or --perturb with "
                            "--samples")
    total = math.prod(len(v) for v in axes.values()) * (samples if pert and samples else 1)
    if total > MAX_VARIANTS:
        sizes = " x ".join([str(len(v)) for v in axes.values()]
                           + ([f"{samples} samples"] if pert and samples else []))
        raise JointlabError(f"the sweep has {sizes} = {total} variants; a sweep takes at most "
                            f"{MAX_VARIANTS} (fewer grid points or samples, or several sweeps)")
    draws = sample_variants(name, pert, samples, seed, sets) \
        if pert and samples is not None else [{}]
    points = [dict(zip(axes, combo, strict=True)) for combo in itertools.product(*axes.values())]
    variants = [{**sets, **g, **d} for g in points for d in draws]
    return variants, list(axes) + [("model_draw" if k == MODEL_KEY else k) for k in pert]


def run_sweep(name: str, variants: Sequence[Mapping[str, Any]], backend: str = "local",
              address: str | None = None, workers: int = 2, chunk_size: int | None = None,
              fast: bool = True, margins: bool = True, progress: bool = False,
              keys: Sequence[str] | None = None,
              on_chunk: Callable[[pd.DataFrame], None] | None = None) -> pd.DataFrame:
    """Run the variants on ``backend`` ('local' or 'ray'); the table of ``run_batch``.
    ``on_chunk(table)``: called with each completed chunk's rows (``ChunkWriter``)."""
    from jointlab.sweep.backends import run_backend

    return run_backend(backend, name, list(variants), address=address, workers=workers,
                       chunk_size=chunk_size, fast=fast, margins=margins, progress=progress,
                       keys=keys, on_chunk=on_chunk)


__all__ = ["MAX_SEED", "MAX_VARIANTS", "build_variants", "grid_values", "parse_grid",
           "parse_perturb", "run_sweep", "sample_variants"]
