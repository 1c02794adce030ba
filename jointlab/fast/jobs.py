"""What the compiled loop drivers share: turning a case into arrays and arrays into a Log.

``start_job`` checks a run's rates as ``simulate`` does and samples its reference (cached
for the many variants of a batch that share it); ``job_meta`` / ``job_log`` give the Log
``simulate`` gives; ``group_jobs`` and ``shared_rows`` batch equal-length jobs. A driver
(``jointlab.fast.hydraulic``, ``jointlab.fast.electric``) raises ``Unsupported`` for a block
it has no compiled form of; callers then run ``simulate``.
"""

from __future__ import annotations

import numpy as np

from jointlab.disturbances import NoDisturbance, TorqueSteps
from jointlab.errors import JointlabError
from jointlab.log import Log, column_units, command_limits
from jointlab.sensing import N_NOISE, noise_sequence
from jointlab.signals import Start, StartState
from jointlab.simulate import time_grid


class Unsupported(Exception):
    """This case has a block the compiled loops do not know; simulate it in Python."""


def start_job(plant, reference, duration: float, control_period: float | None,
              x0: Start | None, seed: int | None):
    """``simulate``'s time grid, the sampled reference (both cached) and the plant reset to
    x0: (control period [s], plant periods per control period, t (n,) [s], ref (4, n))."""
    period, n_sub, n = time_grid(plant, duration, control_period)
    t = cached(("t", n, period), lambda: np.arange(n) * period)
    ref = cached((reference, n, period), lambda: sample_reference(reference, t))
    x0 = x0 or StartState(0.0, 0.0)
    plant.reset(x0.theta, x0.theta_dot, x0.tau, seed=seed)
    return period, n_sub, t, ref


def plant_times(t: np.ndarray, n_sub: int, dt: float) -> np.ndarray:
    """Times [s] of every plant period: n_sub per control period t."""
    return (t[:, None] + np.arange(n_sub)[None, :] * dt).ravel() if n_sub > 1 else t


def job_meta(plant, period: float, meta: dict | None) -> dict:
    """A job's meta: the caller's, plus (under "_m") what ``simulate`` puts in its Log."""
    m = {"plant": plant.name, "command": plant.command_name, "control_period_s": period,
         "command_limits": command_limits(plant)}
    if not plant.sensing.is_ideal:
        m["sensing"] = plant.sensing.as_meta()
    return dict(meta or {}) | {"_m": m}


def sensing_arrays(plant, n: int, seed: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The sensing vector of ``plant.sensing`` (layout ``jointlab.sensing.S_*``) and the
    noise draws (n, N_NOISE) ``simulate`` gives its sensors (zeros when ideal; both cached
    read-only arrays that the variants of a batch share)."""
    sp = plant.sensing
    sv = cached(("sense", sp), sp.vector)
    if sp.is_ideal:
        return sv, cached(("sense0", n), lambda: np.zeros((n, N_NOISE)))
    return sv, cached(("sense", n, seed), lambda: noise_sequence(n, seed))


def job_log(t: np.ndarray, ref: np.ndarray, head: dict, tail: dict, meta: dict) -> Log:
    """The Log ``simulate`` gives: t, the ``head`` columns, the reference (theta_ref,
    theta_dot_ref, tau_ff), the ``tail`` columns; the meta of ``job_meta`` with units."""
    cols = {"t": t, **head, "theta_ref": ref[0], "theta_dot_ref": ref[1], "tau_ff": ref[3],
            **tail}
    meta = dict(meta)
    m = meta.pop("_m")
    m["units"] = column_units(cols, m["command"])
    m.update(meta)
    return Log(cols, m)


def group_jobs(jobs: list) -> dict[tuple[int, int], list[int]]:
    """Indices of the jobs by (control periods, plant periods per control period): each
    group runs as one batch."""
    groups: dict[tuple[int, int], list[int]] = {}
    for i, jb in enumerate(jobs):
        groups.setdefault((len(jb.t), jb.n_sub), []).append(i)
    return groups


def time_only(dist, t: np.ndarray) -> np.ndarray | None:
    """A time-only disturbance evaluated on the plant times t, or None if it reads state."""
    if dist is None or type(dist) is NoDisturbance:
        return np.zeros_like(t)
    if type(dist) is TorqueSteps:
        idx = np.searchsorted(np.asarray(dist.times, dtype=float), t, side="right") - 1
        vals = np.asarray(dist.values, dtype=float)
        return np.where(idx >= 0, vals[np.clip(idx, 0, None)], 0.0)
    return None


_CACHE: dict = {}


def _value_key(x) -> bool:
    """Whether x is safe as part of a cache key: a number, a string, None or a frozen
    dataclass (compared by value; an object compared by identity could change after)."""
    if x is None or isinstance(x, (int, float, str)):
        return True
    params = getattr(type(x), "__dataclass_params__", None)
    return bool(params is not None and params.frozen)


def cached(key: tuple, make):
    """A read-only array for a key of values (time bases, references, time-only torques
    that many variants share); other keys are not cached."""
    if not all(_value_key(k) for k in key):
        return make()
    try:
        hit = _CACHE.get(key)
    except TypeError:  # a frozen dataclass holding something unhashable
        return make()
    if hit is None:
        if len(_CACHE) > 512:
            _CACHE.clear()
            _BASES.clear()
        made = make()
        hit = made.view()
        hit.flags.writeable = False
        _CACHE[key] = hit
        if made.flags.c_contiguous and made.flags.writeable:
            _BASES[id(hit)] = made
    return hit


#: the writable array under each cached read-only view (by the view's id; a view is held by
#: the cache while its entry is here, so its id is not reused)
_BASES: dict[int, np.ndarray] = {}


def kernel_input(a: np.ndarray) -> np.ndarray:
    """``a`` as a writable C-contiguous array for a kernel that only reads it (numba compiles
    read-only arrays as another type): a cached array's own memory, no copy; a writable
    contiguous array itself; anything else copied."""
    base = _BASES.get(id(a))
    if base is not None:
        return base
    if a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, order="C")


def sample_reference(reference, t: np.ndarray) -> np.ndarray:
    """The reference on the control times t [s] as a (4, n) array (theta, theta_dot,
    theta_ddot, tau_ff); refuses NaN or inf."""
    r = reference.sample(t)
    ref = np.empty((4, t.size))
    for i, a in enumerate((r.theta, r.theta_dot, r.theta_ddot, r.tau_ff)):
        ref[i] = np.broadcast_to(np.asarray(a, dtype=float), t.shape)
    if not np.all(np.isfinite(ref)):
        raise JointlabError("reference contains NaN or inf")
    return ref


def stacked_hands(jobs: list, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The jobs' hand tables stacked (one (rows, 4) table a job that has a hand; one zero
    table when none has) and each job's index into them (-1: no hand)."""
    tables = [j.hand for j in jobs if j.hand is not None]
    hands = np.stack(tables) if tables else np.zeros((1, rows, 4))
    idx = np.full(len(jobs), -1, dtype=np.int64)
    c = 0
    for q, j in enumerate(jobs):
        if j.hand is not None:
            idx[q] = c
            c += 1
    return hands, idx


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two arrays hold the same bytes (0.0 and -0.0 differ, as they may in a run)."""
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(
        np.ascontiguousarray(a).view(np.uint8), np.ascontiguousarray(b).view(np.uint8))


def _sketch(a: np.ndarray) -> tuple:
    """A cheap key of an array (shape, dtype and ~64 of its elements' bytes): equal arrays
    have equal sketches; arrays with equal sketches are compared in full."""
    flat = a.reshape(-1)
    step = max(1, flat.size // 64)
    return a.shape, a.dtype.str, flat[::step].tobytes(), flat[-1:].tobytes()


def shared_rows(arrays: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Stack equal arrays once: (unique stack, index of each input). Equal means the same
    bytes; found by object, then by a sketch of the values and a full comparison (hashing
    every array's bytes cost a single 10 s loop ~40 % of its kernel time)."""
    if len(arrays) == 1:
        return np.stack(arrays), np.zeros(1, dtype=np.int64)
    by_id: dict[int, int] = {}  # the same (cached) array object
    by_sketch: dict[tuple, list[int]] = {}
    uniq: list[np.ndarray] = []
    idx = np.empty(len(arrays), dtype=np.int64)
    for i, a in enumerate(arrays):
        j = by_id.get(id(a))
        if j is None:
            cands = by_sketch.setdefault(_sketch(a), [])
            j = next((c for c in cands if _same_bits(uniq[c], a)), None)
            if j is None:
                j = len(uniq)
                cands.append(j)
                uniq.append(a)
            by_id[id(a)] = j
        idx[i] = j
    return np.stack(uniq), idx
