"""The argument types and helpers every command's parser shares (each module of
``jointlab.cli``): ``KEY=VALUE`` sets, ranged numbers and integers, input files, CPU lists and
the ``--live [HOST:]PORT`` flags (the address is ``jointlab.errors.parse_live``'s, which
``jointlab.live`` takes too).

It imports only ``errors`` and ``files`` at its top, so no command module imports the
package's ``__init__`` (the parser and ``main``) back. A bad value raises
``argparse.ArgumentTypeError`` (argparse prints it as one line) or a ``JointlabError`` naming
the flag and the allowed range.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

from jointlab.errors import JointlabError, check_range, parse_live, shown


def parse_sets(items: list[str] | None) -> dict[str, str]:
    """``KEY=VALUE`` strings to a dict; a malformed item or a key given twice raises a
    JointlabError naming it."""
    out: dict[str, str] = {}
    for it in items or []:
        if "=" not in it or not it.split("=", 1)[0].strip():
            raise JointlabError(f"--set expects KEY=VALUE, got {shown(it)}")
        k, v = it.split("=", 1)
        k = k.strip()
        if k in out:
            raise JointlabError(f"--set {shown(k)} given twice ({shown(out[k])} and "
                                f"{shown(v.strip())}); give each key once")
        out[k] = v.strip()
    return out


def number(flag: str, lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False,
           hi_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite float in the range (``check_range``) for ``flag``."""
    def parse(text: str) -> float:
        try:
            return check_range(flag, text, lo, hi, lo_open=lo_open, hi_open=hi_open)
        except JointlabError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    parse.__name__ = flag
    return parse


def integer(flag: str, lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi] for ``flag``."""
    def parse(text: str) -> int:
        try:
            v = int(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag}: expected an integer, got "
                                             f"{shown(text)}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{flag}={v} is out of range; allowed "
                                             f"[{lo}, {hi}]")
        return v
    parse.__name__ = flag
    return parse


def input_file(text: str) -> Path:
    """An argparse type: a file that exists and can be read (``jointlab.files``)."""
    from jointlab.files import check_input

    try:
        return check_input(text, "file")
    except JointlabError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def cpu_list(text: str) -> tuple[int, ...]:
    """``--cpu 1`` / ``--cpu 2,3`` to a tuple of CPU numbers (an argparse type; their range
    is checked by ``jointlab.hw.realtime.check``)."""
    try:
        return tuple(int(c) for c in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected CPU numbers like 1 or 2,3, got {text!r}"
                                         ) from None


def live_address(text: str) -> str:
    """An argparse type: ``[HOST:]PORT`` checked by ``errors.parse_live``."""
    try:
        parse_live(text)
    except JointlabError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def add_live_arguments(p: argparse.ArgumentParser, what: str) -> None:
    """``--live [HOST:]PORT`` and ``--live-allow-remote`` (``jointlab.live``)."""
    p.add_argument("--live", default=None, metavar="[HOST:]PORT", type=live_address,
                   help=f"serve {what} on a Foxglove WebSocket (ROS 2 messages; host "
                        "default 127.0.0.1, port 0: any free one)")
    p.add_argument("--live-allow-remote", action="store_true",
                   help="let --live listen on a non-loopback address (a read-only view, "
                        "but anyone who reaches it sees the joint's signals)")
