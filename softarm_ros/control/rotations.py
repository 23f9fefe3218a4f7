"""Small rotation helpers the controller needs (kept here so control/ does not depend on model/).

The log map and the quaternion-to-matrix conversion are the controller kernel's (``_smc.c``), so the
controller and these helpers compute them once, the same way.
"""

from __future__ import annotations

import math

import numpy as np

from ._native import LIB, ptr, vec

__all__ = ["quaternion_to_matrix", "rotation_vector", "tilt_angle"]


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Return the rotation vector (axis × angle, rad) of a rotation matrix (log map)."""
    R = vec(R, 9)
    out = np.empty(3)
    LIB.smc_rotation_vector(ptr(R), ptr(out))
    return out


def tilt_angle(R: np.ndarray) -> float:
    """Return the angle (rad) between the tip axis R e3 and the base axis e3."""
    return math.acos(max(-1.0, min(1.0, float(np.asarray(R)[2, 2]))))


def quaternion_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Return the rotation matrix of a unit quaternion [x, y, z, w] (normalised first)."""
    q = vec(q_xyzw, 4)
    out = np.empty((3, 3))
    LIB.smc_quaternion_to_matrix(ptr(q), ptr(out))
    return out
