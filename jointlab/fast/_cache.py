"""Keep numba's on-disk cache of the compiled loops in step with the code they inline.

numba invalidates a cached function only when its own file changes; the loops here inline
the control laws, the plant maps and the contact models of other files. ``guard`` hashes
those files and flushes the loops' cache index when the hash differs from the one recorded
beside the cache, so an edited law is compiled again instead of a stale copy being loaded.
"""

from __future__ import annotations

import hashlib
import types
from pathlib import Path
from types import ModuleType
from typing import Any

import numba


def rebind(fn, deps: dict, name: str | None = None):
    """``fn``'s own code as a new function whose globals ``deps`` override (e.g. its callees
    by compiled ones, ``np`` by a vector-math namespace). ``name`` also renames it, so that
    numba caches it apart from ``fn``."""
    f = types.FunctionType(fn.__code__, {**fn.__globals__, **deps}, name or fn.__name__,
                           fn.__defaults__, fn.__closure__)
    if name is not None:
        f.__qualname__ = name
    return f


def njit_nonrt(**options: Any) -> Any:
    """``numba.njit(cache=True, **options)`` without numba's runtime (NRT), for a compiled
    function that allocates nothing: its reference counting of each array it reads from a
    tuple or takes a view of (a locked atomic increment and decrement each) is then gone.
    (Arrays passed in are borrowed either way; such a function cannot allocate.)"""
    opts: dict[str, Any] = {"cache": True, **_NO_NRT, **options}
    return numba.njit(**opts)


def _no_nrt() -> dict[str, Any]:
    """numba's (internal) option that compiles without its runtime, where this numba has it;
    else nothing: the same functions, with reference counting (slower, the same numbers)."""
    try:
        from numba.core.options import DefaultOptions
    except ImportError:
        return {}
    return {"_nrt": False} if hasattr(DefaultOptions, "_nrt") else {}


_NO_NRT = _no_nrt()


def guard(tag: str, dispatchers: list, modules: list[ModuleType]) -> None:
    """Flush the cache of ``dispatchers`` unless ``modules``' sources hash as last time."""
    h = hashlib.sha256()
    for m in modules:
        if m.__file__ is None:
            raise TypeError(f"guard: module {m.__name__} has no source file to hash")
        h.update(Path(m.__file__).read_bytes())
    digest = h.hexdigest()
    cache = getattr(dispatchers[0], "_cache", None)
    path = getattr(cache, "cache_path", None)
    if path is None:  # caching off (e.g. NUMBA_DISABLE_JIT)
        return
    stamp = Path(path) / f"jointlab-{tag}.deps"
    try:
        if stamp.read_text() == digest:
            return
    except OSError:
        pass
    for d in dispatchers:
        d._cache.flush()
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # read-only install: numba then compiles in memory each run
        pass
