"""One naming rule for ``--set`` keys (issue 24 item 6; the rule: ``jointlab.params.GAIN_KEYS``'
comment and the README's "Keys"): a physical quantity's key ends in its unit's suffix, a
controller gain keeps the papers' symbol with its unit in its doc; renamed keys are refused
under their old name with one line naming the new one; ``list -v`` lines up on every row."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from jointlab import experiments
from jointlab.cli import main
from jointlab.errors import JointlabError
from jointlab.experiments import catalog
from jointlab.experiments.spec import Experiment
from jointlab.params import GAIN_KEYS, RENAMED, UNIT_SUFFIXES, Param, naming_problem
from jointlab.plants import PLANTS
from jointlab.sweep import MODEL_KEY


def _all_keys() -> list[tuple[str, Param]]:
    """Every experiment's keys and every registered plant's options."""
    out = [(n, p) for n in experiments.names() for p in experiments.get(n).params]
    return out + [(f"plant {s.name}", p) for s in PLANTS.values() for p in s.options]


def test_every_key_follows_the_naming_rule():
    """Each dimensional key that is not a gain ends in its unit's suffix (``hold_s``,
    ``omega_des_rad_s``); each gain's doc names its unit; ratios and counts name none."""
    broken = [f"{where}: {naming_problem(p)}" for where, p in _all_keys() if naming_problem(p)]
    assert not broken, broken
    for where, p in _all_keys():
        if p.name in GAIN_KEYS:
            assert p.dimensional and p.unit in UNIT_SUFFIXES, (where, p.name, p.doc)
        elif p.dimensional:
            assert p.name.endswith("_" + UNIT_SUFFIXES[p.unit]), (where, p.name)
    declared = {p.name for _, p in _all_keys()}
    assert GAIN_KEYS <= declared, sorted(GAIN_KEYS - declared)  # no stale gain names
    for old, new in RENAMED.items():  # the old names are gone, each new one is declared
        assert old not in declared and set(new) <= declared, (old, new)


@pytest.mark.parametrize("name,doc,wrong", [
    ("omega_des", "desired velocity [rad/s]", "must end in its unit's suffix '_rad_s'"),
    ("amplitude", "excitation peak [valve units]", "'_valve'"),
    ("push_rad", "push torque [N m]", "'_nm'"),
    ("speed_fps", "speed [ft/s]", "has no name suffix"),
    ("hold", "hold time", "must name its unit"),
    ("k_pos", "position gain", "must name its unit"),  # a gain too
])
def test_a_key_that_breaks_the_rule_is_refused(name, doc, wrong):
    """The check refuses a new key without its unit, whether or not it is a gain's
    neighbour; an experiment declaring one does not register."""
    p = Param(name, 1.0, doc, 0.0, 10.0)
    assert wrong in naming_problem(p)
    with pytest.raises(ValueError, match=name):
        Experiment("x-test", "t", "000", "Fig. 0", (p,), lambda q: [], lambda q, lg: {})
    for ok in (Param("k_pos", 1.0, "gain [N m/rad]"), Param("mass_scale", 1.0, "ratio [-]"),
               Param("cycles", 2.0, "cycles [-]"), Param("seed", 0, "seed", kind="int"),
               Param("hold_s", 1.0, "hold [s]"), Param("to_rad", (1.0,), "[rad]", kind="floats"),
               Param("mode", "a", "law", kind="str", choices=("a", "b"))):
        assert naming_problem(ok) == "", ok


@pytest.mark.parametrize("exp,old,new", [
    ("tbvc-torque", "omega_des", "omega_des_rad_s"),
    ("tbvc-velocity", "tau_des", "tau_des_nm"),
    ("arm-tbvc-contact", "tau_des", "tau_des_nm"),  # refused as unknown before the rename
    ("ident-torque", "amplitude", "amplitude_nm"),
    ("ident-valve", "amplitude", "amplitude_valve"),
    ("hyd-bode", "amplitude", "amplitude_valve"),
])
def test_an_old_name_gets_one_line_naming_the_new_key(capsys, exp, old, new):
    assert main(["run", exp, "--set", f"{old}=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{old}: renamed to {new}" in err, err
    with pytest.raises(JointlabError, match=f"{old}: renamed to {new}"):
        experiments.get(exp).resolve({old: 1})


def test_an_old_name_elsewhere_grid_perturb_gains_file(tmp_path, capsys):
    """A sweep's --grid and --perturb and a gains file with an old name say the new one; an
    experiment that takes neither name gets the usual unknown-key line."""
    for argv in (["sweep", "tbvc-torque", "--grid", "omega_des=0.1:0.3:3"],
                 ["sweep", "tbvc-torque", "--perturb", "tau_des=0.1", "--samples", "2"]):
        assert main([*argv, "--out", str(tmp_path / "sw")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "renamed to" in err, err
    gains = tmp_path / "g.json"
    gains.write_text(json.dumps({"format": "jointlab-gains", "version": 1,
                                 "experiment": "tbvc-torque", "plant": "electric-armar6",
                                 "gains": {"kp": {"value": 0.8}, "tau_des": {"value": 3.0}}}))
    assert main(["run", "tbvc-torque", "--gains", str(gains)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "tau_des: renamed to tau_des_nm" in err, err
    assert main(["run", "hyd-step", "--set", "amplitude=1"]) == 2
    assert "unknown key 'amplitude' for hyd-step" in capsys.readouterr().err


def test_a_bad_value_names_the_keys_unit():
    with pytest.raises(JointlabError, match=r"k_torque=.*\[0, 10000\] \(valve units/N m\)"):
        experiments.get("hyd-step").resolve({"k_torque": -1})
    with pytest.raises(JointlabError, match=r"omega_des_rad_s=.*\[-3, 3\] \(rad/s\)"):
        experiments.get("tbvc-torque").resolve({"omega_des_rad_s": 9})
    with pytest.raises(JointlabError) as e:
        experiments.get("hyd-step").resolve({"mass_scale": 99})
    assert str(e.value).endswith("in [0.05, 20]")  # a ratio: no unit


def _starts(line: str, fields: list[str]) -> list[int]:
    """Where each of ``fields`` starts in ``line``, left to right."""
    at, out = 0, []
    for f in fields:
        at = line.index(f, at)
        out.append(at)
        at += len(f)
    return out


def _check_aligned(data: dict) -> None:
    lines = iter(catalog.listing(verbose=True, data=data))
    heads = []
    for e in data["experiments"]:
        head = next(lines)
        heads.append(_starts(head, [e["name"], e["figure"], e["title"]]))
        docs = []
        for d in e["params"]:
            row = next(lines)
            docs.append(_starts(row, [f"--set {d['name']}=", d["doc"]]))
            assert row[docs[-1][1] - 2:docs[-1][1]] == "  ", row  # a gap before the doc
        assert len({tuple(x) for x in docs}) <= 1, (e["name"], docs)
    for line, (_name, fig, title) in zip(catalog.listing(data=data), heads, strict=False):
        assert line[fig - 2:fig] == "  " and line[title - 2:title] == "  ", line
    assert len({tuple(h) for h in heads}) == 1, heads
    rest = list(lines)
    assert rest[0] == "\nplants:"
    starts = {r.index("[", 2) for r in rest[1:]}
    assert len(starts) == 1 and all(r[min(starts) - 2:min(starts)] == "  " for r in rest[1:])


def test_list_v_columns_line_up_on_every_row():
    """The catalog's rows (the long ``arm-*`` figures broke the fixed 12-character column),
    and a catalog with a longer name, figure and key than any shipped one."""
    data = catalog.generate()
    _check_aligned(data)
    long = dict(data["experiments"][0], name="x" * 40, figure="Sec. 9 (" + "y" * 60 + ")")
    long["params"] = [dict(long["params"][0], name="z" * 50)] + long["params"][1:]
    _check_aligned(dict(data, experiments=[*data["experiments"], long]))


def test_the_docs_commands_use_keys_their_experiment_takes():
    """Every ``jointlab run|sweep|tune NAME ... --set/--grid/--perturb KEY=`` in the README
    and docs/ names a key of NAME (a renamed key left in a doc fails here)."""
    root = Path(__file__).resolve().parents[1]
    names = set(experiments.names())
    seen, bad = 0, []
    for f in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        text = f.read_text().replace("\\\n", " ")
        for m in re.finditer(r"jointlab (?:run|sweep|tune) ([a-z0-9-]+)([^\n`|]*)", text):
            exp, rest = m.groups()
            if exp not in names:
                continue
            keys = {p.name for p in experiments.get(exp).params} | {MODEL_KEY}
            for k in re.findall(r"--(?:set|grid|perturb) (\w+)=", rest):
                seen += 1
                if k not in keys:
                    bad.append(f"{f.name}: {exp} --set {k}")
    assert seen > 20 and not bad, bad
