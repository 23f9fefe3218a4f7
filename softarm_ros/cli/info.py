"""``softarm info FILE.mcap``: duration, topics, types, counts, rates and metadata (like ``ros2 bag info``)."""

from __future__ import annotations

import argparse
import dataclasses
import json

from ..bag.tools import format_info, info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of ``softarm info``."""
    parser.add_argument("file", help="an MCAP recording (finished or not)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    parser.add_argument("--metadata", action="store_true", help="print metadata values in full")


def run(args: argparse.Namespace) -> int:
    """Print the summary of a recording."""
    bag = info(args.file)
    if args.json:
        print(json.dumps(dataclasses.asdict(bag), indent=2))
    else:
        print(format_info(bag, metadata_values=args.metadata))
    return 0
