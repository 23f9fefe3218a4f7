"""``softarm twin RECORDING.mcap [--set KEY=VALUE ...] [--config FILE] [--json]``: a recording through the twin,
offline (:mod:`softarm_ros.twin.replay`; docs/model.md, "The twin"): the residual, the fitted parameters with their
95 % intervals and the faults it names, as the live twin reports them."""

from __future__ import annotations

import argparse
import json

from ..twin.replay import replay_twin, twin_parameters
from .common import add_config_arguments

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument("file", metavar="RECORDING.mcap", help="a recording (softarm simulate --out, bringup --record)")
    add_config_arguments(parser, over="the recording's scenario (or the defaults)", example="twin.threshold=8")
    parser.add_argument("--pose-topic", default=None, help="the capture's PoseStamped topic (default: the contract's)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    """Replay the recording through the twin and print its report; exit 0 (faults named are the report's, WARN)."""
    params = twin_parameters(args.file, args.sets, args.config)
    _, summary = replay_twin(args.file, params, args.pose_topic)
    if args.json:
        print(json.dumps(summary, indent=1, allow_nan=False))
        return 0
    r = summary["residual"]
    print(f"{args.file}: {summary['poses']} capture poses through the twin")
    print(
        f"  residual    axial {r['axial_rms_std']:.3g} standard deviations, lateral {1e3 * r['lateral_rms_m']:.3g} mm "
        f"(noise {1e3 * r['position_noise_m']:.3g} mm) in the holds; axial {r['moving']['axial_rms_std']:.3g} "
        "standard deviations in the moves"
    )
    for key, p in summary["parameters"].items():
        note = "" if p.get("identified", True) else "  (not identified: not handed to the controller)"
        print(f"  {key:<20} {p['value']:.6g}  95 % [{p['ci95'][0]:.6g}, {p['ci95'][1]:.6g}]{note}")
    if not summary["faults"]:
        print("  faults      none named")
    for f in summary["faults"]:
        where = f" in chamber {f['chamber']}" if f.get("chamber") else ""
        print(f"  WARN fault  {f['kind']}{where} at t = {f['t_detected']:g} s: {f['evidence']}")
    return 0
