"""Issue 23 (items 7-9, 11, 13): bad robot descriptions, model files and specs are one-line
errors naming what is wrong; the CLI starts without the heavy libraries; the report says why
a claim does not hold."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from jointlab.cli import main
from jointlab.errors import JointlabError
from jointlab.limbs.urdf import MAX_DRIVEN_JOINTS, read_description

DATA = Path(__file__).parent / "data"
ARM_URDF = DATA / "two_link.urdf"
ARM_MAP = DATA / "two_link_actuators.json"


def _chain_urdf(n: int) -> str:
    """A chain of ``n`` revolute joints, each link 0.1 kg."""
    parts = ['<robot name="long"><link name="l0"><inertial><mass value="1"/>'
             '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/>'
             '</inertial></link>']
    for i in range(1, n + 1):
        parts.append(f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/>'
                     f'<child link="l{i}"/><origin xyz="0 0 -0.01"/><axis xyz="0 1 0"/>'
                     '<limit lower="-1" upper="1" effort="10" velocity="3"/></joint>'
                     f'<link name="l{i}"><inertial><mass value="0.1"/><inertia ixx="1e-4" '
                     'iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial></link>')
    parts.append("</robot>")
    return "".join(parts)


# -- item 8: the joint-count limit from the parsed description --------------------------------
def test_a_urdf_over_the_joint_limit_is_refused_before_any_compile(tmp_path, monkeypatch):
    import mujoco

    def no_compile(*a, **k):
        raise AssertionError("MuJoCo compiled a description over the joint limit")

    monkeypatch.setattr(mujoco.MjModel, "from_xml_string", no_compile)
    monkeypatch.setattr(mujoco.MjModel, "from_xml_path", no_compile)
    ok = tmp_path / "ok.urdf"
    ok.write_text(_chain_urdf(MAX_DRIVEN_JOINTS))
    assert len(read_description(ok).joints) == MAX_DRIVEN_JOINTS
    big = tmp_path / "big.urdf"
    big.write_text(_chain_urdf(2000))
    with pytest.raises(JointlabError, match=r"2000 driven joints.*allowed \[1, 64\]"):
        read_description(big)
    amap = tmp_path / "a.json"
    amap.write_text(json.dumps({"actuators": {f"j{i}": {"family": "electric", "params": {}}
                                              for i in range(1, 2001)}}))
    for argv in (["run", "arm-gravity-hold", "--set", f"robot={big}", "--set",
                  f"actuators={amap}"],
                 ["serve-sim", "--robot", str(big), "--actuators", str(amap)]):
        with pytest.raises(SystemExit) as e:
            raise SystemExit(main(argv))
        assert e.value.code == 2


def test_the_protocol_limit_is_the_description_limit():
    from jointlab.hw.protocol import MAX_JOINTS

    assert MAX_JOINTS == MAX_DRIVEN_JOINTS


# -- item 7: URDF values -----------------------------------------------------------------------
ELBOW_LIMIT = '<limit lower="-0.1" upper="2.6" effort="60" velocity="3"/>'


@pytest.mark.parametrize("old, new, words", [
    (ELBOW_LIMIT, ELBOW_LIMIT.replace('velocity="3"', 'velocity="inf"'), ("velocity", "inf")),
    (ELBOW_LIMIT, ELBOW_LIMIT.replace('velocity="3"', 'velocity="nan"'), ("velocity", "nan")),
    (ELBOW_LIMIT, ELBOW_LIMIT.replace('velocity="3"', 'velocity="fast"'), ("velocity", "fast")),
    (ELBOW_LIMIT, ELBOW_LIMIT.replace('velocity="3"', 'velocity="-3"'), ("velocity", ">= 0")),
    (ELBOW_LIMIT, ELBOW_LIMIT.replace('effort="60"', 'effort="inf"'), ("effort", "inf")),
    (ELBOW_LIMIT, ELBOW_LIMIT.replace('effort="60"', 'effort="nan"'), ("effort", "nan")),
    (ELBOW_LIMIT, ELBOW_LIMIT.replace('effort="60"', 'effort="fast"'), ("effort", "fast")),
    (ELBOW_LIMIT, ELBOW_LIMIT.replace('effort="60"', 'effort="-60"'), ("effort", ">= 0")),
    (ELBOW_LIMIT, '<limit lower="-1e308" upper="1e308" effort="60" velocity="3"/>',
     ("lower", "allowed")),
    (ELBOW_LIMIT, '<limit lower="-1" upper="1e308" effort="60" velocity="3"/>',
     ("upper", "allowed")),
    ('<origin xyz="0 0 -0.3" rpy="0 0 0"/><axis xyz="0 1 0"/>',
     '<origin xyz="0 0 -0.3" rpy="0 0 0"/><axis xyz="0 nan 0"/>', ("axis", "xyz")),
    ('<origin xyz="0 0 -0.3" rpy="0 0 0"/><axis xyz="0 1 0"/>',
     '<origin xyz="0 0 -0.3" rpy="0 0 0"/><axis xyz="0 0 0"/>', ("axis", "xyz")),
    ('<origin xyz="0 0 -0.3" rpy="0 0 0"/><axis xyz="0 1 0"/>',
     '<origin xyz="0 nan -0.3" rpy="0 0 0"/><axis xyz="0 1 0"/>', ("origin", "xyz")),
    ('<origin xyz="0 0 -0.3" rpy="0 0 0"/><axis xyz="0 1 0"/>',
     '<origin xyz="0 0 -0.3" rpy="0 inf 0"/><axis xyz="0 1 0"/>', ("origin", "rpy")),
])
def test_bad_urdf_values_are_one_line_naming_joint_and_attribute(tmp_path, capsys, old, new,
                                                                  words):
    text = ARM_URDF.read_text()
    assert text.count(old) == 1  # the elbow's
    bad = tmp_path / "bad.urdf"
    bad.write_text(text.replace(old, new))
    with pytest.raises(JointlabError) as e:
        read_description(bad)
    msg = str(e.value)
    assert "'elbow'" in msg and all(w in msg for w in words), msg
    assert main(["run", "arm-gravity-hold", "--set", f"robot={bad}", "--set",
                 f"actuators={ARM_MAP}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'elbow'" in err[0] and "Traceback" not in err[0]


def test_wide_but_finite_limits_still_run_random_configs(tmp_path):
    from jointlab.experiments.limbs import _random_configs
    from jointlab.limbs.robots import load_robot

    wide = tmp_path / "wide.urdf"
    wide.write_text(ARM_URDF.read_text().replace(
        ELBOW_LIMIT, '<limit lower="-1000" upper="1000" effort="60" velocity="3"/>'))
    q = _random_configs(load_robot(str(wide), str(ARM_MAP)), 50, 1)
    assert q.shape == (50, 2) and (abs(q[:, 1]) <= 850).all()


# -- item 9: tune's impossible spec ------------------------------------------------------------
def test_an_impossible_spec_never_reports_a_nan_best(capsys):
    """t90_s <= 1 ms: every design misses it by more than the score's floor, so the search
    cannot rank them by the score; the analytic start (its loop unstable: no metric at all)
    must not be reported as the best, nor its NaN as the best value."""
    rc = main(["tune", "hyd-step", "--spec", "t90_s<=0.001", "--generations", "2"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "nan" not in out.lower(), out
    line = next(x for x in out.splitlines() if x.startswith("not met:"))
    assert "t90_s<=0.001 is not reachable" in line
    best = float(line.split("best t90_s ")[1].split()[0])
    assert 0.001 < best < 1.0


# -- item 11: the parser loads no heavy library ------------------------------------------------
HEAVY = ("scipy.signal", "numba", "mujoco", "pinocchio", "control", "pandas", "matplotlib")


@pytest.mark.parametrize("argv", [["--help"], ["identify", "--help"], ["tune", "--help"],
                                  ["sweep", "--help"], ["runn"],
                                  ["identify", "x.csv", "--stops-rad", "3,1"]])
def test_help_and_usage_errors_load_no_heavy_library(argv):
    """--help and a usage error build the parser only: none of the numerical libraries (their
    import is seconds on a busy machine) is loaded."""
    code = ("import sys, runpy\nsys.argv = ['jointlab', *sys.argv[1:]]\n"
            "try:\n    runpy.run_module('jointlab.cli', run_name='__main__')\n"
            "except SystemExit as e:\n    code = e.code\n"
            f"print('LOADED', [m for m in {HEAVY!r} if m in sys.modules])\n")
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                       timeout=120, cwd=Path(__file__).parents[1])
    last = [x for x in r.stdout.splitlines() if x.startswith("LOADED")]
    assert last == ["LOADED []"], (r.stdout[-500:], r.stderr[-500:])
    if argv[-1] != "--help":
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_the_stops_in_identify_help_are_the_model_files_default(capsys):
    from jointlab.ident.model_file import DEFAULT_STOPS_RAD

    with pytest.raises(SystemExit):
        main(["identify", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"{DEFAULT_STOPS_RAD[0]:g},{DEFAULT_STOPS_RAD[1]:g}" in text


# -- item 13: the report says why a claim does not hold ----------------------------------------
def _row(name: str, metric: str, holds: bool, holds_ideal: bool = True) -> dict:
    return {"experiment": name, "metric": metric, "paper": "the paper's words",
            "paper_value": None, "ours": 0.5 if holds else 0.9, "bounds": "<= 0.6",
            "holds": holds, "floor": None, "at_floor": False, "why": "",
            "ours_ideal": 0.5, "holds_ideal": holds_ideal, "floor_ideal": None,
            "at_floor_ideal": False, "sensing_key": True}


def test_each_claim_that_does_not_hold_carries_its_reason_on_the_page(tmp_path):
    import html
    import re

    from jointlab import experiments
    from jointlab.report import UNEXPLAINED, write_report
    from jointlab.reproduce import VARIANTS, mark_expected

    vel = next(c for c in experiments.get("tbvc-velocity").claims
               if c.metric == "velocity_rms_error_rel")
    assert vel.why  # a claim known to fail for a physical reason states it
    name, sets, label, fails, note = VARIANTS[0]  # hyd-step valve_ratio=1, t90 meant to fail
    rows = (mark_expected([_row("tbvc-velocity", "velocity_rms_error_rel", False),
                           _row("tbvc-velocity", "contact_torque_error_ratio", True)],
                          "tbvc-velocity", "default", (), "")
            + mark_expected([_row(name, fails[0], False), _row(name, "overshoot", True)],
                            name, label, fails, note)
            + mark_expected([_row("hyd-step", "overshoot", True, holds_ideal=False)],
                            "hyd-step", "default", (), ""))
    out = write_report(tmp_path, [], rows, {})
    saved = json.loads((tmp_path / "claims.json").read_text())
    for c in saved:
        failing = not c["holds"] or not c["holds_ideal"] or not c["expected"]
        assert bool(c["why"]) == failing, c
        if c["experiment"] == "tbvc-velocity" and not c["holds"]:
            assert c["expected"] and c["why"] == vel.why
    assert saved[2]["why"] == note and not saved[2]["expected"]
    assert saved[4]["why"] == UNEXPLAINED  # fails with ideal sensing, no reason known
    page = out.read_text()
    trs = re.findall(r"<tr class=\"(?:ok|bad)\">(.*?)</tr>", page, re.S)
    assert len(trs) == len(rows)
    for tr, c in zip(trs, saved, strict=True):
        if c["why"]:  # the reason is in the claim's own row
            assert html.escape(c["why"]) in tr


def test_the_docs_counts_of_claims_are_reproduces():
    """docs/sensing.md's counts of reproduce's claim rows are what reproduce runs."""
    import re

    from jointlab import experiments
    from jointlab.reproduce import _variants

    text = " ".join((Path(__file__).parents[1] / "docs" / "sensing.md").read_text().split())
    runs = _variants()
    rows = sum(len(experiments.get(n).claims) for n, *_ in runs)
    meant_to_fail = sum(c.metric in f for n, _, _, f, _ in runs
                        for c in experiments.get(n).claims)
    m = re.search(r"`reproduce` checks (\d+) claim rows in (\d+) runs, (\d+) of them meant "
                  r"to fail", text)
    assert m, "docs/sensing.md states reproduce's counts"
    assert (int(m.group(1)), int(m.group(2)), int(m.group(3))) == (rows, len(runs),
                                                                     meant_to_fail)
    sub = [r for r in runs if r[0].startswith("tbvc-")
           or (r[0].startswith("hyd-") and r[0] != "hyd-bode")]
    meant = sum(c.metric not in f for n, _, _, f, _ in sub for c in experiments.get(n).claims)
    m = re.search(r"of the (\d+) meant to hold", text)
    assert m and int(m.group(1)) == meant
    assert "of the 65 claims" not in text  # the stale count is gone
