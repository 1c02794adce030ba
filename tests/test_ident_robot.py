"""identify on robot logs: MCAP input, fresh samples with gaps, the valve-ratio rule, and a
robot-path ident-valve run (UDP against serve-sim) against the same run in simulation."""

from __future__ import annotations

import dataclasses
import json
import subprocess

import numpy as np
import pytest
from test_hw_util import cli, start_server, stop_server

from jointlab.cli import main
from jointlab.errors import JointlabError
from jointlab.experiments import run_experiment
from jointlab.ident.logs import load_log
from jointlab.ident.structured import fit_structured
from jointlab.log import Log
from jointlab.log.mcap import read_mcap

# no noise at all: the plant's own noise off and ideal sensors (the server too, below)
NOISE_FREE = {"tau_noise_nm": 0.0, "theta_noise_rad": 0.0, "sensing": "ideal"}
COMPARED = ("inertia_kgm2", "gravity_stiffness_nm_per_rad", "d1_per_s", "d2_per_s",
            "a2d3_nm_per_rad", "ak_nm_per_s")


@pytest.fixture(scope="module")
def sim_log():
    return run_experiment("ident-valve", {"duration_s": 4, **NOISE_FREE}).logs["valve"]


def _robot_style(lg: Log, skip: np.ndarray, stale: np.ndarray) -> Log:
    """The sim log as the robot loop writes it: rows ``skip`` never ran (skipped cycles),
    rows ``stale`` are followed by a cycle without a new measurement."""
    n = len(lg)
    cols = {c: np.asarray(lg[c], dtype=float) for c in ("t", "theta", "theta_dot", "tau",
                                                         "tau_des", "u")}
    cols["meas_time_s"] = cols["t"].copy()
    cols["fresh"] = np.ones(n)
    cols["stopped"] = np.zeros(n)
    keep = np.setdiff1d(np.arange(n), skip)
    order = np.sort(np.concatenate([keep, np.intersect1d(stale, keep)]))
    out = {c: v[order] for c, v in cols.items()}
    dup = np.flatnonzero(np.diff(order) == 0) + 1
    out["fresh"][dup] = 0.0  # the repeated row: same measurement, fresh 0
    out["t"] = np.arange(order.size) * 1e-3  # loop time: one row per executed cycle
    # a first cycle without a measurement, as an old robot run logged it
    first = {c: np.r_[np.nan if c in ("theta", "theta_dot", "tau", "meas_time_s") else 0.0,
                      v] for c, v in out.items()}
    first["t"] = np.arange(order.size + 1) * 1e-3
    return Log(first, dict(lg.meta))


def test_gapped_robot_log_fits_like_the_gap_free_one(sim_log):
    rng = np.random.default_rng(1)
    n = len(sim_log)
    skip = np.unique(rng.integers(10, n - 10, 60))
    skip = np.unique(np.concatenate([skip, skip + 1, np.arange(2000, 2008)]))  # gaps to 8 ms
    stale = np.unique(rng.integers(10, n - 10, 40))
    rob = load_log(_robot_style(sim_log, skip, stale))
    d = rob.dropped
    assert d["rows_before_first_measurement"] == 1
    assert d["missing_samples"] == skip.size and d["samples"] == n - skip.size
    assert d["stale_rows"] == np.setdiff1d(stale, skip).size and d["gaps"] > 50
    assert not rob.uniform and rob.steps.max() >= 8
    ref = fit_structured(load_log(sim_log))
    m = fit_structured(rob)
    for k in COMPARED:  # noise-free: the same joint, fewer transitions
        assert m.params[k] == pytest.approx(ref.params[k], rel=1e-3), k
    # the free run carries the state across the gaps with the held command (here the
    # skipped rows' own commands were applied, so not exactly); treating the samples as
    # consecutive instead loses the time of the gaps
    fp = m.fit_percent(rob)
    naive = m.fit_percent(dataclasses.replace(rob, steps=None))
    assert min(fp.values()) > 95
    assert fp["theta"] > naive["theta"] + 5
    with pytest.raises(JointlabError, match="gap-free"):
        rob.require_uniform("K_od from a drop")


def test_missing_valve_ratio_is_an_error_not_a_silent_one(sim_log, tmp_path, capsys):
    lg = Log({c: np.asarray(sim_log[c]) for c in ("t", "theta", "theta_dot", "tau", "u")})
    path = lg.to_csv(tmp_path / "no_meta.csv")
    assert main(["identify", str(path)]) == 2
    err = capsys.readouterr().err
    assert "valve_ratio" in err and "--valve-ratio" in err and err.count("\n") == 1
    vr = sim_log.meta["valve_ratio"]
    assert main(["identify", str(path), "--json", "--valve-ratio", str(vr)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["B"][2] == pytest.approx(0.000198226, rel=0.01)
    assert d["data"]["uniform"] is True


#: the monitor's stops that a stall of the machine running client and server causes
STALL_STOPS = ("sensor time jumped", "round trip", "watchdog:")


def test_robot_path_ident_valve_identifies_within_3pct_of_simulation(sim_log, tmp_path,
                                                                     capsys):
    """The robot path's logic (arming, the first command, what the log holds, the fit): on
    the lockstep clock, which a busy machine slows and never breaks (issue 23 item 6; on the
    real-time clock the joint's own watchdog stopped it once with two suites' load)."""
    for attempt in range(2):
        proc, port = start_server("hydraulic-paper", sensing="ideal", clock="lockstep")
        try:
            r = subprocess.run(cli("run", "ident-valve", "--robot",
                                   f"udp://127.0.0.1:{port}", "--duration", "4", "--out",
                                   str(tmp_path), "--json"),
                               capture_output=True, text=True, timeout=60)
        finally:
            stop_server(proc)
        # a stall of this shared machine (the monitor stops the loop on its timing checks,
        # as it must) gets one more attempt; any other stop fails at once
        if r.returncode == 0 or not any(w in r.stderr for w in STALL_STOPS) or attempt:
            break
    assert r.returncode == 0, r.stderr
    mcap = tmp_path / "ident-valve_valve.mcap"
    raw, _ = read_mcap(mcap)
    assert np.isfinite(raw["theta"][0])  # the first cycle has its measurement
    # armed without a centred-valve gap: the reset joint waited at its start for the first
    # command, which drove its first period; the log has what the joint applied
    fresh = np.flatnonzero(raw["fresh"] == 1)
    assert raw["meas_time_s"][0] == 0.0 < raw["meas_time_s"][fresh[1]]
    # (until the joint's first period every command sent is the first one, re-sent)
    assert raw["u_applied"][fresh[1]] == raw["u"][0] != 0.0
    assert np.all(np.diff(raw["meas_time_s"][fresh]) > 0)  # no repeat counts as fresh
    applied = raw["u_applied"][fresh[1:]]
    assert np.all(np.isfinite(applied)) and not np.any(applied == 0.0)
    assert raw.meta["valve_ratio"] == pytest.approx(sim_log.meta["valve_ratio"])
    assert main(["identify", str(mcap), "--json"]) == 0
    rob = json.loads(capsys.readouterr().out)
    assert rob["data"]["rows_before_first_measurement"] == 0
    assert {"stale_rows", "gaps", "missing_samples", "transitions_fitted"} <= set(rob["data"])
    assert rob["data"]["command_source"].startswith("u_applied")
    sim = fit_structured(load_log(sim_log).split(0.75)[0])
    for k in COMPARED:
        assert rob["params"][k] == pytest.approx(sim.params[k], rel=0.03), k


def test_the_applied_command_is_what_the_fit_uses(sim_log):
    """A robot log whose sent command u is not what the joint applied (a command late on the
    wire: the joint held the previous one, in 5 % of the periods) fits as the true record on
    u_applied, the joint's own report, and off on u alone."""
    n = len(sim_log)
    rob = _robot_style(sim_log, np.array([], dtype=int), np.array([], dtype=int))
    cols = {c: np.asarray(rob[c], dtype=float).copy() for c in rob.names}
    applied = cols["u"][1:].copy()  # what drove the joint (the first row: the old-style one)
    late = np.unique(np.random.default_rng(3).integers(2, n - 1, n // 20))
    cols["u"][1:][late] = applied[late + 1]  # the log's u: the command sent, not yet applied
    cols["u_applied"] = np.r_[np.nan, np.nan, applied[:-1]]  # reported with the next sample
    ref = fit_structured(load_log(sim_log))
    with_applied = load_log(Log(cols, dict(rob.meta)))
    assert with_applied.dropped["command_source"].startswith("u_applied")
    m = fit_structured(with_applied)
    blind = fit_structured(load_log(Log({c: v for c, v in cols.items() if c != "u_applied"},
                                        dict(rob.meta))))
    for k in COMPARED:
        assert m.params[k] == pytest.approx(ref.params[k], rel=1e-9), k
    assert max(abs(blind.params[k] / ref.params[k] - 1) for k in COMPARED) > 1e-3
