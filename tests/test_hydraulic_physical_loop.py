"""The paper's closed-loop claims on the physical hydraulic plant (paper 000, Secs. III-IV)."""

import numpy as np
import pytest

from jointlab.control import GravityCompensation, HydraulicTorqueServo
from jointlab.design import margins
from jointlab.disturbances import Hand, hold_at
from jointlab.experiments import run_experiment
from jointlab.models import GravityModel
from jointlab.plants import make_plant
from jointlab.signals import StartState
from jointlab.simulate import simulate
from jointlab.trajectories import Hold


@pytest.mark.parametrize("name", ["hyd-step", "hyd-drop-ff", "hyd-hard-stop", "hyd-stiffness"])
def test_paper_claims_hold_on_the_physical_plant(name):
    with margins.disabled():  # the margins module reads 3-state models only
        res = run_experiment(name, {"plant": "hydraulic-physical"}, None)
    failed = [(c["metric"], c["ours"], c["bounds"]) for c in res.claims if not c["holds"]]
    assert not failed


def test_step_stays_below_the_torque_the_actuator_can_give():
    with margins.disabled():
        res = run_experiment("hyd-step", {"plant": "hydraulic-physical"}, None)
    plant = make_plant("hydraulic-physical")
    p = plant.params
    cap = p.moment_arm_m(0.6) * (p.supply_pressure_pa - p.return_pressure_pa) * p.area_b_m2
    for lg in res.logs.values():
        assert np.abs(lg["tau"]).max() < 1.05 * cap  # pressure-limited, unlike the paper plant
        assert np.all(lg["p_a_pa"] > 0) and np.all(lg["p_b_pa"] > 0)


def test_gravity_hold_with_the_servo_gain_taken_per_angle():
    # The paper fitted f(theta) on the servoed joint; on this plant the servo's DC gain
    # follows the moment arm, so the closed-loop model is support(theta) / gain(theta).
    # Ideal sensors: the velocity itself (realistic ones read a 0.01 rad/s noise floor).
    plant = make_plant("hydraulic-physical", sensing="ideal")
    th = np.linspace(-0.5, 1.3, 40)
    f = np.array([-plant.gravity_torque(x) / plant.torque_servo_dc_gain(90.0, x) for x in th])
    model = GravityModel.fit(th, f, terms=("c_sin", "c_cos", "c0", "c_lin"))
    for pos in (-0.4, 0.4, 1.2):
        ctrl = HydraulicTorqueServo(90.0, GravityCompensation(model))
        hand = Hand(hold_at(pos), stiffness=3000.0, damping=200.0, release_s=0.5)
        lg = simulate(make_plant("hydraulic-physical", sensing="ideal"), ctrl, Hold(), 2.5, hand,
                      StartState(pos, 0.0))
        assert np.abs(lg.window(0.5, np.inf)["theta_dot"]).max() < 0.01, pos
