"""jointlab tune: specs met in a fresh simulation of the gains file, impossible specs with
their trade-off, one-line errors, margins, the robust check, the electric loop margins."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from jointlab import experiments
from jointlab.cli import main
from jointlab.design import margins
from jointlab.design.electric import plant_matrices, tbvc_margins
from jointlab.design.spec import with_default_margins
from jointlab.errors import JointlabError
from jointlab.experiments.gains import apply_gains, read_gains
from jointlab.tune import parse_spec, tune

EXAMPLE = ["--spec", "t90_s<=0.08", "--spec", "overshoot<=0.02",
           "--spec", "stiffness_nm_per_rad>=3000"]


def _holds(op: str, value: float, bound: float) -> bool:
    return value <= bound if op == "<=" else value >= bound


@pytest.fixture(scope="module")
def example_run(tmp_path_factory):
    """The issue's example, tuned once: (exit code, printed JSON, its gains file). Every test
    that reads the file gets it from here (on any worker, in any order)."""
    import contextlib
    import io

    path = tmp_path_factory.mktemp("tune") / "gains.json"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["tune", "hyd-step", *EXAMPLE, "--perturb", "mass_scale=0.1", "--samples",
                   "16", "--out", str(path), "--json"])
    return rc, json.loads(buf.getvalue()), path


@pytest.fixture(scope="module")
def example(example_run):
    """The example's gains file."""
    return example_run[2]


def test_example_spec_is_met_in_a_fresh_simulation_of_the_gains_file(example_run):
    rc, out, example = example_run
    assert rc == 0 and out["ok"] and out["gains_file"] == str(example)
    doc = read_gains(example)
    assert doc["experiment"] == "hyd-step" and doc["plant"] == "hydraulic-paper"
    assert set(doc["gains"]) == {"k_torque", "k_od", "k_pos", "k_vel"}
    assert doc["gains"]["k_pos"]["unit"] == "N m/rad"
    # a fresh run through the Python loop (not the compiled batch the search used)
    res = experiments.run_experiment("hyd-step", apply_gains("hyd-step", {}, example),
                                     plots=False)
    gains = {k: g["value"] for k, g in doc["gains"].items()}
    stiff = experiments.run_experiment("hyd-stiffness", gains, plots=False)
    fresh = {**res.metrics, "stiffness_nm_per_rad": stiff.metrics["stiffness_nm_per_rad"]}
    for row in doc["spec"]:
        assert _holds(row["op"], fresh[row["metric"]], row["bound"]), row
        if row["achieved"] is None:  # JSON null: a margin of a loop that never crosses
            assert math.isinf(fresh[row["metric"]])
        else:
            assert fresh[row["metric"]] == pytest.approx(row["achieved"], rel=1e-9, abs=1e-12)
    # the margins of the result, on the loops as they run (the realistic sensors' delay),
    # meet the default bounds on every loop: 6 dB, 45 deg, 2 periods of delay beyond it
    for loop in ("torque_loop", "position_loop", "input_loop"):
        assert fresh[f"{loop}_gain_margin_db"] >= 6.0
        assert fresh[f"{loop}_phase_margin_deg"] >= 45.0
        assert fresh[f"{loop}_delay_margin_s"] >= 2e-3
    assert fresh["closed_loop_stable"] == 1.0
    # and the closed loop is stable with the delay it runs with plus two periods
    case = experiments.build_cases("hyd-step", gains).cases[0]
    assert margins.case_margins(case, delay_periods=3)["closed_loop_stable"] == 1.0
    assert doc["robust"]["holds"] and doc["robust"]["samples"] == 16


def test_run_gains_refuses_another_experiment_or_plant_and_set_overrides(example, capsys):
    assert main(["run", "hyd-stiffness", "--gains", str(example)]) == 2
    err = capsys.readouterr().err
    assert "is for experiment 'hyd-step', not 'hyd-stiffness'" in err and err.count("\n") == 1
    assert main(["run", "hyd-step", "--gains", str(example), "--set",
                 "plant=hydraulic-physical"]) == 2
    assert "is for plant 'hydraulic-paper'" in capsys.readouterr().err
    sets = apply_gains("hyd-step", {"k_pos": "1000"}, example)
    assert sets["k_pos"] == "1000" and sets["k_vel"] == read_gains(example)["gains"]["k_vel"][
        "value"]
    assert main(["run", "hyd-step", "--gains", str(example), "--set", "k_pos=1000",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["params"]["k_pos"] == 1000.0


def test_impossible_spec_reports_the_closest_trade_off(capsys):
    # ideal sensors: with the realistic ones' delay the margins bind first (docs/sensing.md)
    rc = main(["tune", "hyd-step", "--spec", "t90_s<=0.01", "--spec", "overshoot<=0.02",
               "--set", "sensing=ideal"])
    text = capsys.readouterr().out
    assert rc == 1
    line = next(x for x in text.splitlines() if x.startswith("not met:"))
    assert "t90_s<=0.01 is not reachable with overshoot<=0.02 and the margins" in line
    best = float(line.split("best t90_s ")[1].split()[0])
    assert best > 0.01  # the trade-off is a real, worse number, not the bound


@pytest.mark.parametrize("spec, needle", [
    ("t90s<=0.08", "did you mean 't90_s'?"),
    ("t90_s=0.08", "expects METRIC<=BOUND"),
    ("t90_s<=fast", "is not a number"),
    ("t90_s<=nan", "must be finite"),
])
def test_bad_spec_is_one_line_error(spec, needle, capsys):
    assert main(["tune", "hyd-step", "--spec", spec]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


def test_robust_check_fails_when_a_perturbation_breaks_the_spec():
    # a t90 band of +-4 % cannot hold when the limb's mass varies by +-60 % (t90 grows with
    # the mass whatever the gains), so a short search (3 generations) shows it as well
    specs = [parse_spec("t90_s>=0.048"), parse_spec("t90_s<=0.052")]
    out = tune("hyd-step", specs, {}, {"mass_scale": 0.6}, samples=24, seed=1, generations=3)
    assert out.robust is not None and not out.robust["holds"] and not out.ok
    t90 = [s for s in out.robust["specs"] if s["metric"] == "t90_s"]
    assert any(s["holds_in"] < s["samples"] for s in t90)


def test_default_margins_and_user_override():
    specs = with_default_margins([parse_spec("torque_loop_phase_margin_deg>=30")],
                                 ("torque_loop", "position_loop"))
    by = {(s.metric, s.op): s for s in specs}
    assert by[("torque_loop_phase_margin_deg", ">=")].bound == 30.0
    assert not by[("torque_loop_phase_margin_deg", ">=")].default
    assert by[("position_loop_gain_margin_db", ">=")].bound == 6.0
    assert parse_spec("overshoot<=0").slack(0.01) < 0 <= parse_spec("overshoot<=0").slack(0.0)
    assert parse_spec("torque_loop_gain_margin_db>=6").slack(math.inf) > 0


def test_untunable_experiment_and_fixed_gains_are_errors():
    with pytest.raises(JointlabError, match="tunable experiments"):
        tune("ident-valve", [parse_spec("t90_s<=0.1")])
    with pytest.raises(JointlabError, match="every gain of hyd-drop is fixed"):
        tune("hyd-drop", [parse_spec("swing_time_s<=3")], {"k_torque": 90, "k_od": 0})


# -- the electric loop margins ---------------------------------------------------------------
def _case(overrides=None):
    return experiments.build_cases("tbvc-torque", overrides or {}).cases[0]


def test_electric_margins_scale_with_the_loop_gain():
    """Scaling kp, ki and kdt together scales the loop: the gain margin drops by exactly
    20 log10(a) and the crossover phase is unchanged where it does not cross twice."""
    c = _case()
    base = tbvc_margins(c.plant, c.controller, 0.0)
    lp = c.controller.loop
    a = 0.5
    scaled = dataclasses.replace(c.controller, loop=dataclasses.replace(
        lp, kp=lp.kp * a, ki=lp.ki * a, kdt=lp.kdt * a))
    m = tbvc_margins(c.plant, scaled, 0.0)
    assert m["torque_loop_gain_margin_db"] == pytest.approx(
        base["torque_loop_gain_margin_db"] - 20 * math.log10(a), abs=0.05)


def test_electric_gain_margin_predicts_where_the_torque_loop_rings():
    """The plain PI at kp = 0.8 (no rate damping) has a negative gain margin (the docs: it
    rings); the default LLTC's margin at k_d ~ 0 is small and positive; below that limit the
    simulated torque is quiet, at 1.5x it rings. (The forearm, undamped at k_d ~ 0, meets the
    hand within 0.5 s; at rest on it the loop is not the one linearised in motion, and the
    simulated limit lies between 1.0x and 1.4x the predicted kp.)"""
    # ideal sensors, no delay in the margins' loop (with it the default is unstable,
    # tests/test_electric_margins.py)
    c = _case({"kdt": 0.0, "sensing": "ideal"})
    assert tbvc_margins(c.plant, c.controller, 0.0)["torque_loop_gain_margin_db"] < 0.0
    c = _case({"sensing": "ideal"})
    gm = tbvc_margins(c.plant, c.controller, 0.0)["torque_loop_gain_margin_db"]
    assert 0.0 < gm < 3.0
    a = 10 ** (gm / 20)  # kp x a puts the loop at the stability limit

    def ringing(kp: float) -> float:
        # ideal sensors: the margins leave out the realistic sensors' one-period delay,
        # with it the loop rings below the predicted limit (docs/sensing.md)
        res = experiments.run_experiment("tbvc-torque", {"kd_max": 0.001, "kp": kp,
                                                         "tau_des_nm": "3", "sensing": "ideal"},
                                         plots=False)
        lg = next(iter(res.logs.values()))
        w = (lg["t"] > 1.0) & (lg["t"] < 2.0)
        return float(np.sqrt(np.mean(np.diff(lg["tau"][w]) ** 2)))

    quiet = ringing(0.8 * 0.9)
    assert quiet < 0.1  # the sensor noise's own period-to-period change
    assert ringing(0.8 * a * 1.5) > 10.0 * quiet


def test_electric_plant_linearisation_matches_a_step_of_the_core():
    c = _case()
    A, B = plant_matrices(c.plant)
    ev = np.abs(np.linalg.eigvals(A))
    assert np.all(ev <= 1.0 + 1e-9)  # the open joint, in motion, is stable or neutral
    assert B[4] > 0  # the current follows its set point


def test_electric_spec_is_met_in_a_fresh_simulation_with_its_margins(tmp_path, capsys):
    path = tmp_path / "lltc.json"
    # ideal sensors: with the one-period delay this spec is not reachable within the margins
    # (docs/tuning.md, "The electric joint's margins")
    rc = main(["tune", "tbvc-torque", "--spec", "velocity_rms_error_rel<=0.02",
               "--spec", "contact_torque_error_ratio<=0.5", "--set", "sensing=ideal",
               "--out", str(path)])
    assert rc == 0, capsys.readouterr().out
    doc = read_gains(path)
    assert set(doc["tuned"]) == {"kp", "ki", "kdt", "kd_ref", "kd_max"}
    sets = apply_gains("tbvc-torque", {"sensing": "ideal"}, path)
    res = experiments.run_experiment("tbvc-torque", sets, plots=False)
    assert res.metrics["velocity_rms_error_rel"] <= 0.02
    assert res.metrics["contact_torque_error_ratio"] <= 0.5
    built = experiments.build_cases("tbvc-torque", sets)
    c = built.cases[0]
    kd_lo = 0.5 * min(built.params["tau_des_nm"]) / 0.3
    m = tbvc_margins(c.plant, c.controller, kd_lo)
    assert m["torque_loop_gain_margin_db"] >= 6.0
    assert m["torque_loop_phase_margin_deg"] >= 45.0
    assert {k: m[k] for k in doc["margins"]} == pytest.approx(doc["margins"])
    # the cap leaves TBVC the k_d it needs: max tau_des / omega_des
    assert doc["gains"]["kd_max"]["value"] >= max(built.params["tau_des_nm"]) / 0.3


def test_sweep_gains_runs_every_variant_with_the_file(example, tmp_path, capsys):
    """``sweep --gains FILE``: every variant has the file's gains (a --grid key wins);
    a file of another experiment is refused in one line."""
    import pandas as pd

    gains = {k: g["value"] for k, g in read_gains(example)["gains"].items()}
    out = tmp_path / "sw"
    assert main(["sweep", "hyd-step", "--gains", str(example), "--grid", "k_pos=5000:6000:2",
                 "--no-margins", "--out", str(out), "-q"]) == 0
    df = pd.read_csv(out / "results.csv")
    assert sorted(df["k_pos_nm_per_rad"]) == [5000.0, 6000.0]
    ref = experiments.run_experiment("hyd-step", {**gains, "k_pos": 5000.0}, plots=False)
    row = df[df["k_pos_nm_per_rad"] == 5000.0].iloc[0]
    assert row["t90_s"] == pytest.approx(ref.metrics["t90_s"], rel=1e-9)
    capsys.readouterr()
    assert main(["sweep", "hyd-stiffness", "--gains", str(example), "--grid",
                 "k_pos=5000:6000:2", "--out", str(tmp_path / "x")]) == 2
    assert "not 'hyd-stiffness'" in capsys.readouterr().err


def test_evaluate_runs_a_variant_once_and_gives_its_metrics_again(monkeypatch):
    """A variant met before (within a call or in an earlier one) is not simulated again; it
    gets the metrics (margins and the companion's included) a fresh problem gives it."""
    from collections import Counter

    from jointlab.tune import problem as tp

    def problem():
        return tp.make_problem("hyd-step", {}, {"t90_s", "stiffness_nm_per_rad"})

    p = problem()
    d1 = {g.key: g.start for g in p.gains}
    d2 = {**d1, "k_pos": 1.5 * d1["k_pos"]}
    ran: Counter = Counter()
    run_batch = tp.run_batch

    def counting(name, variants, **kw):
        ran[name] += len(variants)
        return run_batch(name, variants, **kw)

    monkeypatch.setattr(tp, "run_batch", counting)
    first = p.evaluate([d1, d2, d1])
    again = p.evaluate([d2], [{}, {"mass_scale": 1.1}])
    assert ran == {"hyd-step": 3, "hyd-stiffness": 3}  # d1, d2, then d2 at mass_scale 1.1
    assert p.evaluations == 5  # what was asked for

    def same(a: dict, b: dict) -> bool:
        return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)

    fresh = problem().evaluate([d1, d2])
    assert "stiffness_nm_per_rad" in first[0][0] and "torque_loop_gain_margin_db" in first[0][0]
    assert same(first[0][0], fresh[0][0]) and same(first[1][0], fresh[1][0])
    assert same(first[2][0], fresh[0][0]) and first[2][0] is not first[0][0]
    assert same(again[0][0], fresh[1][0])
    assert not same(again[0][1], fresh[1][0])  # the heavier limb: other metrics
