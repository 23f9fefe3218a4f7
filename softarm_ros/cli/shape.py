"""``softarm plot --shape RUN.mcap|RUN.csv --out FIG.png [--times T1,T2,...]``: the arm's shape at chosen times.

The backbone in side (x-z) and top (x-y) views, each chosen time in its own colour with the set-point of
that instant marked (x); default times: the start, the end and each set-point change (the last instant the
set-point was held before it moved). A ``softarm simulate`` CSV has no backbone (tip columns only): its
figure shows the tip's path and the tip at those times, and says so. Options of ``softarm plot``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import SoftarmError
from ..viz.shape import load_shapes, plot_shapes

__all__ = ["add_arguments", "parse_times", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the shape options (added to ``softarm plot``)."""
    parser.add_argument(
        "--shape",
        action="store_true",
        help="draw the arm's backbone (side and top views) at chosen times instead of time series",
    )
    parser.add_argument(
        "--times",
        default=None,
        metavar="T1,T2,...",
        help="with --shape: sim times in s (default: start, end and each set-point change)",
    )


def parse_times(text: str | None) -> list[float] | None:
    """Return the times of ``--times`` (comma-separated seconds), None when not given."""
    if text is None:
        return None
    try:
        times = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SoftarmError(f"--times {text!r}: expected comma-separated times in s, e.g. 0,0.5,1.2") from None
    if not times:
        raise SoftarmError("--times: no time given")
    return times


def run(args: argparse.Namespace) -> int:
    """Draw the shape figure."""
    times = parse_times(args.times)
    shapes = load_shapes(args.run)
    plot_shapes(shapes, args.out, times, title=args.title if args.title is not None else Path(args.run).name)
    return 0
