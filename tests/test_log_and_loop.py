"""Log CSV round trip, the loop's rates and its errors."""

import numpy as np
import pytest

from jointlab.control import HydraulicTorqueServo
from jointlab.errors import JointlabError
from jointlab.log import Log
from jointlab.plants import make_plant
from jointlab.simulate import Diverged, control_substeps, simulate
from jointlab.trajectories import Hold, Quintic, Steps


def test_csv_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(3)
    cols = {"t": np.arange(50) * 1e-3, "theta": rng.standard_normal(50) * 1e-7,
            "tau": rng.standard_normal(50) * 1e5, "u": np.full(50, np.pi)}
    log = Log(cols, {"plant": "x", "k": 1.5})
    back = Log.from_csv(log.to_csv(tmp_path / "a.csv"))
    assert back.names == log.names and back.meta == log.meta
    for n in cols:
        assert np.array_equal(back[n], cols[n])  # bit-exact


def test_simulated_log_round_trip(tmp_path):
    plant = make_plant("hydraulic-paper")
    log = simulate(plant, HydraulicTorqueServo(90.0), Hold(), 0.2,
                   x0=type(plant.reset())(-0.3, 0.0, 0.0))
    for c in ("t", "theta", "theta_dot", "tau", "tau_des", "u", "tau_ext"):
        assert c in log
    back = Log.from_csv(log.to_csv(tmp_path / "b.csv"))
    for n in log.names:
        assert np.array_equal(back[n], log[n])
    assert open(tmp_path / "b.csv").read().splitlines()[0].startswith("t,theta,theta_dot,tau,")


def test_bad_csv_errors(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("t,theta\n0,1\n0.001\n")
    with pytest.raises(JointlabError):
        Log.from_csv(p)
    with pytest.raises(JointlabError, match="does not exist"):
        Log.from_csv(tmp_path / "none.csv")


def test_control_period_must_be_whole_multiple():
    assert control_substeps(2e-3, 1e-3) == 2
    with pytest.raises(JointlabError, match="whole multiple"):
        control_substeps(1.5e-3, 1e-3)


def test_slower_control_period_holds_command():
    plant = make_plant("hydraulic-paper")
    log = simulate(plant, HydraulicTorqueServo(90.0), Hold(tau_ff=10.0), 0.1,
                   control_period=2e-3)
    assert len(log) == 50 and log["t"][1] == pytest.approx(2e-3)


def test_unstable_loop_raises_diverged():
    plant = make_plant("hydraulic-paper")
    # K_torque far above the discrete stability limit 2 / (a k T) ~ 860
    with pytest.raises(Diverged, match="diverged"):
        simulate(plant, HydraulicTorqueServo(5000.0), Hold(tau_ff=1.0), 2.0)


def test_quintic_boundary_conditions_and_feedforward():
    q = Quintic(-0.3, 1.1, 1.0, t0=0.5, inertia=4.25)
    r = q.sample(np.array([0.0, 0.5, 1.0, 1.5, 2.0]))
    assert r.theta[0] == -0.3 and r.theta[1] == -0.3
    assert r.theta[2] == pytest.approx(0.4)  # symmetric midpoint
    assert r.theta[3] == pytest.approx(1.1) and r.theta[4] == pytest.approx(1.1)
    assert np.allclose(r.theta_dot[[1, 3]], 0) and np.allclose(r.theta_ddot[[1, 3]], 0)
    t = np.linspace(0.5, 1.5, 2001)
    s = q.sample(t)
    assert np.allclose(np.gradient(s.theta, t), s.theta_dot, atol=1e-4)
    assert np.allclose(s.tau_ff, 4.25 * s.theta_ddot)
    assert s.theta_dot.max() == pytest.approx(1.875 * 1.4)  # 15/8 d/T peak


def test_steps_reference():
    r = Steps((0.0, 0.2), (0.5, 0.6)).sample(np.array([0.0, 0.19, 0.2, 1.0]))
    assert list(r.theta) == [0.5, 0.5, 0.6, 0.6]
    with pytest.raises(JointlabError):
        Steps((0.2, 0.1), (0.0, 1.0))
