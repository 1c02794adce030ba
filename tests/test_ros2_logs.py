"""Run logs as ROS 2 data: rosbags reads a robot run's MCAP (JointState + the diagnostics
channel + events) and its values are the run's log; N joints carry arrays; the legacy JSON
logs still read."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from test_hw_util import hyd_step

from jointlab.errors import JointlabError
from jointlab.hw.driver import InProcessDriver
from jointlab.hw.runner import run_case
from jointlab.log.mcap import McapLogWriter, read_mcap
from jointlab.log.ros2 import (
    CYCLE_TOPIC,
    CYCLE_TYPE,
    EVENT_TOPIC,
    FIELDS,
    JOINT_STATE_TOPIC,
    JOINT_STATE_TYPE,
    PER_JOINT,
    Layout,
    stamp_ns,
)

rosbags = pytest.importorskip("rosbags.highlevel")


def _read_rosbags(path: Path) -> dict[str, list]:
    """Every message of the file, decoded by rosbags (types from the file's own schemas)."""
    out: dict[str, list] = {}
    with rosbags.AnyReader([path]) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        assert types[JOINT_STATE_TOPIC] == JOINT_STATE_TYPE
        assert types[CYCLE_TOPIC] == CYCLE_TYPE
        for c, t_ns, raw in r.messages():
            out.setdefault(c.topic, []).append((t_ns, r.deserialize(raw, c.msgtype)))
    return out


def test_a_robot_runs_log_reads_with_rosbags_and_equals_the_run(tmp_path):
    _, _, cases = hyd_step()
    case = cases[0]
    path = tmp_path / "run.mcap"
    res = run_case(case, InProcessDriver(case.plant, case.disturbance), 0.4, mcap_path=path)
    lg = res.log
    assert len(lg) > 50  # (cycles skipped under load are not rows; a stop changes nothing here)
    msgs = _read_rosbags(path)
    js = [m for _, m in msgs[JOINT_STATE_TOPIC]]
    cyc = [m for _, m in msgs[CYCLE_TOPIC]]
    assert len(js) == len(cyc) == len(lg)
    assert all(list(m.name) == ["hip_pitch"] for m in js)  # the joint, not the plant
    for key, col in (("position", "theta"), ("velocity", "theta_dot"), ("effort", "tau")):
        np.testing.assert_array_equal([getattr(m, key)[0] for m in js], lg[col])
    for f in ("tau_des", "u", "theta_ref"):
        np.testing.assert_array_equal([getattr(m, f)[0] for m in cyc], lg[f])
    np.testing.assert_array_equal([m.t for m in cyc], lg["t"])
    np.testing.assert_array_equal([m.lateness_s for m in cyc], lg["lateness_s"])
    assert [float(m.fresh) for m in cyc] == lg["fresh"].tolist()
    # header stamps: the run's start plus the loop time, on both channels, = the log time
    start = read_mcap(path)[0].meta["start_time_ns"]
    stamps = np.array([stamp_ns(m.header.stamp) for m in js])
    np.testing.assert_array_equal(stamps - start, np.round(lg["t"] * 1e9).astype(np.int64))
    assert [t for t, _ in msgs[JOINT_STATE_TOPIC]] == stamps.tolist()
    assert [stamp_ns(m.header.stamp) for m in cyc] == stamps.tolist()
    # the project's own reader gives the same log
    back, info = read_mcap(path)
    assert info["complete"] and back.names == list(FIELDS)
    for c in FIELDS:
        np.testing.assert_array_equal(back[c], lg[c])


def test_n_joints_are_arrays_and_stop_events_are_ros_logs(tmp_path):
    joints = ("hip", "knee", "ankle")
    lay = Layout(joints)
    assert len(lay.columns) == len(FIELDS) + len(PER_JOINT) * 2 and "theta.knee" in lay.columns
    w = McapLogWriter(tmp_path / "limb.mcap", {"case": "x"}, joints=joints, flush_s=0.05)
    rows = []
    for k in range(100):
        r = [math.nan] * len(lay.columns)
        for f in FIELDS:
            for j, i in enumerate(lay.index[f]):
                r[i] = k * 1e-3 if f == "t" else (1.0 if f == "fresh" else
                                                  0.0 if f == "stopped" else
                                                  10 * j + k + 0.25 * FIELDS.index(f))
        rows.append(tuple(r))
        w.push(tuple(r))
    w.event(0.05, "stop: torque limit on knee")
    assert w.close()["rows_written"] == 100
    msgs = _read_rosbags(tmp_path / "limb.mcap")
    js = [m for _, m in msgs[JOINT_STATE_TOPIC]]
    assert list(js[7].name) == list(joints)
    np.testing.assert_array_equal(js[7].position, [rows[7][i] for i in lay.index["theta"]])
    cyc = msgs[CYCLE_TOPIC][7][1]
    np.testing.assert_array_equal(cyc.tau_ff, [rows[7][i] for i in lay.index["tau_ff"]])
    (_, ev), = msgs[EVENT_TOPIC]
    assert ev.msg == "stop: torque limit on knee" and ev.level == 30
    back, info = read_mcap(tmp_path / "limb.mcap")
    assert back.names == list(lay.columns)
    np.testing.assert_array_equal(back["theta_ref.ankle"], [r[lay.index["theta_ref"][2]]
                                                            for r in rows])
    assert back.meta["units"]["theta_dot.hip"] == "rad/s"
    assert info["events"] == [{"t": 0.05, "text": "stop: torque limit on knee"}]


def test_bad_joint_names_are_refused():
    for bad in ((), ("a", "a"), ("",)):
        with pytest.raises(JointlabError, match="joints"):
            Layout(bad)


def test_a_legacy_json_log_still_reads(tmp_path):
    """Logs written before the ROS 2 form (JSON on /joint/cycle) read as before."""
    from mcap.writer import Writer

    path = tmp_path / "old.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="jointlab")
        props = {c: {"type": ["number", "null"]} for c in FIELDS}
        sid = w.register_schema("jointlab.Cycle", "jsonschema",
                                json.dumps({"type": "object", "properties": props}).encode())
        ch = w.register_channel("/joint/cycle", "json", sid)
        for k in range(20):
            rec = {c: float(k) for c in FIELDS}
            rec["u"] = None
            w.add_message(ch, k, json.dumps(rec).encode(), k)
        w.finish()
    lg, info = read_mcap(path)
    assert info["complete"] and len(lg) == 20 and lg.names == list(FIELDS)
    assert lg["theta"][5] == 5.0 and np.isnan(lg["u"]).all()
