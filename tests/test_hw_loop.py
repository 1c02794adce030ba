"""The deadline loop with the in-process joint: same numbers as ``simulate`` when it keeps its
deadlines, overruns counted and skipped, stats, gc and exceptions handled."""

from __future__ import annotations

import gc
import json
import math
import sys
import time

import numpy as np
import pytest
from test_hw_util import hyd_step, timing_stop

from jointlab import experiments
from jointlab.cli import main
from jointlab.errors import JointlabError
from jointlab.experiments import simulate_case
from jointlab.hw.driver import InProcessDriver
from jointlab.hw.loop import LoopConfig, percentiles, run_loop
from jointlab.hw.runner import run_case
from jointlab.hw.safety import SafetyMonitor
from jointlab.signals import Command
from jointlab.trajectories import Hold


def test_in_process_run_is_the_simulation_while_deadlines_hold():
    """Up to the first late, skipped or held cycle the real-time run steps the same plant with the
    same commands as ``simulate``: bit-identical rows. (This VM is shared: a stall of a few ms
    can come at any time; after it the joint has run on a held command, as a real one would.)
    """
    exp = experiments.get("hyd-step")
    prm = exp.resolve({"step_at_s": 0.02})  # the step in cycle 20: stalls come every ~0.1 s
    sim = simulate_case(exp.build(prm)[0])
    best = 0
    for _ in range(5):
        case = exp.build(prm)[0]
        res = run_case(case, InProcessDriver(case.plant), 0.3)
        lg = res.log
        # every cycle so far ran, got a measurement, and it was of plant step k (a read late
        # by over half a period sees the plant one step on)
        k = np.arange(len(lg))
        ok = (np.abs(lg["t"] - k * 1e-3) < 1e-12) & (lg["fresh"] == 1) & \
            (np.abs(lg["meas_time_s"] - k * 1e-3) < 1e-9)
        n = len(lg) if ok.all() else int(np.argmin(ok))
        for col in ("theta", "theta_dot", "tau", "u", "tau_des"):
            np.testing.assert_array_equal(lg[col][:n], sim[col][:n], err_msg=col)
        best = max(best, n)
        if best >= 120:  # 100 cycles past the step, most of its rise
            return
    pytest.skip(f"machine overloaded: at most {best} cycles before the first stall")


class Slow:
    """Sleeps 3.5 ms in cycle 50: one overrun, three deadlines skipped."""

    def __init__(self) -> None:
        self.k = 0

    def reset(self) -> None:
        self.k = 0

    def step(self, meas, ref) -> Command:
        self.k += 1
        if self.k == 51:
            time.sleep(0.0035)
        return Command(0.0, 0.0)


def test_overruns_are_counted_and_missed_deadlines_skipped():
    case = hyd_step()[2][0]
    drv = InProcessDriver(case.plant)
    res = run_loop(drv, SafetyMonitor(Slow(), drv), Hold(0.5), 0.2, case.x0)
    if res.stopped and timing_stop(res.reason) and res.skipped > 3 + 0.01 * 200:
        # this machine's stalls (beyond the controller's one) stopped it before the end
        pytest.skip(f"machine overloaded: {res.skipped} cycles skipped, stop: {res.reason!r}")
    assert res.overruns >= 1 and res.skipped >= 3
    assert res.cycles + res.skipped == 200
    assert np.diff(res.log["t"]).max() >= 0.004 - 1e-9
    assert res.compute["max_s"] >= 0.0035 and res.lateness["p50_s"] < 0.001
    assert not res.stopped  # the driver holds the command; the physics kept going


def test_gc_and_switch_interval_restored_even_after_an_exception():
    class Boom:
        def reset(self):
            pass

        def step(self, meas, ref):
            raise ZeroDivisionError("bad law")

    case = hyd_step()[2][0]
    drv = InProcessDriver(case.plant)
    si = sys.getswitchinterval()
    assert gc.isenabled()
    res = run_loop(drv, SafetyMonitor(Boom(), drv), Hold(0.5), 0.2, case.x0)
    assert gc.isenabled() and sys.getswitchinterval() == si
    assert res.stopped and "ZeroDivisionError: bad law" in res.reason
    assert res.stopped_at_s == 0.0 and drv.joint_stopped()
    assert res.cycles <= 0.05 / 1e-3 + 2  # ended shortly after the stop


def test_exception_in_the_driver_stops_the_joint():
    case = hyd_step()[2][0]
    drv = InProcessDriver(case.plant)
    orig = drv.read
    calls = [0]

    def read(wait_s=0.0):
        calls[0] += 1
        if calls[0] == 30:
            raise OSError("bus error")
        return orig(wait_s)

    drv.read = read
    res = run_loop(drv, SafetyMonitor(case.controller, drv), case.reference, 0.2, case.x0)
    assert res.stopped and "exception in the loop: OSError: bus error" in res.reason
    stopped = np.nonzero(res.log["stopped"] == 1)[0]
    assert stopped[0] == 29  # the cycle of the 30th read, whatever cycles were skipped


def test_percentiles_and_config_errors():
    p = percentiles(np.arange(1001) * 1e-6)
    assert p["p50_s"] == pytest.approx(500e-6) and p["max_s"] == pytest.approx(1e-3)
    assert p["p999_s"] == pytest.approx(999e-6)
    assert math.isnan(percentiles(np.array([]))["p50_s"])
    with pytest.raises(JointlabError, match="spin_s"):
        LoopConfig(period_s=1e-3, spin_s=2e-3)
    case = hyd_step()[2][0]
    drv = InProcessDriver(case.plant)
    with pytest.raises(JointlabError, match="duration"):
        run_loop(drv, SafetyMonitor(case.controller, drv), Hold(), 0.0)


def test_cli_run_inproc_json(tmp_path, capsys):
    rc = main(["run", "hyd-step", "--robot", "inproc://", "--duration", "0.3", "--json",
               "--clock", "lockstep", "--out", str(tmp_path)])  # (the CLI, not the timing)
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["cycles"] + out["skipped_cycles"] == 300
    for k in ("p50_s", "p99_s", "p999_s", "max_s"):
        assert out["lateness"][k] >= 0 and out["compute"][k] > 0
    assert (tmp_path / "hyd-step_up.mcap").exists() and out["log"]["rows_dropped"] == 0


@pytest.mark.parametrize("argv, msg", [
    (["run", "hyd-step", "--robot", "tcp://x:1"], "udp://HOST:PORT"),
    (["run", "hyd-step", "--robot", "inproc://", "--key-file", "k"], "udp://"),
    (["run", "hyd-step", "--robot", "inproc://", "--duration", "-1"], "duration"),
    (["serve-sim", "--plant", "hydraulic-paper", "--host", "0.0.0.0"], "--key-file"),
    (["serve-sim", "--plant", "no-such-plant", "--port", "0"], "unknown plant"),
    (["log", "export", "missing.mcap", "--csv", "x.csv"], "does not exist"),
])
def test_cli_errors_are_one_line_exit_2(argv, msg, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("jointlab: error:") and msg in err and "\n" not in err


def test_next_cycle_by_hand():
    from jointlab.hw.loop import next_cycle

    assert next_cycle(0, 0.5e-3, 0.0, 1e-3, 10) == (1, 0, 0)  # on time
    assert next_cycle(0, 3.5e-3, 0.0, 1e-3, 10) == (4, 1, 3)  # deadlines 1, 2, 3 passed
    assert next_cycle(0, 1.0e-3, 0.0, 1e-3, 10) == (1, 0, 0)  # exactly on the next deadline
    assert next_cycle(8, 20e-3, 0.0, 1e-3, 10) == (20, 1, 1)  # only cycle 9 was left
