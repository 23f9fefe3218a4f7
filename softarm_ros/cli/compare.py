"""``softarm compare FILE.mcap [--input ...] [--set KEY=VALUE ...] [--json] [--plot FIG.png]``.

Feeds the recorded pressure input (``/softarm/pressure_cmd``, or ``/softarm/pressure_measured`` when
recorded) and disturbance through the model on the recording's time grid, with the lockstep loop's
hold semantics, and reports the recorded tip trajectory against the simulated one: RMS and maximum
position error, per axis (:mod:`softarm_ros.sim.compare`). Arm parameters come from the recording's
metadata when it has them; ``--config`` and ``--set`` change them (e.g. to show the model mismatch). Before the
re-simulation its wall time is estimated (the recorded span over ``solver.dt``, a timed probe of the arm scaled by
``solver.n_nodes``); above ``--max-wall-time`` it is refused unless ``--force`` (docs/recordings.md, "Wall time").
"""

from __future__ import annotations

import argparse
import math
import sys

from ..errors import CompareError
from ..sim.compare import INPUTS, check_wall, estimate, load_inputs, plot_comparison, resimulate
from .common import add_config_arguments

__all__ = ["MAX_WALL_S", "add_arguments", "run"]

MAX_WALL_S = 3600.0  # s: a re-simulation estimated longer is refused unless --force (--max-wall-time)
SAY_WALL_S = 10.0  # s: an estimate from this on is printed before the run


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument(
        "file",
        metavar="FILE.mcap",
        help="a recording (softarm simulate --out, bringup --record, ros2 bag record -s mcap)",
    )
    parser.add_argument(
        "--input",
        choices=INPUTS,
        default="auto",
        help="pressure topic to feed the model (auto: the measured pressures when recorded)",
    )
    add_config_arguments(parser, over="the recording's arm parameters", example="arm.youngs_modulus=420e3")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--plot", metavar="FIG.png", default=None, help="draw recorded and simulated trajectories")
    parser.add_argument(
        "--max-wall-time",
        type=float,
        default=MAX_WALL_S,
        metavar="S",
        help=f"refuse a re-simulation estimated to take longer (default {MAX_WALL_S:g} s)",
    )
    parser.add_argument("--force", action="store_true", help="run a re-simulation longer than --max-wall-time")


def run(args: argparse.Namespace) -> int:
    """Re-simulate the recording and print the report."""
    if not (args.max_wall_time > 0 and math.isfinite(args.max_wall_time)):
        raise CompareError(f"--max-wall-time {args.max_wall_time:g}: must be a finite number > 0 (s)")
    inputs = load_inputs(args.file, args.input, args.sets, args.config)
    est = estimate(inputs)
    check_wall(est, args.max_wall_time, args.force, str(args.file))
    if est.wall_s >= SAY_WALL_S:
        print(f"softarm compare: {args.file}: {est.text()} (estimated)", file=sys.stderr)
    result = resimulate(inputs, progress=True)
    for warning in result.inputs.warnings:
        print(f"softarm compare: warning: {warning}", file=sys.stderr)
    if args.plot:
        plot_comparison(result, args.plot)
    print(result.to_json() if args.json else result.format())
    return 0
