"""``jointlab log export FILE.mcap --csv FILE.csv``: a robot run's MCAP log as CSV."""

from __future__ import annotations

import argparse
from pathlib import Path


def cmd_log_export(args: argparse.Namespace) -> int:
    from jointlab.files import check_input, check_output_file
    from jointlab.log import check_csv_name
    from jointlab.log.mcap import export_csv

    check_input(args.file, "log file")
    check_csv_name(args.csv, "--csv")
    check_output_file(args.csv, "--csv", inputs=[args.file])  # never over its input
    path, info = export_csv(args.file, args.csv)
    note = "" if info["complete"] else " (file was cut off: read up to its last complete chunk)"
    print(f"wrote {path}: {info['rows']} cycles{note}")
    return 0


def add_parser(sub) -> None:
    """Add ``log`` to the jointlab CLI."""
    p = sub.add_parser("log", help="hardware run logs (MCAP)")
    lsub = p.add_subparsers(dest="log_command", required=True)
    e = lsub.add_parser("export", help="convert an MCAP run log (even a cut-off one) to CSV")
    e.add_argument("file", type=Path, help="the .mcap log")
    e.add_argument("--csv", type=Path, required=True, help="CSV file to write")
    e.set_defaults(func=cmd_log_export)
