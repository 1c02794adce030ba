"""Each experiment takes exactly the keys it reads; each range is defined once; plant options
come from the plant; one case builder and no private keys in the params."""

from __future__ import annotations

from pathlib import Path

import pytest

from jointlab import experiments
from jointlab.batch import run_batch
from jointlab.cli import main
from jointlab.control.impedance import K_POS_RANGE, K_VEL_RANGE, PositionVelocity
from jointlab.control.lltc import KD_REF_RANGE, KDT_RANGE, KI_RANGE, KP_RANGE, PITorqueLoop
from jointlab.control.tbvc import KD_MAX_RANGE, TBVC
from jointlab.control.torque_servo import (
    K_OD_RANGE,
    K_TORQUE_RANGE,
    HydraulicTorqueServo,
    OilDampingFF,
)
from jointlab.errors import JointlabError
from jointlab.plants import make_plant, plant_spec
from jointlab.plants.electric import OPTION_RANGES
from jointlab.plants.hydraulic_paper import (
    SCALE_RANGES,
    VALVE_RATIO_RANGE,
    HydraulicPaperParams,
)

#: overrides that keep each experiment's simulated time short (the test is about keys)
_DATA = Path(__file__).parent / "data"
_ARM2 = {"robot": str(_DATA / "two_link.urdf"),
         "actuators": str(_DATA / "two_link_actuators.json")}
_LEG2 = {"robot": str(_DATA / "leg.urdf"), "actuators": str(_DATA / "leg_actuators.json")}
SHORT: dict[str, dict] = {
    "hyd-backdrive-slow": {"freq_hz": 1.0, "cycles": 0.5},
    "hyd-backdrive-fast": {"cycles": 0.5},
    "hyd-gravity-hold": {"positions_rad": "0.2,0.6", "hold_s": 0.2, "settle_s": 0.1},
    "hyd-drop": {"duration_s": 1.0},
    "hyd-drop-ff": {"duration_s": 1.0},
    "hyd-push": {"duration_s": 1.0},
    "hyd-hard-stop": {"duration_s": 1.0},
    "hyd-stiffness": {"segment_s": 0.2, "torques_nm": "50,0"},
    "hyd-step": {"settle_s": 0.2},
    "hyd-quintic": {"move_s": 0.05, "pause_s": 0.0},
    "ident-valve": {"duration_s": 3.0, "f_lo_hz": 1.0},
    "ident-torque": {"duration_s": 3.0, "f_lo_hz": 1.0},
    "ident-holds": {"holds": 4, "hold_s": 2.5},
    "ident-drop": {"duration_s": 1.5},
    "hyd-bode": {"duration_s": 4.0, "f_lo_hz": 1.0},
    "ident-elec-sweep": {"speeds_rad_s": "0.8", "theta_lo_rad": 0.0, "theta_hi_rad": 1.2},
    "ident-elec-multisine": {"duration_s": 2.5},
    "ident-elec": {"speeds_rad_s": "0.8", "theta_lo_rad": 0.0, "theta_hi_rad": 1.2,
                   "duration_s": 2.5},
    "tbvc-velocity": {"omega_des_rad_s": "1.0", "tau_des_nm": "5", "contact_angle_rad": 0.3,
                      "hold_s": 0.8},
    "tbvc-torque": {"omega_des_rad_s": 1.0, "tau_des_nm": "5", "contact_angle_rad": 0.3,
                    "hold_s": 0.8},
    "tbvc-session": {"omega_des_rad_s": 1.0, "start_rad": 0.2, "pushed_to_rad": 0.0,
                     "push_speed_rad_s": 1.0, "release_s": 0.5, "contact_angle_rad": 0.4,
                     "hold_s": 0.8},
    "tbvc-naive-vs-proposed": {"omega_des_rad_s": "1.0", "tau_des_nm": "5",
                               "contact_angle_rad": 0.3, "hold_s": 0.8},
    # the limb experiments on the 2-link test chains of tests/data
    "arm-gravity-hold": {**_ARM2, "n_configs": 1, "settle_s": 0.1, "hold_s": 0.1},
    "arm-active-damping": {**_ARM2, "duration_s": 0.7, "start_rad": "0.5,1.5"},
    "arm-tbvc-contact": {**_ARM2, "start_rad": "0.3,0.5", "contact_s": 0.3, "rest_s": 0.5},
    "arm-backdrive": {**_ARM2, "start_rad": "0.3,0.5", "contact_s": 0.3, "push_s": 0.1,
                      "resume_s": 0.6},
    "leg-quintic": {**_LEG2, "start_rad": "0,-0.3", "to_rad": "0.8,-1.2", "move_s": 0.1,
                    "k_pos": "4500,1000", "k_vel": "250,50"},
    "leg-stiffness": {**_LEG2, "start_rad": "0.3,-0.6", "k_pos": "4500,1000",
                      "k_vel": "250,50", "duration_s": 1.0},
}


class Recorder(dict):
    """A params dict that records the keys read (``p[k]`` and ``p.get(k)`` of a key it has).

    A plain copy (``dict(p, k=v)``) does not record: a key read only through a copy shows up
    as unused, and the test fails rather than passes."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.read: set[str] = set()

    def __getitem__(self, k):
        self.read.add(k)
        return super().__getitem__(k)

    def get(self, k, default=None):
        if k in self:
            self.read.add(k)
        return super().get(k, default)


def _plants(exp) -> list[str]:
    if "plant" not in {q.name for q in exp.params}:  # a limb experiment: robot=, no plant=
        return []
    choices = exp.param("plant").choices
    return list(choices() if callable(choices) else choices)


def test_registry_is_covered():
    assert set(SHORT) == set(experiments.names())


@pytest.mark.parametrize("name", sorted(SHORT))
def test_declared_keys_are_the_keys_used(name, paper_model_file):
    """Build + metrics with the default plant read every key the experiment declares, and
    nothing else (an undeclared key would raise KeyError). A plant option counts as used when
    building with any of the experiment's plants reads it (valve_ratio: the paper plants;
    model_draw, model_spread: a model file, drawn)."""
    exp = experiments.get(name)
    p = Recorder(exp.resolve(SHORT[name]))
    cases = exp.build(p)
    exp.metrics(p, {c.label: experiments.simulate_case(c) for c in cases})
    used = set(p.read)
    plants = _plants(exp)
    has_plant = any(q.name == "plant" for q in exp.params)  # a limb has robot= instead
    files = [paper_model_file] if has_plant and getattr(exp.param("plant").choices(),
                                                        "family", "") == "hydraulic" else []
    for plant in plants + files:
        draw = {"model_draw": 1} if plant in files else {}
        q = Recorder(exp.resolve({**SHORT[name], "plant": plant, **draw}))
        exp.build(q)
        used |= q.read
        # the params hold exactly the plant options that this plant takes
        takes = set(plant_spec(plant).option_names)
        assert set(q) & set(exp.plant_options) == takes & set(exp.plant_options), plant
    declared = {q.name for q in exp.params}
    assert used == declared, (f"declared, not read: {sorted(declared - used)}; "
                              f"read, not declared: {sorted(used - declared)}")


def test_no_private_keys_and_one_builder():
    for name in experiments.names():
        built = experiments.build_cases(name)
        assert built.experiment is experiments.get(name) and built.name == name
        assert not [k for k in built.params if k.startswith("_")]
        assert set(built.params) <= {q.name for q in built.experiment.params}
        assert built.cases and len({c.label for c in built.cases}) == len(built.cases)


def test_a_key_the_experiment_does_not_read_is_refused(capsys):
    # hyd-push has no position loop: k_pos would change nothing
    assert main(["run", "hyd-push", "--set", "k_pos=3000"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "k_pos" in err and "valid keys" in err
    assert "k_od" in err and "push_nm" in err
    for name, key in (("hyd-step", "seed"), ("hyd-drop", "gravity_model"),
                      ("tbvc-naive-vs-proposed", "mode")):
        with pytest.raises(JointlabError, match="valid keys"):
            experiments.build_cases(name, {key: "1"})


def test_plant_option_the_plant_does_not_take_is_refused_before_running(capsys, monkeypatch):
    def boom(case):
        raise AssertionError("simulated although the keys were bad")

    monkeypatch.setattr(experiments, "simulate_case", boom)
    args = ["run", "hyd-step", "--set", "plant=hydraulic-physical", "--set", "valve_ratio=2"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "valve_ratio" in err and "mass_scale, leakage_scale, valve_gain_scale" in err
    with pytest.raises(JointlabError, match="not an option of plant 'hydraulic-physical'"):
        run_batch("hyd-step", [{}, {"plant": "hydraulic-physical", "valve_ratio": 2.0}])
    from jointlab.sweep import build_variants

    for grid, perturb, samples in (([], ["valve_ratio=0.1"], 3), (["valve_ratio=1,2"], [], None)):
        with pytest.raises(JointlabError, match="valve_gain_scale"):
            variants, _ = build_variants("hyd-step", grid, perturb, samples,
                                         sets={"plant": "hydraulic-physical"})
            run_batch("hyd-step", variants)
    # the default of an option the plant does not take is left out, not an error
    p = experiments.build_cases("hyd-step", {"plant": "hydraulic-physical"}).params
    assert "valve_ratio" not in p and p["mass_scale"] == 1.0
    assert "valve_ratio" in experiments.build_cases("hyd-step").params


def test_list_shows_each_experiments_keys(capsys):
    assert main(["list", "-v"]) == 0
    out = capsys.readouterr().out
    for name in experiments.names():
        block = out.split(name, 1)[1]
        for q in experiments.get(name).params:
            assert f"--set {q.name}=" in block
    assert "(plant option of hydraulic-paper, hydraulic-paper-linear only)" in out


def _both_refuse(param, block, value) -> None:
    with pytest.raises(JointlabError):
        param.parse(value)
    with pytest.raises(JointlabError):
        block(value)


@pytest.mark.parametrize("exp,key,rng,block", [
    ("hyd-step", "k_torque", K_TORQUE_RANGE, HydraulicTorqueServo),
    ("hyd-step", "k_od", K_OD_RANGE, OilDampingFF),
    ("hyd-step", "k_pos", K_POS_RANGE, lambda v: PositionVelocity(v, 1.0)),
    ("hyd-step", "k_vel", K_VEL_RANGE, lambda v: PositionVelocity(1.0, v)),
    ("hyd-step", "valve_ratio", VALVE_RATIO_RANGE,
     lambda v: HydraulicPaperParams(**{**HydraulicPaperParams.from_paper().__dict__,
                                       "valve_ratio": v})),
    ("hyd-step", "mass_scale", SCALE_RANGES["mass_scale"],
     lambda v: make_plant("hydraulic-paper", mass_scale=v)),
    ("hyd-step", "valve_gain_scale", SCALE_RANGES["valve_gain_scale"],
     lambda v: make_plant("hydraulic-physical", valve_gain_scale=v)),
    ("tbvc-torque", "kp", KP_RANGE, lambda v: PITorqueLoop(kp=v)),
    ("tbvc-torque", "ki", KI_RANGE, lambda v: PITorqueLoop(ki=v)),
    ("tbvc-torque", "kd_ref", KD_REF_RANGE, lambda v: PITorqueLoop(kd_ref=v)),
    ("tbvc-torque", "kdt", KDT_RANGE, lambda v: PITorqueLoop(kdt=v)),
    ("tbvc-torque", "kd_max", KD_MAX_RANGE, lambda v: TBVC(None, kd_max=v)),
    ("tbvc-torque", "friction_scale", OPTION_RANGES["friction_scale"],
     lambda v: make_plant("electric-armar6", friction_scale=v)),
])
def test_each_range_is_one_definition(exp, key, rng, block):
    """The --set key and the block that validates the value take the same bounds: both
    accept each bound and both refuse just outside it."""
    param = experiments.get(exp).param(key)
    lo, hi = rng
    assert (param.lo, param.hi) == (lo, hi)
    for v in (lo, hi):
        param.parse(v)
        block(v)
    _both_refuse(param, block, hi * 1.001)
    _both_refuse(param, block, lo - max(abs(lo) * 1e-3, 1e-9))


@pytest.mark.parametrize("name", sorted(n for n in SHORT if n.startswith(("arm-", "leg-"))))
def test_limb_runs_are_repeatable(name):
    """Every limb case seeds its sensor noise: the same keys give the same numbers (they
    differed from run to run when the chain plant drew unseeded noise)."""
    a = experiments.run_experiment(name, SHORT[name], plots=False).metrics
    b = experiments.run_experiment(name, SHORT[name], plots=False).metrics
    assert a.keys() == b.keys()
    for k in a:
        assert a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]), (k, a[k], b[k])
