"""Where the package's shared files (config, msg_defs, launch) are, installed or in a source tree."""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "softarm_ros"


def share_dir() -> Path:
    """Return the package's share directory (``config/``, ``msg_defs/``, ``launch/`` live there)."""
    source_tree = Path(__file__).resolve().parent.parent
    if (source_tree / "msg_defs").is_dir() and (source_tree / "package.xml").is_file():
        return source_tree
    candidates = [Path(p) / "share" / PACKAGE for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    candidates.append(Path(sys.prefix) / "share" / PACKAGE)
    for candidate in candidates:
        if (candidate / "msg_defs").is_dir():
            return candidate
    raise FileNotFoundError(
        f"cannot find the share directory of {PACKAGE} (looked in {', '.join(map(str, candidates))})"
    )


def config_path(name: str) -> Path:
    """Return a file under ``config/`` by its relative name (``arm.yaml``, ``scenarios/setpoint.yaml``)."""
    return share_dir() / "config" / name


def msg_defs_path(name: str) -> Path:
    """Return a file under ``msg_defs/``."""
    return share_dir() / "msg_defs" / name
