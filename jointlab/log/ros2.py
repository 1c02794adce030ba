"""ROS 2 messages for the joint's signals: one layout, written to MCAP logs and served live.

A control cycle is one row of floats (``FIELDS`` for one joint; see ``Layout`` for N). It is
sent as two ROS 2 messages (``ros2msg`` schemas, CDR-encoded by ``mcap-ros2-support``):

- ``/joint_states``, ``sensor_msgs/msg/JointState``: ``name`` (the joints), ``position``
  [rad], ``velocity`` [rad/s], ``effort`` [N m] per joint: what Foxglove, rosbags and ROS 2
  tools read with no set-up;
- ``/jointlab/cycle``, ``jointlab_msgs/msg/Cycle``: the rest of the row (commands,
  references, the loop's lateness and compute time, fresh / stopped flags, the sensor
  time), per-joint values as arrays in the order of ``name``;

and text events (a stop's reason) on ``/jointlab/events`` as ``rcl_interfaces/msg/Log``
(Foxglove's Log panel shows them). Both messages of a row carry the same header stamp: the
run's start (Unix time [ns]) plus the row's loop time ``t`` [s].
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from jointlab.errors import JointlabError
from jointlab.log import UNITS

#: one joint's row, in this order (SI units; fresh/stopped are 0 or 1; meas_time_s is the
#: sensor time of the measurement, from the driver, NaN where it gives none; u is the command
#: this cycle sent, u_applied the one the joint applied over the period that ended at the
#: row's measurement, as the driver reports it: ``Driver.held_command``, on UDP the joint's
#: own echo in its measurement)
FIELDS = ("t", "theta", "theta_dot", "tau", "tau_des", "u", "theta_ref", "theta_dot_ref",
          "tau_ff", "lateness_s", "compute_s", "fresh", "stopped", "meas_time_s", "u_applied")
#: fields with one value per joint (the others: one per cycle)
PER_JOINT = ("theta", "theta_dot", "tau", "tau_des", "u", "theta_ref", "theta_dot_ref",
             "tau_ff", "u_applied")
#: JointState's arrays and the fields they carry
JOINT_STATE = (("position", "theta"), ("velocity", "theta_dot"), ("effort", "tau"))
FLAGS = ("fresh", "stopped")
HW_UNITS = {**UNITS, "lateness_s": "s", "compute_s": "s", "fresh": "0/1", "stopped": "0/1",
            "meas_time_s": "s", "u_applied": UNITS["u"]}

JOINT_STATE_TOPIC = "/joint_states"
CYCLE_TOPIC = "/jointlab/cycle"
EVENT_TOPIC = "/jointlab/events"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
CYCLE_TYPE = "jointlab_msgs/msg/Cycle"
EVENT_TYPE = "rcl_interfaces/msg/Log"
#: rcl_interfaces/msg/Log levels
INFO, WARN = 20, 30

_SEP = "=" * 80 + "\n"
_HEADER = ("MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n" + _SEP
           + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
#: message definitions (ROS 2 concatenated .msg text, dependencies after the type)
MSGDEFS = {
    JOINT_STATE_TYPE: ("std_msgs/Header header\nstring[] name\nfloat64[] position\n"
                       "float64[] velocity\nfloat64[] effort\n" + _SEP + _HEADER),
    CYCLE_TYPE: ("# one cycle of the jointlab control loop (SI units)\n"
                 "std_msgs/Header header\n"
                 "float64 t  # loop time of the cycle [s]\n"
                 "string[] name  # the joints, in the order of every array below\n"
                 "float64[] tau_des  # torque command [N m]\n"
                 "float64[] u  # actuator command [valve units or A]\n"
                 "float64[] theta_ref  # [rad]\n"
                 "float64[] theta_dot_ref  # [rad/s]\n"
                 "float64[] tau_ff  # torque feed-forward [N m]\n"
                 "float64 lateness_s  # wake-up minus deadline [s]\n"
                 "float64 compute_s  # controller compute time [s]\n"
                 "bool fresh  # a new measurement this cycle\n"
                 "bool stopped  # the joint is in its safe stop\n"
                 "float64 meas_time_s  # the joint's sensor time [s] (NaN: none)\n"
                 "float64[] u_applied  # the command the joint applied [valve units or A]\n"
                 + _SEP + _HEADER),
    EVENT_TYPE: ("builtin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\n"
                 "string file\nstring function\nuint32 line\n" + _SEP
                 + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"),
}
TOPICS = ((JOINT_STATE_TOPIC, JOINT_STATE_TYPE), (CYCLE_TOPIC, CYCLE_TYPE),
          (EVENT_TOPIC, EVENT_TYPE))


def encoders() -> dict[str, Callable[[dict], bytes]]:
    """CDR encoders of the three message types (``mcap_ros2``), by type name."""
    from mcap_ros2._dynamic import serialize_dynamic

    return {t: serialize_dynamic(t, d)[t] for t, d in MSGDEFS.items()}


def decoders() -> dict[str, Callable[[bytes], object]]:
    """CDR decoders of the three message types (``mcap_ros2``), by type name."""
    from mcap_ros2._dynamic import generate_dynamic

    return {t: generate_dynamic(t, d)[t] for t, d in MSGDEFS.items()}


def stamp(ns: int) -> dict:
    """A builtin_interfaces/Time from Unix time [ns]."""
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def stamp_ns(ros_time) -> int:
    """Unix time [ns] of a decoded builtin_interfaces/Time."""
    return int(ros_time.sec) * 1_000_000_000 + int(ros_time.nanosec)


def joint_names(plant) -> tuple[str, ...]:
    """The joints a plant drives: its ``joint_names`` (a limb's, or the joint a registered
    plant is: ``hip_pitch``, ``ArmL5_Elb1``), else its name."""
    names = getattr(plant, "joint_names", None)
    return tuple(names) if names else (str(plant.name),)


@dataclass(frozen=True)
class Layout:
    """Where each field of each joint sits in a row (a flat tuple of floats).

    A row is ``FIELDS`` in order, each ``PER_JOINT`` field repeated once per joint; for one
    joint that is ``FIELDS`` itself. ``columns`` names them: the field for one joint,
    ``field.joint`` for several (e.g. ``theta.knee``).
    """

    joints: tuple[str, ...]
    columns: tuple[str, ...] = field(init=False)
    index: dict[str, tuple[int, ...]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.joints or len(set(self.joints)) != len(self.joints) \
                or not all(isinstance(j, str) and j for j in self.joints):
            raise JointlabError(f"joints={self.joints!r}: expected distinct non-empty names")
        cols: list[str] = []
        index: dict[str, tuple[int, ...]] = {}
        for f in FIELDS:
            n = len(self.joints) if f in PER_JOINT else 1
            index[f] = tuple(range(len(cols), len(cols) + n))
            if f in PER_JOINT and len(self.joints) > 1:
                cols += [f"{f}.{j}" for j in self.joints]
            else:
                cols.append(f)
        object.__setattr__(self, "columns", tuple(cols))
        object.__setattr__(self, "index", index)

    def unit(self, column: str) -> str:
        """A column's unit (its field's)."""
        return HW_UNITS.get(column.split(".", 1)[0], "")

    def messages(self, row: Sequence[float], start_ns: int) -> tuple[int, dict, dict]:
        """(stamp [ns], JointState, Cycle) of one row; ``start_ns``: the run's start [ns]."""
        ix = self.index
        ns = start_ns + round(row[0] * 1e9)
        hdr = {"stamp": stamp(ns), "frame_id": ""}
        names = list(self.joints)
        js: dict = {"header": hdr, "name": names}
        for key, f in JOINT_STATE:
            js[key] = [float(row[i]) for i in ix[f]]
        cyc: dict = {"header": hdr, "name": names, "t": float(row[0])}
        for f in FIELDS[1:]:
            if f in PER_JOINT:
                if f not in ("theta", "theta_dot", "tau"):
                    cyc[f] = [float(row[i]) for i in ix[f]]
            elif f in FLAGS:
                cyc[f] = bool(row[ix[f][0]] == 1.0)
            else:
                cyc[f] = float(row[ix[f][0]])
        return ns, js, cyc

    def row(self, js, cyc) -> list[float]:
        """The row back from a decoded JointState and Cycle (the inverse of ``messages``)."""
        out = [math.nan] * len(self.columns)
        ix = self.index
        src = {f: getattr(js, key) for key, f in JOINT_STATE}
        for f in FIELDS:
            if f in src:
                vals = src[f]
            elif f in PER_JOINT:
                vals = getattr(cyc, f)
            else:
                vals = [float(getattr(cyc, f))]
            if len(vals) != len(ix[f]):
                raise JointlabError(f"{f}: {len(vals)} values for {len(ix[f])} joints")
            for i, v in zip(ix[f], vals, strict=True):
                out[i] = float(v)
        return out


def event(t: float, text: str, start_ns: int, level: int = INFO) -> tuple[int, dict]:
    """(stamp [ns], rcl_interfaces/msg/Log) of a text event at loop time t [s]."""
    ns = start_ns + round(t * 1e9)
    return ns, {"stamp": stamp(ns), "level": level, "name": "jointlab", "msg": text,
                "file": "", "function": "", "line": 0}
