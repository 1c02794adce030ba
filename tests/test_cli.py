"""The command line: output shape and one-line errors with exit code 2."""

import json

import pytest

from jointlab.cli import main


def _strict(c):
    raise ValueError(f"not strict JSON: {c}")


def test_run_json(capsys):
    # ideal sensing: its torque loop has no delay, so a gain margin that is unbounded
    assert main(["run", "hyd-step", "--set", "step_rad=0.05", "--set", "sensing=ideal",
                 "--json"]) == 0
    # strict JSON: an unbounded gain margin or a t90 never reached is null, not Infinity/NaN
    out = json.loads(capsys.readouterr().out, parse_constant=_strict)
    assert out["metrics"]["torque_loop_gain_margin_db"] is None
    assert out["experiment"] == "hyd-step"
    assert out["params"]["step_rad"] == 0.05
    assert set(out) >= {"experiment", "params", "metrics", "artifacts"}
    assert out["metrics"]["t90_s"] > 0


@pytest.mark.parametrize("args,needle", [
    (["run", "hyd-step", "--set", "nope=1"], "valid keys"),
    (["run", "hyd-step", "--set", "k_pos=abc"], "k_pos"),
    (["run", "hyd-step", "--set", "k_pos=-5"], "[0, 1e+06]"),
    (["run", "hyd-step", "--set", "plant=moon"], "one of"),
    (["run", "hyd-step", "--set", "k_pos"], "KEY=VALUE"),
    (["run", "no-such-exp"], "available"),
    (["run", "hyd-step", "--set", "step_rad=nan"], "step_rad"),
])
def test_bad_input_is_one_line_exit_2(capsys, args, needle):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_list_and_run_with_out(tmp_path, capsys):
    assert main(["list"]) == 0
    assert "hyd-step" in capsys.readouterr().out
    assert main(["run", "hyd-drop", "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert any(a.endswith(".png") for a in out["artifacts"])
    assert (tmp_path / "hyd-drop_drop.csv").exists()


#: reproduce's runs the report test writes its page from: one of each paper, and a variant
#: meant to fail (a marked cell); each of reproduce's runs has its own test, with every hyd
#: claim as expected, in test_reproduce_runs.py
REPORT_RUNS = (("hyd-step", "default"), ("hyd-step", "valve_ratio=1"),
               ("tbvc-session", "default"))


def test_reproduce_writes_report(tmp_path, capsys, monkeypatch):
    # (--no-ideal: the sensing=ideal column is tested on two runs in test_metric_floors.py)
    from jointlab import reproduce as rep

    runs = [r for r in rep._variants() if (r[0], r[2]) in REPORT_RUNS]
    assert len(runs) == len(REPORT_RUNS)
    monkeypatch.setattr(rep, "_variants", lambda: runs)
    assert main(["reproduce", "--out", str(tmp_path), "-q", "--no-ideal"]) == 0
    assert (tmp_path / "index.html").exists()
    claims = json.loads((tmp_path / "claims.json").read_text())
    assert {(c["experiment"], c["variant"]) for c in claims} == set(REPORT_RUNS)
    hyd = [c for c in claims if c["experiment"].startswith("hyd")]
    assert hyd and all(c["as_expected"] for c in hyd)
    assert not all(c["expected"] for c in hyd)  # the variant's t90 is meant to fail
    out = capsys.readouterr().out
    meant = [c for c in claims if c["expected"]]
    assert f"{sum(c['holds'] for c in meant)} of {len(meant)} hold" in out  # in the terminal
    page = (tmp_path / "index.html").read_text()
    assert "Compliant Control of a Hydraulic Humanoid Joint" in page
    assert "Torque-Based Velocity Control for Safe Human-Humanoid Interaction" in page
    assert "of paper 000" not in page and 'td class="n"' in page  # failing cells are marked
    # the runs' logs are not kept by default (they were ~170 MB), nor their temporary folder
    assert not (tmp_path / "runs").exists() and not list(tmp_path.glob(".runs-*"))


def test_reproduce_keep_runs_keeps_the_logs(tmp_path, monkeypatch):
    from jointlab import reproduce as rep

    monkeypatch.setattr(rep, "_variants", lambda: [("hyd-step", {"settle_s": 0.3}, "default",
                                                     (), "")])
    assert main(["reproduce", "--out", str(tmp_path / "a"), "-q", "--keep-runs"]) == 0
    assert list((tmp_path / "a" / "runs" / "hyd-step").glob("hyd-step_*.csv"))
    assert main(["reproduce", "--out", str(tmp_path / "b"), "-q"]) == 0
    assert (tmp_path / "b" / "index.html").exists() and not (tmp_path / "b" / "runs").exists()
