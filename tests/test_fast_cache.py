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
