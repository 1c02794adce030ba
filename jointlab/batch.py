"""Run many variants of one experiment and get their metrics as one table.

``run_batch(name, variants)`` gives the rows that ``run_experiment(name, variant)`` would
give one by one: the same parameters, the experiment's own cases, its own metrics function
and claims. Loops the compiled path knows (``jointlab.fast``: the paper's and the physical
hydraulic plants with the hydraulic controller stack, the electric elbow, the limbs) run
there, in parallel; any other variant runs through
``run_experiment``. A variant whose loop diverges gets ``diverged = True``, its error text
and NaN metrics instead of stopping the batch.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import pandas as pd

from jointlab import experiments
from jointlab.design.margins import disabled as no_margins
from jointlab.errors import JointlabError
from jointlab.simulate import Diverged

_LOG = logging.getLogger("jointlab.batch")
#: variants turned into arrays at once (bounds memory: ~n_steps * 56 B per case)
CHUNK = 256


def claim_columns(name: str) -> list[str]:
    """Column names of the experiment's claims: ``claim_<metric>`` (suffixed if repeated)."""
    out: list[str] = []
    for c in experiments.get(name).claims:
        col = f"claim_{c.metric}"
        k = 2
        while col in out:
            col = f"claim_{c.metric}_{k}"
            k += 1
        out.append(col)
    return out


_COLS: dict[str, list[str]] = {}


def _claim_columns(name: str) -> list[str]:
    if name not in _COLS:
        _COLS[name] = claim_columns(name)
    return _COLS[name]


def _cell(v: Any) -> Any:
    if isinstance(v, tuple):
        return ",".join(f"{x:g}" for x in v)
    return v


def _row(name: str, index: int, keys: Sequence[str], params: dict, metrics: dict | None,
         error: str, diverged: bool, fast: bool) -> dict:
    exp = experiments.get(name)
    row: dict[str, Any] = {"variant": index}
    row.update({k: _cell(params[k]) for k in keys})
    row.update(metrics or {})
    row["diverged"] = diverged
    row["error"] = error
    row["fast"] = fast
    if metrics:
        holds = [c.holds(metrics.get(c.metric)) for c in exp.claims]  # as check_claims
    else:
        holds = [False] * len(exp.claims)
    for col, h in zip(_claim_columns(name), holds, strict=True):
        row[col] = bool(h)
    row["claims_hold"] = bool(all(holds)) if holds else not error
    return row


def _slow(name: str, index: int, keys: Sequence[str], overrides: Mapping,
          built: experiments.Built | None = None) -> dict:
    """One variant through ``build_cases`` (unless ``built`` already is) + ``run_built``
    (the Python loop)."""
    if built is None:
        try:
            built = experiments.build_cases(name, overrides)
        except JointlabError as e:  # a build error: the row gets the resolved params
            params = experiments.get(name).resolve(overrides)
            return _row(name, index, keys, params, None, str(e), False, False)
    try:
        res = experiments.run_built(built, plots=False)
    except Diverged as e:
        return _row(name, index, keys, built.params, None, str(e), True, False)
    except JointlabError as e:
        return _row(name, index, keys, built.params, None, str(e), False, False)
    return _row(name, index, keys, built.params, res.metrics, "", False, False)


def _fast_row(name: str, index: int, keys: Sequence[str], built: experiments.Built,
              jobs: list, res: list, on_fallback: Callable[[str, str], None]) -> dict:
    """The row of a variant whose compiled jobs gave ``res`` (a Log or Diverged each)."""
    params = built.params
    # a compiled job that ran in Python after all says why (``reran``)
    reran = next((j.reran for j in jobs if getattr(j, "reran", "")), "")
    compiled = not reran
    if reran:
        on_fallback(name, reran)
    bad = next((r for r in res if isinstance(r, Diverged)), None)
    if bad is not None:
        return _row(name, index, keys, params, None, str(bad), True, compiled)
    try:
        m = built.metrics(dict(zip([c.label for c in built.cases], res, strict=True)))
    except JointlabError as e:
        return _row(name, index, keys, params, None, str(e), False, compiled)
    return _row(name, index, keys, params, m, "", False, compiled)


def _run_chunk(name: str, items: list[tuple[int, Mapping]], keys: Sequence[str],
               fast: bool, on_fallback: Callable[[str, str], None]) -> list[dict]:
    from jointlab.fast import Unsupported, prepare, run_jobs

    exp = experiments.get(name)
    rows: dict[int, dict] = {}
    pending: list[tuple[int, experiments.Built, int, int]] = []  # index, built, start, n
    jobs: list = []
    for index, ov in items:
        built: experiments.Built | None = None
        if fast:
            try:
                built = experiments.build_cases(name, ov)
                mine = [prepare(c.plant, c.controller, c.reference, c.duration,
                                c.disturbance, c.x0, c.control_period, c.seed,
                                {"case": c.label}) for c in built.cases]
            except Unsupported as e:  # runs in Python below, from the cases just built
                on_fallback(name, str(e))
            except JointlabError as e:  # a build error: the row gets the resolved params
                rows[index] = _row(name, index, keys, exp.resolve(ov), None, str(e), False,
                                   True)
                continue
            else:
                if mine and all(getattr(j, "run_alone", False) for j in mine):
                    # (limb runs) at once: the chunk never holds all its Logs
                    rows[index] = _fast_row(name, index, keys, built, mine, run_jobs(mine),
                                            on_fallback)
                else:  # run with the chunk's others (in parallel)
                    pending.append((index, built, len(jobs), len(mine)))
                    jobs += mine
                continue
        rows[index] = _slow(name, index, keys, ov, built)
    results = run_jobs(jobs) if jobs else []
    for index, built, start, n in pending:
        rows[index] = _fast_row(name, index, keys, built, jobs[start:start + n],
                                results[start:start + n], on_fallback)
    return [rows[i] for i, _ in items]


_SAID: set[tuple[str, str]] = set()


def say_fallback(name: str, reason: str) -> None:
    """Say once per process and reason that variants of ``name`` run in Python (the
    compiled path has no form of a block), so that a slow batch is never a silent one."""
    if (name, reason) not in _SAID:
        _SAID.add((name, reason))
        _LOG.warning("jointlab: %s: the compiled path does not support %s; those variants "
                     "run in Python (column fast = False)", name, reason)


def variant_keys(variants: Sequence[Mapping[str, Any]]) -> list[str]:
    """The keys set in any variant, in order of first appearance."""
    keys: list[str] = []
    for v in variants:
        keys += [k for k in v if k not in keys]
    return keys


def run_batch(name: str, variants: Sequence[Mapping[str, Any]], *, fast: bool = True,
              margins: bool = True, start_index: int = 0, keys: Sequence[str] | None = None,
              progress: Callable[[int], None] | None = None, checked: bool = False,
              on_fallback: Callable[[str, str], None] | None = None) -> pd.DataFrame:
    """Metrics of each variant (``--set`` overrides) of experiment ``name`` as a DataFrame.

    Columns: ``variant`` (start_index + position), the variant keys, the metrics (SI units in
    their names), ``diverged``, ``error``, ``fast`` (compiled path used), ``claim_<metric>``
    per claim and ``claims_hold``. ``fast=False`` runs every variant through
    ``run_experiment``. ``margins=False`` leaves out the loop margins (``jointlab.design.margins``,
    ~10 ms a variant with python-control) for large Monte Carlo runs. Every variant is
    checked before anything runs: a bad key or value raises a JointlabError naming it.
    ``progress(n)`` is called after each chunk of n; ``checked=True`` skips the up-front check
    (the caller did it). ``on_fallback(name, reason)`` is called for each variant the
    compiled path does not take (default ``say_fallback``: once per process and reason on
    the ``jointlab.batch`` logger; a sweep's workers hand the reasons to the caller's
    process instead, which says each once).
    """
    exp = experiments.get(name)
    variants = list(variants)
    if not checked:
        for v in variants:
            exp.resolve(v)
    keys = list(keys) if keys is not None else variant_keys(variants)
    said = say_fallback if on_fallback is None else on_fallback
    rows: list[dict] = []
    for s in range(0, len(variants), CHUNK):
        items = [(start_index + s + i, v) for i, v in enumerate(variants[s:s + CHUNK])]
        if margins:
            rows += _run_chunk(name, items, keys, fast, said)
        else:
            with no_margins():
                rows += _run_chunk(name, items, keys, fast, said)
        if progress is not None:
            progress(len(items))
    return table(rows, name, keys)


def table(rows: list[dict], name: str, keys: Sequence[str]) -> pd.DataFrame:
    """Rows to a DataFrame with a fixed column order (metrics in order of appearance)."""
    fixed = ["variant", *keys]
    tail = ["diverged", "error", "fast", *claim_columns(name), "claims_hold"]
    metrics: list[str] = []
    for r in rows:
        metrics += [k for k in r if k not in fixed and k not in tail and k not in metrics]
    df = pd.DataFrame(rows, columns=fixed + metrics + tail)
    for k in metrics:
        df[k] = pd.to_numeric(df[k], errors="coerce").astype(float)
    for k in ("diverged", "fast", "claims_hold", *claim_columns(name)):
        df[k] = df[k].astype(bool)
    df["error"] = df["error"].fillna("").astype(str)
    return df.reset_index(drop=True)


def run_one_by_one(name: str, variants: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    """The reference: ``run_experiment`` per variant, the same table as ``run_batch``."""
    keys = variant_keys(variants)
    rows = [_slow(name, i, keys, v) for i, v in enumerate(variants)]
    return table(rows, name, keys)


__all__ = ["CHUNK", "claim_columns", "run_batch", "run_one_by_one", "say_fallback", "table",
           "variant_keys"]
