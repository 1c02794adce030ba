"""The CiA 402 drive profile, independent of the transport (CANopen here; EtherCAT CoE alike).

What a CiA 402 drive is, as objects and a state machine, written once:

* ``OD``: the objects jointlab uses (index, sub-index, data type), the standard ones of
  CiA 402 / CiA 301;
* ``State``, ``decode_state``: the eight states of the drive's power state machine from its
  statusword (0x6041); ``Controlword``: the commands (0x6040) that move it;
* ``DriveStateMachine``: the device's side (the simulated drive runs it): which controlword
  takes which state where, what it refuses, faults and the quick stop;
* ``enable_sequence`` / ``next_command``: the master's side: the controlword that leads from
  the state the drive reports towards operation enabled (shutdown -> switch on -> enable
  operation), a fault reset only when the caller asks for one;
* ``Units``: the conversions between the drive's integers and SI, declared once: position in
  encoder increments (``increments_per_rev`` a motor revolution, ``gear_ratio`` motor
  revolutions per joint revolution), velocity in increments per second, torque in per-mille
  of the motor's rated torque (0x6076, through the gear), the command (target torque 0x6071)
  in per-mille of ``rated_command`` (command units at 1000 per-mille). Read from the drive's
  object dictionary (``Units.from_od``) or a small joint file (``Units.from_file``).
* ``ObjectAccess``: what the master needs of a transport (read / write one object), so an
  EtherCAT master's CoE mailbox (e.g. ``pysoem``'s ``sdo_read`` / ``sdo_write``) plugs in
  where CANopen's SDO client does here.
"""

from __future__ import annotations

import enum
import json
import math
import struct
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol

from jointlab.errors import JointlabError, check_positive

# -- objects -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Obj:
    """One object: index, sub-index, struct format (little endian) and name."""

    index: int
    sub: int
    fmt: str
    name: str

    @property
    def bits(self) -> int:
        return 8 * struct.calcsize("<" + self.fmt)

    def pack(self, value: int) -> bytes:
        return struct.pack("<" + self.fmt, int(value))

    def unpack(self, data: bytes) -> int:
        return int(struct.unpack("<" + self.fmt, bytes(data))[0])


class OD:
    """The CiA 301 / CiA 402 objects jointlab reads and writes."""

    DEVICE_TYPE = Obj(0x1000, 0, "I", "device type")
    ERROR_REGISTER = Obj(0x1001, 0, "B", "error register")
    COB_ID_SYNC = Obj(0x1005, 0, "I", "COB-ID SYNC")
    CYCLE_PERIOD = Obj(0x1006, 0, "I", "communication cycle period [us]")
    CONSUMER_HEARTBEAT = Obj(0x1016, 1, "I", "consumer heartbeat time (node << 16 | ms)")
    PRODUCER_HEARTBEAT = Obj(0x1017, 0, "H", "producer heartbeat time [ms]")
    VENDOR_ID = Obj(0x1018, 1, "I", "vendor id")
    PRODUCT_CODE = Obj(0x1018, 2, "I", "product code")
    ERROR_CODE = Obj(0x603F, 0, "H", "error code")
    CONTROLWORD = Obj(0x6040, 0, "H", "controlword")
    STATUSWORD = Obj(0x6041, 0, "H", "statusword")
    QUICK_STOP_OPTION = Obj(0x605A, 0, "h", "quick stop option code")
    MODE = Obj(0x6060, 0, "b", "modes of operation")
    MODE_DISPLAY = Obj(0x6061, 0, "b", "modes of operation display")
    POSITION_ACTUAL = Obj(0x6064, 0, "i", "position actual value [inc]")
    VELOCITY_ACTUAL = Obj(0x606C, 0, "i", "velocity actual value [velocity units]")
    TARGET_TORQUE = Obj(0x6071, 0, "h", "target torque [per mille of rated]")
    MAX_TORQUE = Obj(0x6072, 0, "H", "max torque [per mille of rated]")
    RATED_CURRENT = Obj(0x6075, 0, "I", "motor rated current [mA]")
    RATED_TORQUE = Obj(0x6076, 0, "I", "motor rated torque [mN m]")
    TORQUE_ACTUAL = Obj(0x6077, 0, "h", "torque actual value [per mille of rated]")
    ENCODER_INCREMENTS = Obj(0x608F, 1, "I", "position encoder resolution: increments")
    ENCODER_REVS = Obj(0x608F, 2, "I", "position encoder resolution: motor revolutions")
    GEAR_MOTOR_REVS = Obj(0x6091, 1, "I", "gear ratio: motor revolutions")
    GEAR_SHAFT_REVS = Obj(0x6091, 2, "I", "gear ratio: shaft revolutions")
    VELOCITY_FACTOR_NUM = Obj(0x6096, 1, "I", "velocity factor: numerator")
    VELOCITY_FACTOR_DIV = Obj(0x6096, 2, "I", "velocity factor: divisor")
    SUPPORTED_MODES = Obj(0x6502, 0, "I", "supported drive modes")


#: 0x1000 of a CiA 402 servo drive (profile 402, type: servo)
DEVICE_TYPE_402 = 0x00020192
#: 0x6060: cyclic synchronous torque mode
MODE_CST = 10
#: 0x6502 bit of CST
SUPPORTS_CST = 1 << 9

#: the process data: what the drive sends on every SYNC (two TPDOs of <= 8 bytes) and what
#: the master sends every cycle (one RPDO)
TPDO_MAP: tuple[tuple[Obj, ...], ...] = (
    (OD.STATUSWORD, OD.POSITION_ACTUAL, OD.TORQUE_ACTUAL),
    (OD.VELOCITY_ACTUAL,),
)
RPDO_MAP: tuple[tuple[Obj, ...], ...] = ((OD.CONTROLWORD, OD.TARGET_TORQUE),)


def pdo_struct(objs: tuple[Obj, ...]) -> struct.Struct:
    """The little-endian layout of one PDO's mapped objects."""
    s = struct.Struct("<" + "".join(o.fmt for o in objs))
    if s.size > 8:
        raise JointlabError(f"PDO of {s.size} bytes: a CAN PDO holds at most 8")
    return s


def mapping_entry(obj: Obj) -> int:
    """The 32-bit PDO mapping entry (index << 16 | sub << 8 | bits)."""
    return (obj.index << 16) | (obj.sub << 8) | obj.bits


# -- the state machine --------------------------------------------------------------------


class State(enum.Enum):
    """The CiA 402 power state machine's states."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


# (mask, value, state): statusword bits 0-3, 5, 6 (CiA 402 table)
_SW = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)
_SW_OF = {State.NOT_READY_TO_SWITCH_ON: 0x00, State.SWITCH_ON_DISABLED: 0x40,
          State.READY_TO_SWITCH_ON: 0x21, State.SWITCHED_ON: 0x23,
          State.OPERATION_ENABLED: 0x27, State.QUICK_STOP_ACTIVE: 0x07,
          State.FAULT_REACTION_ACTIVE: 0x0F, State.FAULT: 0x08}
#: statusword bits beyond the state
SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11


def decode_state(statusword: int) -> State | None:
    """The state a statusword reports (None: a bit pattern CiA 402 does not define)."""
    for mask, value, state in _SW:
        if statusword & mask == value:
            return state
    return None


def statusword_of(state: State, extra: int = SW_VOLTAGE_ENABLED | SW_REMOTE) -> int:
    """The statusword a drive in ``state`` reports (with the ``extra`` bits; the voltage bit
    only where the power stage is on)."""
    sw = _SW_OF[state] | (extra & ~0x6F)
    if state in (State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED, State.FAULT):
        sw &= ~SW_VOLTAGE_ENABLED
    return sw


class Controlword(enum.IntEnum):
    """The device control commands (controlword bits 0-3, 7)."""

    SHUTDOWN = 0x06
    SWITCH_ON = 0x07
    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    DISABLE_OPERATION = 0x07  # same bits as SWITCH_ON, from operation enabled
    ENABLE_OPERATION = 0x0F
    FAULT_RESET = 0x80


def decode_command(cw: int) -> str:
    """The command a controlword carries: 'fault reset', 'disable voltage', 'quick stop',
    'shutdown', 'switch on', 'enable operation' (CiA 402's decoding, bit 7 first)."""
    if cw & 0x80:
        return "fault reset"
    if not cw & 0x02:
        return "disable voltage"
    if not cw & 0x04:
        return "quick stop"
    if not cw & 0x01:
        return "shutdown"
    if not cw & 0x08:
        return "switch on"
    return "enable operation"


class DriveStateMachine:
    """The drive's side of the CiA 402 state machine (the simulated drive runs it).

    ``command(cw)`` applies a controlword (its transition, or none: a command the state does
    not take is refused and counted in ``refused``); ``fault(code)`` goes through fault
    reaction to FAULT (the power stage off); a fault reset's rising edge (bit 7) in FAULT
    goes to SWITCH_ON_DISABLED. Quick stop: with option code 2 (the default, 0x605A) the
    drive stops its torque and ends in SWITCH_ON_DISABLED, latched: it takes the whole
    enable sequence again; with 5..8 it stays in QUICK_STOP_ACTIVE until enable operation.
    ``torque_enabled`` is True only in OPERATION_ENABLED: in every other state the drive
    applies its safe command.
    """

    def __init__(self, quick_stop_option: int = 2) -> None:
        self.state = State.SWITCH_ON_DISABLED  # after its own initialisation
        self.quick_stop_option = int(quick_stop_option)
        self.refused = 0
        self.transitions = 0
        self._last_cw = 0

    @property
    def statusword(self) -> int:
        return statusword_of(self.state)

    @property
    def torque_enabled(self) -> bool:
        return self.state is State.OPERATION_ENABLED

    def fault(self) -> None:
        """A fault: the drive stops its torque (fault reaction), then FAULT."""
        self._go(State.FAULT)

    def command(self, cw: int) -> State:
        """Apply one controlword; returns the state after it."""
        rising_reset = bool(cw & 0x80) and not self._last_cw & 0x80
        self._last_cw = int(cw)
        cmd = decode_command(cw)
        s = self.state
        nxt: State | None = None
        if s in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            if cmd == "fault reset" and rising_reset and s is State.FAULT:
                nxt = State.SWITCH_ON_DISABLED
            elif cmd == "fault reset":
                return s  # held high: no new edge, nothing to do
        elif cmd == "fault reset":
            return s  # no fault to reset: ignored (CiA 402), not a refusal
        elif cmd == "disable voltage":
            nxt = State.SWITCH_ON_DISABLED if s is not State.SWITCH_ON_DISABLED else s
        elif cmd == "quick stop":
            if s is State.OPERATION_ENABLED:
                nxt = State.QUICK_STOP_ACTIVE if self.quick_stop_option in (5, 6, 7, 8) \
                    else State.SWITCH_ON_DISABLED
            elif s in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON):
                nxt = State.SWITCH_ON_DISABLED
            elif s in (State.SWITCH_ON_DISABLED, State.QUICK_STOP_ACTIVE):
                nxt = s
        elif cmd == "shutdown":
            if s in (State.SWITCH_ON_DISABLED, State.SWITCHED_ON, State.OPERATION_ENABLED,
                     State.READY_TO_SWITCH_ON):
                nxt = State.READY_TO_SWITCH_ON
        elif cmd == "switch on":
            if s in (State.READY_TO_SWITCH_ON, State.OPERATION_ENABLED, State.SWITCHED_ON):
                nxt = State.SWITCHED_ON
        elif cmd == "enable operation":
            if s in (State.SWITCHED_ON, State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
                nxt = State.OPERATION_ENABLED
            elif s is State.READY_TO_SWITCH_ON:
                nxt = State.SWITCHED_ON  # bits 0-3 set: switch on first (transition 3)
        if nxt is None:
            self.refused += 1
            return s
        self._go(nxt)
        return self.state

    def _go(self, state: State) -> None:
        if state is not self.state:
            self.transitions += 1
        self.state = state


def next_command(state: State | None, fault_reset: bool = False) -> int | None:
    """The master's next controlword from ``state`` towards OPERATION_ENABLED (None: there
    already). In FAULT it is a fault reset only if ``fault_reset`` is asked for, else a
    JointlabError: a fault is never cleared behind the operator's back."""
    if state is State.OPERATION_ENABLED:
        return None
    if state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
        if not fault_reset:
            raise JointlabError("the drive is in FAULT: it is reset only on request "
                                "(fault_reset=true in the URL, after finding the cause)")
        return int(Controlword.FAULT_RESET)
    if state in (State.SWITCH_ON_DISABLED, State.QUICK_STOP_ACTIVE):
        return int(Controlword.SHUTDOWN)
    if state is State.READY_TO_SWITCH_ON:
        return int(Controlword.SWITCH_ON)
    if state is State.SWITCHED_ON:
        return int(Controlword.ENABLE_OPERATION)
    raise JointlabError(f"the drive reports {state.value if state else 'an undefined state'}: "
                        f"it cannot be enabled from there")


# -- units -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Units:
    """The drive's integers in SI, declared once.

    increments_per_rev: encoder increments per motor revolution (0x608F 1 / 2);
    gear_ratio: motor revolutions per joint revolution (0x6091 1 / 2);
    rated_torque_nm: the motor's rated torque [N m] (0x6076 / 1000), the torque per-mille's
    reference (the joint's torque is the motor's times gear_ratio);
    rated_command: the command [command units] at 1000 per-mille of target torque (for a
    motor current, its rated current 0x6075 / 1000 [A]); max_per_mille: 0x6072;
    velocity_scale: velocity units per increment/s (the factor group's velocity factor
    0x6096 1 / 2; e.g. 1000: the velocity in milli-increments per second).
    """

    increments_per_rev: float
    gear_ratio: float = 1.0
    rated_torque_nm: float = 1.0
    rated_command: float = 1.0
    max_per_mille: int = 32767
    velocity_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("increments_per_rev", "gear_ratio", "rated_torque_nm", "rated_command",
                     "velocity_scale"):
            check_positive(name, getattr(self, name))
        if not 1 <= int(self.max_per_mille) <= 32767:
            raise JointlabError(f"max_per_mille={self.max_per_mille!r}: allowed [1, 32767]")

    @property
    def rad_per_count(self) -> float:
        """One position increment at the joint [rad]."""
        return 2.0 * math.pi / (self.increments_per_rev * self.gear_ratio)

    @property
    def nm_per_mille(self) -> float:
        """One per-mille of torque at the joint [N m]."""
        return self.rated_torque_nm * self.gear_ratio / 1000.0

    @property
    def command_per_mille(self) -> float:
        """One per-mille of target torque [command units]."""
        return self.rated_command / 1000.0

    # drive -> SI
    def position_rad(self, counts: int) -> float:
        return counts * self.rad_per_count

    def velocity_rad_s(self, counts_s: int) -> float:
        return counts_s * (self.rad_per_count / self.velocity_scale)

    def torque_nm(self, per_mille: int) -> float:
        return per_mille * self.nm_per_mille

    def command(self, per_mille: int) -> float:
        return per_mille * self.command_per_mille

    # SI -> drive (nearest integer; a value outside the type's range is an error)
    def position_counts(self, theta_rad: float) -> int:
        return _to_int("position", theta_rad / self.rad_per_count, -2**31, 2**31 - 1)

    def velocity_counts(self, theta_dot_rad_s: float) -> int:
        return _to_int("velocity", theta_dot_rad_s / (self.rad_per_count / self.velocity_scale),
                       -2**31, 2**31 - 1)

    def torque_per_mille(self, tau_nm: float) -> int:
        return _to_int("torque", tau_nm / self.nm_per_mille, -32768, 32767)

    def command_per_mille_of(self, u: float) -> int:
        """The target torque of command u, saturated to +-max_per_mille (a NaN: error)."""
        if not math.isfinite(u):
            raise JointlabError(f"command u={u!r} is not finite")
        m = int(self.max_per_mille)
        return max(-m, min(m, int(round(u / self.command_per_mille))))

    @classmethod
    def from_od(cls, access: ObjectAccess, overrides: dict | None = None) -> Units:
        """From the drive's own objects (0x608F, 0x6091, 0x6076, 0x6075; 0x6072 and the
        velocity factor 0x6096 where the drive has them, else 32767 and 1), except what
        ``overrides`` (a joint file's keys, ``read_joint_file``) gives: those objects are not
        read. A required object the drive lacks is an error naming the joint file key."""
        kw = dict(overrides or {})

        def get(key: str, objs: tuple[Obj, ...], f, default=None) -> None:
            if key in kw:
                return
            try:
                vals = [access.read(o) for o in objs]
            except NoSuchObject:
                if default is None:
                    raise JointlabError(
                        f"the drive has no {', '.join(f'0x{o.index:04X}' for o in objs)} "
                        f"({objs[0].name}): give {key} in a joint file") from None
                kw[key] = default
                return
            if not all(v > 0 for v in vals):
                raise JointlabError(f"the drive's {objs[0].name} ({vals}, 0x{objs[0].index:04X})"
                                    f" has a zero: give {key} in a joint file")
            kw[key] = f(*vals)

        get("increments_per_rev", (OD.ENCODER_INCREMENTS, OD.ENCODER_REVS), lambda a, b: a / b)
        get("gear_ratio", (OD.GEAR_MOTOR_REVS, OD.GEAR_SHAFT_REVS), lambda a, b: a / b)
        get("rated_torque_nm", (OD.RATED_TORQUE,), lambda a: a / 1000.0)
        get("rated_command", (OD.RATED_CURRENT,), lambda a: a / 1000.0)
        get("max_per_mille", (OD.MAX_TORQUE,), int, 32767)
        get("velocity_scale", (OD.VELOCITY_FACTOR_NUM, OD.VELOCITY_FACTOR_DIV),
            lambda a, b: a / b, 1.0)
        return cls(**kw)

    @classmethod
    def from_file(cls, path: str | Path, base: Units | None = None) -> Units:
        """A joint file (``read_joint_file``) over ``base`` (the drive's objects)."""
        kw = asdict(base) if base is not None else {}
        kw.update(read_joint_file(path))
        if "increments_per_rev" not in kw:
            raise JointlabError(f"joint file {path}: needs increments_per_rev")
        return cls(**kw)


def read_joint_file(path: str | Path) -> dict:
    """A joint file (JSON): any of ``Units``' fields. Unknown keys are an error naming the
    allowed ones."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise JointlabError(f"joint file {path}: {e}") from None
    allowed = set(Units.__dataclass_fields__)
    if not isinstance(data, dict) or set(data) - allowed:
        bad = sorted(set(data) - allowed) if isinstance(data, dict) else data
        raise JointlabError(f"joint file {path}: unknown keys {bad}; allowed: "
                            f"{sorted(allowed)}")
    return data


class NoSuchObject(JointlabError):
    """The drive has no such object (CANopen SDO abort 0x06020000 / 0x06090011; CoE alike)."""


def _to_int(what: str, x: float, lo: int, hi: int) -> int:
    if not math.isfinite(x):
        raise JointlabError(f"{what} {x!r} is not finite")
    n = int(round(x))
    if not lo <= n <= hi:
        raise JointlabError(f"{what} {n} increments outside the object's range [{lo}, {hi}]")
    return n


# -- the master's configuration, over any transport ---------------------------------------


class ObjectAccess(Protocol):
    """Read / write one object of the drive (CANopen SDO; EtherCAT CoE)."""

    def read(self, obj: Obj) -> int: ...

    def write(self, obj: Obj, value: int) -> None: ...


def check_device(access: ObjectAccess) -> None:
    """The drive is a CiA 402 drive that offers CST (0x1000, 0x6502), else a JointlabError."""
    dt = access.read(OD.DEVICE_TYPE)
    if dt & 0xFFFF != 402:
        raise JointlabError(f"device type 0x{dt:08X} (0x1000) is not a CiA 402 drive")
    if not access.read(OD.SUPPORTED_MODES) & SUPPORTS_CST:
        raise JointlabError("the drive does not offer cyclic synchronous torque (0x6502 bit 9)")


def configure_cst(access: ObjectAccess, period_s: float) -> None:
    """The drive's set-up before enabling: CST mode, zero target torque, the quick stop
    option (2: stop, then switch on disabled) and the cycle period (0x1006) [s]; the last
    two where the drive has them (both are optional objects: without 0x605A the drive's own
    quick stop reaction applies)."""
    access.write(OD.MODE, MODE_CST)
    access.write(OD.TARGET_TORQUE, 0)
    for obj, value in ((OD.QUICK_STOP_OPTION, 2), (OD.CYCLE_PERIOD, int(round(period_s * 1e6)))):
        try:
            access.write(obj, value)
        except NoSuchObject:
            pass
    shown = access.read(OD.MODE_DISPLAY)
    if shown != MODE_CST:
        raise JointlabError(f"the drive shows mode {shown} (0x6061) after asking for CST "
                            f"({MODE_CST})")
