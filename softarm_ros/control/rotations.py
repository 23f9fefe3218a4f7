"""Small rotation helpers the controller needs (kept here so control/ does not depend on model/)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["quaternion_to_matrix", "rotation_vector", "tilt_angle"]


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Return the rotation vector (axis × angle, rad) of a rotation matrix (log map)."""
    R = np.asarray(R, dtype=float)
    cos_a = max(-1.0, min(1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    angle = math.acos(cos_a)
    skew = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-6:
        return 0.5 * skew
    if angle > math.pi - 1e-6:  # near pi: take the axis from the symmetric part
        k = int(np.argmax(np.diag(R)))
        axis = (R[:, k] + np.eye(3)[k]) / math.sqrt(max(2.0 * (1.0 + R[k, k]), 1e-300))
        return angle * axis / np.linalg.norm(axis)
    return angle / (2.0 * math.sin(angle)) * skew


def tilt_angle(R: np.ndarray) -> float:
    """Return the angle (rad) between the tip axis R e3 and the base axis e3."""
    return math.acos(max(-1.0, min(1.0, float(np.asarray(R)[2, 2]))))


def quaternion_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Return the rotation matrix of a unit quaternion [x, y, z, w]."""
    x, y, z, w = (float(v) for v in q_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
