"""Model files: identify --save, --set plant=FILE.json everywhere a plant name goes, the
compiled path, draws from the fit's covariance, bad files, serve-sim --plant FILE.json."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest
from test_hw_util import start_server, stop_server

from jointlab import experiments
from jointlab.batch import run_batch
from jointlab.cli import main
from jointlab.conformance import check_plant
from jointlab.errors import JointlabError
from jointlab.experiments import run_experiment
from jointlab.fast import simulate_fast
from jointlab.hw.runner import run_case
from jointlab.hw.udp import UdpDriver
from jointlab.plants import make_plant, plant_spec
from jointlab.plants.hydraulic_paper import HydraulicPaper, HydraulicPaperParams
from jointlab.plants.identified import DRAWN, IdentifiedHydraulic, read_model_file
from jointlab.simulate import simulate
from jointlab.sweep import build_variants

STEP = ("t90_s", "overshoot", "settling_time_s", "position_loop_crossover_hz",
        "position_loop_phase_margin_deg", "torque_loop_phase_margin_deg")


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """ident-valve (12 s, the experiment's sensor noise) on hydraulic-paper, identified and
    saved through the CLI: (folder, model path, CSV path)."""
    d = tmp_path_factory.mktemp("model")
    # the default (realistic) sensors: the fit is output error with the delay found
    assert main(["run", "ident-valve", "--set", "duration_s=12", "--out", str(d)]) == 0
    csv = d / "ident-valve_valve.csv"
    model = d / "model.json"
    assert main(["identify", str(csv), "--save", str(model), "--json"]) == 0
    return d, model, csv


def test_the_file_documents_the_fit_and_its_data(made, capsys):
    _, model, csv = made
    doc = json.loads(model.read_text())
    assert (doc["format"], doc["version"], doc["structure"]) == ("jointlab-model", 1,
                                                                 "hydraulic-paper")
    assert doc["data"]["sha256"] == hashlib.sha256(csv.read_bytes()).hexdigest()
    assert doc["data"]["file"] == csv.name and "identify" in doc["data"]["command"]
    assert doc["data"]["samples_fit"] + doc["data"]["samples_held_out"] == 12000
    truth = HydraulicPaperParams.from_paper()
    for k in ("inertia_kgm2", "d2_per_s", "a2d3_nm_per_rad", "ak_nm_per_s"):
        rec = doc["parameters"][k]
        assert rec["unit"] and 0 < rec["stderr"] < 0.05 * abs(rec["value"])
        # the fit is within 4 standard errors of the plant it came from (noise only)
        assert abs(rec["value"] - getattr(truth, k)) < 4 * rec["stderr"] + 1e-3 * rec["value"]
    cov = np.array(doc["covariance"]["matrix"])
    se = [doc["parameters"][k]["stderr"] for k in DRAWN]
    assert np.allclose(np.sqrt(np.diag(cov)), se, rtol=1e-9)
    assert doc["plant"]["dt_s"] == 1e-3
    assert doc["model"]["A"][1][2] == pytest.approx(1e-3 / doc["plant"]["inertia_kgm2"])


def test_hyd_step_on_the_file_is_close_to_the_builtin_plant(made):
    """The round trip: a plant identified from its own ident-valve log runs hyd-step (with its
    gravity model and margins, all from the file) like the plant it came from."""
    _, model, _ = made
    ours = run_experiment("hyd-step", {"plant": str(model)}).metrics
    ref = run_experiment("hyd-step").metrics
    for k in STEP:
        tol = 2e-3 if k == "overshoot" else 0.01 * abs(ref[k]) + 1e-3
        assert abs(ours[k] - ref[k]) <= tol, (k, ours[k], ref[k])
    assert ours["closed_loop_stable"] == 1.0


def test_the_file_plant_is_a_paper_plant_on_every_path(made):
    _, model, _ = made
    name = str(model)
    check_plant(name)  # the conformance rules of every registered plant
    plant = make_plant(name)
    assert isinstance(plant, IdentifiedHydraulic) and isinstance(plant, HydraulicPaper)
    assert plant.core is HydraulicPaper.core and plant_spec(name).family == "hydraulic"
    b = experiments.build_cases("hyd-step", {"plant": name})
    c = b.cases[0]
    kw = dict(disturbance=c.disturbance, x0=c.x0, control_period=c.control_period)
    a = simulate(c.plant, c.controller, c.reference, c.duration, **kw)
    f = simulate_fast(c.plant, c.controller, c.reference, c.duration, **kw)
    for col in ("theta", "tau", "u"):
        assert np.array_equal(a[col], f[col]), col
    table = run_batch("hyd-step", [{"plant": name}, {"plant": name, "mass_scale": 1.2}])
    assert table["fast"].all() and not table["error"].astype(bool).any()


def test_draws_follow_the_fit_covariance(made):
    _, model, _ = made
    mf = read_model_file(model)
    assert mf.drawn(0) == mf.plant_params
    assert mf.drawn(7) == mf.drawn(7) and mf.drawn(7) != mf.drawn(8)
    draws = np.array([[getattr(mf.drawn(i), f) for f in DRAWN.values()] for i in range(1, 401)])
    rel = draws.std(axis=0) / np.abs(draws.mean(axis=0))
    want = np.sqrt(np.diag(mf.cov)) / np.abs(mf.values)
    assert np.allclose(rel, want, rtol=0.2)  # 400 draws: the std within ~7 %
    wide = np.array([mf.drawn(i, 3.0).inertia_kgm2 for i in range(1, 401)])
    assert np.std(wide) == pytest.approx(3.0 * draws[:, 0].std(), rel=0.2)
    # the draws are plant options: the true plant only, the controller keeps the fit
    b = experiments.build_cases("hyd-step", {"plant": str(model), "model_draw": 3})
    assert b.cases[0].plant.params == mf.drawn(3)


def test_perturb_model_draws_in_a_monte_carlo(made):
    _, model, _ = made
    v, keys = build_variants("hyd-step", perturb=["model=2", "k_pos=0.1"], samples=5, seed=1,
                             sets={"plant": str(model)})
    assert keys == ["model_draw", "k_pos"]
    assert all(x["model_spread"] == 2.0 and x["model_draw"] >= 1 for x in v)
    assert len({x["model_draw"] for x in v}) == 5
    plain, _ = build_variants("hyd-step", perturb=["k_pos=0.1"], samples=5, seed=1,
                              sets={"plant": str(model)})
    assert [x["k_pos"] for x in v] == [x["k_pos"] for x in plain]  # the other draws stay
    with pytest.raises(JointlabError, match="needs --set plant=FILE.json"):
        build_variants("hyd-step", perturb=["model=1"], samples=2)


def _mutations():
    def set_(path, value):
        def f(doc):
            d = doc
            for k in path[:-1]:
                d = d[k]
            if value is KeyError:
                del d[path[-1]]
            else:
                d[path[-1]] = value
        return f

    bad_cov = set_(("covariance", "matrix", 0, 0), -1.0)
    return [
        ("format", set_(("format",), "other"), "format"),
        ("old", set_(("version",), 0), "version is 0, older"),
        ("new", set_(("version",), 2), "version is 2, newer"),
        ("no version", set_(("version",), KeyError), "version"),
        ("structure", set_(("structure",), "pneumatic"), "structure"),
        ("missing", set_(("plant", "inertia_kgm2"), KeyError), "plant.inertia_kgm2 missing"),
        ("negative", set_(("plant", "d2_per_s"), -1.0), "plant.d2_per_s"),
        ("text", set_(("plant", "mgl_nm"), "heavy"), "plant.mgl_nm"),
        ("stderr", set_(("parameters", "d1_per_s", "stderr"), None), "d1_per_s.stderr"),
        ("cov", bad_cov, "covariance.matrix"),
        # the fitted matrices: their shape, finiteness and type (issue 23 item 9)
        ("A shape", set_(("model", "A"), [[1.0, 0.0], [0.0, 1.0]]), "model.A is not a 3 x 3"),
        ("A row", set_(("model", "A", 1), [0.0, 1.0]), "model.A is not a 3 x 3"),
        ("A nan", set_(("model", "A", 1, 1), math.nan), "model.A[1][1]"),
        ("A text", set_(("model", "A", 0, 0), "one"), "model.A[0][0]"),
        ("A missing", set_(("model", "A"), KeyError), "model.A missing"),
        ("B shape", set_(("model", "B"), [0.0, 1.0]), "model.B is not a list of 3"),
        ("B nan", set_(("model", "B", 2), math.nan), "model.B[2]"),
        ("B text", set_(("model", "B"), "0 0 1"), "model.B is not a list of 3"),
        ("offset inf", set_(("model", "offset", 0), math.inf), "model.offset[0]"),
        ("no model", set_(("model",), KeyError), "model missing"),
    ]


@pytest.mark.parametrize("label,mutate,field", _mutations(), ids=[m[0] for m in _mutations()])
def test_a_bad_model_file_is_one_line_naming_the_field(made, tmp_path, capsys, label, mutate,
                                                       field):
    _, model, _ = made
    doc = json.loads(model.read_text())
    mutate(doc)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    assert main(["run", "hyd-step", "--set", f"plant={bad}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and "Traceback" not in err, err


def test_the_gravity_fit_follows_a_rewritten_file(made, tmp_path):
    """The controller's gravity fit is cached per model file state, not per name: a file
    rewritten with twice the gravity moment gets a fit of twice the torque."""
    import os

    from jointlab.experiments.hydraulic_common import gravity_model

    _, model, _ = made
    path = tmp_path / "m.json"
    doc = json.loads(model.read_text())
    path.write_text(json.dumps(doc))
    p = experiments.get("hyd-step").resolve({"plant": str(path)})
    before = gravity_model(p)
    doc["plant"]["mgl_nm"] *= 2.0
    path.write_text(json.dumps(doc))
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # a coarse clock
    after = gravity_model(p)
    th = np.linspace(-0.5, 1.0, 7)
    np.testing.assert_allclose(after(th), 2.0 * before(th), rtol=1e-6)


def test_corrupt_and_missing_files(made, tmp_path, capsys):
    cut = tmp_path / "cut.json"
    cut.write_text('{"format": "jointlab-model", "version": 1, "plant": {')
    for arg, want in ((cut, "invalid JSON at line 1"), (tmp_path / "none.json", "not found")):
        assert main(["run", "hyd-step", "--set", f"plant={arg}"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and want in err, err
    with pytest.raises(JointlabError, match="electric"):  # a hydraulic file for TBVC
        experiments.get("tbvc-velocity").resolve({"plant": str(made[1])})


def test_save_refuses_other_kinds_and_its_input(made, capsys):
    _, model, csv = made
    assert main(["identify", str(csv), "--kind", "gravity", "--save", str(model)]) == 2
    assert "--kind model" in capsys.readouterr().err
    assert main(["identify", str(csv), "--save", str(csv)]) == 2


def test_serve_sim_serves_the_file(made):
    """serve-sim --plant FILE.json over loopback UDP: a short hyd-step case (0.4 s, ~400
    packets each way) runs unstopped, and the joint follows the file's plant (its final angle
    within 2 mrad of the same case simulated on it)."""
    _, model, _ = made
    proc, port = start_server(str(model), clock="lockstep")  # (the logic, not the timing)
    try:
        case = experiments.build_cases("hyd-step", {"plant": str(model)}).cases[0]
        res = run_case(case, UdpDriver("127.0.0.1", port), duration=0.4,
                       realtime={"lockstep": True})
    finally:
        stats = stop_server(proc)
    assert not res.stopped, res.reason
    assert stats["commands_applied"] > 200 and res.cycles <= 400
    sim = simulate(case.plant, case.controller, case.reference, 0.4, x0=case.x0)
    fresh = res.log["fresh"] == 1
    th = res.log["theta"][fresh]
    assert math.isfinite(th[-1]) and abs(th[-1] - sim["theta"][-1]) < 2e-3


def test_reproduce_adds_the_file_as_a_variant(made, tmp_path, capsys):
    from jointlab.reproduce import plant_variants

    _, model, _ = made
    runs = plant_variants((str(model),))
    assert {r[2] for r in runs} == {"plant=model.json"}
    assert {r[0] for r in runs} >= {"hyd-step", "hyd-stiffness", "hyd-hard-stop", "hyd-bode"}
    assert all(r[1] == {"plant": str(model)} for r in runs)
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["reproduce", "--plant", str(bad), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "format" in err and not (tmp_path / "r").exists()


def test_save_refuses_a_fit_that_is_no_joint(made, tmp_path):
    """A fit whose numbers are no plant (here a negative viscous friction, A[1,1] > 1) is
    refused with its field before anything is written."""
    import dataclasses

    from jointlab.ident.logs import load_log
    from jointlab.ident.model_file import model_document, save_model
    from jointlab.ident.structured import fit_structured

    _, _, csv = made
    rec = load_log(csv)
    m = fit_structured(rec)
    A = m.A.copy()
    A[1, 1] = 1.001
    doc = model_document(dataclasses.replace(m, A=A), rec, csv, {}, {}, 1.0, "test")
    with pytest.raises(JointlabError, match=r"no plant .*plant\.d1_per_s"):
        save_model(tmp_path / "m.json", doc)
    assert not (tmp_path / "m.json").exists()


def test_tune_designs_on_the_file_and_over_its_fit(made):
    """``tune --set plant=FILE --perturb model=K``: the search's robust corners are draws of
    the fit (the box corners of a scale key do not exist for a correlated fit), and the
    Monte Carlo check draws from the same covariance; the design meets the spec in a fresh
    run on the file."""
    from jointlab.tune import parse_spec, tune
    from jointlab.tune.design import MODEL_CORNER_DRAWS, _corners
    from jointlab.tune.problem import make_problem

    _, model, _ = made
    specs = [parse_spec("t90_s<=0.08"), parse_spec("overshoot<=0.02")]
    sets = {"plant": str(model)}
    corners = _corners(make_problem("hyd-step", sets, set()), {"model": 1.0})
    assert corners[0] == {} and len(corners) == 1 + MODEL_CORNER_DRAWS
    assert all(c["model_spread"] == 1.0 and c["model_draw"] >= 1 for c in corners[1:])
    # 5 generations (the default 30): the search meets the spec with room (t90 0.063 s,
    # overshoot 0.005), and what is tested here is where the corners and draws come from
    out = tune("hyd-step", specs, sets, {"model": 1.0}, samples=8, seed=2, generations=5)
    assert out.ok and out.robust is not None and out.robust["holds"]
    m = run_experiment("hyd-step", {"plant": str(model), **out.gains}).metrics
    assert m["t90_s"] <= 0.08 and m["overshoot"] <= 0.02
    with pytest.raises(JointlabError, match="needs --set plant=FILE"):
        _corners(make_problem("hyd-step", {}, set()), {"model": 1.0})


def test_the_file_carries_the_delay_and_its_plant_applies_it(made, tmp_path):
    """The fit found the log's one-period delay; the file says so and its plant applies it
    as its sensing delay (0 in a file that says 0); a delay the plants cannot simulate is
    one line naming the field."""
    _, model, _ = made
    doc = json.loads(model.read_text())
    assert doc["model"]["delay_samples"] == 1 and doc["plant"]["delay_periods"] == 1
    assert doc["fit"]["method"] == "output error"
    assert make_plant(str(model)).params.sensing.delay_periods == 1
    doc["plant"]["delay_periods"] = 0
    zero = tmp_path / "zero.json"
    zero.write_text(json.dumps(doc))
    assert make_plant(str(zero)).params.sensing.delay_periods == 0
    assert make_plant(str(zero), sensing="ideal").params.sensing.delay_periods == 0
    doc["plant"]["delay_periods"] = 2
    two = tmp_path / "two.json"
    two.write_text(json.dumps(doc))
    with pytest.raises(JointlabError, match=r"plant\.delay_periods is 2"):
        read_model_file(two)


def test_draws_stay_physical_with_a_wide_fit(made, tmp_path):
    """A fit whose d1 is barely determined (standard error 1.5 times the value, as an
    equation-error fit of a delayed log gives) still draws only positive parameters
    (log-normal draws), and a draw out of a field's range is a plain number, never a
    numpy repr."""
    _, model, _ = made
    doc = json.loads(model.read_text())
    names = doc["covariance"]["names"]
    i = names.index("d1_per_s")
    c = np.array(doc["covariance"]["matrix"])
    v = doc["parameters"]["d1_per_s"]["value"]
    c[i, :] = c[:, i] = 0.0
    c[i, i] = (1.5 * v) ** 2
    doc["covariance"]["matrix"] = c.tolist()
    wide = tmp_path / "wide.json"
    wide.write_text(json.dumps(doc))
    mf = read_model_file(wide)
    d1 = np.array([mf.drawn(k).d1_per_s for k in range(1, 301)])
    assert np.all(d1 > 0)
    assert np.median(d1) == pytest.approx(mf.plant_params.d1_per_s, rel=0.25)
    with pytest.raises(JointlabError) as e:  # spread 10: some draw leaves d1 <= 1e4 1/s
        for k in range(1, 2000):
            mf.drawn(k, 10.0)
    assert "np.float64" not in str(e.value) and "model_draw=" in str(e.value)
