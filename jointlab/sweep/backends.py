"""Sweep backends, one signature: the variants cut into chunks, each chunk a ``run_batch``.

* ``local``: a pool of ``workers`` processes on this machine (spawned, one numba thread
  each); one worker runs in this process.
* ``ray``: each chunk a Ray task (1 CPU) on the cluster at ``address``, or on a local Ray
  started here when no address is given (and stopped again). Every node needs jointlab
  installed (``pip install jointlab[ray]``).

Rows come back in variant order, so every backend gives the same table.
"""

from __future__ import annotations

import math
import socket
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import pandas as pd

from jointlab.errors import JointlabError

BACKENDS = ("local", "ray")


def chunk_bounds(n: int, chunk_size: int | None, workers: int) -> list[tuple[int, int]]:
    """[start, stop) of each chunk. ``chunk_size`` None: guided, each chunk a 1 / (4
    workers) share of the variants left (16..2000): large chunks first (few tables to pass
    back), small ones last, so the workers finish within ~16 variants of each other (equal
    chunks of n / (8 workers) left one worker up to a chunk, ~14 s of a 10,000-run arm
    sweep, running alone at the end)."""
    if chunk_size is not None:
        if chunk_size < 1:
            raise JointlabError(f"chunk_size={chunk_size} is out of range; allowed >= 1")
        return [(s, min(n, s + chunk_size)) for s in range(0, n, chunk_size)]
    out: list[tuple[int, int]] = []
    s = 0
    while s < n:
        size = min(2000, max(16, math.ceil((n - s) / max(1, 4 * workers))))
        out.append((s, min(n, s + size)))
        s += size
    return out


def run_chunk(name: str, start: int, variants: list[dict[str, Any]], keys: list[str],
              fast: bool, margins: bool) -> tuple[pd.DataFrame, list[str]]:
    """One chunk in a worker: its part of the ``run_batch`` table, and the reasons some of
    its variants ran in Python (the caller says each once: a worker's own log line would
    come once per worker locally and never from a Ray node)."""
    import numba

    from jointlab.batch import run_batch

    numba.set_num_threads(1)
    reasons: list[str] = []

    def note(_name: str, reason: str) -> None:
        if reason not in reasons:
            reasons.append(reason)

    df = run_batch(name, variants, fast=fast, margins=margins, start_index=start, keys=keys,
                   checked=True, on_fallback=note)
    return df, reasons


def _local(name: str, chunks: list[tuple[int, list[dict[str, Any]]]], keys: list[str], fast: bool,
           margins: bool, workers: int, address: str | None,
           finished: Callable[[int, pd.DataFrame, list[str]], None]) -> list[pd.DataFrame]:
    if address is not None:
        raise JointlabError("--address is for --backend ray")
    out: dict[int, pd.DataFrame] = {}
    if workers <= 1 or len(chunks) == 1:
        from jointlab import batch

        for i, (start, vs) in enumerate(chunks):
            out[i] = batch.run_batch(name, vs, fast=fast, margins=margins, start_index=start,
                                     keys=keys, checked=True)  # says its fallbacks itself
            finished(i, out[i], [])
        return [out[i] for i in range(len(chunks))]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")
    # one thread a worker by numba.set_num_threads(1) in run_chunk, not by NUMBA_NUM_THREADS:
    # an environment value set after numba read its config makes its next compile fail
    # ("Cannot set NUMBA_NUM_THREADS to a different value once the threads have been
    # launched"), which a worker hit on its first chunk after the cache was invalidated
    pool = ProcessPoolExecutor(max_workers=min(workers, len(chunks)), mp_context=ctx)
    interrupted = False
    try:
        futs = {pool.submit(run_chunk, name, start, vs, keys, fast, margins): i
                for i, (start, vs) in enumerate(chunks)}
        for f in as_completed(futs):
            i = futs[f]
            out[i], reasons = f.result()
            finished(i, out[i], reasons)
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        if interrupted:  # do not wait for the running chunks: stop their workers
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
        pool.shutdown(wait=not interrupted, cancel_futures=True)
    return [out[i] for i in range(len(chunks))]


def _probe(address: str, timeout_s: float = 3.0) -> None:
    """Fail at once, with one line, when nothing listens at a HOST:PORT (or ray://HOST:PORT)
    address: Ray itself keeps retrying a dead address for minutes. ``auto`` / ``local`` and
    other forms are left to Ray."""
    hostport = address.removeprefix("ray://")
    if address in ("auto", "local") or "/" in hostport:
        return
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise JointlabError(f"--address {address!r}: expected HOST:PORT (port 1-65535), "
                            "ray://HOST:PORT, or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise JointlabError(f"--address {address!r}: nothing answers there within "
                            f"{timeout_s:g} s ({e.strerror or type(e).__name__}); is the Ray "
                            "head running (ray start --head)?") from None


def _ray(name: str, chunks: list[tuple[int, list[dict[str, Any]]]], keys: list[str], fast: bool,
         margins: bool, workers: int, address: str | None,
         finished: Callable[[int, pd.DataFrame, list[str]], None]) -> list[pd.DataFrame]:
    try:
        import ray
    except ModuleNotFoundError:
        raise JointlabError("--backend ray needs Ray: pip install 'jointlab[ray]'") from None
    started = False
    if not ray.is_initialized():
        if address is not None:
            _probe(address)
            try:
                ray.init(address=address, log_to_driver=False)
            except Exception as e:  # noqa: BLE001 (Ray raises several kinds)
                raise JointlabError(f"--address {address!r}: no Ray cluster there "
                                    f"({type(e).__name__}: {str(e).splitlines()[0][:160]})"
                                    ) from None
        else:
            # "local": a private Ray, never one already running here (nor RAY_ADDRESS)
            ray.init(address="local", num_cpus=max(1, workers), include_dashboard=False,
                     log_to_driver=False)
        started = True
    try:
        task = ray.remote(num_cpus=1)(run_chunk)
        refs = [task.remote(name, start, vs, keys, fast, margins) for start, vs in chunks]
        index = {r: i for i, r in enumerate(refs)}
        out: dict[int, pd.DataFrame] = {}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for r in done:
                i = index[r]
                out[i], reasons = ray.get(r)
                finished(i, out[i], reasons)
        return [out[i] for i in range(len(chunks))]
    finally:
        if started:
            ray.shutdown()


def run_backend(backend: str, name: str, variants: Sequence[Mapping[str, Any]], *,
                address: str | None = None, workers: int = 2, chunk_size: int | None = None,
                fast: bool = True, margins: bool = True, progress: bool = False,
                keys: Sequence[str] | None = None,
                on_chunk: Callable[[pd.DataFrame], None] | None = None) -> pd.DataFrame:
    """All variants on ``backend``; the ``run_batch`` table in variant order.
    ``on_chunk(table)`` is called with each chunk's table as it completes (e.g. to write it:
    an interrupted sweep then keeps every completed chunk)."""
    from jointlab import experiments
    from jointlab.batch import say_fallback, variant_keys

    if backend not in BACKENDS:
        raise JointlabError(f"unknown backend {backend!r}; available: {', '.join(BACKENDS)}")
    if not 1 <= workers <= 1024:
        raise JointlabError(f"workers={workers} is out of range; allowed [1, 1024]")
    exp = experiments.get(name)
    vs = [dict(v) for v in variants]
    for v in vs:  # every mistake before anything runs
        exp.resolve(v)
    cols = list(keys) if keys is not None else variant_keys(vs)
    cols += [k for k in variant_keys(vs) if k not in cols]
    chunks = [(s, vs[s:e]) for s, e in chunk_bounds(len(vs), chunk_size, workers)]
    from tqdm import tqdm

    bar = tqdm(total=len(vs), unit="variant", disable=not progress, file=sys.stderr,
               desc=f"{name} [{backend}]")
    def done(i: int, part: pd.DataFrame, fallbacks: list[str]) -> None:
        for reason in fallbacks:  # once per reason in this process, whichever worker ran it
            say_fallback(name, reason)
        bar.update(len(chunks[i][1]))
        if on_chunk is not None:
            on_chunk(part)

    try:
        fn = _local if backend == "local" else _ray
        parts = fn(name, chunks, cols, fast, margins, workers, address, done)
    finally:
        bar.close()
    return merge(parts, name, cols)


def merge(parts: list[pd.DataFrame], name: str, keys: list[str]) -> pd.DataFrame:
    """The chunks' tables as one, columns as ``jointlab.batch.table`` orders them."""
    from jointlab.batch import table

    df = pd.concat(parts, ignore_index=True)
    order = table([], name, keys).columns.tolist()
    metrics = [c for c in df.columns if c not in order]
    fixed = order[:1 + len(keys)]
    return df[fixed + metrics + order[1 + len(keys):]]


__all__ = ["BACKENDS", "chunk_bounds", "run_backend", "run_chunk"]
