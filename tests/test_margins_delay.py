"""The hydraulic loops as they run: the sensing delay in the loop model, the delay margin
and the modulus margin, checked against physics and against independent references.

The closed loop with N periods of delay is built here on its own (every measurement N
periods old: 3 extra states a period, the margins module delays the valve command instead)
and its eigenvalues say where it goes unstable. The modulus margin is checked against a dense
frequency grid; the delayed loops' gain and phase margins against the dense-grid reference
of tests/test_margins_numerics.py and python-control's ``stability_margins``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from test_margins_numerics import _db, _reference, _resp, _same

import jointlab.experiments.hydraulic  # noqa: F401
from jointlab import experiments
from jointlab.design import margins
from jointlab.errors import JointlabError
from jointlab.experiments import simulate_case
from jointlab.experiments.hydraulic_common import build_plant, controller
from jointlab.simulate import Diverged

PAPER: dict = {}
#: the README tune command's gains before the delay was in the loop model (issue 21)
OLD_TUNED = {"k_torque": 316.0, "k_od": 2260.0, "k_pos": 21081.0, "k_vel": 526.0}


def _plant_gains(sets: dict):
    p = experiments.get("hyd-step").resolve(sets)
    plant, ctl = build_plant(p), controller(p, position=True)
    return p, plant, ctl


def _radius(sets: dict, n_delay: int) -> float:
    """Largest |pole| of the whole linear loop with every measurement n_delay periods old,
    built with output delay states (independent of ``margins.with_delay``)."""
    p, plant, ctl = _plant_gains(sets)
    th = p["start_rad"]
    g = ctl.linearize(th)
    law = g.torque
    K = -(np.array(g.servo) + np.array(g.feedforward)) - g.k_tau_des * np.array(
        [law.theta, law.theta_dot, law.tau])  # u = -K y_(k - n_delay)
    A, B = (np.asarray(x, dtype=float) for x in plant.linear_matrices(th))
    n = 3 * (n_delay + 1)
    M = np.zeros((n, n))
    M[:3, :3] = A
    if n_delay == 0:
        M[:3, :3] -= B @ K[None, :]
    else:
        M[:3, n - 3:] = -B @ K[None, :]      # u from the oldest sample
        M[3:6, :3] = np.eye(3)               # s_1' = y
        for i in range(1, n_delay):          # s_(i+1)' = s_i
            M[3 * (i + 1):3 * (i + 2), 3 * i:3 * (i + 1)] = np.eye(3)
    return float(np.abs(np.linalg.eigvals(M)).max())


@pytest.mark.parametrize("sets", [PAPER, OLD_TUNED,
                                  {"k_torque": 150.0, "k_pos": 9000.0, "k_vel": 320.0},
                                  {"k_torque": 60.0, "k_od": 1000.0, "mass_scale": 2.0},
                                  {"plant": "hydraulic-physical"}])
def test_delay_margin_is_where_the_closed_loop_goes_unstable(sets):
    """The input loop's delay margin (the whole stack's, beyond the one period it runs
    with): the loop with k more periods is stable for k dt below it and unstable at the
    first k above it; at exactly that delay the Nyquist curve passes through -1."""
    p, plant, ctl = _plant_gains(sets)
    n0 = plant.sensing.delay_periods
    assert n0 == 1  # the default sensors
    m = margins.loop_margins(plant, ctl, p["start_rad"])
    dm, dt = m["input_loop_delay_margin_s"], plant.dt
    assert m["closed_loop_stable"] == (1.0 if _radius(sets, n0) < 1.0 else 0.0)
    assert 0.0 < dm < math.inf
    k_lim = dm / dt
    assert abs(k_lim - round(k_lim)) > 1e-6  # not on an integer (a marginal case)
    for k in range(0, math.ceil(k_lim)):
        assert _radius(sets, n0 + k) < 1.0, (k, k_lim)
    assert _radius(sets, n0 + math.ceil(k_lim)) > 1.0, k_lim
    # the delay margin rotates the loop onto -1 at a gain crossover
    A, B = (np.asarray(x, dtype=float) for x in plant.linear_matrices(p["start_rad"]))
    loops = margins._loop_systems(*margins.with_delay(A, B, np.eye(3), n0),
                                  ctl.linearize(p["start_rad"]))
    a, b, c = loops["input"]
    w = np.geomspace(1e-2, math.pi / dt * (1 - 1e-9), 20000)
    L = _resp(a, b, c, dt, w) * np.exp(-1j * w * dm)
    assert np.min(np.abs(1.0 + L)) < 1e-3


def test_delay_margins_follow_the_delay_the_loop_runs_with():
    """One period more in the model takes exactly one period off the delay margin of a loop
    whose every path carries it (the torque loop, the input loop; not the position loop,
    whose inner torque servo changes with it), and w dt of phase at the same crossover; the
    ideal sensors' loop has no delay (its margins are those of delay_periods = 0)."""
    p, plant, ctl = _plant_gains(PAPER)
    th, dt = p["start_rad"], plant.dt
    m1 = margins.loop_margins(plant, ctl, th)
    m0 = margins.loop_margins(plant, ctl, th, delay_periods=0)
    m2 = margins.loop_margins(plant, ctl, th, delay_periods=2)
    ideal = margins.case_margins(experiments.build_cases("hyd-step", {"sensing": "ideal"})
                                 .cases[0])
    assert {k: v for k, v in ideal.items() if k != margins.NOISE_KEY} == \
        {k: v for k, v in m0.items() if k != margins.NOISE_KEY}
    assert ideal[margins.NOISE_KEY] == 0.0 < m0[margins.NOISE_KEY]  # ideal: no noise either
    for loop in ("torque_loop", "input_loop"):
        d0, d1 = m0[f"{loop}_delay_margin_s"], m1[f"{loop}_delay_margin_s"]
        d2 = m2[f"{loop}_delay_margin_s"]
        assert d0 - d1 == pytest.approx(dt, rel=1e-6) and d1 - d2 == pytest.approx(dt, rel=1e-6)
    for key in ("torque_loop", "input_loop"):  # the crossover does not move with a delay
        f = m0[f"{key}_crossover_hz"]
        assert m1[f"{key}_crossover_hz"] == pytest.approx(f, rel=1e-9)
        assert m0[f"{key}_phase_margin_deg"] - m1[f"{key}_phase_margin_deg"] == \
            pytest.approx(360.0 * f * dt, rel=1e-6)
    # a delay adds phase lag: the loop gets closer to -1
    assert m1["input_loop_modulus_margin"] < m0["input_loop_modulus_margin"]
    assert math.isinf(m0["torque_loop_gain_margin_db"]) and \
        math.isfinite(m1["torque_loop_gain_margin_db"])


def test_the_papers_gains_stay_stable_up_to_six_periods():
    """Issue 21: the paper's gains stay stable with up to six periods of delay (the old tuned
    gains only with one); the delay margins say so."""
    assert all(_radius(PAPER, n) < 1.0 for n in range(7)) and _radius(PAPER, 7) > 1.0
    assert _radius(OLD_TUNED, 1) < 1.0 < _radius(OLD_TUNED, 2)
    p, plant, ctl = _plant_gains(PAPER)
    m = margins.loop_margins(plant, ctl, p["start_rad"])
    assert 5.0 < m["input_loop_delay_margin_s"] / plant.dt < 6.0
    p, plant, ctl = _plant_gains(OLD_TUNED)
    m = margins.loop_margins(plant, ctl, p["start_rad"])
    assert 0.0 < m["input_loop_delay_margin_s"] / plant.dt < 1.0
    assert m["torque_loop_gain_margin_db"] < 6.0 and m["input_loop_phase_margin_deg"] < 45.0


def test_closed_loop_stable_with_the_delay_is_what_the_simulation_does():
    """K_torque 500 with the paper's other gains: stable on ideal sensors, unstable with the
    realistic sensors' one-period delay; the nonlinear simulation agrees both ways."""
    sets = {"k_torque": 500.0, "settle_s": 0.3}
    ideal = experiments.build_cases("hyd-step", {**sets, "sensing": "ideal"}).cases[0]
    real = experiments.build_cases("hyd-step", sets).cases[0]
    assert margins.case_margins(ideal)["closed_loop_stable"] == 1.0
    assert margins.case_margins(real)["closed_loop_stable"] == 0.0
    lg = simulate_case(ideal)
    t, tau = np.asarray(lg["t"]), np.asarray(lg["tau"])
    assert np.std(tau[t > t[-1] - 0.1]) < 1.0  # quiet at rest [N m]
    with pytest.raises(Diverged):
        simulate_case(real)


def _delayed_loops(n: int, seed: int) -> list:
    """The three loops of random hydraulic designs with 1-3 periods of delay."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        sets = {"k_torque": float(np.exp(rng.uniform(math.log(20), math.log(600)))),
                "k_od": float(rng.uniform(0, 2500)), "k_pos": float(rng.uniform(500, 25000)),
                "k_vel": float(rng.uniform(50, 600)),
                "mass_scale": float(np.exp(rng.normal(0, 0.4)))}
        p, plant, ctl = _plant_gains(sets)
        A, B = (np.asarray(x, dtype=float) for x in plant.linear_matrices(p["start_rad"]))
        N = int(rng.integers(1, 4))
        loops = margins._loop_systems(*margins.with_delay(A, B, np.eye(3), N),
                                      ctl.linearize(p["start_rad"]))
        out += [(*loops[k], plant.dt) for k in ("torque", "position", "input")]
    return out


@pytest.fixture(scope="module")
def delayed():
    return _delayed_loops(45, 7)


def test_modulus_margin_is_the_minimum_of_the_frequency_response(delayed):
    """min |1 + L| over [0, pi/dt] against a dense grid refined by a golden-section search
    around its smallest point: never above it (to rounding), never below the grid's true
    minimum by more than the refinement's tolerance."""
    import scipy.optimize as so

    for A, b, c, dt in delayed:
        ours = margins._exact_all(A, b, c, dt)[4]
        wn = math.pi / dt
        w = np.unique(np.concatenate([np.geomspace(1e-7 * wn, wn, 8000),
                                      np.linspace(0.0, wn, 8000)]))
        g = np.abs(1.0 + _resp(A, b, c, dt, w))
        i = int(np.argmin(g))
        lo, hi = w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)]
        if hi > lo:
            r = so.minimize_scalar(lambda x, s=(A, b, c, dt): abs(1.0 + _resp(*s, x)[0]),
                                   bounds=(lo, hi), method="bounded",
                                   options={"xatol": 1e-12 * hi})
            ref = min(float(g[i]), float(r.fun))
        else:
            ref = float(g[i])
        assert ours <= ref * (1 + 1e-9) + 1e-12, (ours, ref)
        assert ours >= ref * (1 - 1e-7) - 1e-12, (ours, ref)


def test_delayed_loops_match_the_reference_and_python_control(delayed):
    """The exact path on the delayed loops (a pole at z = 0 per period): gain margin, phase
    margin and crossover against the dense-grid reference to 1e-9 where it is well posed;
    against python-control to 1e-6 where python-control is right (on the delayed loops it
    often is not: it misses or shifts crossings near the Nyquist frequency; where it
    differs, it is python-control that is off the reference); the modulus margin against
    python-control's stability margin to 1e-6 on most, and never above |1 + L| at
    python-control's frequency (where they differ python-control's number is not |1 + L| at
    its own frequency); the
    delay margin against the one from every crossover python-control reports."""
    import control

    posed = agree = mm_agree = 0
    for A, b, c, dt in delayed:
        gm, pm, wgc, dm, mm = margins._exact_all(A, b, c, dt)
        ours = (_db(gm), pm, wgc)
        gref, pref, wref, info = _reference(A, b, c, dt)
        if info["posed"] or info["dc"]:
            assert all(_same(x, y, 1e-9) for x, y in
                       zip(ours, (_db(gref), pref, wref), strict=True)), (ours, info)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sys = control.ss(A, b, c, 0.0, dt)
            cgm, cpm, csm, _wp, cwgc, cwms = control.stability_margins(sys)
        mm_agree += abs(mm - float(csm)) <= 1e-6 * float(csm)
        assert mm <= abs(1.0 + _resp(A, b, c, dt, float(cwms))[0]) * (1 + 1e-9)
        if info["posed"]:
            posed += 1
            if all(_same(x, y, 1e-6) for x, y in
                   zip(ours, (_db(cgm), float(cpm), float(cwgc)), strict=True)):
                agree += 1
                cdm = margins._control_margins(A, b, c, dt)[3]
                assert _same(dm, cdm, 1e-6), (dm, cdm)
            else:
                assert not all(_same(x, y, 1e-6) for x, y in
                               zip((_db(cgm), float(cpm), float(cwgc)),
                                   (_db(gref), pref, wref), strict=True))
    assert posed >= 30 and agree >= 10, (agree, posed)
    assert mm_agree >= 0.9 * len(delayed), mm_agree


def test_fast_path_and_python_control_path_agree_with_the_delay():
    """loop_margins against loop_margins_control on the delayed loops of the paper's and the
    old tuned gains: every key to 1e-6."""
    for sets in (PAPER, OLD_TUNED, {"plant": "hydraulic-physical"}):
        p, plant, ctl = _plant_gains(sets)
        ours = margins.loop_margins(plant, ctl, p["start_rad"])
        ref = margins.loop_margins_control(plant, ctl, p["start_rad"])
        assert list(ours) == list(ref) == list(margins.KEYS)
        for k in margins.KEYS:
            assert _same(ours[k], ref[k], 1e-6), (sets, k, ours[k], ref[k])


@pytest.mark.parametrize("bad", [-1, 1.5, True, "1", margins.MAX_DELAY_PERIODS + 1])
def test_bad_delay_is_a_clear_error(bad):
    p, plant, ctl = _plant_gains(PAPER)
    with pytest.raises(JointlabError, match=r"delay_periods=.*expected an integer in \[0, "):
        margins.loop_margins(plant, ctl, p["start_rad"], delay_periods=bad)


@pytest.mark.parametrize("name", ["hyd-gravity-hold", "hyd-hard-stop", "hyd-push"])
def test_the_floating_limb_is_neutral_whatever_the_last_bit(name):
    """A torque stack whose gravity compensation cancels the model's gravity spring has a
    closed-loop pole at z = 1 to rounding (the limb floats): closed_loop_stable is 1 for
    every delay and for the plant's matrices moved by a few ulps (before, the flag was the
    sign of a 1e-15 rounding error and flipped with the delay); the input loop, which
    touches -1 at w = 0 there whatever the gains, is NaN like the position loop."""
    case = experiments.build_cases(name).cases[0]
    th = case.x0.theta
    gains = case.controller.linearize(th)
    A, B = (np.asarray(x, dtype=float) for x in case.plant.linear_matrices(th))
    radii = []
    for n in range(4):
        for k in (-3, 0, 2):
            f = 1.0 + k * np.finfo(float).eps
            Ad, Bd, Cd = margins.with_delay(A * f, B, np.eye(3), n)
            radii.append(np.abs(np.linalg.eigvals(
                margins._loop_systems(Ad, Bd, Cd, gains)["closed"])).max())
            m = margins._loops(A * f, B, np.eye(3), case.plant.dt, gains, True, n)
            assert m["closed_loop_stable"] == 1.0, (n, k)
            assert all(math.isnan(m[f"input_loop_{x}"]) for x in margins.PER_LOOP)
    assert max(abs(r - 1.0) for r in radii) < 1e-12  # it is the neutral mode, to rounding


def test_modulus_margin_bounds_the_gain_and_phase_margins(delayed):
    """The Nyquist curve passes -1/GM on the real axis and e^{j(PM - 180 deg)} on the unit
    circle, so neither point is nearer -1 than min |1 + L|: |1 - 1/GM| >= MM and
    2 sin(|PM|/2) >= MM (a modulus margin too large would break this)."""
    n = 0
    for A, b, c, dt in delayed:
        gm, pm, _w, _dm, mm = margins._exact_all(A, b, c, dt)
        assert 0.0 <= mm < math.inf
        if math.isfinite(gm):
            assert abs(1.0 - 1.0 / gm) >= mm * (1 - 1e-9), (gm, mm)
            n += 1
        if math.isfinite(pm):
            assert 2.0 * math.sin(math.radians(abs(pm)) / 2.0) >= mm * (1 - 1e-9), (pm, mm)
    assert n >= 20


@pytest.mark.parametrize("sets", [PAPER, OLD_TUNED])
def test_rest_torque_noise_is_what_the_simulation_shows(sets):
    """The predicted std of the measured torque at rest (the sensors' noise and counts
    through the linear loop with its delay) against the nonlinear simulation's over 2.5 s
    at rest after the step: within 10 %; 0 with ideal sensors; it grows with the gains."""
    case = experiments.build_cases("hyd-step", {**sets, "settle_s": 3.0}).cases[0]
    pred = margins.case_margins(case)["rest_torque_noise_nm"]
    lg = simulate_case(case)
    t, tau = np.asarray(lg["t"]), np.asarray(lg["tau"])
    sim = float(np.std(tau[t > t[-1] - 2.5]))
    assert pred == pytest.approx(sim, rel=0.1), (pred, sim)
    ideal = experiments.build_cases("hyd-step", {**sets, "sensing": "ideal"}).cases[0]
    assert margins.case_margins(ideal)["rest_torque_noise_nm"] == 0.0


def test_rest_torque_noise_grows_with_the_velocity_gain():
    """The velocity noise enters through K_vel: more K_vel, more torque noise at rest."""
    vals = [margins.case_margins(experiments.build_cases(
        "hyd-step", {"k_vel": kv}).cases[0])["rest_torque_noise_nm"] for kv in (150, 250, 400)]
    assert vals[0] < vals[1] < vals[2]


@pytest.mark.parametrize("sets", [PAPER, OLD_TUNED, {"k_torque": 63.7, "k_od": 79.7,
                                                     "k_pos": 7072.0, "k_vel": 271.8}])
def test_margins_do_not_jump_with_the_last_bit(sets):
    """The plant's matrices moved by a few ulps (what another CPU's floating point may do)
    move every margin, the rest noise and the flag by no more than ~1e-9 relative: no
    crossing is decided by rounding on these designs."""
    p, plant, ctl = _plant_gains(sets)
    th = p["start_rad"]
    gains = ctl.linearize(th)
    A, B = (np.asarray(x, dtype=float) for x in plant.linear_matrices(th))
    eps = np.finfo(float).eps
    base = margins._loops(A, B, np.eye(3), plant.dt, gains, True, 1, plant.sensing)
    for ka, kb in ((3, 0), (-2, 1), (0, -4)):
        m = margins._loops(A * (1 + ka * eps), B * (1 + kb * eps), np.eye(3), plant.dt, gains,
                           True, 1, plant.sensing)
        for k in margins.KEYS:
            assert _same(m[k], base[k], 1e-9), (k, m[k], base[k])
