"""``softarm compare FILE.mcap [--input ...] [--set KEY=VALUE ...] [--json] [--plot FIG.png]``.

Feeds the recorded pressure input (``/softarm/pressure_cmd``, or ``/softarm/pressure_measured`` when
recorded) and disturbance through the model on the recording's time grid, with the lockstep loop's
hold semantics, and reports the recorded tip trajectory against the simulated one: RMS and maximum
position error, per axis (:mod:`softarm_ros.sim.compare`). Arm parameters come from the recording's
metadata when it has them; ``--config`` and ``--set`` change them (e.g. to show the model mismatch).
"""

from __future__ import annotations

import argparse
import sys

from ..sim.compare import INPUTS, compare, plot_comparison
from .common import add_config_arguments

__all__ = ["add_arguments", "run"]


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


def run(args: argparse.Namespace) -> int:
    """Re-simulate the recording and print the report."""
    result = compare(args.file, args.input, args.sets, args.config)
    for warning in result.inputs.warnings:
        print(f"softarm compare: warning: {warning}", file=sys.stderr)
    if args.plot:
        plot_comparison(result, args.plot)
    print(result.to_json() if args.json else result.format())
    return 0
