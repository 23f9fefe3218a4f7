"""The arm as RViz/Foxglove markers, built from the engine's state (no ROS).

:func:`arm_markers` returns plain :class:`Marker` values; ``messages.builders.marker_array`` turns them into the
``visualization_msgs/MarkerArray`` dict and ``messages.packers.pack_marker_array`` into its CDR bytes (the
same bytes, checked by ``test/test_viz.py``). Namespaces and ids are stable, so each message replaces the
previous one's markers in the viewer:

- ``backbone`` 0: LINE_STRIP through the N + 1 section positions r_i (the backbone PoseArray's positions).
- ``sections`` 0: TRIANGLE_LIST of the cross-section discs, one per section, in the plane of d1, d2 (the
  first two columns of R_i). Each disc has three sectors, one per chamber (centred on the chamber's
  direction p_i, eq. 10), coloured by that chamber's pressure: blue at 0 Pa, red at ``pressure_scale``.
- ``setpoint`` 0: SPHERE at the set-point (when there is one).
- ``tip_frame`` 0, 1, 2: ARROWs along d1, d2, d3 of the tip section (red, green, blue).
- ``workspace`` 0: TRIANGLE_LIST of the reachable set's boundary (``workspace.source: computed``; the mesh of
  control/reachable.py), translucent, in the first message only (:func:`workspace_marker`).

The markers of a run's first state start with a DELETEALL (``start=True``), clearing what an earlier run left.
Positions are m in the base frame (``softarm_base``); colours RGBA in [0, 1].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from ..arm import ArmParameters

__all__ = [
    "ARROW",
    "DELETEALL",
    "LINE_STRIP",
    "SPHERE",
    "TRIANGLE_LIST",
    "ArmGeometry",
    "Marker",
    "arm_markers",
    "pressure_color",
    "workspace_marker",
]

# visualization_msgs/Marker types and actions
ARROW, SPHERE, LINE_STRIP, TRIANGLE_LIST = 0, 2, 4, 11
ADD, DELETEALL = 0, 3

SECTOR_TRIANGLES = 4  # triangles per chamber sector of a disc (a 120 degree fan)
LOW, HIGH = np.array([0.15, 0.35, 1.0]), np.array([1.0, 0.15, 0.1])  # pressure colours at 0 and full scale


@dataclass(frozen=True)
class Marker:
    """One ``visualization_msgs/Marker`` as plain values (``points`` (n, 3) m, ``colors`` (n, 4) RGBA)."""

    ns: str
    id: int
    type: int
    action: int = ADD
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # x y z w
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))


@dataclass(frozen=True)
class ArmGeometry:
    """What the markers need of the arm: its radius, the chambers' directions, the colour scale."""

    radius: float  # m, of the cross-section discs
    chamber_angles: tuple[float, ...]  # rad, direction of p_i in the (d1, d2) plane (one per chamber)
    pressure_scale: float  # Pa drawn fully red
    line_width: float = 0.002  # m, backbone line and arrow shafts
    setpoint_diameter: float = 0.012  # m

    @classmethod
    def from_params(cls, params: ArmParameters, pressure_scale: float) -> ArmGeometry:
        """Build from ``ArmParameters`` (disc radius sqrt(A / pi); chamber directions of eq. 10)."""
        p = np.asarray(params.chamber_positions)
        angles = tuple(float(math.atan2(y, x)) for x, y in p[:, :2])
        if not any(np.hypot(p[:, 0], p[:, 1])):  # no chambers (offset 0): the usual layout
            angles = (math.pi, math.pi / 3, -math.pi / 3)
        return cls(
            radius=math.sqrt(float(params.area) / math.pi), chamber_angles=angles, pressure_scale=float(pressure_scale)
        )


def pressure_color(p: npt.ArrayLike, scale: float, alpha: float = 1.0) -> np.ndarray:
    """Return the RGBA colours (n, 4) of chamber pressures: blue at 0 Pa to red at ``scale`` (clipped)."""
    pa = np.asarray(p, dtype=float).reshape(-1)
    if scale > 0:
        f = pa / scale
        f[~(f > 0.0)] = 0.0  # (NaN and negative: blue)
        f[f > 1.0] = 1.0
    else:
        f = np.zeros_like(pa)
    out = np.empty((pa.size, 4))
    out[:, :3] = LOW + f[:, None] * (HIGH - LOW)
    out[:, 3] = alpha
    return out


@lru_cache(maxsize=8)
def _disc_unit_fans(angles: tuple[float, ...]) -> np.ndarray:
    """Vertices (3 chambers, SECTOR_TRIANGLES, 3 vertices, 2) of the unit-disc fans in the (d1, d2) plane."""
    out = np.zeros((3, SECTOR_TRIANGLES, 3, 2))
    for j, centre in enumerate(angles):
        edges = centre + np.linspace(-math.pi / 3, math.pi / 3, SECTOR_TRIANGLES + 1)
        cs = np.column_stack([np.cos(edges), np.sin(edges)])
        out[j, :, 1] = cs[:-1]
        out[j, :, 2] = cs[1:]  # vertex 0 is the centre (0, 0)
    out.flags.writeable = False
    return out


def arm_markers(
    r: np.ndarray,
    R: np.ndarray,
    pressure: npt.ArrayLike,
    geometry: ArmGeometry,
    setpoint: Sequence[float] | np.ndarray | None = None,
    start: bool = False,
) -> list[Marker]:
    """Return the markers of one state: section positions ``r`` (N+1, 3), rotations ``R`` (N+1, 3, 3)."""
    r = np.asarray(r, dtype=float)
    R = np.asarray(R, dtype=float)
    out: list[Marker] = []
    if start:
        out.append(Marker("", 0, ARROW, action=DELETEALL))
    w = geometry.line_width
    out.append(Marker("backbone", 0, LINE_STRIP, scale=(w, 0.0, 0.0), color=(0.9, 0.9, 0.9, 1.0), points=r.copy()))
    # discs: vertex = r_i + rho (c d1 + s d2), per section i, chamber j, triangle k, vertex v
    # (one matmul: the markers are drawn in the realtime loop at the backbone's rate)
    fans = geometry.radius * _disc_unit_fans(tuple(geometry.chamber_angles)).reshape(-1, 2)  # (3 T 3, 2)
    verts = r[:, None, :] + fans @ np.swapaxes(R[:, :, :2], 1, 2)  # (N+1, 3 T 3, 3): (c, s) . (d1, d2)
    n_sec = r.shape[0]
    chamber_colors = pressure_color(pressure, geometry.pressure_scale, alpha=0.85)  # (3, 4)
    colors = np.tile(np.repeat(chamber_colors, SECTOR_TRIANGLES * 3, axis=0), (n_sec, 1))
    out.append(Marker("sections", 0, TRIANGLE_LIST, points=verts.reshape(-1, 3), colors=colors))
    if setpoint is not None:
        d = geometry.setpoint_diameter
        out.append(
            Marker(
                "setpoint",
                0,
                SPHERE,
                position=(float(setpoint[0]), float(setpoint[1]), float(setpoint[2])),
                scale=(d, d, d),
                color=(0.1, 0.85, 0.2, 0.8),
            )
        )
    tip, Rt = r[-1], R[-1]
    length = 4.0 * geometry.radius
    for j, color in enumerate(((1.0, 0.0, 0.0, 1.0), (0.0, 1.0, 0.0, 1.0), (0.0, 0.0, 1.0, 1.0))):
        out.append(
            Marker(
                "tip_frame",
                j,
                ARROW,
                scale=(w, 2.0 * w, 3.0 * w),
                color=color,
                points=np.array([tip, tip + length * Rt[:, j]]),
            )
        )
    return out


def workspace_marker(triangles: npt.ArrayLike) -> Marker:
    """The ``workspace`` marker: the boundary mesh's triangles (T, 3, 3) (m, base frame), one translucent colour."""
    tri = np.asarray(triangles, dtype=float).reshape(-1, 3)
    return Marker("workspace", 0, TRIANGLE_LIST, color=(0.3, 0.7, 1.0, 0.15), points=tri.copy())
