"""identify --kind electric: the electric joint's parameters from ident-elec's two logs
(the plant's torque-sensor noise on), what one log alone gives, robot-style logs with gaps,
the CLI's one-line errors, and the robot log's control period never guessed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jointlab.cli import main
from jointlab.errors import JointlabError
from jointlab.experiments import build_cases, simulate_case
from jointlab.experiments.ident_electric import CLAIMED, true_values
from jointlab.ident.electric import fit_electric, grid_segments, two_mass_response
from jointlab.ident.logs import load_log
from jointlab.log import Log
from jointlab.plants.electric import ElectricJointParams

GEAR = ("gear_stiffness_nm_per_rad", "gear_damping_nms_per_rad", "response_delay_s")


def _logs(overrides: dict) -> dict[str, Log]:
    built = build_cases("ident-elec", overrides)
    return {c.label: simulate_case(c) for c in built.cases}


@pytest.fixture(scope="module")
def logs():
    lg = _logs({"seed": 7})
    assert lg["sweep"].meta["plant"] == "electric-armar6"
    return lg


def _recs(logs, *labels):
    return [load_log(logs[k], need_valve_ratio=False) for k in labels]


def test_each_parameter_within_5pct_with_sensor_noise(logs):
    fit = fit_electric(_recs(logs, "sweep", "multisine"))
    truth = true_values(ElectricJointParams())
    assert ElectricJointParams().torque_noise_nm > 0  # the plant's noise is on
    for name in (*CLAIMED, "motor_inertia_kgm2", "mgl_nm"):
        e = fit[name]
        assert e.value == pytest.approx(truth[name], rel=0.05), name
        assert 0 < e.stderr < 0.05 * abs(e.value), name
    # the rigid-body terms come out far tighter than the 5 %
    for name in ("torque_per_amp_nm_per_a", "link_inertia_kgm2", "mass_com_kgm"):
        assert fit[name].value == pytest.approx(truth[name], rel=0.01), name
    assert abs(fit["gravity_offset_rad"].value) < 0.01
    assert fit.not_identified == {}
    units = {e.name: e.unit for e in fit.estimates}
    assert units["gear_stiffness_nm_per_rad"] == "N m/rad" and units["mass_com_kgm"] == "kg m"


def test_the_sweep_alone_gives_friction_and_gravity_but_not_the_gear(logs):
    fit = fit_electric(_recs(logs, "sweep"))
    truth = true_values(ElectricJointParams())
    for name in ("link_coulomb_nm", "motor_coulomb_nm", "link_viscous_nms_per_rad",
                 "motor_viscous_nms_per_rad", "mass_com_kgm", "torque_per_amp_nm_per_a"):
        assert fit[name].value == pytest.approx(truth[name], rel=0.05), name
    assert set(GEAR) <= set(fit.not_identified)
    with pytest.raises(JointlabError, match="ident-elec-multisine"):
        fit["gear_stiffness_nm_per_rad"]


def test_estimates_follow_a_changed_plant():
    """A stiffer gear, heavier forearm and doubled friction: the estimates move with the
    truth (a shorter, two-speed sweep and a 6 s multisine)."""
    over = {"stiffness_scale": 1.5, "mass_scale": 1.3, "friction_scale": 2.0, "seed": 3,
            "speeds_rad_s": "0.3,0.8", "duration_s": 6.0}
    lg = _logs(over)
    fit = fit_electric(_recs(lg, "sweep", "multisine"))
    truth = true_values(ElectricJointParams().scaled(1.3, 2.0, 1.5))
    for name in CLAIMED:
        assert fit[name].value == pytest.approx(truth[name], rel=0.05), name
    assert fit["gear_stiffness_nm_per_rad"].value > 1.4e4


def test_two_mass_response_has_its_free_mode_and_dc_gain():
    p = ElectricJointParams()
    f = np.linspace(1.0, 150.0, 3000)
    g = two_mass_response(f, p.torque_per_amp_nm_per_a, p.motor_inertia_out_kgm2, 0.0,
                          p.link_inertia_kgm2, 0.0, 0.0, p.gear_stiffness_nm_per_rad, 0.0)
    f_peak = f[np.argmax(np.abs(g))]
    assert f_peak == pytest.approx(p.gear_mode_rad_s / (2 * np.pi), rel=0.01)
    g0 = two_mass_response(np.array([1e-4]), 11.2, 0.33, 1.0, 0.2, 0.2, 7.8, 1e4, 5.0)
    assert abs(g0[0]) == pytest.approx(11.2, rel=1e-3)


def _robot_style(lg: Log, skip: np.ndarray, meta: dict) -> Log:
    """The sim log as the robot loop writes it, with the cycles ``skip`` missing."""
    keep = np.setdiff1d(np.arange(len(lg)), skip)
    cols = {c: np.asarray(lg[c], dtype=float)[keep]
            for c in ("t", "theta", "theta_dot", "tau", "tau_des", "u", "tau_ff")}
    cols["meas_time_s"] = cols["t"].copy()
    cols["fresh"] = np.ones(keep.size)
    cols["stopped"] = np.zeros(keep.size)
    cols["t"] = np.arange(keep.size) * 1e-3
    return Log(cols, meta)


def test_robot_log_with_gaps_bridged_and_reported(logs):
    rng = np.random.default_rng(0)
    skip = np.unique(rng.integers(10, len(logs["multisine"]) - 10, 400))
    meta = {"control_period_s": 1e-3, "plant": "electric-armar6"}
    rob = _robot_style(logs["multisine"], skip, meta)
    rec = load_log(rob, need_valve_ratio=False)
    segs, info = grid_segments(rec, 0.02, 2.0)
    assert info["interpolated_samples"] == skip.size
    assert sum(int(s.measured.sum()) for s in segs) == len(rec)
    fit = fit_electric([load_log(logs["sweep"], need_valve_ratio=False), rec])
    truth = true_values(ElectricJointParams())
    for name in CLAIMED:
        assert fit[name].value == pytest.approx(truth[name], rel=0.05), name
    # gaps longer than max_gap_s cut the record instead: here into stretches under 2 s
    _, info = grid_segments(rec, 0.0, 2.0)
    assert info["bridged_gaps"] == 0 and info["segments"] == 0
    assert info["dropped_s"] == pytest.approx(len(rec) * 1e-3)
    with pytest.raises(JointlabError, match="max_gap_s"):
        fit_electric([rec], max_gap_s=0.0)


def test_robot_log_without_control_period_is_an_error(logs, tmp_path, capsys):
    rob = _robot_style(logs["multisine"], np.array([100, 101, 500]), {})
    with pytest.raises(JointlabError, match="control_period_s.*--period-s"):
        load_log(rob, need_valve_ratio=False)
    rec = load_log(rob, need_valve_ratio=False, period_s=1e-3)
    assert rec.dropped["missing_samples"] == 3
    path = rob.to_csv(tmp_path / "robot.csv")
    assert main(["identify", "--kind", "electric", str(path)]) == 2
    err = capsys.readouterr().err
    assert "control_period_s" in err and "--period-s" in err and err.count("\n") == 1
    assert main(["identify", "--kind", "electric", str(path), "--period-s", "0.001",
                 "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["params"]["gear_stiffness_nm_per_rad"] == pytest.approx(1e4, rel=0.05)


def test_cli_two_logs_and_one_line_errors(logs, tmp_path, capsys):
    a = logs["sweep"].to_csv(tmp_path / "sweep.csv")
    b = logs["multisine"].to_csv(tmp_path / "multisine.csv")
    assert main(["identify", "--kind", "electric", str(a), str(b), "--json",
                 "--out", str(tmp_path)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["units"]["torque_per_amp_nm_per_a"] == "N m/A"
    assert d["params"]["torque_per_amp_nm_per_a"] == pytest.approx(11.2, rel=0.01)
    assert [x["log"] for x in d["data"]["logs"]] == ["sweep.csv", "multisine.csv"]
    assert (tmp_path / "identify_electric.json").is_file()
    for argv, words in (
            (["--kind", "hydra", str(a)], ("--kind", "electric", "model")),
            (["--kind", "model", str(a), str(b)], ("one log", "--kind electric")),
            (["--kind", "electric", str(a), "--valve-ratio", "2"], ("--valve-ratio",)),
            (["--kind", "electric", str(a), "--period-s", "0.002"], ("--period-s", "0.001")),
    ):
        assert main(["identify", *argv]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and all(w in err for w in words), err
    hyd = Log({c: logs["sweep"][c] for c in ("t", "theta", "theta_dot", "tau", "u")},
              {"u_units": "controller valve units"})
    h = hyd.to_csv(tmp_path / "hyd.csv")
    assert main(["identify", "--kind", "electric", str(h)]) == 2
    assert "motor current set point [A]" in capsys.readouterr().err
