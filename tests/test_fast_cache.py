"""The cache guard recompiles a cached loop when a file it inlines changes."""

from __future__ import annotations

import importlib.util
import sys
import textwrap

import numpy as np

from jointlab.jit.cache import guard


def _load(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_edited_dependency_is_recompiled_not_loaded_stale(tmp_path, monkeypatch):
    law = tmp_path / "law_dep.py"
    loop = tmp_path / "loop_mod.py"
    loop.write_text(textwrap.dedent("""
        import numba
        import law_dep
        gain = numba.njit(law_dep.gain)

        @numba.njit(cache=True)
        def run(x):
            return gain(x)
    """))
    monkeypatch.syspath_prepend(str(tmp_path))

    def fresh(k: float) -> float:
        law.write_text(f"def gain(x):\n    return {k} * x\n")
        for m in ("law_dep", "loop_mod"):
            sys.modules.pop(m, None)
        dep = _load(law, "law_dep")
        mod = _load(loop, "loop_mod")
        guard("test", [mod.run], [dep])
        return mod.run(np.float64(2.0))

    assert fresh(3.0) == 6.0
    assert fresh(3.0) == 6.0  # same source: loaded from the cache
    # the loop's own file is unchanged, so numba alone would load the stale 3 * x
    assert fresh(5.0) == 10.0


_TAKE_TURNS = r"""
import importlib.util, json, sys, time
from pathlib import Path
from numba.core import event
import jointlab.jit.cache  # jointlab's cached functions' compiles take the file lock

d, role = Path(sys.argv[1]), sys.argv[2]
sys.path.insert(0, str(d))
# one of "jointlab's" functions: the module is named as one of the package's
spec = importlib.util.spec_from_file_location("jointlab.probe_turns", d / "loop_mod.py")
loop_mod = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = loop_mod
spec.loader.exec_module(loop_mod)


def wait_for(name):
    t_end = time.monotonic() + 120
    while not (d / name).exists() and time.monotonic() < t_end:
        time.sleep(0.01)


if role == "first":  # compiles, and saves only after the second one has called the loop
    class Slow(event.Listener):
        def on_start(self, ev):
            (d / "compiling").touch()

        def on_end(self, ev):
            wait_for("calling")
            time.sleep(0.5)

    event.register("numba:compile", Slow())
else:
    wait_for("compiling")
    (d / "calling").touch()
v = loop_mod.run(2.0)
print(json.dumps({"v": v, "misses": sum(loop_mod.run._cache_misses.values()),
                  "hits": sum(loop_mod.run._cache_hits.values())}))
"""


def test_a_second_process_waits_for_the_first_compile_and_loads_it(tmp_path):
    """Two processes call a cached jointlab function on a cold cache at once: the second,
    calling while the first is compiling, waits on the lock and then loads the first one's
    result from the disk cache (a cache hit, no compile of its own); without the lock it
    would compile the function a second time."""
    import json
    import subprocess

    (tmp_path / "law_dep.py").write_text("def gain(x):\n    return 3.0 * x\n")
    (tmp_path / "loop_mod.py").write_text(textwrap.dedent("""
        import numba
        import law_dep
        gain = numba.njit(law_dep.gain)

        @numba.njit(cache=True)
        def run(x):
            return gain(x)
    """))
    script = tmp_path / "turns.py"
    script.write_text(_TAKE_TURNS)
    procs = [subprocess.Popen([sys.executable, str(script), str(tmp_path), role],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for role in ("first", "second")]
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
        outs.append(json.loads(out))
    first, second = outs
    assert first == {"v": 6.0, "misses": 1, "hits": 0}
    assert second == {"v": 6.0, "misses": 0, "hits": 1}
