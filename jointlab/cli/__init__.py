"""The ``jointlab`` command line: list | run | reproduce | identify | serve-sim | log | sweep |
tune.

One module of this package per command group, each with ``add_parser(subparsers)`` that adds
its parser with ``set_defaults(func=...)``: ``run`` (list, run, reproduce), ``identify``,
``serve`` (serve-sim), ``log`` (log export), ``sweep``, ``tune``; ``args`` holds the argument
types they share. No module outside this package imports it. A module's top imports only the
standard library and ``args``: the heavy work is imported by the command that needs it, so
``--help``, ``list`` and a usage mistake stay light.

A user's mistake (unknown key, bad value, bad file) prints one line on stderr and exits 2.
"""

from __future__ import annotations

import argparse
import re
import sys
from typing import NoReturn

from jointlab.cli import identify, log, run, serve, sweep, tune
from jointlab.errors import JointlabError, shown
from jointlab.files import guard_inputs
from jointlab.params import did_you_mean

#: the command modules, in the order of ``jointlab --help``
COMMANDS = (run, identify, serve, log, sweep, tune)

#: longest line of an error message the CLI prints [characters]
MESSAGE_MAX = 400


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: a usage mistake raises a JointlabError (exit 2)."""

    def error(self, message: str) -> NoReturn:
        m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if m:  # a misspelled subcommand or --kind etc.: the closest choice
            message += did_you_mean(m.group(1), re.findall(r"'([^']*)'", m.group(2)))
        raise JointlabError(f"{self.prog}: {message} (see {self.prog} --help)")


def build_parser() -> argparse.ArgumentParser:
    """The ``jointlab`` parser with every command of ``COMMANDS``."""
    ap = Parser(prog="jointlab", description="Joint-level torque control of "
                                 "humanoid robot joints (SI units).")
    sub = ap.add_subparsers(dest="command", required=True)
    for mod in COMMANDS:
        mod.add_parser(sub)
    return ap


def _error(text: str) -> int:
    line = " ".join(str(text).split())
    if len(line) > MESSAGE_MAX:
        line = f"{line[:MESSAGE_MAX]}... ({len(line)} characters)"
    print(f"jointlab: error: {line}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (2: a user's mistake, one line)."""
    ap = build_parser()
    try:
        with guard_inputs():  # no command writes over a file it read
            args = ap.parse_args(argv)
            args.argv = list(sys.argv[1:] if argv is None else argv)  # e.g. for provenance
            return int(args.func(args) or 0)
    except JointlabError as e:
        return _error(str(e))
    except KeyboardInterrupt:
        print("jointlab: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`: not an error of ours
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except OSError as e:  # a file the user named that the system refuses
        if e.filename is None:
            raise
        return _error(f"{shown(str(e.filename))}: {e.strerror or type(e).__name__}")
