"""Real-time settings of the loop's thread: applied for the run and undone after it, refusals
as one-line errors that say what to change (and undo what was already set)."""

from __future__ import annotations

import errno
import os
import sys

import pytest
from test_hw_util import hyd_step

from jointlab.cli import main
from jointlab.errors import JointlabError
from jointlab.hw import realtime
from jointlab.hw.driver import InProcessDriver
from jointlab.hw.loop import LoopConfig, run_loop
from jointlab.hw.safety import SafetyMonitor
from jointlab.trajectories import Hold

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux scheduling")


def _fifo_allowed() -> bool:
    old = os.sched_getparam(0).sched_priority, os.sched_getscheduler(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        return False
    os.sched_setscheduler(0, old[1], os.sched_param(old[0]))
    return True


@pytest.mark.parametrize("prio, cpus, words", [
    (100, (), "rt_priority=100 out of range: an integer in [1, 99]"),
    (-1, (), "rt_priority=-1"),
    (True, (), "rt_priority=True"),
    (2.5, (), "rt_priority=2.5"),
    (0, (os.cpu_count(),), f"cpu={os.cpu_count()} out of range"),
    (0, (-1,), "cpu=-1"),
])
def test_bad_settings_name_the_setting_and_its_range(prio, cpus, words):
    with pytest.raises(JointlabError) as e:
        LoopConfig(rt_priority=prio, cpus=cpus)
    assert words in str(e.value)


@linux
def test_the_loop_runs_with_them_and_puts_everything_back():
    before = realtime.state()
    case = hyd_step()[2][0]
    drv = InProcessDriver(case.plant)
    prio = 10 if _fifo_allowed() else 0
    cfg = LoopConfig(rt_priority=prio, cpus=(0,), lock_memory=False)
    res = run_loop(drv, SafetyMonitor(case.controller, drv), Hold(0.5), 0.05, case.x0, cfg)
    assert res.realtime["cpus"] == [0]
    assert res.realtime["policy"] == ("SCHED_FIFO" if prio else before["policy"])
    assert res.realtime["priority"] == prio
    assert res.summary()["realtime"] == res.realtime and not res.stopped
    assert realtime.state() == before


@linux
def test_refused_priority_says_how_and_undoes_the_affinity(monkeypatch):
    before = realtime.state()

    def refuse(*a):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with pytest.raises(JointlabError, match="SCHED_FIFO not permitted.*CAP_SYS_NICE.*rtprio"):
        realtime.apply(5, (0,))
    assert realtime.state() == before  # the pinning done first was undone


@linux
def test_refused_memory_lock_says_how(monkeypatch):
    class Libc:
        def mlockall(self, flags):
            import ctypes
            ctypes.set_errno(errno.ENOMEM)
            return -1

    monkeypatch.setattr(realtime, "_libc", lambda: Libc())
    with pytest.raises(JointlabError, match="mlockall failed .ENOMEM.*ulimit -l"):
        realtime.apply(0, (), lock_memory=True)


@linux
def test_memory_lock_is_released_after_the_run():
    try:
        undo = realtime.apply(0, (), lock_memory=True)
    except JointlabError as e:
        pytest.skip(f"memory locking not allowed here: {e}")
    with open("/proc/self/status") as f:
        locked = [ln for ln in f if ln.startswith("VmLck:")][0]
    undo()
    with open("/proc/self/status") as f:
        after = [ln for ln in f if ln.startswith("VmLck:")][0]
    assert int(locked.split()[1]) > 0 and int(after.split()[1]) == 0


@pytest.mark.parametrize("argv, words", [
    (["run", "hyd-step", "--rt-priority", "20"], "--rt-priority applies to the real-time loop"),
    (["run", "hyd-step", "--cpu", "0"], "--cpu applies"),
    (["run", "hyd-step", "--lock-memory"], "--lock-memory applies"),
    (["run", "hyd-step", "--robot", "inproc://", "--rt-priority", "200"], "[1, 99]"),
    (["run", "hyd-step", "--robot", "inproc://", "--cpu", "999"], "out of range"),
    (["run", "hyd-step", "--robot", "inproc://", "--cpu", "-1"], "cpu=-1 out of range"),
])
def test_cli_mistakes_are_one_line(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("jointlab: error:") and words in err and "\n" not in err
    assert not list(tmp_path.iterdir())  # refused before anything ran
