"""``softarm bag repair IN.mcap OUT.mcap``: rewrite an unfinished recording complete and indexed."""

from __future__ import annotations

import argparse
import sys

from ..bag.chunks import limits_from_sets
from ..bag.tools import repair
from ..bag.writer import COMPRESSIONS
from .info import add_limit_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the ``softarm bag`` tools."""
    sub = parser.add_subparsers(dest="tool", metavar="TOOL")
    sub.required = True
    p = sub.add_parser("repair", help="rewrite a recording (e.g. after a crash) with summary and index")
    p.add_argument("input", help="the recording to repair")
    p.add_argument("output", help="the repaired file to write")
    p.add_argument("--compression", choices=sorted(COMPRESSIONS), default="zstd", help="chunk compression")
    add_limit_arguments(p)


def run(args: argparse.Namespace) -> int:
    """Run the chosen tool."""
    report = repair(args.input, args.output, compression=args.compression, limits=limits_from_sets(args.sets))
    if report.warning:
        print(f"softarm bag: warning: {report.warning}", file=sys.stderr)
    state = (
        "was complete"
        if report.source_complete
        else (f"was unfinished ({report.dropped_tail_bytes} torn bytes at the end dropped)")
    )
    if report.damaged_chunks:
        lost = "an unknown number of" if report.lost_messages is None else str(report.lost_messages)
        state += f"; {report.damaged_chunks} damaged chunk(s) skipped, {lost} messages lost"
    print(
        f"{args.output}: {report.messages} messages on {report.topics} topics, "
        f"{report.metadata_records} metadata records; the input {state}"
    )
    return 0
