"""Shared command-line pieces: loading parameters from --config and --set."""

from __future__ import annotations

import argparse
import math
import os
import re
import stat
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


def check_distinct_files(outputs: Mapping[str, str | None], inputs: Mapping[str, str | None] | None = None) -> None:
    """Refuse outputs that name the same file (each would overwrite the other) or an input, in one line.

    ``outputs`` and ``inputs``: option -> path (None: not given). Paths are compared resolved (symlinks, ``..``),
    and by device and inode where the file exists (a hard link).
    """

    def identity(path: str) -> tuple[str, tuple[int, int] | None] | None:
        real = os.path.realpath(path)
        try:
            st = os.stat(real)
        except OSError:
            return real, None
        if not stat.S_ISREG(st.st_mode):
            return None  # a device (/dev/null, /dev/full) or a pipe: many writers may share it
        return real, (st.st_dev, st.st_ino)

    seen: list[tuple[str, str, str, tuple[int, int] | None]] = []  # (kind, option, real path, inode)
    for kind, items in (("input", inputs or {}), ("output", outputs)):
        for option, path in items.items():
            if not path:
                continue
            ident = identity(str(path))
            if ident is None:
                continue
            real, inode = ident
            for other_kind, other, other_real, other_inode in seen:
                if real == other_real or (inode is not None and inode == other_inode):
                    what = (
                        "an output would overwrite an input"
                        if other_kind == "input"
                        else "one output would overwrite the other"
                    )
                    raise ConfigError(
                        f"{option} {path} and {other} name the same file ({what}): give each its own file"
                    )
            seen.append((kind, option, real, inode))
