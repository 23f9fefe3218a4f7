"""``softarm animate RUN.mcap --out RUN.gif|RUN.mp4 [--fps N] [--speed X]``: the moving arm beside tip z and pressures.

One frame every ``speed / fps`` s of sim time, from the recording's first backbone to its last (``--speed 0.25``
is slow motion, a quarter of real time); a progress bar (tqdm, on stderr) while it renders.
GIF through matplotlib's PillowWriter; MP4 through ffmpeg, which must be on PATH (a one-line error otherwise).
The recording is one of ``softarm simulate --out`` or ``softarm bringup --record`` (a CSV has no backbone).
"""

from __future__ import annotations

import argparse
import math
import sys

from ..errors import SoftarmError
from ..viz.shape import animate, frame_times, load_shapes

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument("run", metavar="RUN.mcap", help="a recording (simulate --out, bringup --record)")
    parser.add_argument("--out", required=True, metavar="RUN.gif|RUN.mp4", help="animation to write")
    parser.add_argument("--fps", type=float, default=20.0, metavar="N", help="frames per second (default 20)")
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="sim seconds per second of the animation (default 1: real time)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Render the animation."""
    from tqdm import tqdm

    for option, value, hi in (("--fps", args.fps, 120.0), ("--speed", args.speed, 1000.0)):
        if not (math.isfinite(value) and 0.0 < value <= hi):
            raise SoftarmError(f"{option} {value:g}: must be in (0, {hi:g}]")
    shapes = load_shapes(args.run)
    n = len(frame_times(shapes, args.fps, args.speed)) if shapes.has_backbone else 0
    with tqdm(total=n, unit="frame", desc="animate", disable=args.quiet or None, file=sys.stderr) as bar:
        out, frames = animate(shapes, args.out, fps=args.fps, speed=args.speed, progress=bar.update)
    if not args.quiet:
        print(f"{out}: {frames} frames at {args.fps:g} fps ({args.speed:g}x sim time)", file=sys.stderr)
    return 0
