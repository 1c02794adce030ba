"""Keep numba's on-disk cache of the compiled loops in step with the code they inline.

numba invalidates a cached function only when its own file changes; the loops here inline
the control laws, the plant maps and the contact models of other files. ``guard`` hashes
those files and flushes the loops' cache index when the hash differs from the one recorded
beside the cache, so an edited law is compiled again instead of a stale copy being loaded.
On import it also makes the first compile of each of jointlab's cached functions one
process's work: two processes that miss the cache at once (e.g. two test workers) take
turns on a file lock beside the cache, and the second loads what the first saved instead of
compiling it again (``_compile_taking_turns``).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import threading
import time
import types
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numba
import numba.core.dispatcher
from numba.core import event as _event
from numba.core import sigutils
from numba.core.compiler_lock import global_compiler_lock

try:
    import fcntl
except ImportError:  # not POSIX: each process compiles its own copy, as numba does
    fcntl = None  # type: ignore[assignment]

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


#: how long a process waits for another one's compile of the same loop before compiling
#: its own copy [s] (a cold compile takes tens of seconds, minutes on a busy machine)
LOCK_WAIT_S = 900.0
#: the process's outermost locked compile in progress (under numba's compiler lock)
_HOLDING = threading.local()


@contextlib.contextmanager
def _file_lock(path: Path, wait_s: float) -> Iterator[None]:
    """An exclusive ``flock`` of ``path`` for the block; after ``wait_s`` seconds without
    it, or where the file cannot be opened, the block runs without it."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        yield
        return
    held, t_end = False, time.monotonic() + wait_s
    try:
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                held = True
                break
            except OSError:
                if time.monotonic() > t_end:
                    _LOG.warning("jointlab: waited %.0f s for another process's compile "
                                 "(%s); compiling here too", wait_s, path.name)
                    break
                time.sleep(0.05)
        yield
    finally:
        if held:
            fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _ours(dispatcher: Any) -> bool:
    module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
    return module == "jointlab" or module.startswith("jointlab.")


_Dispatcher = numba.core.dispatcher.Dispatcher
#: numba's own compile (also when this module is loaded again)
_COMPILE = getattr(_Dispatcher.compile, "numba_compile", _Dispatcher.compile)


def _compile_taking_turns(self: Any, sig: Any) -> Any:
    """numba's ``Dispatcher.compile`` of a new signature of one of jointlab's cached
    functions, holding a file lock beside its cache while numba looks in the cache, compiles
    and saves: a second process that misses the cache at the same time waits, then loads the
    first one's result instead of compiling the same function again. Compiles nested in a
    locked one (its callees) take no lock, so a process holds at most one and waits only
    while it holds none. Any other function, or without ``fcntl`` or an on-disk cache
    (``NUMBA_DISABLE_JIT``, ``cache=False``): numba's compile as it is."""
    path = getattr(getattr(self, "_cache", None), "cache_path", None)
    if fcntl is None or path is None or not _ours(self):
        return _COMPILE(self, sig)
    with global_compiler_lock:
        args, _ = sigutils.normalize_signature(sig)
        if getattr(_HOLDING, "on", False) or tuple(args) in self.overloads:
            return _COMPILE(self, sig)
        lock = Path(path) / f"jointlab-{self.py_func.__qualname__}.lock"
        with _file_lock(lock, LOCK_WAIT_S):
            _HOLDING.on = True
            try:
                return _COMPILE(self, sig)
            finally:
                _HOLDING.on = False


_compile_taking_turns.numba_compile = _COMPILE  # type: ignore[attr-defined]
setattr(_Dispatcher, "compile", _compile_taking_turns)  # noqa: B010 (a method, on purpose)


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
