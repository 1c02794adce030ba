"""Loop margins of the linear hydraulic loops (python-control) against first principles."""

from __future__ import annotations

import math

import numpy as np
import pytest

import jointlab.experiments.hydraulic  # noqa: F401
from jointlab import experiments, margins
from jointlab.experiments.hydraulic_common import build_plant, gravity_model


def _params(name: str = "hyd-step", **sets) -> dict:
    return experiments.build_cases(name, sets).params


def _closed_loop_radius(p: dict, scale: float) -> float:
    """Largest |pole| of the whole linear loop with the position gains times ``scale``."""
    sys = build_plant(p).linearize(p["start_rad"])
    g = gravity_model(p)
    th = p["start_rad"]
    slope = g.c_sin * math.cos(th) - g.c_cos * math.sin(th) + g.c_lin
    kt = p["k_torque"]
    K = np.array([[kt * scale * (p["k_pos"] - slope), kt * scale * p["k_vel"] - p["k_od"], kt]])
    A, B = np.asarray(sys.A), np.asarray(sys.B)
    return float(np.abs(np.linalg.eigvals(A - B @ K)).max())


def test_position_gain_margin_is_where_the_loop_goes_unstable():
    p = _params()
    m = margins.loop_margins(p)
    gm = 10 ** (m["position_loop_gain_margin_db"] / 20)
    assert 6.0 < m["position_loop_gain_margin_db"] < 60.0
    assert _closed_loop_radius(p, 1.0) < 1.0
    assert _closed_loop_radius(p, gm * 0.999) < 1.0 < _closed_loop_radius(p, gm * 1.001)


def test_torque_loop_of_a_heavy_limb_is_the_locked_limb_first_order_lag():
    """With the limb 20x heavier the torque loop is ~ k a k T / (z - (1 - d2 T)): its
    crossover solves |e^{jwT} - a| = K_torque a k T."""
    p = _params(mass_scale=20.0)
    m = margins.loop_margins(p)
    pp = build_plant(p).params
    T, a = pp.dt, 1.0 - pp.d2_per_s * pp.dt
    g = p["k_torque"] * pp.ak_ctrl_nm_per_s * T
    wT = math.acos((1 + a * a - g * g) / (2 * a))
    f = wT / T / (2 * math.pi)
    assert m["torque_loop_crossover_hz"] == pytest.approx(f, rel=0.02)
    L = g / (complex(math.cos(wT), math.sin(wT)) - a)
    pm = 180.0 + math.degrees(math.atan2(L.imag, L.real))
    assert m["torque_loop_phase_margin_deg"] == pytest.approx(pm, abs=1.0)
    assert math.isinf(m["torque_loop_gain_margin_db"])  # a first-order lag never reaches -180


def test_low_velocity_gain_is_flagged_unstable():
    ok = margins.loop_margins(_params())
    bad = margins.loop_margins(_params(k_pos=20000.0, k_vel=20.0))
    assert ok["closed_loop_stable"] == 1.0 and ok["position_loop_phase_margin_deg"] > 45.0
    assert bad["closed_loop_stable"] == 0.0
    assert bad["position_loop_phase_margin_deg"] < 0.0


def test_margins_are_metrics_of_step_and_stiffness():
    r = experiments.run_experiment("hyd-step", {"settle_s": 0.3}, plots=False)
    assert r.metrics["position_loop_phase_margin_deg"] == pytest.approx(
        margins.loop_margins(_params(settle_s=0.3))["position_loop_phase_margin_deg"])
    r = experiments.run_experiment("hyd-stiffness", {"segment_s": 0.3}, plots=False)
    assert "torque_loop_phase_margin_deg" in r.metrics
    with margins.disabled():
        assert margins.loop_margins(_params()) == {}
