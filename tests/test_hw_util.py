"""Helpers for the hardware tests: a serve-sim process, the hyd-step setup (no tests here)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from jointlab import experiments

STEP_KEYS = ("t90_s", "settling_time_s", "overshoot", "steady_error_rad")


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "jointlab.cli", *args]


#: ``run_case(..., realtime=LOCKSTEP)``: the loop on the lockstep clock
LOCKSTEP = {"lockstep": True}


def start_server(plant: str = "hydraulic-paper", key_file=None,
                 watchdog_ms: float | None = None, port: int = 0,
                 sensing: str | None = None, clock: str | None = None
                 ) -> tuple[subprocess.Popen, int]:
    """A ``jointlab serve-sim`` process on loopback (``port`` 0: a free one); returns
    (process, port). clock: ``lockstep`` for tests of the robot path's logic (a busy machine
    slows them, never breaks them), ``realtime`` (the default) for timing."""
    args = ["serve-sim", "--plant", plant, "--port", str(port)]
    if clock is not None:
        args += ["--clock", clock]
    if sensing is not None:
        args += ["--sensing", sensing]
    if watchdog_ms is not None:
        args += ["--watchdog-ms", str(watchdog_ms)]
    if key_file is not None:
        args += ["--key-file", str(key_file)]
    proc = subprocess.Popen(cli(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    line = proc.stdout.readline()
    if not line.startswith("listening udp://"):
        proc.kill()
        raise RuntimeError(f"serve-sim did not start: {line!r} {proc.stderr.read()!r}")
    port = int(line.split()[1].rsplit(":", 1)[1])
    return proc, port


#: how the safety monitor's stop reasons begin when the machine, not the joint, was late:
#: on the real-time clock these measure the machine (the lockstep tests cover the logic)
TIMING_STOPS = ("watchdog", "sensor time jumped", "round trip", "the joint reports its safe "
                "stop")


def timing_stop(reason: str | None) -> bool:
    """Whether a stop reason is one of the machine's timing (``TIMING_STOPS``)."""
    return bool(reason) and str(reason).startswith(TIMING_STOPS)


def watchdog_gap(reason: str) -> tuple[float, int]:
    """(time [ms], cycles) without a measurement that the loop's watchdog reported in its
    stop reason ("watchdog: no measurement for 22.0 ms (21 cycles without one; ...)"). It
    trips after more than 20 cycles without one, or 21.5 periods of time; its time runs from
    the last fresh measurement's read, and a stalled loop skips cycles, so either can be the
    one that fired."""
    gap = float(reason.split("no measurement for ")[1].split(" ms")[0])
    cycles = int(reason.split(" ms (")[1].split(" cycle")[0])
    return gap, cycles


def stop_server(proc: subprocess.Popen) -> dict:
    """SIGTERM the server; its final stats line as a dict."""
    proc.terminate()
    out, _ = proc.communicate(timeout=10)
    return json.loads(out.strip().splitlines()[-1])


def hyd_step():
    """(experiment, params, cases) of hyd-step with its defaults."""
    b = experiments.build_cases("hyd-step")
    return b.experiment, b.params, b.cases


def close_enough(name: str, ours: float, sim: float) -> bool:
    """Within 5 % of the simulation; metrics that are ~0 in simulation (overshoot 2e-4,
    steady error 5e-16 rad) get an absolute floor of 0.1 % of the 0.1 rad step."""
    floor = {"overshoot": 1e-3, "steady_error_rad": 1e-4}.get(name.rsplit("_up")[0]
                                                              .rsplit("_down")[0], 0.0)
    return abs(ours - sim) <= 0.05 * abs(sim) + floor
