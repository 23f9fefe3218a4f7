"""``softarm bench``: solver speed (and, when present, recorder and graph benchmarks) as JSON.

The arguments only; the cases are :mod:`softarm_ros.bench` (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import json
import sys

from ..bench import CASES
from ..bench import run as run_cases
from ..errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command's arguments."""
    parser.add_argument(
        "--case",
        choices=CASES + ("all",),
        action="append",
        help="which benchmark (repeatable; default: all: " + ", ".join(CASES) + ")",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object (the default output)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per solver case; the median run is reported")
    parser.add_argument(
        "--closed-loop-duration",
        type=float,
        default=None,
        metavar="S",
        help="cap on the sim seconds of each closed_loop scenario (default: the scenario's own)",
    )
    parser.add_argument(
        "--graph-duration", type=float, default=60.0, metavar="S", help="sim seconds of the graph case (default 60)"
    )
    parser.add_argument(
        "--graph-priority",
        type=int,
        default=20,
        metavar="P",
        help="SCHED_FIFO priority of the graph's simulator and controller where permitted "
        "(1-99; 0: normal scheduling; default 20)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the chosen cases and print JSON."""
    if not 0 <= args.graph_priority <= 99:
        raise ConfigError(f"--graph-priority must be in 0..99 (0: normal scheduling), got {args.graph_priority}")
    if args.closed_loop_duration is not None and not args.closed_loop_duration > 0:
        raise ConfigError(f"--closed-loop-duration must be > 0 s, got {args.closed_loop_duration}")
    if not args.graph_duration > 0:
        raise ConfigError(f"--graph-duration must be > 0 s, got {args.graph_duration}")
    result = run_cases(
        args.case or CASES,
        repeat=args.repeat,
        closed_loop_duration=args.closed_loop_duration,
        graph_duration=args.graph_duration,
        graph_priority=args.graph_priority,
        done=lambda case: print(f"bench: {case} done", file=sys.stderr),
    )
    print(json.dumps(result, indent=2))
    return 0
