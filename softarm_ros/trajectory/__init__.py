"""Tip set-point generators (no ROS): set-point sequences, the paper's double sine, waypoint files.

Each generator returns position, velocity and acceleration (:class:`SetPoint`) at any time, C2 in
time. :func:`from_section` builds one from a scenario's ``trajectory:`` section::

    trajectory: {type: setpoints, start: home, t0: 0.5, blend: 0.3,
                 points: [{z: 0.18, hold: 3.0}, {position: [0, 0, 0.2], hold: 3.0}]}
    trajectory: {type: double_sine, t0: 0.5, move: 2.0, fade: 1.0}
    trajectory: {type: waypoints, file: path.csv, start: home}
    trajectory: {type: circle, center: [0, 0, 0.21], radius: 0.005, period: 4.0, cycles: 2, t0: 0.5, blend: 1.0}

Set-points may leave the axis: ``{x: 0.003, y: -0.002, z: 0.195, hold: 2.0}`` (x and y default to 0, the axis).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError
from .blend import QuinticSegment, smoothstep5
from .generators import Circle, DoubleSine, SetPoint, SetpointSequence, Trajectory, Waypoints

__all__ = [
    "TRAJECTORY_TYPES",
    "Circle",
    "DoubleSine",
    "QuinticSegment",
    "SetPoint",
    "SetpointSequence",
    "Trajectory",
    "Waypoints",
    "from_section",
    "smoothstep5",
]

# type -> allowed keys (besides "type")
TRAJECTORY_TYPES: dict[str, tuple[str, ...]] = {
    "setpoints": ("start", "t0", "blend", "points"),
    "double_sine": ("start", "t0", "move", "fade", "z0", "amplitude", "periods"),
    "waypoints": ("start", "file"),
    "circle": ("start", "t0", "move", "blend", "center", "radius", "axis", "period", "cycles"),
}


def _number(section: Mapping[str, Any], key: str, default: float, lo: float = 0.0) -> float:
    value = section.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < lo:
        raise ScenarioError(f"trajectory.{key} = {value!r}: must be a finite number >= {lo:g}")
    return float(value)


def _start(section: Mapping[str, Any], home: np.ndarray | None) -> np.ndarray:
    start = section.get("start", "home")
    if start == "home":
        if home is None:
            raise ScenarioError("trajectory.start = home: the home position is not known here")
        return np.asarray(home, dtype=float).copy()
    if isinstance(start, (list, tuple)) and len(start) == 3:
        try:
            arr = np.asarray([float(x) for x in start])
        except (TypeError, ValueError):
            arr = np.full(3, np.nan)
        if np.all(np.isfinite(arr)):
            return arr
    raise ScenarioError(f"trajectory.start = {start!r}: must be 'home' or [x, y, z] in m")


def _coordinate(item: Mapping[str, Any], key: str, where: str, default: float | None) -> float:
    if key not in item:
        if default is None:
            raise ScenarioError(f"{where}: missing '{key}' (m)")
        return default
    value = item[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where}.{key} = {value!r}: must be a finite number (m)")
    return float(value)


def _point(item: Any, i: int) -> tuple[np.ndarray, float]:
    where = f"trajectory.points[{i}]"
    if not isinstance(item, Mapping):
        raise ScenarioError(
            f"{where}: expected a mapping like {{z: 0.18, hold: 3.0}} or {{x: 0.003, z: 0.195, hold: 2}}"
        )
    for key in item:
        if key not in ("position", "x", "y", "z", "hold"):
            raise ScenarioError(f"{where}: unknown key {key!r} (allowed: position, x, y, z, hold)")
    if ("position" in item) == ("z" in item):
        raise ScenarioError(f"{where}: give exactly one of 'position: [x, y, z]' or 'z' (with x, y: default 0)")
    if "z" in item:
        pos = np.array([_coordinate(item, k, where, d) for k, d in (("x", 0.0), ("y", 0.0), ("z", None))])
    else:
        if "x" in item or "y" in item:
            raise ScenarioError(f"{where}: x and y go with z, not with 'position'")
        raw = item["position"]
        ok = (
            isinstance(raw, (list, tuple))
            and len(raw) == 3
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in raw)
        )
        if not ok:
            raise ScenarioError(f"{where}.position = {raw!r}: must be [x, y, z], finite numbers in m")
        pos = np.asarray(raw, dtype=float)
    if "hold" not in item:
        raise ScenarioError(f"{where}: missing 'hold' (s)")
    hold = item["hold"]
    if isinstance(hold, bool) or not isinstance(hold, (int, float)) or not math.isfinite(hold) or hold <= 0:
        raise ScenarioError(f"{where}.hold = {hold!r}: must be a finite number > 0 (s)")
    return pos, float(hold)


def _vector(section: Mapping[str, Any], key: str, default: list[float] | None) -> np.ndarray:
    raw = section.get(key, default)
    ok = (
        isinstance(raw, (list, tuple))
        and len(raw) == 3
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in raw)
    )
    if not ok:
        raise ScenarioError(f"trajectory.{key} = {raw!r}: must be [x, y, z], three finite numbers")
    return np.asarray(raw, dtype=float)


def from_section(section: Any, home: np.ndarray | None = None, base_dir: Path | None = None) -> Trajectory:
    """Build a trajectory from a scenario's ``trajectory:`` section (``home``: the arm's initial tip)."""
    if not isinstance(section, Mapping):
        raise ScenarioError("trajectory: expected a mapping with a 'type' (" + ", ".join(TRAJECTORY_TYPES) + ")")
    kind = section.get("type")
    if kind not in TRAJECTORY_TYPES:
        raise ScenarioError(
            f"trajectory.type = {kind!r}: unknown trajectory type (one of " + ", ".join(TRAJECTORY_TYPES) + ")"
        )
    allowed = TRAJECTORY_TYPES[kind]
    for key in section:
        if key != "type" and key not in allowed:
            raise ScenarioError(f"trajectory: unknown key {key!r} for type {kind} (allowed: {', '.join(allowed)})")
    if kind == "setpoints":
        points = section.get("points")
        if not isinstance(points, list) or not points:
            raise ScenarioError("trajectory.points: expected a list of {z: ..., hold: ...} (at least one)")
        parsed = [_point(p, i) for i, p in enumerate(points)]
        return SetpointSequence(
            _start(section, home),
            [p for p, _ in parsed],
            [h for _, h in parsed],
            blend=_number(section, "blend", 0.3),
            t0=_number(section, "t0", 0.0),
        )
    if kind == "double_sine":
        periods = section.get("periods", [2.0, 3.0])
        if not (
            isinstance(periods, (list, tuple))
            and len(periods) == 2
            and all(isinstance(p, (int, float)) and not isinstance(p, bool) and p > 0 for p in periods)
        ):
            raise ScenarioError(f"trajectory.periods = {periods!r}: must be two positive numbers (s)")
        move = _number(section, "move", 2.0)
        if move <= 0:
            raise ScenarioError(f"trajectory.move = {move!r}: must be > 0 (s)")
        return DoubleSine(
            _start(section, home),
            t0=_number(section, "t0", 0.0),
            move=move,
            fade=_number(section, "fade", 1.0),
            z0=_number(section, "z0", 0.2, lo=-math.inf),
            amplitude=_number(section, "amplitude", 0.0125),
            periods=(float(periods[0]), float(periods[1])),
        )
    if kind == "circle":
        for key, what in (("center", "[x, y, z] in m"), ("radius", "m"), ("period", "s")):
            if key not in section:
                raise ScenarioError(f"trajectory.{key} is required for type circle ({what})")
        radius, period = _number(section, "radius", 0.0), _number(section, "period", 0.0)
        cycles, move = _number(section, "cycles", 1.0), _number(section, "move", 2.0)
        for key, value in (("radius", radius), ("period", period), ("cycles", cycles), ("move", move)):
            if value <= 0:
                raise ScenarioError(f"trajectory.{key} = {section.get(key)!r}: must be a finite number > 0")
        axis = _vector(section, "axis", [0.0, 0.0, 1.0])
        if not np.any(axis):
            raise ScenarioError("trajectory.axis = [0, 0, 0]: must not be zero")
        blend = _number(section, "blend", 1.0)
        if blend > cycles * period:
            raise ScenarioError(
                f"trajectory.blend = {blend:g}: must be at most cycles * period = {cycles * period:g} s"
            )
        return Circle(
            _start(section, home),
            _vector(section, "center", None),
            radius,
            period,
            cycles=cycles,
            axis=axis,
            t0=_number(section, "t0", 0.0),
            move=move,
            blend=blend,
        )
    # waypoints
    file = section.get("file")
    if not isinstance(file, str) or not file:
        raise ScenarioError("trajectory.file: a CSV path with rows t,x,y,z is required for type waypoints")
    path = Path(file)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    start = _start(section, home) if "start" in section else None
    return Waypoints.from_csv(path, start=start)
