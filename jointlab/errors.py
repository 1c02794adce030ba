"""Errors raised for a user's bad input; the CLI turns them into one-line messages."""

from __future__ import annotations

import math


class JointlabError(ValueError):
    """A user's mistake (bad parameter, bad file): the message names what and the allowed range."""


#: longest echo of a user's value in an error message [characters]
ECHO_MAX = 60


def shown(value: object, limit: int = ECHO_MAX) -> str:
    """``repr(value)`` for an error message, cut to ``limit`` characters (a 100 kB value is
    not echoed in full): ``'12345...' (100001 characters)``."""
    r = repr(value)
    if len(r) <= limit:
        return r
    n = len(value) if isinstance(value, str | bytes) else len(r)
    return f"{r[:limit]}... ({n} characters)"


def check_range(name: str, value: float | str, lo: float, hi: float, *, lo_open: bool = False,
                hi_open: bool = False) -> float:
    """Return float(value) or raise JointlabError naming the parameter and its allowed range."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise JointlabError(f"{name}: expected a number, got {shown(value)}") from None
    lo_ok = v > lo if lo_open else v >= lo
    hi_ok = v < hi if hi_open else v <= hi
    if not (math.isfinite(v) and lo_ok and hi_ok):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise JointlabError(f"{name}={shown(value)} is out of range; allowed {lb}{lo:g}, "
                            f"{hi:g}{rb}")
    return v


def check_positive(name: str, value: object) -> float:
    """Return ``value`` (an int or a float, finite and > 0) as a float, or raise JointlabError
    naming the parameter (a bool, a string or NaN is refused, not converted)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or \
            not (math.isfinite(value) and value > 0):
        raise JointlabError(f"{name}={value!r}: must be a finite number > 0")
    return float(value)


def parse_live(text: str) -> tuple[str, int]:
    """``--live [HOST:]PORT`` to (host, port); host defaults to 127.0.0.1, port 0 picks a
    free one. Raises JointlabError naming the flag and the allowed form. (Here, without
    numpy, for the command's parser; ``jointlab.live`` opens the address.)"""
    s = str(text).strip()
    host, _, port_s = s.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_s)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise JointlabError(f"--live {shown(text)}: expected [HOST:]PORT with PORT in "
                            f"[0, 65535] (0: any free port), e.g. 8765 or 127.0.0.1:8765")
    return host, port


def json_safe(obj):
    """``obj`` with tuples as lists, numpy scalars as Python numbers and non-finite floats as
    None, so that ``json.dumps`` writes strict JSON (null for a value that is not reached or
    unbounded, e.g. a t90 never reached or an infinite gain margin)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "item") and not hasattr(obj, "__len__"):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
