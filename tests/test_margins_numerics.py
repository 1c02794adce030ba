"""The margins' own numerics (``margins._exact_margins``) against python-control's
``stability_margins`` and against an independent reference, on many random loops.

Loops: the hydraulic joint's torque and position loops over random plants, scales, angles and
gains (stable and unstable), and random 3-state discrete loops (real, complex and resonant
poles, stable and unstable, gains over 4 decades) with several gain and phase crossings.

The reference evaluates L(e^{j w dt}) = c (zI - A)^-1 b by a linear solve on a dense grid,
brackets every sign change of |L| - 1 and of Im L and refines it with brentq: our margins must
match it to 1e-9 (relative). python-control falls back for most position loops to
interpolating a 1000-point spline of the frequency response (its 'frd' method, ~1e-8 off):
we match it to 1e-6, on the loops where it is well posed (no crossing near tangent, near
w = 0 or the Nyquist frequency, none at w = 0, which its 'frd' method cannot see).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.optimize as so

import jointlab.experiments.hydraulic  # noqa: F401
from jointlab import experiments
from jointlab.design import margins
from jointlab.errors import JointlabError
from jointlab.experiments.hydraulic_common import build_plant, controller

DT = 0.001


def _resp(A, b, c, dt, w):
    """L(e^{j w dt}) for an array of w [rad/s], by solving (zI - A) x = b."""
    w = np.atleast_1d(np.asarray(w, dtype=float))
    z = np.exp(1j * w * dt)
    M = z[:, None, None] * np.eye(A.shape[0]) - A
    x = np.linalg.solve(M, np.broadcast_to(np.ravel(b).astype(complex), (len(w), A.shape[0]))
                        [..., None])[..., 0]
    return x @ np.ravel(c)


def _reference(A, b, c, dt, n_grid=6000):
    """(gm [-], pm [deg], wgc [rad/s], info) by dense grid + brentq; info: crossings and
    whether the loop is well posed for a comparison with python-control."""
    wn = math.pi / dt
    w = np.unique(np.concatenate([np.geomspace(1e-8 * wn, wn * (1 - 1e-9), n_grid),
                                  np.linspace(1e-4 * wn, wn * (1 - 1e-9), n_grid)]))
    L = _resp(A, b, c, dt, w)
    mag = np.abs(L) - 1.0
    f = lambda x: abs(_resp(A, b, c, dt, x)[0]) - 1.0  # noqa: E731
    g = lambda x: _resp(A, b, c, dt, x)[0].imag  # noqa: E731
    wc = [so.brentq(f, w[i], w[i + 1], xtol=1e-13 * w[i], rtol=1e-15)
          for i in np.flatnonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)]
    im = L.imag
    w180 = [so.brentq(g, w[i], w[i + 1], xtol=1e-13 * w[i], rtol=1e-15)
            for i in np.flatnonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)]
    l180 = [_resp(A, b, c, dt, x)[0] for x in w180]
    gms = [1 / abs(v) for x, v in zip(w180, l180, strict=True) if v.real <= 0]
    w180n = [x for x, v in zip(w180, l180, strict=True) if v.real <= 0]
    L1 = _resp(A, b, c, dt, 0.0)[0]
    dc = L1.real < 0
    if dc:
        gms.insert(0, 1 / abs(L1))
    gm = math.inf
    if gms and not all(math.isinf(x) for x in gms):
        lg = [abs(math.log(x)) for x in gms]
        gm = gms[lg.index(min(lg))]
    pm, wgc = math.inf, math.nan
    for x in wc:
        v = _resp(A, b, c, dt, x)[0]
        p = math.degrees(math.atan2(v.imag, v.real)) % 360 - 180
        if abs(p) < abs(pm):
            pm, wgc = p, x
    # well posed: |L| - 1 and Im L stay away from 0 at their grid extrema (no near tangency),
    # every crossing transversal and away from the grid's ends
    def clear(y, scale):
        ext = np.flatnonzero(np.diff(np.sign(np.diff(y))) != 0) + 1
        return np.all(np.abs(y[ext]) > 1e-3 * scale[ext])
    ends = all(2e-4 * wn < x < 0.98 * wn for x in wc + w180n)
    posed = bool(clear(mag, np.ones_like(mag)) and clear(im, np.abs(L)) and ends and not dc)
    return gm, pm, wgc, {"wc": wc, "w180": w180n, "dc": dc, "posed": posed}


def _db(gm):
    return 20 * math.log10(gm) if math.isfinite(gm) and gm > 0 else math.inf


def _same(a, b, rel):
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= rel * max(1.0, abs(b))


def _hydraulic_loops(n, seed):
    rng = np.random.default_rng(seed)
    exp = experiments.get("hyd-step")
    out = []
    while len(out) < n:
        plant = rng.choice(["hydraulic-paper", "hydraulic-paper", "hydraulic-physical"])
        ov = {"plant": str(plant),
              "mass_scale": float(np.exp(rng.normal(0, 0.6))),
              "leakage_scale": float(np.exp(rng.normal(0, 1.0))),
              "valve_gain_scale": float(np.exp(rng.normal(0, 0.5))),
              "k_torque": float(np.exp(rng.uniform(math.log(5), math.log(1000)))),
              "k_pos": float(rng.uniform(0, 20000)), "k_vel": float(rng.uniform(0, 400)),
              "k_od": float(rng.uniform(0, 3000)), "start_rad": float(rng.uniform(-0.3, 1.2))}
        try:
            p = exp.resolve(ov)
            plant = build_plant(p)
            gains = controller(p, position=True).linearize(p["start_rad"])
            sys = plant.linearize(p["start_rad"])
        except JointlabError:
            continue  # an angle the perturbed actuator cannot hold
        loops = margins._loop_systems(np.asarray(sys.A), np.asarray(sys.B),
                                      np.asarray(sys.C), gains)
        out += [(*loops["torque"], sys.dt), (*loops["position"], sys.dt)]
    return out


def _random_loops(n, seed):
    """Random 3-state discrete loops: poles real or complex, slow (near 1) to fast, some
    outside the unit circle, lightly damped resonances; gains over 4 decades."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        kind = rng.integers(3)
        if kind == 0:  # three real poles
            poles = [complex(1 - 10 ** rng.uniform(-4, 0) * rng.choice([1, 1, 1, -0.2]))
                     for _ in range(3)]
        else:  # a complex pair (resonant for kind 2) and a real pole
            r = 1 - 10 ** (rng.uniform(-3.5, -1.5) if kind == 2 else rng.uniform(-3, -0.3))
            r *= rng.choice([1, 1, 1, 1.01])
            th = 10 ** rng.uniform(-2.5, 0.3)
            poles = [r * np.exp(1j * th), r * np.exp(-1j * th),
                     complex(1 - 10 ** rng.uniform(-4, -0.5))]
        Aj = np.diag(poles)
        V = rng.normal(size=(3, 3))
        T = np.eye(3) + 0.3 * V
        # real form: blocks for the complex pair
        if kind:
            re, im = poles[0].real, poles[0].imag
            Ar = np.array([[re, im, 0], [-im, re, 0], [0, 0, poles[2].real]])
        else:
            Ar = np.real(Aj)
        A = T @ Ar @ np.linalg.inv(T)
        b = rng.normal(size=(3, 1))
        c = rng.normal(size=(1, 3))
        # scale the gain so that |L| spans 1 somewhere (several crossings often)
        w = np.geomspace(1e-3, math.pi / DT * 0.999, 400)
        mag = np.abs(_resp(A, b, c, DT, w))
        gain = 10 ** rng.uniform(-1, 1) / np.median(mag)
        out.append((A, b, c * gain, DT))
    return out


@pytest.fixture(scope="module")
def results():
    """Per loop: ours, the reference (with its crossings), python-control (with a flag for
    its 'frd' fallback)."""
    import control

    out = []
    for A, b, c, dt in _hydraulic_loops(120, 1) + _random_loops(200, 2):
        ours = margins._exact_margins(A, b, c, dt)
        ref = _reference(A, b, c, dt)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            cgm, cpm, _sm, _wpc, cwgc, _wms = control.stability_margins(
                control.ss(A, b, c, 0.0, dt))
        frd = any("frd" in str(x.message) for x in caught)
        out.append({"ours": (_db(ours[0]), ours[1], ours[2]),
                    "ref": (_db(ref[0]), ref[1], ref[2]), "info": ref[3],
                    "control": (_db(cgm), float(cpm), float(cwgc)), "frd": frd})
    return out


def _agree(x, y, rel):
    return all(_same(a, b, rel) for a, b in zip(x, y, strict=True))


def _count_kinds(n: dict, r: dict) -> None:
    """Count the kinds of loop ``r`` is (no gain / phase crossing, several, unstable)."""
    info = r["info"]
    gm_db, pm, _w = r["ours"]
    n["gm_inf"] += math.isinf(gm_db)
    n["pm_inf"] += math.isinf(pm)
    n["multi_wc"] += len(info["wc"]) > 1
    n["multi_w180"] += len(info["w180"]) > 1
    n["unstable"] += bool(pm < 0 or gm_db < 0)


def test_exact_margins_match_an_independent_reference(results):
    """Gain margin [dB], phase margin [deg], crossover [rad/s] and the choice of the smallest
    margin against dense-grid brentq, to 1e-9, on every loop but those with a near-tangent
    crossing (ill-conditioned by nature; the grid may miss it); the sample covers loops with
    no phase crossing, no gain crossover, several of each, unstable loops, DC crossings."""
    n = {"compared": 0, "gm_inf": 0, "pm_inf": 0, "multi_wc": 0, "multi_w180": 0,
         "unstable": 0, "dc": 0}
    bad = []
    for r in results:
        info = r["info"]
        if not (info["posed"] or info["dc"]):
            continue
        n["compared"] += 1
        _count_kinds(n, r)
        n["dc"] += info["dc"]
        if not _agree(r["ours"], r["ref"], 1e-9):
            bad.append((r["ours"], r["ref"]))
    assert not bad, bad[:5]
    assert n["compared"] >= 250, n
    assert min(n.values()) >= 10, n


def test_exact_margins_match_python_control(results):
    """Against ``control.stability_margins`` (how the margins were computed before), on every
    well-posed loop: the same gain margin [dB], phase margin [deg] and crossover [rad/s] to
    1e-6 (relative, or absolute below 1), the same inf / NaN, on at least 85 % of them
    (among them >= 10 with each of: no phase crossing, no gain crossover, several gain
    crossovers, several phase crossings, unstable, python-control's 'frd' fallback). Where
    they differ python-control is the one that is off (it misses or invents a crossing, or its
    spline or its z-polynomial roots are inaccurate there) and ours matches the reference."""
    n = {"gm_inf": 0, "pm_inf": 0, "multi_wc": 0, "multi_w180": 0, "unstable": 0, "frd": 0}
    posed = agree = 0
    for r in results:
        info = r["info"]
        if not info["posed"]:
            continue
        posed += 1
        if _agree(r["ours"], r["control"], 1e-6):
            agree += 1
            _count_kinds(n, r)
            n["frd"] += r["frd"]
        else:
            assert _agree(r["ours"], r["ref"], 1e-9), r
            assert not _agree(r["control"], r["ref"], 1e-6), r
    assert agree >= 0.85 * posed and posed >= 150, (agree, posed)
    assert min(n.values()) >= 10, n


def test_hydraulic_metrics_match_python_control_path():
    """loop_margins (ours) against loop_margins_control (python-control) on the paper's
    joint: every key, to 1e-6; the stability flag exactly."""
    exp = experiments.get("hyd-step")
    for sets in ({}, {"k_pos": 20000.0, "k_vel": 20.0}, {"mass_scale": 20.0},
                 {"plant": "hydraulic-physical"}, {"valve_ratio": 1.0},
                 {"k_od": 0.0, "gravity_model": "none"}):
        p = exp.resolve(sets)
        plant, ctl = build_plant(p), controller(p, position=True)
        ours = margins.loop_margins(plant, ctl, p["start_rad"])
        ref = margins.loop_margins_control(plant, ctl, p["start_rad"])
        assert list(ours) == list(ref) == list(margins.KEYS)
        for k in margins.KEYS:
            assert _same(ours[k], ref[k], 1e-6), (sets, k, ours[k], ref[k])
        assert ours["closed_loop_stable"] == ref["closed_loop_stable"]
