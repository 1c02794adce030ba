"""The sensors block (jointlab.sensing): quantisation, noise, delay, ideal == identity, the
compiled paths on the same core, the simulated robot applying it once, bad input."""

import math
from dataclasses import replace

import numpy as np
import pytest

from jointlab import experiments, sensing
from jointlab.cli import main
from jointlab.errors import JointlabError
from jointlab.fast import prepare, run_jobs
from jointlab.plants import PLANTS, make_plant
from jointlab.plants.electric import ARMAR6_SENSING
from jointlab.plants.hydraulic_paper import SARCOS_SENSING
from jointlab.sensing import SensingParams, Sensors, SensorStream, noise_sequence
from jointlab.signals import Command, JointState
from jointlab.simulate import simulate
from jointlab.trajectories import Hold


def test_quantisation_error_is_at_most_half_a_count_and_lands_on_counts():
    rng = np.random.default_rng(1)
    for q in (SARCOS_SENSING.theta_quantum_rad, ARMAR6_SENSING.theta_quantum_rad,
              SARCOS_SENSING.tau_quantum_nm):
        xs = rng.uniform(-3.0, 3.0, 20000)
        ys = np.array([sensing.quantise(float(x), q) for x in xs])
        assert np.max(np.abs(ys - xs)) <= 0.5 * q * (1 + 1e-9)
        counts = ys / q
        assert np.max(np.abs(counts - np.round(counts))) < 1e-6
        # a staircase of exactly this step: 200 counts swept give 201 levels
        fine = np.linspace(0.3 * q, 200.3 * q, 20001)
        levels = np.unique([sensing.quantise(float(x), q) for x in fine])
        assert len(levels) == 201 and np.allclose(np.diff(levels), q, rtol=1e-9)


def test_noise_std_matches_the_record_within_sampling_error():
    sp = replace(SARCOS_SENSING, delay_periods=0)
    n = 40000
    blk = Sensors(sp, noise_sequence(n, 7))
    true = JointState(0.3, 0.0, 12.0)
    blk.start(true)
    seen = np.array([[m.theta, m.theta_dot, m.tau] for m in (blk.read(true) for _ in range(n))])
    for col, std in ((1, sp.theta_dot_noise_rad_s), (2, sp.tau_noise_nm)):
        s = float(np.std(seen[:, col]))
        # sampling error of a std: std / sqrt(2 n); the torque's quantum adds q^2 / 12
        want = math.sqrt(std ** 2 + (sp.tau_quantum_nm ** 2 / 12.0 if col == 2 else 0.0))
        assert abs(s - want) < 4.0 * want / math.sqrt(2 * n)
        assert abs(float(np.mean(seen[:, col])) - (0.0, 0.0, 12.0)[col]) < 4 * want / math.sqrt(n)
    # the angle has no noise in this record: a constant angle reads one count
    assert np.all(seen[:, 0] == sensing.quantise(0.3, sp.theta_quantum_rad))


class _Fixed:
    """A controller that ignores the measurement: the plant then runs the same whatever the
    sensors say, so the logs of two sensor models compare sample by sample."""

    def reset(self) -> None:
        pass

    def step(self, meas, ref) -> Command:
        return Command(u=3.0, tau_des=0.0)


def test_one_period_delay_shifts_the_measurement_by_exactly_one_period():
    plant = make_plant("hydraulic-paper")
    sp = plant.sensing
    assert sp.delay_periods == 1
    logs = {}
    for d in (0, 1):
        p = type(plant)(replace(plant.params, sensing=replace(sp, delay_periods=d)))
        logs[d] = simulate(p, _Fixed(), Hold(0.2), 0.5, seed=3)
    for c in ("theta", "theta_dot", "tau"):
        assert np.array_equal(logs[1][c][1:], logs[0][c][:-1])
        assert logs[1][c][0] == logs[0][c][0]  # the first period: the first sample
    assert not np.array_equal(logs[1]["theta"], logs[0]["theta"])


def test_the_ideal_block_is_the_identity_bit_for_bit():
    sv = tuple(SensingParams.ideal().vector().tolist())
    for x in (0.0, -0.0, 1e-300, -2.5, math.inf, -math.inf, 0.1 + 0.2):
        out = sensing.sample(sv, 9.0, 9.0, 9.0, x, x, x, 1.7, -0.3, 2.2)
        for v in out:
            assert math.copysign(1.0, v) == math.copysign(1.0, x) and (v == x)
    nan = sensing.sense(sv, math.nan, math.nan, math.nan, 1.0, 1.0, 1.0)
    assert all(math.isnan(v) for v in nan)
    # and an experiment with sensing=ideal has no sensors in its log (none were applied)
    c = experiments.build_cases("hyd-step", {"sensing": "ideal", "settle_s": 0.2}).cases[0]
    lg = experiments.simulate_case(c)
    assert "sensing" not in lg.meta and c.plant.sensing.is_ideal
    # perfect sensors: the logged angle is the plant's own, off the counts
    q = SARCOS_SENSING.theta_quantum_rad
    assert np.max(np.abs(lg["theta"] / q - np.round(lg["theta"] / q))) > 0.1


def test_realistic_is_the_default_on_every_plant_and_shows_in_the_log():
    for name, spec in PLANTS.items():
        opt = spec.option("sensing")
        assert opt.default == "realistic" and opt.choices == ("realistic", "ideal")
        assert not make_plant(name).sensing.is_ideal, name
        assert make_plant(name, sensing="ideal").sensing.is_ideal, name
    c = experiments.build_cases("hyd-step", {"settle_s": 0.2}).cases[0]
    lg = experiments.simulate_case(c)
    q = c.plant.sensing.theta_quantum_rad
    assert lg.meta["sensing"]["theta_quantum_rad"] == q
    counts = lg["theta"] / q
    assert np.max(np.abs(counts - np.round(counts))) < 1e-6
    # every value has a source, and the guesses say so
    for sp in (SARCOS_SENSING, ARMAR6_SENSING):
        src = dict(sp.sources)
        assert set(src) == {"theta_quantum_rad", "theta_dot_noise_rad_s", "tau_noise_nm",
                            "tau_quantum_nm", "delay_periods"}
        assert any("estimate" in s for s in src.values())


@pytest.mark.parametrize("name,overrides", [
    ("hyd-step", {"settle_s": 0.3}),
    ("hyd-push", {}),  # the hand reads the true state, the stack the sensed one
    ("hyd-step", {"plant": "hydraulic-paper-linear", "settle_s": 0.3}),
    ("tbvc-torque", {}),
])
def test_compiled_equals_python_with_realistic_sensing(name, overrides):
    built = experiments.build_cases(name, overrides)
    for c in built.cases[:2]:
        assert not c.plant.sensing.is_ideal
        py = simulate(c.plant, c.controller, c.reference, c.duration, c.disturbance, c.x0,
                      c.control_period, c.seed)
        (fast,) = run_jobs([prepare(c.plant, c.controller, c.reference, c.duration,
                                    c.disturbance, c.x0, c.control_period, c.seed)])
        for col in py.names:
            assert np.array_equal(py[col], fast[col]), (name, c.label, col)
        assert py.meta["sensing"] == fast.meta["sensing"]


def test_the_compiled_sensors_are_the_source_compiled_not_copied():
    from jointlab.fast import electric as fe
    from jointlab.fast import hydraulic as fh
    from jointlab.fast import lanes

    for mod in (fh, fe, lanes):
        assert mod.sample.py_func.__code__ is sensing.sample.__code__
        assert mod.sense.py_func.__code__ is sensing.sense.__code__
    assert fh.quantise.py_func.__code__ is sensing.quantise.__code__


def test_a_monte_carlo_batch_with_realistic_sensing_stays_compiled():
    from jointlab.batch import run_batch

    variants = [{"mass_scale": m, "settle_s": 0.3} for m in np.linspace(0.8, 1.2, 12)]
    df = run_batch("hyd-step", variants, margins=False)
    assert df["fast"].all() and not df["diverged"].any()
    # the variants see one noise sequence (seed None): the moved metrics come from the plant
    assert df["t90_s"].nunique() > 1


def test_the_stream_continues_the_pre_drawn_sequence():
    a = Sensors(SARCOS_SENSING, noise_sequence(10000, None))
    b = SensorStream(SARCOS_SENSING)
    states = [JointState(0.01 * k, 0.1, float(k)) for k in range(10000)]
    a.start(states[0])
    b.start(states[0])
    for s in states:
        assert a.read(s) == b.read(s)


def test_the_in_process_robot_applies_the_sensors_once(monkeypatch):
    """The in-process driver is the simulated joint: it reads like simulate's loop, one
    sensor sample a plant period, delayed once (a twin plant through the block alone)."""
    from jointlab.hw import driver as drv_mod

    clock = [100.0]
    monkeypatch.setattr(drv_mod.time, "perf_counter", lambda: clock[0])
    plant = make_plant("hydraulic-paper")
    drv = drv_mod.InProcessDriver(plant)
    drv.start()
    twin = make_plant("hydraulic-paper")
    blk = SensorStream(twin.sensing)
    m = twin.reset(0.0, 0.0, None)
    blk.start(m)
    want = [blk.read(m)]
    got = [drv.read()]
    for _ in range(50):
        drv.write(2.0)
        clock[0] += plant.dt
        got.append(drv.read())
        want.append(blk.read(twin.step(2.0, 0.0)))
    assert got == want
    assert got[1] == got[0]  # the one-period delay, once (twice would repeat it again)
    assert got[2] != got[1]


@pytest.mark.parametrize("args,needle", [
    (["run", "hyd-step", "--set", "sensing=perfect"], "sensing='perfect' is not valid"),
    (["run", "tbvc-torque", "--set", "sensing=idael"], "did you mean 'ideal'"),
])
def test_a_bad_sensing_value_is_one_line_naming_the_key_and_the_values(capsys, args, needle):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "realistic, ideal" in err


def test_a_bad_sensor_record_is_refused():
    with pytest.raises(JointlabError, match="delay_periods"):
        SensingParams(delay_periods=2)
    with pytest.raises(JointlabError, match="tau_noise_nm"):
        SensingParams(tau_noise_nm=-1.0)
    with pytest.raises(JointlabError, match="sensing"):
        make_plant("electric-armar6", sensing="none")
