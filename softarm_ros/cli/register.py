"""``softarm register RECORDING [--out F.yaml] [--json] [--config FILE] [--set KEY=VALUE]``.

Fits ``sensor.world_to_base`` (the base frame's pose in the capture frame) and ``sensor.marker_offset`` (the
rigid body's origin in the tip section's frame) to marker poses recorded at held pressures (CSV
``t,p1,p2,p3,x,y,z[,qx,qy,qz,qw]``, or an MCAP recording's PoseStamped and pressure topics), against the
model's static tips under the arm of ``--config``/``--set`` (:mod:`softarm_ros.calibrate.register`;
docs/real-arm.md "Registration").
"""

from __future__ import annotations

import argparse
import json

from ..calibrate.mcap_inputs import MOCAP_TOPIC
from ..calibrate.register import load_recording, register, split_holds, write_registration
from ..errors import CalibrationError
from .common import add_config_arguments, parameters_from

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument(
        "recording",
        metavar="RECORDING",
        help="CSV t,p1,p2,p3 (Pa),x,y,z (m, capture frame)[,qx,qy,qz,qw], or .mcap (PoseStamped and pressures)",
    )
    parser.add_argument(
        "--pose-topic",
        default=MOCAP_TOPIC,
        metavar="TOPIC",
        help=f"MCAP: the marker's geometry_msgs/PoseStamped topic (default {MOCAP_TOPIC})",
    )
    parser.add_argument(
        "--pressure-topic",
        default="auto",
        metavar="TOPIC",
        help="MCAP: the pressures' topic (default: /softarm/pressure_measured where recorded, else "
        "/softarm/pressure_cmd)",
    )
    add_config_arguments(
        parser, over="the defaults (config/arm.yaml): the arm the model predicts", example="arm.youngs_modulus=385000"
    )
    parser.add_argument(
        "--out", metavar="F.yaml", default=None, help="write sensor.world_to_base and sensor.marker_offset (ROS YAML)"
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=0.3,
        metavar="S",
        help="seconds dropped at the start of each hold while the arm settles (default 0.3)",
    )
    parser.add_argument(
        "--hold-tolerance",
        type=float,
        default=500.0,
        metavar="PA",
        help="a pressure change larger than this starts a new hold (default 500 Pa)",
    )
    parser.add_argument(
        "--position-noise",
        type=float,
        default=None,
        metavar="M",
        help="marker position noise per axis, m (default: the within-hold scatter)",
    )
    parser.add_argument(
        "--orientation-noise",
        type=float,
        default=None,
        metavar="RAD",
        help="marker orientation noise per axis, rad (default: the within-hold scatter)",
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def _positive(option: str, value: float | None, zero_ok: bool = False) -> None:
    if value is None:
        return
    if not (value >= 0.0 if zero_ok else value > 0.0) or value != value or value == float("inf"):
        raise CalibrationError(f"{option} {value:g}: must be a finite number {'>= 0' if zero_ok else '> 0'}")


def run(args: argparse.Namespace) -> int:
    """Load the recording, fit, report."""
    _positive("--settle", args.settle, zero_ok=True)
    _positive("--hold-tolerance", args.hold_tolerance)
    _positive("--position-noise", args.position_noise)
    _positive("--orientation-noise", args.orientation_noise)
    params = parameters_from(args)
    rec = load_recording(args.recording, args.pose_topic, args.pressure_topic)
    holds = split_holds(rec, tolerance=args.hold_tolerance, settle=args.settle)
    result = register(holds, params, args.position_noise, args.orientation_noise)
    if args.out:
        write_registration(args.out, result, [args.recording])
    if args.json:
        print(json.dumps(result.summary(), indent=2))
    else:
        print(result.format())
        if args.out:
            print(f"  registration written to {args.out}")
    return 0
