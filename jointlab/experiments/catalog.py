"""The experiment registry's listing without its heavy imports: ``catalog.json``.

``jointlab list`` (and ``list -v``), an unknown experiment's name and a bad ``--set`` key or
value need only each experiment's name, figure, title and keys (default, doc, range,
choices) and the plants' names, families and docs. Building the registry imports every
experiment module, and with them python-control, SciPy, numba, MuJoCo and Pinocchio (seconds);
this module reads the same facts from ``catalog.json`` beside it (milliseconds) and imports
nothing heavy.

One source of truth: the experiment modules. ``catalog.json`` is *generated* from the built
registry (``generate``) by ``python -m jointlab.experiments.catalog --write``, never edited
by hand; ``tests/test_startup.py`` fails, naming the experiment that differs, whenever the
file is not what the registry reports (``python -m jointlab.experiments.catalog --check``
says the same). The light checks (``check_run``) only ever raise the error the full build
would raise, with the same words; anything they cannot decide (a model file given as the
plant) is left to the build.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

from jointlab.errors import JointlabError
from jointlab.params import Param, did_you_mean, unknown_key

#: the generated listing (``python -m jointlab.experiments.catalog --write``)
CATALOG_FILE = Path(__file__).with_name("catalog.json")
#: bumped when the layout of ``catalog.json`` changes (2: open range ends are null, strict
#: JSON, not ``Infinity``)
FORMAT = 2
#: the command that rewrites ``catalog.json`` from the registry
REGENERATE = "python -m jointlab.experiments.catalog --write"


class Choices(tuple):
    """A key's allowed strings as the catalog lists them, with the registry's ``also`` (e.g.
    plants: "or a model file FILE.json ..."): what ``Param.allowed`` prints."""

    also: str = ""


# ---------------------------------------------------------------- generating (heavy)

def _jsonable(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    raise TypeError(f"catalog: a default of type {type(v).__name__} cannot be listed: {v!r}")


def _bound(v: float) -> float | None:
    """A range bound as strict JSON keeps it: None for an open end (JSON has no infinity)."""
    return None if math.isinf(v) else v


def _param_data(exp: Any, p: Param, note: str) -> dict[str, Any]:
    from jointlab.plants import PlantChoices
    from jointlab.plants.identified import SUFFIX

    ch = p.choices() if callable(p.choices) else p.choices
    return {"name": p.name, "default": _jsonable(p.default), "doc": p.doc,
            "lo": _bound(p.lo), "hi": _bound(p.hi), "kind": p.kind,
            "choices": None if ch is None else [str(c) for c in ch],
            "also": str(getattr(ch, "also", "")),
            "files": SUFFIX if isinstance(ch, PlantChoices) else "", "note": note}


def option_note(exp: Any, key: str) -> str:
    """For a plant option that not every plant of the experiment takes: which do (the
    registry's answer; the catalog keeps it as ``note``)."""
    from jointlab.plants import PLANTS, PlantChoices
    from jointlab.plants.identified import FILE_OPTIONS

    if key not in exp.plant_options:
        return ""
    choices = exp.param("plant").choices
    plants = choices() if callable(choices) else (choices or ())
    takes = [n for n in plants if key in PLANTS[n].option_names]
    files = isinstance(plants, PlantChoices) and \
        key in {o.name for o in FILE_OPTIONS.get(plants.family, ())}
    if files:
        takes.append("model files")
    return "" if len(takes) == len(plants) + files \
        else f" (plant option of {', '.join(takes)} only)"


def experiment_data(exp: Any) -> dict[str, Any]:
    """What the catalog keeps of one built ``Experiment``."""
    return {"name": exp.name, "title": exp.title, "paper": exp.paper, "figure": exp.figure,
            "description": exp.description, "plant_options": list(exp.plant_options),
            "params": [_param_data(exp, p, option_note(exp, p.name)) for p in exp.params]}


def generate() -> dict[str, Any]:
    """The catalog as the registry reports it (imports every experiment module: slow)."""
    from jointlab import experiments
    from jointlab.plants import PLANTS

    return {"format": FORMAT,
            "note": f"generated from the experiment registry by `{REGENERATE}`; "
                    "do not edit by hand",
            "experiments": [experiment_data(experiments.get(n)) for n in experiments.names()],
            "plants": [{"name": s.name, "family": s.family, "doc": s.doc,
                        "options": list(s.option_names)} for s in PLANTS.values()]}


def dumps(data: Mapping[str, Any]) -> str:
    """The catalog's text: an experiment's head on one line and each key and plant on its
    own (a changed key is one line of diff, a merge conflict one line to regenerate)."""
    def line(obj: Any) -> str:
        return json.dumps(obj, allow_nan=False)  # strict JSON: no Infinity, no NaN

    exps = list(data["experiments"])
    out = ["{", f' "format": {line(data["format"])},', f' "note": {line(data["note"])},',
           ' "experiments": [']
    for i, e in enumerate(exps):
        head = line({k: v for k, v in e.items() if k != "params"})
        out.append(f"  {head[:-1]}, \"params\": [")
        ps = e["params"]
        out += [f"   {line(p)}{',' if j < len(ps) - 1 else ''}" for j, p in enumerate(ps)]
        out.append(f"  ]}}{',' if i < len(exps) - 1 else ''}")
    out.append(" ],")
    pl = list(data["plants"])
    out.append(' "plants": [')
    out += [f"  {line(p)}{',' if j < len(pl) - 1 else ''}" for j, p in enumerate(pl)]
    out += [" ]", "}"]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- reading (light)

@lru_cache(maxsize=1)
def load() -> dict[str, Any]:
    """The catalog file's contents (a JointlabError if it is missing or of another format)."""
    try:
        data = json.loads(CATALOG_FILE.read_text())
    except (OSError, ValueError) as e:
        raise JointlabError(f"the experiment catalog cannot be read ({e}); "
                            f"rewrite it with {REGENERATE}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise JointlabError(f"the experiment catalog is of another format; rewrite it with "
                            f"{REGENERATE}")
    return data


def names() -> list[str]:
    """The experiments' names in registry order."""
    return [e["name"] for e in load()["experiments"]]


def experiment(name: str) -> dict[str, Any]:
    """The catalog entry of ``name``; an unknown name raises the registry's error."""
    for e in load()["experiments"]:
        if e["name"] == name:
            return e
    known = names()
    raise JointlabError(f"unknown experiment {name!r}{did_you_mean(name, known)}; "
                        f"available: {', '.join(sorted(known))}")


def param(d: Mapping[str, Any]) -> Param:
    """A catalog key as a ``Param`` (its choices the listed ones)."""
    ch = d["choices"]
    choices = None
    if ch is not None:
        choices = Choices(ch)
        choices.also = d["also"]
    default = tuple(d["default"]) if isinstance(d["default"], list) else d["default"]
    lo, hi = (-math.inf if d["lo"] is None else d["lo"]), (math.inf if d["hi"] is None else d["hi"])
    return Param(d["name"], default, d["doc"], lo, hi, d["kind"], choices)


def params(name: str) -> list[Param]:
    """The keys of experiment ``name`` as ``Param``s."""
    return [param(d) for d in experiment(name)["params"]]


def plants() -> list[dict[str, Any]]:
    """The registered plants: name, family, doc, option names."""
    return list(load()["plants"])


def registry_loaded() -> bool:
    """Whether this process has built the registry already (then it, not the file, is the
    answer: it also holds experiments registered at run time)."""
    mod = sys.modules.get("jointlab.experiments")
    return bool(getattr(mod, "_loaded", False))


def usable() -> bool:
    """Whether the light path may answer: the registry is not built in this process and the
    catalog file reads (else the registry answers, slower but the same)."""
    if registry_loaded():
        return False
    try:
        load()
    except JointlabError:
        return False
    return True


def current() -> dict[str, Any]:
    """The catalog file's (light) where ``usable``, else the built registry's."""
    return load() if usable() else generate()


def check_run(name: str, overrides: Mapping[str, Any]) -> bool:
    """Raise the error ``experiments.build_cases(name, overrides)`` would raise first for an
    unknown experiment, an unknown key, a bad value or a plant option the chosen (registered)
    plant does not take, in its words; return where the catalog cannot tell (the build
    then decides: a model file as the plant, the run's size, anything the cases check) or
    where the registry is built already (it answers as fast). True: the catalog vouches that
    ``Experiment.resolve`` takes ``overrides``; False: it left something to the build."""
    if not usable():
        return False
    exp = experiment(name)
    keys = {d["name"]: d for d in exp["params"]}
    values = {k: d["default"] for k, d in keys.items()}
    for k, v in overrides.items():
        if k not in keys:
            check_key(name, k)
        d = keys[k]
        if d["files"] and str(v) not in d["choices"] and str(v).lower().endswith(d["files"]):
            return False  # a model file: the registry reads it (and refuses a bad one)
        values[k] = param(d).parse(v)
    if not exp["plant_options"]:
        return True
    plant = values.get("plant")
    spec = next((s for s in plants() if s["name"] == plant), None)
    if spec is None:
        return False
    takes = set(spec["options"])
    for k in exp["plant_options"]:  # in the order Experiment.resolve checks them
        if k in takes and k in overrides:
            return False  # the plant's own range may differ from the key's: the build checks it
        if k not in takes and k in overrides:
            offered = [j for j in exp["plant_options"] if j in takes]
            raise JointlabError(
                f"{k} is not an option of plant {plant!r}; {name} with this plant takes "
                f"the plant options: {', '.join(offered) or 'none'}")
    return True


def check_key(name: str, key: str) -> None:
    """Raise ``Experiment.param``'s error, in its words, where experiment ``name`` has no key
    ``key`` (e.g. a sweep's ``--grid KEY=...``); return where the catalog cannot tell."""
    if not usable():
        return
    listed = [d["name"] for d in experiment(name)["params"]]
    if key not in listed:
        raise unknown_key(key, name, listed)


def check_plant(name: str) -> None:
    """Raise ``plants.plant_spec``'s error, in its words, for a plant name that is neither
    registered nor a model file (``*.json``); return where the catalog cannot tell."""
    if not usable():
        return
    known = [s["name"] for s in plants()]
    if name in known or str(name).lower().endswith(".json"):
        return
    raise JointlabError(f"unknown plant {name!r}{did_you_mean(name, known)}; available: "
                        f"{', '.join(sorted(known))}, or "
                        "a model file FILE.json (jointlab identify --save)")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return ",".join(_fmt(x) for x in v)
    return str(v)


def listing(verbose: bool = False, data: Mapping[str, Any] | None = None) -> list[str]:
    """The lines of ``jointlab list`` (``-v``: with every ``--set`` key) of the catalog
    ``data`` (default ``current()``): a table whose columns are as wide as their longest
    entry, so every row lines up: name, figure, title over the experiments; under each (``-v``)
    its keys' ``--set KEY=DEFAULT``, then the doc with the unit, range and plant note (as wide
    as that experiment's longest: a list default of 70 characters would push every doc right)."""
    data = current() if data is None else data
    exps = list(data["experiments"])
    w_name = max((len(e["name"]) for e in exps), default=0)
    w_fig = max((len(e["figure"]) for e in exps), default=0)
    out = []
    for e in exps:
        out.append(f"{e['name']:{w_name}s}  {e['figure']:{w_fig}s}  {e['title']}")
        if verbose:
            sets = [f"--set {d['name']}={_fmt(d['default'])}" for d in e["params"]]
            w_set = max((len(x) for x in sets), default=0)
            for x, d in zip(sets, e["params"], strict=True):
                out.append(f"    {x:{w_set}s}  {d['doc']}; {param(d).allowed()}{d['note']}")
    rows = [(s["name"], f"[{s['family']}] {s['doc']}") for s in data["plants"]]
    rows.append(("FILE.json", "[hydraulic] a model file: jointlab identify LOG --save FILE.json"))
    w_plant = max(len(n) for n, _ in rows)
    out.append("\nplants:")
    out += [f"  {n:{w_plant}s}  {doc}" for n, doc in rows]
    return out


def differences(current: Mapping[str, Any], stored: Mapping[str, Any]) -> list[str]:
    """Where the stored catalog differs from the registry's (one line each; empty: none)."""
    cur = json.loads(dumps(current))  # tuples as lists, as stored
    out = []
    if cur.get("format") != stored.get("format"):
        out.append(f"format {stored.get('format')!r}, the code's {cur.get('format')!r}")
    a = {e["name"]: e for e in cur.get("experiments", [])}
    b = {e["name"]: e for e in stored.get("experiments", [])}
    for n in a:
        if n not in b:
            out.append(f"experiment {n}: missing")
        elif a[n] != b[n]:
            keys = [k for k in a[n] if a[n][k] != b[n].get(k)]
            out.append(f"experiment {n}: {', '.join(keys)} differ")
    out += [f"experiment {n}: no longer registered" for n in b if n not in a]
    if list(a) != list(b) and not out:
        out.append("the experiments' order differs")
    if cur.get("plants") != stored.get("plants"):
        out.append("plants differ")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``--write``: rewrite ``catalog.json`` from the registry; ``--check``: exit 1 naming
    what differs."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args not in (["--write"], ["--check"]):
        print("usage: python -m jointlab.experiments.catalog --write | --check",
              file=sys.stderr)
        return 2
    data = generate()
    if args == ["--write"]:
        from jointlab.files import write_text

        write_text(CATALOG_FILE, dumps(data))
        print(f"wrote {CATALOG_FILE.name}: {len(data['experiments'])} experiments, "
              f"{len(data['plants'])} plants")
        return 0
    try:
        stored = json.loads(CATALOG_FILE.read_text())
    except (OSError, ValueError) as e:
        print(f"{CATALOG_FILE.name}: cannot be read ({e}); run {REGENERATE}", file=sys.stderr)
        return 1
    diff = differences(data, stored)
    for line in diff:
        print(f"{CATALOG_FILE.name}: {line}", file=sys.stderr)
    if diff:
        print(f"run {REGENERATE}", file=sys.stderr)
    return 1 if diff else 0


__all__ = ["CATALOG_FILE", "FORMAT", "REGENERATE", "Choices", "check_run", "current",
           "differences", "dumps", "experiment", "experiment_data", "generate", "listing",
           "load", "main", "names", "option_note", "param", "params", "plants",
           "registry_loaded", "usable"]


if __name__ == "__main__":
    sys.exit(main())
