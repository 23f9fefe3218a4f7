"""Shared command-line pieces: loading parameters from --config and --set."""

from __future__ import annotations

import argparse
from typing import Any

from ..config import apply_sets, defaults, load_file


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--config FILE`` and ``--set KEY=VALUE`` (repeatable)."""
    parser.add_argument("--config", metavar="FILE", help="ROS parameter YAML over the defaults (config/arm.yaml)")
    parser.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="sets",
                        help="override one parameter, e.g. --set arm.viscosity=150 (repeatable)")


def parameters_from(args: argparse.Namespace) -> dict[str, Any]:
    """Return validated parameters: defaults, then --config, then --set."""
    params = defaults()
    if getattr(args, "config", None):
        params = {**params, **load_file(args.config, known_only=False)}
    return apply_sets(params, getattr(args, "sets", []) or [])
