"""Start-up (issue 23 item 11): ``jointlab --help``, ``list`` and the common one-line errors
import none of the heavy libraries, and the light catalog they read is what the experiment
registry reports. No wall-clock asserts: which modules a command imports is what decides its
start-up time (bench/ measures the seconds)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from jointlab.experiments import catalog

ROOT = Path(__file__).resolve().parents[1]

#: libraries whose import alone takes 0.2-1.7 s (python -X importtime): none of them may be
#: imported by --help, list or a one-line error of run
HEAVY = ("scipy", "scipy.signal", "numba", "mujoco", "pinocchio", "control", "matplotlib",
         "pandas", "jointlab.simulate", "jointlab.plants", "jointlab.experiments.spec")


_PROBE = """
import contextlib, io, json, sys
from jointlab.cli import main

out, err = io.StringIO(), io.StringIO()
with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
    try:
        rc = main(sys.argv[1:])
    except SystemExit as e:  # --help
        rc = e.code
print(json.dumps({"rc": rc, "out": out.getvalue(), "err": err.getvalue(),
                  "heavy": sorted(m for m in HEAVY if m in sys.modules)}))
"""


def _probe(argv: list[str]) -> dict:
    """Run the CLI with ``argv`` in a fresh interpreter: exit code, output, heavy modules."""
    code = f"HEAVY = {HEAVY!r}\n{_PROBE}"
    p = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                       cwd=ROOT, timeout=120, env=_env())
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.splitlines()[-1])


def _env() -> dict:
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return env


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["list"], ["list", "-v"]])
def test_help_and_list_import_nothing_heavy(argv):
    r = _probe(argv)
    assert r["rc"] == 0 and r["out"]
    assert r["heavy"] == [], f"jointlab {' '.join(argv)} imported {r['heavy']}"


def test_help_imports_no_numpy():
    """``jointlab --help`` builds every command's parser and imports no numpy (it did through
    the package's own ``__init__``, ``ident``'s and ``sweep``'s)."""
    code = f"HEAVY = {('numpy',)!r}\n{_PROBE}"
    p = subprocess.run([sys.executable, "-c", code, "--help"], capture_output=True,
                       text=True, cwd=ROOT, timeout=120, env=_env())
    r = json.loads(p.stdout.splitlines()[-1])
    assert r["rc"] == 0 and "serve-sim" in r["out"] and r["heavy"] == [], r["heavy"]


@pytest.mark.parametrize("argv, words", [
    (["run", "hyd-stpe"], "unknown experiment 'hyd-stpe' (did you mean 'hyd-step'?)"),
    (["run", "hyd-step", "--set", "k_poss=1"], "unknown key 'k_poss' for hyd-step"),
    (["run", "hyd-step", "--set", "k_pos=abc"], "k_pos='abc' is not valid"),
    (["run", "hyd-step", "--set", "k_pos=1e9"], "[0, 1e+06]"),
    (["run", "hyd-step", "--set", "sensing=foo"], "sensing='foo' is not valid"),
    (["run", "tbvc-torque", "--set", "plant=moon"], "plant='moon' is not valid"),
    (["run", "hyd-step", "--set", "plant=hydraulic-physical", "--set", "valve_ratio=2"],
     "valve_ratio is not an option of plant 'hydraulic-physical'"),
    (["run", "hyd-step", "--set", "k_pos"], "--set expects KEY=VALUE"),
    (["run", "hyd-step", "--robot", "inproc://", "--set", "k_poss=1"], "unknown key"),
    # experiments.get refuses a name the catalog does not list before importing the modules
    (["sweep", "hyd-stpe", "--grid", "k_pos=1:2:2", "--out", "unused"], "did you mean"),
    (["tune", "hyd-stpe"], "unknown experiment 'hyd-stpe'"),
    # serve-sim's plant and sweep's --set and --grid keys, checked from the catalog
    (["serve-sim", "--plant", "nope"], "unknown plant 'nope'"),
    (["sweep", "hyd-step", "--grid", "badkey=1:2:2", "--out", "unused"],
     "unknown key 'badkey' for hyd-step"),
    (["sweep", "hyd-step", "--set", "k_poss=1", "--grid", "k_pos=1:2:2", "--out", "unused"],
     "unknown key 'k_poss' for hyd-step"),
    # a key renamed by the naming rule (issue 24): the new name, from the catalog too
    (["run", "arm-tbvc-contact", "--set", "tau_des=4"], "tau_des: renamed to tau_des_nm"),
    (["sweep", "ident-torque", "--grid", "amplitude=1:2:2", "--out", "unused"],
     "amplitude: renamed to amplitude_nm"),
])
def test_common_mistakes_are_one_line_without_heavy_imports(argv, words):
    r = _probe(argv)
    assert r["rc"] == 2 and r["out"] == ""
    assert len(r["err"].splitlines()) == 1 and words in r["err"], r["err"]
    assert r["heavy"] == [], f"jointlab {' '.join(argv)} imported {r['heavy']}"


# ------------------------------------------------ the catalog is the registry's (one truth)

@pytest.fixture(scope="module")
def registry():
    from jointlab import experiments

    return {n: experiments.get(n) for n in experiments.names()}


def test_catalog_file_is_what_the_registry_reports(registry):
    stored = json.loads(catalog.CATALOG_FILE.read_text())
    diff = catalog.differences(catalog.generate(), stored)
    assert not diff, f"catalog.json is stale ({'; '.join(diff)}): run {catalog.REGENERATE}"


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON")


def test_catalog_file_is_strict_json_with_open_ends_read_back(registry):
    """No ``Infinity``/``NaN`` (strict parsers refuse them); an open end is null, and reads
    back as the registry's infinite bound."""
    stored = json.loads(catalog.CATALOG_FILE.read_text(), parse_constant=_refuse_constant)
    plant = next(p for p in stored["experiments"][0]["params"] if p["name"] == "plant")
    assert plant["lo"] is None and plant["hi"] is None
    read = catalog.param(plant)
    assert read.lo == -math.inf and read.hi == math.inf
    assert read.lo == registry[stored["experiments"][0]["name"]].param("plant").lo


def test_every_experiment_and_key_listed_as_registered(registry):
    stored = catalog.load()
    assert [e["name"] for e in stored["experiments"]] == list(registry)
    for e in stored["experiments"]:
        exp = registry[e["name"]]
        assert (e["title"], e["figure"], e["paper"], e["description"]) == \
            (exp.title, exp.figure, exp.paper, exp.description), exp.name
        assert tuple(e["plant_options"]) == exp.plant_options, exp.name
        assert [d["name"] for d in e["params"]] == [p.name for p in exp.params], exp.name
        for d, p in zip(e["params"], exp.params, strict=True):
            light = catalog.param(d)
            what = f"{exp.name}.{p.name}"
            assert light.default == p.default and type(light.default) is type(p.default), what
            assert (light.doc, light.kind, light.unit, light.column) == \
                (p.doc, p.kind, p.unit, p.column), what
            assert light.lo == p.lo and light.hi == p.hi, what
            assert light.allowed() == p.allowed(), what


def _registry_listing(registry, verbose: bool) -> list[str]:
    """``jointlab list`` rendered from the built experiments and plants (what it printed
    before the catalog; the catalog's rendering must not differ by a character)."""
    from jointlab.plants import PLANTS

    out = []
    wn = max(len(e.name) for e in registry.values())  # columns as wide as their data
    wf = max(len(e.figure) for e in registry.values())
    for exp in registry.values():
        out.append(f"{exp.name:{wn}s}  {exp.figure:{wf}s}  {exp.title}")
        if verbose:
            sets = [f"--set {p.name}={catalog._fmt(p.default)}" for p in exp.params]
            ws = max(map(len, sets))
            for x, p in zip(sets, exp.params, strict=True):
                out.append(f"    {x:{ws}s}  {p.doc}; "
                           f"{p.allowed()}{catalog.option_note(exp, p.name)}")
    out.append("\nplants:")
    wp = max(len(n) for n in [*PLANTS, "FILE.json"])
    out += [f"  {n:{wp}s}  [{s.family}] {s.doc}" for n, s in PLANTS.items()]
    out.append(f"  {'FILE.json':{wp}s}  [hydraulic] a model file: jointlab identify LOG --save "
               "FILE.json")
    return out


@pytest.mark.parametrize("verbose", [False, True])
def test_listing_from_the_file_equals_the_registrys(registry, verbose):
    assert catalog.listing(verbose, catalog.load()) == _registry_listing(registry, verbose)


def _error(fn, *args) -> str | None:
    from jointlab.errors import JointlabError

    try:
        fn(*args)
    except JointlabError as e:
        return str(e)
    return None


def _light(name: str, overrides: dict) -> str | None:
    """``check_run`` as a fresh process runs it (the registry not built)."""
    import jointlab.experiments as ex

    was, ex._loaded = ex._loaded, False
    try:
        return _error(catalog.check_run, name, overrides)
    finally:
        ex._loaded = was


def _bad_values(p) -> list:
    if p.kind == "str":
        return ["no-such-choice"] if p.choices is not None else []
    if p.kind == "bool":
        return ["maybe"]
    out = ["nan", "abc", "١٢", "1e-400"]
    out += [repr(p.lo - max(1.0, abs(p.lo)))] if math.isfinite(p.lo) else []
    out += [repr(p.hi + max(1.0, abs(p.hi)))] if math.isfinite(p.hi) else []
    return out + (["0.5"] if p.kind == "int" else [])


def test_light_errors_are_the_builds_for_every_key(registry):
    """For every experiment and key: a bad value's light error is the registry's, word for
    word, or the light check leaves it to the build (never a different error, never an error
    where the registry takes the value)."""
    checked = 0
    for name, exp in registry.items():
        assert _light(name, {}) is None
        for p in exp.params:
            ok = {p.name: catalog._fmt(p.default)}  # the default as a --set text
            assert _light(name, ok) in (None, _error(exp.resolve, ok)), (name, p.name)
            for v in _bad_values(p):
                light, full = _light(name, {p.name: v}), _error(exp.resolve, {p.name: v})
                assert full is not None, f"{name}: {p.name}={v!r} accepted"
                assert light in (None, full), (name, p.name, v)
                checked += light is not None
        for bad in ("no_such_key", "omega_des", "tau_des", "amplitude"):  # renamed ones too
            assert _light(name, {bad: 1}) == _error(exp.resolve, {bad: 1}), (name, bad)
    assert _light("no-such-experiment", {}) == \
        _error(__import__("jointlab.experiments").experiments.get, "no-such-experiment")
    assert checked > 100  # the light path decides most mistakes itself


def test_light_check_defers_what_it_cannot_know(registry, tmp_path):
    # a model file is read by the registry (and a bad one refused there, in its own words)
    assert _light("hyd-step", {"plant": str(tmp_path / "m.json")}) is None
    # a plant option the plant takes: the plant's own range decides, in the build
    assert _light("hyd-step", {"plant": "hydraulic-physical", "mass_scale": "2"}) is None
    # the plant options are checked as resolve checks them
    bad = {"plant": "hydraulic-physical", "valve_ratio": "2"}
    assert _light("hyd-step", bad) == _error(registry["hyd-step"].resolve, bad) is not None


def test_light_plant_and_grid_key_errors_are_the_registrys(registry, tmp_path):
    """serve-sim's plant and sweep's --grid keys, refused from the catalog in the words of
    ``plants.plant_spec`` and ``Experiment.param``; a registered plant or a model file, and
    a valid key, left to the build; ``check_run`` says whether it vouched for every --set."""
    import jointlab.experiments as ex
    from jointlab.plants import plant_spec
    from jointlab.sweep import build_variants

    plants = ["nope", "hydraulic-papr", "hydraulic-paper", str(tmp_path / "m.json")]
    was, ex._loaded = ex._loaded, False
    try:
        light_plants = [_error(catalog.check_plant, n) for n in plants]
        light_keys = {n: (_error(catalog.check_key, n, "k_poss"),
                          _error(catalog.check_key, n, exp.params[0].name))
                      for n, exp in registry.items()}
        vouched = (catalog.check_run("hyd-step", {"k_pos": "2"}),
                   catalog.check_run("hyd-step", {"plant": plants[3]}))
    finally:
        ex._loaded = was
    assert light_plants[:2] == [_error(plant_spec, n) for n in plants[:2]]
    assert None not in light_plants[:2] and light_plants[2:] == [None, None]
    for n, exp in registry.items():
        assert light_keys[n] == (_error(exp.param, "k_poss"), None) != (None, None), n
    assert vouched == (True, False)
    # the build checks every axis's key before any axis's values, as the light check does
    assert _error(build_variants, "hyd-step", ["k_pos=1:2", "k_poss=1,2"]) == \
        light_keys["hyd-step"][0]


def test_a_run_time_registration_is_listed_and_runs_past_the_light_check(registry, capsys):
    """Once the registry is built in a process, it (not the file) answers: an experiment
    registered at run time is listed and not refused as unknown."""
    import dataclasses

    from jointlab import experiments
    from jointlab.cli import main

    extra = dataclasses.replace(registry["hyd-step"], name="hyd-step-extra")
    experiments.register(extra)
    try:
        assert main(["list"]) == 0
        assert "hyd-step-extra" in capsys.readouterr().out
        assert catalog.check_run("hyd-step-extra", {"step_rad": "0.05"}) is False  # deferred
    finally:
        del experiments.EXPERIMENTS["hyd-step-extra"]


def test_catalog_check_command_names_a_stale_entry(tmp_path, monkeypatch, capsys, registry):
    stored = json.loads(catalog.CATALOG_FILE.read_text())
    stored["experiments"][0]["params"][0]["doc"] = "edited by hand"
    stale = tmp_path / "catalog.json"
    stale.write_text(catalog.dumps(stored))
    monkeypatch.setattr(catalog, "CATALOG_FILE", stale)
    assert catalog.main(["--check"]) == 1
    err = capsys.readouterr().err
    assert f"experiment {stored['experiments'][0]['name']}: params differ" in err
    assert catalog.REGENERATE in err


# ------------------------------------------------ numba: compiled once per install, said so

_KERNEL = """
import json
from jointlab.jit.cache import NOTICE
from jointlab.plants import hydraulic_physical_kernel as hp
print(json.dumps({"v": [hp._sqrt_lam(4.0, 0.1), hp._sqrt_lam(9.0, 0.1)],
                  "compiled": NOTICE.compiled}))
"""


def _kernel_run(cache_dir: Path) -> tuple[dict, str]:
    env = {**_env(), "NUMBA_CACHE_DIR": str(cache_dir)}
    env.pop("NUMBA_DISABLE_JIT", None)
    p = subprocess.run([sys.executable, "-c", _KERNEL], capture_output=True, text=True,
                       cwd=ROOT, timeout=300, env=env)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout), p.stderr


def test_a_kernel_compiles_once_per_install_and_says_so_on_stderr(tmp_path):
    """A cold numba cache: the first process compiles the kernel and says so in one stderr
    line (stdout keeps only what the program prints); a second process loads it from the
    on-disk cache: nothing compiled, nothing said."""
    first, err1 = _kernel_run(tmp_path)
    assert first["v"] == [2.0, 3.0]
    assert ["jointlab.plants.hydraulic_physical_kernel._sqrt_lam", True] in first["compiled"]
    said = [ln for ln in err1.splitlines() if "compiling" in ln]
    assert len(said) == 1 and "once per install" in said[0] and "_sqrt_lam" in said[0]
    second, err2 = _kernel_run(tmp_path)
    assert second == {**first, "compiled": []}
    assert "compiling" not in err2


def test_the_notice_names_an_uncached_kernel_apart(caplog):
    """An outermost compile of a jointlab function without cache=True is recorded as not
    cached and not announced as once per install (it would be paid again every process)."""
    import numba

    from jointlab.jit.cache import NOTICE

    ns: dict = {"__name__": "jointlab.probe_uncached"}
    exec("def twice(x):\n    return 2.0 * x\n", ns)
    before, said = len(NOTICE.compiled), NOTICE.said
    NOTICE.said = False
    try:
        with caplog.at_level("WARNING", logger="jointlab.fast"):
            assert numba.njit(ns["twice"])(1.5) == 3.0
        assert not NOTICE.said and not caplog.records
    finally:
        NOTICE.said = said
    assert NOTICE.compiled[before:] == [("jointlab.probe_uncached.twice", False)]


def test_the_registrys_order_does_not_depend_on_which_module_came_first():
    """A caller that imports one experiment module before the registry loads (a test did)
    gets the same order as ``jointlab list``: MODULES' order, not the import order."""
    code = ("import jointlab.experiments.limbs_arm, jointlab.experiments.tbvc\n"
            "from jointlab import experiments\nprint(','.join(experiments.names()))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=ROOT, timeout=300, env=_env())
    assert p.returncode == 0, p.stderr[-500:]
    assert p.stdout.strip().splitlines()[-1].split(",") == catalog.names()
