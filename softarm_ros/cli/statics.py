"""``softarm statics``: the static shape for given chamber pressures and tip wrench."""

from __future__ import annotations

import argparse
import json
import math

from ..errors import ConfigError
from ..model import CosseratArm, Wrench
from ..model.cc import ConstantCurvatureArm
from .common import add_config_arguments, allow_negative_numbers, check_pressures, parameters_from


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command's arguments."""
    parser.add_argument(
        "--pressure", nargs=3, type=float, required=True, metavar=("P1", "P2", "P3"), help="chamber pressures, Pa gauge"
    )
    parser.add_argument("--tip-force", nargs=3, type=float, default=[0.0, 0.0, 0.0], metavar=("FX", "FY", "FZ"))
    parser.add_argument("--tip-moment", nargs=3, type=float, default=[0.0, 0.0, 0.0], metavar=("MX", "MY", "MZ"))
    parser.add_argument("--frame", choices=("base", "body"), default="base", help="frame of the tip wrench")
    parser.add_argument(
        "--model",
        choices=("cosserat", "cc"),
        default="cosserat",
        help="cosserat (the paper's rod) or cc (constant curvature: pressures only, no loads)",
    )
    add_config_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    allow_negative_numbers(parser)


def run(args: argparse.Namespace) -> int:
    """Solve and print."""
    for name, values in (
        ("--pressure", args.pressure),
        ("--tip-force", args.tip_force),
        ("--tip-moment", args.tip_moment),
    ):
        if not all(math.isfinite(v) for v in values):
            raise ConfigError(f"{name} {values}: every value must be finite")
    params = parameters_from(args)
    check_pressures("--pressure", args.pressure, params)
    arm: ConstantCurvatureArm | CosseratArm
    if getattr(args, "model", "cosserat") == "cc":
        arm = ConstantCurvatureArm.from_config(params)
    else:
        arm = CosseratArm.from_config(params)
    res = arm.statics(args.pressure, Wrench(tuple(args.tip_force), tuple(args.tip_moment), args.frame))
    st, d = res.state, res.diagnostics
    out = {
        "tip_position": st.tip_position.tolist(),
        "tip_quaternion": st.tip_quaternion.tolist(),
        "tip_force": st.tip_force.tolist(),
        "tip_moment": st.tip_moment.tolist(),
        "base_force": st.n[0].tolist(),
        "base_moment": st.m[0].tolist(),
        "backbone": st.r.tolist(),
        "converged": d.converged,
        "residual": d.residual,
        "iterations": d.iterations,
        "wall_time_s": d.wall_time,
    }
    if args.json:
        print(json.dumps(out))
    else:
        x, y, z = (1e3 * c for c in st.tip_position)
        print(f"tip position: x = {x:.5f} mm, y = {y:.5f} mm, z = {z:.5f} mm")
        print("tip quaternion [x y z w]: " + " ".join(f"{c:.6f}" for c in st.tip_quaternion))
        print(f"converged: {d.converged} (residual {d.residual:.3g} after {d.iterations} iterations)")
    return 0
