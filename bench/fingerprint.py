"""A fingerprint of every number jointlab gives, to compare two versions of the code.

    python bench/fingerprint.py OUT.json            # write this tree's fingerprint
    python bench/fingerprint.py OUT.json --compare BASE.json   # and list what moved
    python bench/fingerprint.py OUT.json --set sensing=ideal --compare BASE.json

For every run of ``jointlab reproduce`` (defaults and variants) it records each metric
(exact, as ``float.hex``) and a SHA-256 of every log column; for a batch of variants of each
experiment the compiled kernels can run it records the batch table (fast path, and the
one-by-one reference), and the lanes path's theta for a grid of gains. A redesign that keeps
every number gives the same file. Exit code 1 when ``--compare`` finds a difference.

``--set KEY=VALUE`` (repeatable) adds that key to every run, batch variant and lanes case
of an experiment that takes it (every shipped one, the limbs' too); the batch tables then
leave out its
column, so a fingerprint with ``--set sensing=ideal`` compares with one of a tree that had
no such key (``sensing=ideal`` must reproduce that tree's numbers bit for bit).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys

import numpy as np

from jointlab import convergence


def _num(v):
    if isinstance(v, float | np.floating):
        v = float(v)
        return v.hex() if math.isfinite(v) else repr(v)
    if isinstance(v, bool | np.bool_ | int | np.integer | str) or v is None:
        return v if not isinstance(v, np.generic) else v.item()
    if isinstance(v, tuple | list):
        return [_num(x) for x in v]
    return repr(v)


def _col_hash(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes()
                          ).hexdigest()[:16]


#: metrics that are wall-clock times (``jointlab.convergence.WALL_CLOCK``, and the fit time's
#: name before it followed the key rule, ``fit_seconds``): they move with the machine's load
#: on every run, so ``--compare`` does not count them
WALL_CLOCK = convergence.WALL_CLOCK | {"fit_seconds"}


def _taken(name: str, extra: dict | None) -> dict:
    """The keys of ``extra`` that experiment ``name`` takes; a key renamed by the naming rule
    (``jointlab.params.RENAMED``, e.g. ``tau_des`` -> ``tau_des_nm``) is mapped to the new
    name the experiment takes, so one ``--set`` works on a tree before and after the rename
    (the fingerprint itself holds no key names: runs are labelled by ``reproduce``'s
    variants, batch tables by their variant keys, none of them renamed)."""
    from jointlab import experiments

    try:
        from jointlab.params import RENAMED
    except ImportError:  # a tree before the rename
        RENAMED = {}  # noqa: N806
    keys = {p.name for p in experiments.get(name).params}
    out = {}
    for k, v in (extra or {}).items():
        k = next((n for n in RENAMED.get(k, ()) if n in keys), k)
        if k in keys:
            out[k] = v
    return out


def runs(extra: dict | None = None) -> dict:
    from jointlab import experiments
    from jointlab.reproduce import _variants

    out = {}
    for name, sets, label, _f, _n in _variants():
        res = experiments.run_experiment(name, dict(sets) | _taken(name, extra), plots=False)
        out[f"{name}[{label}]"] = {
            "metrics": {k: _num(v) for k, v in res.metrics.items()},
            "logs": {lab: {c: _col_hash(lg[c]) for c in lg.names}
                     for lab, lg in res.logs.items()},
        }
    return out


#: batches: experiment, variants
BATCHES = (
    ("hyd-step", [{"k_pos": k, "k_vel": v} for k in (1500.0, 4500.0, 12000.0)
                  for v in (60.0, 250.0)] + [{"mass_scale": 1.3, "leakage_scale": 0.5}]),
    ("hyd-push", [{"mass_scale": 0.8}, {"valve_gain_scale": 1.2}]),
    ("tbvc-torque", [{"kd_max": 20.0}, {"kp": 0.3}]),
)


def batches(extra: dict | None = None) -> dict:
    from jointlab.batch import run_batch, run_one_by_one

    extra = dict(extra or {})
    out = {}
    for name, variants in BATCHES:
        taken = _taken(name, extra)
        variants = [v | taken for v in variants]
        for tag, df in (("fast", run_batch(name, variants)),
                        ("slow", run_one_by_one(name, variants))):
            cols = {c: [_num(x) for x in df[c].tolist()] for c in df.columns
                    if c != "fast" and c not in taken}
            out[f"{name}:{tag}"] = cols
    return out


def lanes(extra: dict | None = None) -> dict:
    from jointlab import experiments
    from jointlab.fast import prepare
    from jointlab.fast.lanes import simulate_lanes

    jobs = []
    for k in np.linspace(1000.0, 20000.0, 5):
        for v in np.linspace(20.0, 400.0, 5):
            c = experiments.build_cases("hyd-step", {"k_pos": float(k), "k_vel": float(v),
                                                     "settle_s": 0.8, **(extra or {})}).cases[0]
            jobs.append(prepare(c.plant, c.controller, c.reference, c.duration,
                                c.disturbance, c.x0))
    th, status = simulate_lanes(jobs)
    return {"theta": _col_hash(th), "status": status.tolist()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--compare", default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="add this key to every case (repeatable)")
    a = ap.parse_args(argv)
    extra = {}
    for kv in a.set:
        k, sep, v = kv.partition("=")
        if not sep or not k:
            ap.error(f"--set {kv!r}: expected KEY=VALUE")
        extra[k.strip()] = v.strip()
    fp = {"runs": runs(extra), "batches": batches(extra), "lanes": lanes(extra)}
    with open(a.out, "w") as f:
        json.dump(fp, f, indent=1, sort_keys=True)
    if a.compare is None:
        return 0
    with open(a.compare) as f:
        base = json.load(f)
    diffs = []

    def walk(x, y, path):
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted((set(x) | set(y)) - WALL_CLOCK):
                if k not in x or k not in y:
                    diffs.append(f"{path}/{k}: only in {'new' if k in x else 'base'}")
                else:
                    walk(x[k], y[k], f"{path}/{k}")
        elif x != y and path.rsplit("/", 1)[-1] not in WALL_CLOCK:
            diffs.append(f"{path}: {str(y)[:80]} -> {str(x)[:80]}")

    walk(fp, base, "")
    for d in diffs:
        print(d)
    print(f"{len(diffs)} differences")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
