"""Converged physics: an experiment's metrics at the default integration step and at a 4x
finer one (``substep_scale=4``) agree within 1 % or the metric's floor
(``jointlab.convergence``).

Every plant that integrates a continuous model is checked on a representative experiment
with its durations shortened (the suite's budget): the physical hydraulic joint, the
electric elbow, the arm and the leg. Every experiment and shipped robot at its full
defaults is in docs/convergence.md (``bench/convergence.py`` writes that table).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from jointlab import experiments
from jointlab.convergence import FINER, WALL_CLOCK, compare, differs, metric_floor
from jointlab.errors import JointlabError
from jointlab.limbs.chain import LimbPlant, substep_need
from jointlab.limbs.loop import joint_array, simulate_limb
from jointlab.limbs.robots import load_robot
from jointlab.plants import electric as el
from jointlab.plants import make_plant
from jointlab.signals import JointState


def _metrics(name: str, sets: dict, scale: int) -> dict:
    res = experiments.run_experiment(name, {**sets, "substep_scale": str(scale)}, plots=False)
    return {k: v for k, v in res.metrics.items() if isinstance(v, int | float)}


def _assert_converged(name: str, sets: dict) -> dict:
    coarse, fine = _metrics(name, sets, 1), _metrics(name, sets, FINER)
    assert coarse.keys() == fine.keys()
    broken = compare(coarse, fine)
    assert not broken, f"{name} {sets}: moved past 1 % / the floor at 4x finer: {broken}"
    return fine


# each plant on one experiment, shortened where its keys allow
CASES = [
    ("hyd-hard-stop", {"plant": "hydraulic-physical", "duration_s": "1"}),
    ("hyd-hard-stop", {"duration_s": "1"}),  # the paper plant's contact sub-steps
    ("hyd-step", {"plant": "hydraulic-physical", "settle_s": "0.4"}),
    # the elbow with LLTC gains that keep their margin with the one-period delay (the
    # default gains do not: test_the_default_lltc_limit_cycle_is_not_converged)
    ("tbvc-session", {"kp": "0.3", "ki": "6", "release_s": "1", "hold_s": "0.8"}),
    # the free motion at its default length: stick-slip resolves the breakaway from rest to
    # a sub-step, so a 0.5 s run (mostly the start) scatters ~1 % with the step
    ("arm-tbvc-contact", {"contact_s": "2", "rest_s": "0.5"}),
    ("leg-stiffness", {"duration_s": "1"}),
    ("leg-quintic", {"compare_single": "false"}),
]


@pytest.mark.parametrize("name, sets", CASES,
                         ids=[f"{c[0]}-{c[1].get('plant', 'default')}" for c in CASES])
def test_metrics_agree_at_a_4x_finer_step(name, sets):
    fine = _assert_converged(name, sets)
    assert fine  # the experiment gave numbers


def test_the_sensed_elbow_is_converged_without_its_delay():
    """The same elbow experiment with ideal sensing (no delay): the integration itself
    converges with the default gains too."""
    _assert_converged("tbvc-naive-vs-proposed", {"sensing": "ideal", "hold_s": "0.8"})


@pytest.mark.xfail(strict=True, reason="the default LLTC gains with the one-period delay: "
                   "naive TBVC's k_d (16.7) leaves a 51 Hz mode of the continuous loop just "
                   "unstable (|z| ~1.0005), which the default step's integration error makes "
                   "stable (|z| 0.9977): it grows with the sub-steps (velocity "
                   "error 0.043 / 0.046 / 0.071 rad/s at 4 / 16 / 64), the same with the "
                   "friction stick-slip or tanh: issue 21 item 4, docs/convergence.md")
def test_the_default_lltc_limit_cycle_is_not_converged():
    _assert_converged("tbvc-naive-vs-proposed", {"hold_s": "0.8"})


def test_naive_tbvcs_loop_is_unstable_only_once_the_step_is_fine():
    """The reason of the xfail above, on the linear loop: at naive TBVC's k_d = 16.7 (5 N m
    at 0.3 rad/s) with the one-period delay, the closed loop's 51 Hz pole pair is inside the
    unit circle at the default 4 sub-steps and outside it, converging, as the step shrinks
    (the real pole at z = 1, the free link's angle, left aside)."""
    from jointlab.control.lltc import PITorqueLoop
    from jointlab.design import electric as te

    r = []
    for n in (4, 64, 256):
        p = el.ElectricArmar6(el.ElectricJointParams(n_sub=n))._p
        A, B = te.condition_matrices(p, te.IN_MOTION_FLOATING)
        ev = np.linalg.eigvals(te.closed_loop(A, B, PITorqueLoop(), 5 / 0.3, 1))
        r.append(max(abs(ev[abs(ev.imag) > 1e-9])))
    assert r[0] < 0.999 and 1.0 < r[1] < r[2]
    assert r[2] - r[1] < r[1] - 1.0  # converging: the limit is just unstable


def test_the_forearm_rotation_alone_with_a_delay_does_not_ring_at_the_default_step():
    """The issue's case: ArmL6_Elb2 alone (the rest welded) on its LLTC with a one-period
    measurement delay. With the link friction implicit at its steepest slope the light link
    carried an artificial inertia h s (7.5x its own at 5 sub-steps) and rang: torque error
    3.2 N m at the default step against 0.2 N m at 20. Now the default and 4x agree."""
    built = experiments.build_cases("arm-active-damping", {"k_d": "0", "duration_s": "0.8"})
    case = next(c for c in built.cases if c.label == "locked_ArmL6_Elb2")

    class Delayed:  # the controller gets the previous period's measurement
        def __init__(self, c):
            self.c, self.prev = c, None

        def reset(self):
            self.c.reset()
            self.prev = None

        def step(self, meas, ref):
            m = JointState(*(np.array(v, float) for v in (meas.theta, meas.theta_dot,
                                                           meas.tau)))
            use, self.prev = (m if self.prev is None else self.prev), m
            return self.c.step(use, ref)

    errs = []
    for scale in (1, FINER):
        p0 = case.plant
        plant = LimbPlant(p0.description, p0.actuators, substep_scale=scale)
        lg = simulate_limb(plant, Delayed(case.controller), case.reference, case.duration,
                           x0=case.x0, seed=case.seed)
        e = joint_array(lg, plant.joints, "tau_nm") - joint_array(lg, plant.joints,
                                                                  "tau_des_nm")
        late = lg["t"] > case.duration - 0.3
        errs.append(float(np.sqrt(np.mean(e[:, late] ** 2))))
    # a limit cycle of the delayed loop (~0.2 N m rms; the gains are issue 21 item 4's):
    # its amplitude scatters a few % between steps, the old rule's ringing was 14x
    assert errs[0] < 1.0
    assert abs(errs[0] - errs[1]) < 0.1 * errs[1], errs


def test_the_arm_sub_step_resolves_its_fastest_joint():
    """The rule: h r <= 0.1 for every electric joint's gear mode and link damping rate at
    its own inertia 1 / (M^-1)_ii; the arm's fastest is the forearm rotation's link
    damping (B_L + D) / J, ~3000 1/s; asking for fewer sub-steps is refused, naming it."""
    robot = load_robot("armar6-arm")
    plant = robot.plant()
    assert plant.h * 3000.0 <= 0.1 + 1e-12
    with pytest.raises(JointlabError, match="ArmL6_Elb2.*link damping rate"):
        robot.plant(n_sub=plant.n_sub - 1)
    assert robot.plant(substep_scale=4).n_sub == 4 * plant.n_sub
    # the single elbow's default (4 sub-steps) meets the same rule
    p = el.ElectricJointParams()
    need, _why = substep_need(p.to_array(), p.link_inertia_kgm2, p.dt)
    assert need <= p.n_sub


def test_the_limbs_current_loop_keeps_its_bandwidth_at_any_sub_step():
    """The current loop's lag is exact for the limb's sub-step: a current step reaches
    1 - exp(-1) of its set point after 1 / (2 pi f_i) whatever n_sub."""
    robot = load_robot("armar6-arm")
    got = []
    for scale in (1, 3):
        plant = robot.plant(substep_scale=scale)
        plant.reset()
        i0 = plant.signals()["current_a"].copy()
        u = i0 + 1.0
        plant.step(u)
        got.append(plant.signals()["current_a"] - i0)
    f = np.array([a.params.current_bandwidth_hz for a in robot.actuators])
    want = 1.0 - np.exp(-plant.dt * 2.0 * math.pi * f)
    # (the back-EMF limit is far at rest: the step is the lag alone)
    np.testing.assert_allclose(got[0], want, rtol=1e-9)
    np.testing.assert_allclose(got[1], want, rtol=1e-9)


def test_the_option_is_checked_and_multiplies_the_sub_steps():
    assert make_plant("electric-armar6", substep_scale=4).params.n_sub == 16
    assert make_plant("hydraulic-physical", substep_scale=3).n_sub == 30
    assert make_plant("hydraulic-paper", substep_scale=2).n_sub == 40  # its contact
    with pytest.raises(JointlabError, match=r"substep_scale=0 .*\[1, 64\]"):
        make_plant("electric-armar6", substep_scale=0)
    with pytest.raises(JointlabError, match="substep_scale is not an option of plant"):
        experiments.build_cases("hyd-step", {"plant": "hydraulic-paper-linear",
                                             "substep_scale": "2"})


def test_the_rule_compares_with_the_floor():
    assert metric_floor("contact_torque_error_nm") == 1e-2
    assert metric_floor("max_abs_velocity_rad_s") == 2e-3
    assert metric_floor("max_drift_rad") == 2e-5
    assert metric_floor("gear_stiffness_nm_per_rad_stderr") == math.inf
    assert metric_floor("link_inertia_kgm2_error_pct") == 0.1
    # the unit before a case suffix; a compound unit has no floor of its own
    assert metric_floor("velocity_rms_error_rad_s_naive_w0.3_t5") == 2e-3
    assert metric_floor("contact_torque_error_ratio_w0.1_t1") == 1e-3
    assert metric_floor("stiffness_nm_per_rad") == metric_floor("max_kd_w0.3_t3") == 1e-6
    assert metric_floor("max_drift_mass_error_ArmL7_Wri1_rad") == 2e-5
    assert not differs("x_nm", 10.0, 10.09)   # 0.9 %
    assert differs("x_nm", 10.0, 10.2)        # 2 %
    assert not differs("x_nm", 0.001, 0.009)  # under 0.01 N m
    assert differs("x_rel", math.nan, 0.1)
    assert not differs("x_rel", math.inf, math.inf)
    assert compare({"a_nm": 1.0, "b_nm": 5.0}, {"a_nm": 1.0, "b_nm": 5.5}) == {
        "b_nm": (5.0, 5.5)}
    assert set(compare({"a_nm": 1.0}, {})) == {"a_nm"}
    # a wall-clock time is the machine's, not the integrator's: never compared
    assert compare({"fit_time_s": 1.7, "a_nm": 1.0}, {"fit_time_s": 2.4, "a_nm": 1.0}) == {}


def test_the_identification_reports_its_fit_time_in_seconds():
    """The fit's wall-clock time follows the key rule (``_s``) and is the one WALL_CLOCK
    metric the identification reports."""
    res = experiments.run_experiment("ident-valve", {"duration_s": "3"}, plots=False)
    assert res.metrics["fit_time_s"] >= 0.0 and "fit_seconds" not in res.metrics
    assert {k for k in res.metrics if k in WALL_CLOCK} == {"fit_time_s"}
