"""The reachable tip workspace: set-points outside it are clamped to it (docs/graph.md, "Workspace").

A set-point the arm cannot reach (z = 5 m, z = -1 m, or far off the axis) only winds the controller's integral
up and saturates the pressures. ``workspace.z_min`` / ``workspace.z_max`` bound the tip height and
``workspace.radius`` its distance from the base axis (sqrt(x^2 + y^2)), all in the base frame. A clamped
set-point is held on the boundary: the clamped components of its velocity and acceleration are zeroed. The
trajectory node, the controller node and the one-process runner apply the same rule (:meth:`Workspace.clamp`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..config import settings

__all__ = ["Workspace"]


@dataclass(frozen=True)
class Workspace:
    """Tip height range and radius (m, base frame; ``workspace.*`` of config/controller.yaml)."""

    GROUP: ClassVar[str] = "workspace"

    z_min: float
    z_max: float
    radius: float

    @classmethod
    def from_config(cls, params: Mapping[str, Any]) -> Workspace:
        """Build from ``workspace.z_min``, ``workspace.z_max``, ``workspace.radius`` (a missing key: the default)."""
        return settings(cls, params)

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
