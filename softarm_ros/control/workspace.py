"""The reachable tip workspace: set-points outside it are clamped to it (docs/graph.md, "Workspace").

A set-point the arm cannot reach (z = 5 m, z = -1 m, or far off the axis) only winds the controller's integral
up and saturates the pressures. ``workspace.z_min`` / ``workspace.z_max`` bound the tip height and
``workspace.radius`` its distance from the base axis (sqrt(x^2 + y^2)), all in the base frame. A clamped
set-point is held on the boundary: the clamped components of its velocity and acceleration are zeroed. The
trajectory node, the controller node and the one-process runner apply the same rule (:meth:`Workspace.clamp`).
``workspace.source: computed`` adds the reachable set of the pressure cube (:class:`ClampedWorkspace`, over
control/reachable.py's :class:`~softarm_ros.control.reachable.ComputedWorkspace`); the box stays an extra limit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..config import settings

__all__ = ["ClampedWorkspace", "Workspace"]


@dataclass(frozen=True)
class Workspace:
    """Tip height range and radius (m, base frame; ``workspace.*`` of config/controller.yaml)."""

    GROUP: ClassVar[str] = "workspace"

    z_min: float
    z_max: float
    radius: float
    source: str  # "box": these limits only; "computed": also the reachable set (sim/workspace.py builds it)
    resolution: int  # pressure grid points per axis of the computed workspace (control/reachable.py)

    @classmethod
    def from_config(cls, params: Mapping[str, Any]) -> Workspace:
        """Build from ``workspace.*`` (a missing key: the default)."""
        return settings(cls, params)

    def describe(self) -> str:
        """The limits, for a warning."""
        return f"z in [{self.z_min:g}, {self.z_max:g}] m, radius {self.radius:g} m"

    def contains(self, position: Any) -> bool:
        """Whether a position is inside (boundary included)."""
        r = np.asarray(position, dtype=float)
        return bool(self.z_min <= r[2] <= self.z_max and math.hypot(r[0], r[1]) <= self.radius)

    def clamp(
        self, position: Any, velocity: Any = None, acceleration: Any = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Return (position, velocity, acceleration, clamped): inside unchanged, outside on the boundary."""
        r = np.array(position, dtype=float)
        v = np.zeros(3) if velocity is None else np.array(velocity, dtype=float)
        a = np.zeros(3) if acceleration is None else np.array(acceleration, dtype=float)
        clamped = False
        if not self.z_min <= r[2] <= self.z_max:
            r[2] = min(max(r[2], self.z_min), self.z_max)
            v[2] = a[2] = 0.0
            clamped = True
        rho = math.hypot(r[0], r[1])
        if rho > self.radius:
            scale = self.radius / rho
            r[0] *= scale
            r[1] *= scale
            v[:2] = 0.0
            a[:2] = 0.0
            clamped = True
        return r, v, a, clamped


@dataclass(frozen=True)
class ClampedWorkspace:
    """The box, then the computed reachable set (``workspace.source: computed``): what passes both is reachable."""

    box: Workspace
    reachable: Any  # a control.reachable.ComputedWorkspace (with its model attached)

    @property
    def z_min(self) -> float:
        """The box's lowest height."""
        return self.box.z_min

    @property
    def z_max(self) -> float:
        """The box's highest height."""
        return self.box.z_max

    @property
    def radius(self) -> float:
        """The box's radius."""
        return self.box.radius

    def describe(self) -> str:
        """The limits, for a warning."""
        lo, hi = self.reachable.z_range
        return f"{self.box.describe()}, and the reachable set of the pressure cube (z in [{lo:.6g}, {hi:.6g}] m)"

    def contains(self, position: Any) -> bool:
        """Whether a position is inside both."""
        return self.box.contains(position) and bool(self.reachable.contains(position))

    def clamp(
        self, position: Any, velocity: Any = None, acceleration: Any = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """The box's clamp, then the reachable set's (the nearest reachable point, at rest); a point well inside both
        (the usual case: checked in floats, a few us) comes back as given."""
        if velocity is not None and acceleration is not None:
            x, y, z = (float(c) for c in position)
            b = self.box
            if b.z_min <= z <= b.z_max and math.hypot(x, y) <= b.radius and self.reachable.inside(x, y, z):
                return position, velocity, acceleration, False
        r, v, a, boxed = self.box.clamp(position, velocity, acceleration)
        r, v, a, outside = self.reachable.clamp(r, v, a)
        return r, v, a, boxed or outside
