"""Keep numba's on-disk cache of the compiled loops in step with the code they inline.

numba invalidates a cached function only when its own file changes; the loops here inline
the control laws, the plant maps and the contact models of other files. ``guard`` hashes
those files and flushes the loops' cache index when the hash differs from the one recorded
beside the cache, so an edited law is compiled again instead of a stale copy being loaded.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import types
from pathlib import Path
from types import ModuleType
from typing import Any

import numba
from numba.core import event as _event

_LOG = logging.getLogger("jointlab.fast")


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


class CompileNotice(_event.Listener):
    """Says, once per process on the ``jointlab.fast`` logger (stderr by default, never
    stdout), that numba is compiling one of jointlab's cached kernels: a cache miss, paid once
    per install (and after an edit of the code it inlines), not once per process. ``compiled``
    records each outermost compile of a jointlab function as ``(qualified name, cached)``:
    what the tests read to show that a second process compiles nothing."""

    def __init__(self) -> None:
        self._depth = threading.local()
        self.said = False
        self.compiled: list[tuple[str, bool]] = []

    def on_start(self, event: Any) -> None:
        depth = getattr(self._depth, "n", 0)
        self._depth.n = depth + 1
        disp = (event.data or {}).get("dispatcher")
        fn = getattr(disp, "py_func", None)
        module = getattr(fn, "__module__", "") or ""
        if depth or not (module == "jointlab" or module.startswith("jointlab.")):
            return  # a callee compiled inside its caller, or not one of ours
        cached = type(getattr(disp, "_cache", None)).__name__ not in ("NullCache", "NoneType")
        name = f"{module}.{getattr(fn, '__qualname__', '?')}"
        self.compiled.append((name, cached))
        if cached and not self.said:
            self.said = True
            _LOG.warning("jointlab: compiling %s and the kernels it calls with numba, once "
                         "per install (kept in numba's on-disk cache; tens of seconds, minutes "
                         "on a busy machine)", name)

    def on_end(self, event: Any) -> None:
        self._depth.n = max(0, getattr(self._depth, "n", 1) - 1)


#: the process's one notice (registered on import of any compiled path)
NOTICE = CompileNotice()
_event.register("numba:compile", NOTICE)
