"""The physical hydraulic plant against the paper's identified model (paper 000, Sec. II)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from jointlab.errors import JointlabError
from jointlab.plants import PLANTS, make_plant
from jointlab.plants.hydraulic_paper import (
    PAPER_A,
    PAPER_B,
    PAPER_K_OD_OPTIMUM,
    HydraulicPaperParams,
)
from jointlab.plants.hydraulic_physical import (
    HydraulicPhysical,
    calibrated,
    paper_form,
    steady_state,
)
from jointlab.plants.hydraulic_physical_params import (
    PAPER_PISTON_DIAMETER_M,
    PAPER_ROD_DIAMETER_M,
    SUPPLY_GAUGE_PA,
    HydraulicPhysicalParams,
)

PAPER = HydraulicPaperParams.from_paper()


@pytest.fixture(scope="module")
def plant() -> HydraulicPhysical:
    return make_plant("hydraulic-physical")


def test_registered_as_hydraulic_with_the_scale_options():
    spec = PLANTS["hydraulic-physical"]
    assert spec.family == "hydraulic"
    assert spec.option_names == ("mass_scale", "leakage_scale", "valve_gain_scale", "sensing",
                                 "substep_scale")
    heavy = make_plant("hydraulic-physical", mass_scale=2.0)
    assert heavy.params.inertia_kgm2 == pytest.approx(2 * PAPER.inertia_kgm2)
    with pytest.raises(JointlabError, match="valve_ratio"):
        make_plant("hydraulic-physical", valve_ratio=2.0)
    with pytest.raises(JointlabError, match="mass_scale"):
        make_plant("hydraulic-physical", mass_scale=-1.0)


def test_paper_dimensions_read_literally_give_an_impossible_force():
    # 158.75 mm bore at 3000 psi: ~400 kN; the factor-of-ten reading: ~2.6 kN on the annulus
    literal = math.pi / 4 * PAPER_PISTON_DIAMETER_M ** 2 * SUPPLY_GAUGE_PA
    assert literal > 3.5e5
    p = HydraulicPhysicalParams()
    force = p.area_b_m2 * (p.supply_pressure_pa - p.return_pressure_pa)
    assert 2e3 < force < 3e3
    assert p.rod_diameter_m == pytest.approx(PAPER_ROD_DIAMETER_M / 10)
    # and it can hold the limb's weight with margin over the paper's range of motion
    for th in np.linspace(-0.46, 1.2, 12):
        assert p.moment_arm_m(th) * force > 1.5 * p.mgl_nm * abs(math.sin(th))


def test_moment_arm_is_the_derivative_of_the_stroke():
    p = HydraulicPhysicalParams()
    for th in (-0.4, 0.5, 1.5):
        h = 1e-6
        dl = (p.length_m(th + h) - p.length_m(th - h)) / (2 * h)
        assert p.moment_arm_m(th) == pytest.approx(dl, rel=1e-7)


def test_linearization_at_half_a_radian_gives_the_papers_a_and_b():
    A, B = paper_form(HydraulicPhysicalParams())
    # every non-trivial entry within 5 % (the paper's A is the Euler form; ours is ZOH)
    for i, j in ((0, 1), (1, 0), (1, 1), (1, 2), (2, 1), (2, 2)):
        assert A[i, j] == pytest.approx(PAPER_A[i, j], rel=0.05), (i, j)
    assert B[2] == pytest.approx(PAPER_B[2], rel=0.05)
    # stricter, on the continuous rates (the Euler form's entries): leakage d2, a^2 d3, a k
    Ac, Bc = paper_form(HydraulicPhysicalParams(), continuous=True)
    assert -Ac[2, 2] == pytest.approx(PAPER.d2_per_s, rel=1e-3)
    assert -Ac[2, 1] == pytest.approx(PAPER.a2d3_nm_per_rad, rel=1e-3)
    assert Bc[2] == pytest.approx(PAPER.ak_nm_per_s, rel=1e-3)
    assert -Ac[1, 1] == pytest.approx(PAPER.d1_per_s, rel=1e-6)
    # the paper's structural zero: torque rate per angle at fixed torque (the moment arm and
    # chamber volumes change with theta) is small beside the velocity term
    assert abs(A[2, 0]) * 0.1 < 0.01 * abs(A[2, 1]) * 1.0


def test_default_calibration_is_the_fixed_point():
    p = HydraulicPhysicalParams()
    q = calibrated(replace(p, bulk_modulus_pa=5e8, current_per_unit_a=2e-6))
    assert q.bulk_modulus_pa == pytest.approx(p.bulk_modulus_pa, rel=1e-4)
    assert q.piston_leakage_m3_per_s_pa == pytest.approx(p.piston_leakage_m3_per_s_pa, rel=1e-4)
    assert q.current_per_unit_a == pytest.approx(p.current_per_unit_a, rel=1e-4)


def test_servo_gain_and_k_od_optimum(plant):
    assert plant.k_od_cancel() == pytest.approx(PAPER_K_OD_OPTIMUM, rel=0.005)
    assert plant.torque_servo_dc_gain(90.0) == pytest.approx(PAPER.servo_dc_gain(90.0), rel=0.01)
    # shorter moment arm at 1.2 rad: less valve authority, the servo holds less
    assert plant.torque_servo_dc_gain(90.0, 1.2) < plant.torque_servo_dc_gain(90.0) - 0.03
    with pytest.raises(JointlabError, match="k_torque"):
        plant.torque_servo_dc_gain(-1.0)


def _freq(sys, out: int, f_hz: np.ndarray) -> np.ndarray:
    z = np.exp(1j * 2 * np.pi * f_hz * sys.dt)
    a, b, c = np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C)
    n = a.shape[0]
    return np.array([(c[out] @ np.linalg.solve(zz * np.eye(n) - a, b))[0] for zz in z])


@pytest.mark.parametrize("full", [True, False])
def test_frequency_responses_match_the_paper_model(plant, full):
    ours = plant.linearize(0.5, full=full)
    assert ours.noutputs == 3 and ours.ninputs == 1 and ours.dt == pytest.approx(1e-3)
    assert ours.nstates == (6 if full else 3)
    paper = make_plant("hydraulic-paper").linearize(0.5)
    f = np.logspace(-1, 1, 41)
    for out in (2, 1):  # valve -> torque, valve -> velocity
        g1, g0 = _freq(ours, out, f), _freq(paper, out, f)
        db = 20 * np.log10(np.abs(g1) / np.abs(g0))
        deg = np.degrees(np.angle(g1 / g0))
        assert np.abs(db).max() < 3.0, out
        assert np.abs(deg).max() < 20.0, out
    if not full:
        return
    # the limb-on-oil-column resonance (the paper's "marked increase at around 5 Hz")
    fr = np.linspace(2, 10, 161)
    peak = fr[np.argmax(np.abs(_freq(ours, 1, fr)))]
    assert 4.5 < peak < 5.5
    # above it the valve's own dynamics (250 Hz) add lag the paper's model does not have
    hi = np.array([100.0])
    lag = np.degrees(np.angle(_freq(ours, 2, hi) / _freq(paper, 2, hi)))[0]
    assert -60 < lag < -15


def test_simulated_sine_response_agrees_with_the_linearization(plant):
    x0 = steady_state(plant.params, 0.5, plant.params.mgl_nm * math.sin(0.5))
    u0 = x0[4] * plant.params.rated_current_a / plant.params.current_per_unit_a
    f, amp = 3.0, 30.0
    plant.reset(0.5)
    n = 3000
    tau = np.empty(n)
    for k in range(n):
        tau[k] = plant.step(u0 + amp * math.sin(2 * math.pi * f * k * 1e-3)).tau
    t = np.arange(1, n + 1) * 1e-3
    w = t > 1.0
    c = 2 * np.mean((tau[w] - tau[w].mean()) * np.exp(-2j * np.pi * f * (t[w] - 1e-3)))
    g = _freq(plant.linearize(0.5, full=True), 2, np.array([f]))[0]
    assert abs(c) / amp == pytest.approx(abs(g), rel=0.03)


def test_reset_holds_the_limb_with_consistent_pressures(plant):
    meas = plant.reset(0.2)
    assert meas.tau == pytest.approx(-plant.gravity_torque(0.2), rel=1e-9)
    s = plant.signals()
    p = plant.params
    force = s["p_a_pa"] * p.area_a_m2 - s["p_b_pa"] * p.area_b_m2
    assert force * p.moment_arm_m(0.2) == pytest.approx(meas.tau, rel=1e-9)
    u_hold = plant.state_vector()[4] * p.rated_current_a / p.current_per_unit_a
    for _ in range(200):
        m = plant.step(u_hold)
    assert abs(m.theta - 0.2) < 1e-5 and abs(m.theta_dot) < 1e-4


def test_bad_input_raises(plant):
    with pytest.raises(JointlabError, match="tau"):
        plant.reset(0.5, tau=5000.0)
    with pytest.raises(JointlabError, match="theta"):
        plant.reset(3.0)
    plant.reset(0.5)
    with pytest.raises(JointlabError, match="finite"):
        plant.step(float("nan"))
    with pytest.raises(JointlabError, match="gamma0_rad"):
        HydraulicPhysicalParams(gamma0_rad=0.2)
    with pytest.raises(JointlabError, match="null_underlap"):
        calibrated(HydraulicPhysicalParams(null_underlap=0.5))


def test_rated_current_saturates_the_valve(plant):
    p = plant.params
    plant.reset(0.5)
    plant.step(10 * p.units_at_rated_current)
    assert plant.signals()["valve_current_a"] == pytest.approx(p.rated_current_a)
    for _ in range(30):
        plant.step(10 * p.units_at_rated_current)
    assert plant.signals()["spool_frac"] < 1.06  # second-order spool, 5 % overshoot at most
