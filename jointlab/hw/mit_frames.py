"""The MIT mini-cheetah CAN frames (the protocol ``jointlab.hw.mit_can`` describes): the
special frames, the ranges, and packing / unpacking of commands and replies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from jointlab.errors import JointlabError, check_positive

ENTER = bytes([0xFF] * 7 + [0xFC])
EXIT = bytes([0xFF] * 7 + [0xFD])
ZERO = bytes([0xFF] * 7 + [0xFE])


@dataclass(frozen=True)
class MitRanges:
    """The actuator's ranges (its firmware's constants): p_max [rad], v_max [rad/s],
    kp_max [N m/rad], kd_max [N m s/rad], t_max (the command's t_ff range [t units]),
    tau_max (the reply's torque range [N m]), command_per_t: command units per t unit."""

    p_max: float = 12.5
    v_max: float = 65.0
    kp_max: float = 500.0
    kd_max: float = 5.0
    t_max: float = 18.0
    tau_max: float = 18.0
    command_per_t: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            check_positive(f"MIT range {f.name}", getattr(self, f.name))


def to_code(x: float, lo: float, hi: float, bits: int) -> tuple[int, bool]:
    """x [lo, hi] to the nearest of 2^bits codes; (code, saturated). NaN: an error."""
    if not math.isfinite(x):
        raise JointlabError(f"MIT frame value {x!r} is not finite")
    top = (1 << bits) - 1
    sat = not lo <= x <= hi
    x = min(max(x, lo), hi)
    return int(round((x - lo) * top / (hi - lo))), sat


def from_code(c: int, lo: float, hi: float, bits: int) -> float:
    return lo + c * (hi - lo) / ((1 << bits) - 1)


def pack_command(r: MitRanges, p: float, v: float, kp: float, kd: float,
                 t: float) -> tuple[bytes, int]:
    """The 8-byte command frame and how many of its five values were saturated."""
    cp, s1 = to_code(p, -r.p_max, r.p_max, 16)
    cv, s2 = to_code(v, -r.v_max, r.v_max, 12)
    ck, s3 = to_code(kp, 0.0, r.kp_max, 12)
    cd, s4 = to_code(kd, 0.0, r.kd_max, 12)
    ct, s5 = to_code(t, -r.t_max, r.t_max, 12)
    b = bytes([cp >> 8, cp & 0xFF, cv >> 4, ((cv & 0xF) << 4) | (ck >> 8), ck & 0xFF,
               cd >> 4, ((cd & 0xF) << 4) | (ct >> 8), ct & 0xFF])
    return b, s1 + s2 + s3 + s4 + s5


def unpack_command(r: MitRanges, b: bytes) -> tuple[float, float, float, float, float]:
    """p [rad], v [rad/s], kp, kd, t of a command frame (8 bytes)."""
    cp = b[0] << 8 | b[1]
    cv = b[2] << 4 | b[3] >> 4
    ck = (b[3] & 0xF) << 8 | b[4]
    cd = b[5] << 4 | b[6] >> 4
    ct = (b[6] & 0xF) << 8 | b[7]
    return (from_code(cp, -r.p_max, r.p_max, 16), from_code(cv, -r.v_max, r.v_max, 12),
            from_code(ck, 0.0, r.kp_max, 12), from_code(cd, 0.0, r.kd_max, 12),
            from_code(ct, -r.t_max, r.t_max, 12))


def pack_reply(r: MitRanges, node: int, p: float, v: float, tau: float) -> bytes:
    cp, _ = to_code(p, -r.p_max, r.p_max, 16)
    cv, _ = to_code(v, -r.v_max, r.v_max, 12)
    ct, _ = to_code(tau, -r.tau_max, r.tau_max, 12)
    return bytes([node & 0xFF, cp >> 8, cp & 0xFF, cv >> 4, ((cv & 0xF) << 4) | (ct >> 8),
                  ct & 0xFF])


def unpack_reply(r: MitRanges, b: bytes) -> tuple[int, float, float, float, int, int]:
    """(node, p [rad], v [rad/s], tau [N m], velocity code, torque code) of a 6-byte reply."""
    cp = b[1] << 8 | b[2]
    cv = b[3] << 4 | b[4] >> 4
    ct = (b[4] & 0xF) << 8 | b[5]
    return (b[0], from_code(cp, -r.p_max, r.p_max, 16), from_code(cv, -r.v_max, r.v_max, 12),
            from_code(ct, -r.tau_max, r.tau_max, 12), cv, ct)


def message(can_id: int, data: bytes):
    import can

    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
