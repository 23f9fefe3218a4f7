"""``softarm inverse``: the chamber pressures whose static tip is at a point (docs/model.md, "Inverse statics")."""

from __future__ import annotations

import argparse
import json
import math
import sys

from ..config import settings
from ..control import ControllerSettings
from ..control.inverse import TOLERANCE, solve
from ..errors import ConfigError
from ..model import CosseratArm
from .common import add_config_arguments, allow_negative_numbers, parameters_from

#: exit status of an unreachable target (argparse and bad input: 2)
UNREACHABLE = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command's arguments."""
    parser.add_argument("--tip", nargs="*", metavar="X Y Z", help="the tip position wanted, m, base frame")
    parser.add_argument(
        "--start", nargs="*", metavar="P1 P2 P3", help="pressures to start from, Pa (default: a coarse grid)"
    )
    parser.add_argument(
        "--tolerance", type=float, default=TOLERANCE, help=f"reached within this distance, m (default {TOLERANCE:g})"
    )
    add_config_arguments(parser, example="controller.p_max=80000")
    parser.add_argument("--json", action="store_true", help="print one JSON object (also when unreachable)")
    allow_negative_numbers(parser)


def _three(option: str, values: list[str] | None, unit: str) -> list[float]:
    """Three finite numbers from an option's words, or a one-line ConfigError naming the option."""
    if values is None:
        raise ConfigError(f"{option} is required: three numbers ({unit})")
    try:
        numbers = [float(v) for v in values]
    except ValueError:
        raise ConfigError(f"{option} {' '.join(values)}: expected three numbers ({unit})") from None
    if len(numbers) != 3 or not all(math.isfinite(v) for v in numbers):
        raise ConfigError(f"{option} {' '.join(values)}: expected three finite numbers ({unit})")
    return numbers


def run(args: argparse.Namespace) -> int:
    """Solve and print; exit 3 when the target is out of reach."""
    target = _three("--tip", args.tip, "x y z in m")
    start = None if args.start is None else _three("--start", args.start, "P1 P2 P3 in Pa")
    if not (math.isfinite(args.tolerance) and args.tolerance > 0):
        raise ConfigError(f"--tolerance {args.tolerance}: must be a finite number > 0 (m)")
    params = parameters_from(args)
    limits = settings(ControllerSettings, params)
    res = solve(target, CosseratArm.from_config(params), (limits.p_min, limits.p_max), start, args.tolerance)
    if args.json:
        print(json.dumps(res.as_dict()))
    else:
        kpa = " ".join(f"{p / 1e3:.4f}" for p in res.pressures)
        mm = " ".join(f"{c * 1e3:.6f}" for c in res.tip)
        print(f"pressures: {kpa} kPa")
        print(f"tip: {mm} mm (residual {res.residual_m:.3g} m)")
    if not res.reachable:
        mm = ", ".join(f"{c * 1e3:.4f}" for c in res.tip)
        kpa = ", ".join(f"{p / 1e3:.3f}" for p in res.pressures)
        print(
            f"softarm inverse: unreachable: the nearest reachable point is ({mm}) mm at pressures ({kpa}) kPa, "
            f"{res.residual_m * 1e3:.4f} mm from the target",
            file=sys.stderr,
        )
        return UNREACHABLE
    return 0
