"""Rotation matrix to quaternion (ROS order [x, y, z, w]); the inverse, for the controller, is in control/."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["quaternion_xyzw", "quaternions_xyzw"]


def _shepperd(r: list[list[float]]) -> list[float]:
    """[x, y, z, w] (w >= 0, unit) of one rotation matrix given as nested lists (Shepperd's method).

    Plain float arithmetic (IEEE double, as numpy's): a few microseconds a matrix, where numpy's per-call
    overhead on 3 x 3 arrays costs ten times that; one function for one matrix or many, so the tip pose
    and the backbone's last pose carry the same bits.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        x, y, z, w = (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s, 0.25 * s
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        x, y, z, w = 0.25 * s, (r01 + r10) / s, (r02 + r20) / s, (r21 - r12) / s
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        x, y, z, w = (r01 + r10) / s, 0.25 * s, (r12 + r21) / s, (r02 - r20) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        x, y, z, w = (r02 + r20) / s, (r12 + r21) / s, 0.25 * s, (r10 - r01) / s
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return [x / norm, y / norm, z / norm, w / norm]


def quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Return the unit quaternion [x, y, z, w] (w >= 0) of a rotation matrix (Shepperd's method)."""
    return np.array(_shepperd(np.asarray(R, dtype=float).reshape(3, 3).tolist()))


def quaternions_xyzw(R: np.ndarray) -> list[list[float]]:
    """Return the unit quaternions [x, y, z, w] (w >= 0) of rotation matrices (n, 3, 3), as lists of floats."""
    return [_shepperd(r) for r in np.asarray(R, dtype=float).reshape(-1, 3, 3).tolist()]
