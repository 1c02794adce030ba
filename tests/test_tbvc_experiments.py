"""The tbvc-* experiments: the paper's claims through the registry and the CLI."""

import json

import numpy as np
import pytest

from jointlab.cli import main
from jointlab.experiments import run_experiment


def _claims(res) -> dict[str, bool]:
    return {c["metric"]: c["holds"] for c in res.claims}


def test_torque_at_rest_is_gravity_plus_tau_des_and_hand_is_safe():
    res = run_experiment("tbvc-torque", plots=False)
    m = res.metrics
    for tau in (3, 5, 10):
        excess = m[f"contact_excess_torque_nm_w0.3_t{tau}"]
        target = m[f"gravity_torque_nm_w0.3_t{tau}"] + tau
        assert abs(m[f"contact_torque_nm_w0.3_t{tau}"] - target) <= max(0.5, 0.05 * target)
        assert excess == pytest.approx(tau, abs=0.5)
        # at rest the hand takes exactly tau_des: F = tau_des / lever arm
        assert m[f"contact_force_n_w0.3_t{tau}"] == pytest.approx(tau / 0.25, rel=0.05)
    assert m["peak_contact_force_n"] < 140.0
    assert all(_claims(res).values())


def test_naive_error_at_least_3x_and_matches_eq7():
    res = run_experiment("tbvc-naive-vs-proposed", plots=False)
    m = res.metrics
    assert m["velocity_error_ratio"] >= 3.0
    # the naive mode settles where Eq. 7 says (from the true gravity and link friction)
    assert m["velocity_rms_error_rad_s_naive"] == pytest.approx(
        m["eq7_velocity_rms_error_rad_s"], rel=0.1)
    assert m["velocity_rms_error_rel_proposed"] < 0.05
    assert all(_claims(res).values())


def test_naive_matches_proposed_without_model_error_or_friction():
    """Eq. 7 with tau_gm = tau_grav and tau_dyn = 0: both modes hold omega_des."""
    res = run_experiment("tbvc-naive-vs-proposed", {"gravity_model_error": 0.0,
                                                    "friction_scale": 0.0}, plots=False)
    assert res.metrics["velocity_rms_error_rel_naive"] < 0.05


def test_session_backdrive_then_resume():
    res = run_experiment("tbvc-session", plots=False)
    m = res.metrics
    assert 0.0 < m["backdrive_force_n"] < 140.0
    assert m["backdrive_velocity_rad_s"] == pytest.approx(-0.3, abs=0.05)
    assert m["velocity_rms_error_rel"] < 0.05
    assert m["contact_excess_torque_nm"] == pytest.approx(10.0, abs=0.5)
    assert all(_claims(res).values())


@pytest.mark.parametrize("error", [0.0, 0.2])
def test_velocity_holds_over_the_issue_range(error):
    """omega_des 0.1 to 1 rad/s x tau_des 1 to 10 N m, nominal and with the gravity model
    20 % high: within 5 % rms of omega_des (proposed mode), k_d under its cap. Ideal sensors:
    the LLTC gains were tuned without a measurement delay, and with the one-period delay of
    realistic sensing the tau_des = 1 N m cases lose omega_des (docs/sensing.md); the
    tau_des = 10 N m ones still hold it."""
    res = run_experiment("tbvc-velocity", {"omega_des_rad_s": "0.1,0.3,0.6,1",
                                           "tau_des_nm": "1,3,5,10",
                                           "gravity_model_error": error, "sensing": "ideal"},
                         plots=False)
    assert res.metrics["velocity_rms_error_rel"] < 0.05
    assert res.metrics["max_kd"] <= 150.0
    real = run_experiment("tbvc-velocity", {"omega_des_rad_s": "0.3,1", "tau_des_nm": "10",
                                            "gravity_model_error": error}, plots=False)
    assert real.metrics["velocity_rms_error_rel"] < 0.05


def test_torque_rate_damping_is_what_allows_the_high_kp():
    """K_p = 0.8 A/(N m) without the rate term: the 45 Hz gear / sensor mode goes unstable
    (the torque rings at ~60 Hz); with it the same gains hold omega_des (ideal sensors: the
    gains were tuned without the measurement delay)."""
    sets = {"omega_des_rad_s": 1.0, "tau_des_nm": 1.0, "sensing": "ideal"}
    bare = run_experiment("tbvc-velocity", {**sets, "kdt": 0.0}, plots=False).logs
    damped = run_experiment("tbvc-velocity", sets, plots=False).logs
    ripple = {}
    for name, logs in (("bare", bare), ("damped", damped)):
        lg = next(iter(logs.values()))
        tau = lg["tau"][300:1200]  # free motion, before the hand
        smooth = np.convolve(tau, np.ones(25) / 25, "valid")
        ripple[name] = float(np.std(tau[12:-12] - smooth))  # what a 25 ms mean leaves [N m]
    assert ripple["bare"] > 10 * ripple["damped"], ripple


def test_cli_json_and_errors(capsys):
    assert main(["run", "tbvc-session", "--json", "--set", "hold_s=0.8"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "backdrive_force_n" in out["metrics"] and "contact_force_n" in out["metrics"]
    assert main(["run", "tbvc-torque", "--set", "mode=stiff"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "mode" in err
    assert main(["run", "tbvc-velocity", "--set", "omega_des_rad_s=0"]) == 2
    assert "omega_des_rad_s" in capsys.readouterr().err
    assert main(["run", "tbvc-velocity", "--set", "kd_max=-1"]) == 2


def test_negative_direction_mirrors():
    res = run_experiment("tbvc-torque", {"omega_des_rad_s": -0.3, "tau_des_nm": 5.0}, plots=False)
    m = res.metrics
    assert m["contact_excess_torque_nm"] == pytest.approx(-5.0, abs=0.5)
    assert m["gravity_torque_nm"] < 0 and m["contact_torque_error_ratio"] <= 1.0


def test_at_rest_against_a_stiff_hand_the_torque_settles():
    """A 300 N/mm contact hit at 2.4 rad/s (naive mode): at rest the torque settles to
    gravity + tau_des, its per-period changes at the sensor-noise level (0.05 N m). The
    paper's plain PI (K_p 0.08, no rate term) keeps ringing there: a limit cycle (ideal
    sensors: the gains were tuned without the measurement delay)."""
    sets = {"omega_des_rad_s": 2.4, "tau_des_nm": 5.0, "mode": "naive",
            "hand_stiffness_n_per_m": 3e5, "sensing": "ideal"}
    plain = {"kp": 0.08, "ki": 8.0, "kd_ref": 10.0, "kdt": 0.0}
    ripple = {}
    for name, extra in (("ours", {}), ("plain", plain)):
        res = run_experiment("tbvc-torque", {**sets, **extra}, plots=False)
        lg = next(iter(res.logs.values()))
        ripple[name] = float(np.std(np.diff(lg["tau"][-500:])))  # last 0.5 s [N m]
        if name == "ours":
            assert res.metrics["contact_excess_torque_nm"] == pytest.approx(5.0, abs=0.1)
    assert ripple["ours"] < 0.1 < 1.0 < ripple["plain"], ripple
