"""Shared command-line pieces: loading parameters from --config and --set."""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

from ..config import apply_sets, load_file, settings
from ..control import ControllerSettings, controller_defaults
from ..errors import ConfigError

# A number argparse takes for a value, not an option: -1e5, -1.5E+3, -.5, -inf (argparse's own pattern
# knows only -1 and -1.5, so "--pressure -1e5 0 0" would read -1e5 as an unknown option).
_NEGATIVE_NUMBER = re.compile(r"^-(?:(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|inf|infinity|nan)$", re.IGNORECASE)


def allow_negative_numbers(parser: argparse.ArgumentParser) -> None:
    """Let option values such as ``-1e5`` through as numbers (validation then judges them)."""
    parser._negative_number_matcher = _NEGATIVE_NUMBER  # argparse has no public hook for this


def add_config_arguments(
    parser: argparse.ArgumentParser, over: str = "the defaults (config/arm.yaml)", example: str = "arm.viscosity=150"
) -> None:
    """Add ``--config FILE`` (a parameter file over ``over``) and ``--set KEY=VALUE`` (repeatable)."""
    parser.add_argument("--config", metavar="FILE", help=f"ROS parameter YAML over {over}")
    parser.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        dest="sets",
        help=f"override one parameter, e.g. --set {example} (repeatable)",
    )


def parameters_from(args: argparse.Namespace) -> dict[str, Any]:
    """Return validated parameters: defaults (arm, solver, controller), then --config, then --set."""
    params = controller_defaults()
    if getattr(args, "config", None):
        params = {**params, **load_file(args.config)}
    return apply_sets(params, getattr(args, "sets", []) or [])


def check_pressures(option: str, values: Sequence[float], params: Mapping[str, Any]) -> None:
    """Refuse chamber pressures outside [controller.p_min, controller.p_max], naming the option and range."""
    limits = settings(ControllerSettings, params)
    lo, hi = limits.p_min, limits.p_max
    for v in values:
        if not math.isfinite(v) or not lo <= v <= hi:
            shown = " ".join(f"{x:g}" for x in values)
            raise ConfigError(
                f"{option} {shown}: each pressure must be a finite number in [{lo:g}, {hi:g}] Pa gauge "
                "(controller.p_min, controller.p_max; change them with --set if intended)"
            )
