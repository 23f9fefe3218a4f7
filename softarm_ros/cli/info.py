"""``softarm info FILE.mcap [--json] [--set bag.KEY=VALUE]``: duration, topics, types, counts, rates and metadata
(like ``ros2 bag info``); ``--set`` raises the reader's bounds (docs/recordings.md, "Bounds")."""

from __future__ import annotations

import argparse
import dataclasses
import json

from ..bag.chunks import limits_from_sets
from ..bag.tools import format_info, info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of ``softarm info``."""
    parser.add_argument("file", help="an MCAP recording (finished or not)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    parser.add_argument("--metadata", action="store_true", help="print metadata values in full")
    add_limit_arguments(parser)


def add_limit_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--set bag.KEY=VALUE`` (repeatable): the reader's bounds, for the commands that only read recordings."""
    parser.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        dest="sets",
        help="raise a bound of the reader for a trusted file, e.g. --set bag.max_chunk_bytes=134217728 "
        "(bag.max_chunk_bytes, bag.max_decompressed_bytes; docs/recordings.md, Bounds)",
    )


def run(args: argparse.Namespace) -> int:
    """Print the summary of a recording."""
    bag = info(args.file, limits_from_sets(args.sets))
    if args.json:
        print(json.dumps(dataclasses.asdict(bag), indent=2))
    else:
        print(format_info(bag, metadata_values=args.metadata))
    return 0
