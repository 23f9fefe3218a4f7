"""Rotations, one module for the model, the controller, the messages and the plots (quaternions ROS order [x, y, z, w]).

- :func:`quaternion_xyzw` / :func:`quaternions_xyzw`: rotation matrix to quaternion (Shepperd's method, plain floats).
- :func:`quaternion_to_matrix` and :func:`rotation_vector` (the log map) are the controller kernel's (``_smc.c``), so
  the controller and these helpers compute them once, the same way; the kernel is loaded on the first call (this
  module imports neither ``model`` nor ``control``, which both import it).
- :func:`tilt_angle` (of a matrix) and :func:`quaternion_tilt` (of quaternions' x and y): the angle between the tip
  axis R e3 and the base axis e3.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "quaternion_tilt",
    "quaternion_to_matrix",
    "quaternion_xyzw",
    "quaternions_xyzw",
    "rotation_vector",
    "tilt_angle",
]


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


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Return the rotation vector (axis × angle, rad) of a rotation matrix (log map)."""
    from .control._native import LIB, ptr, vec

    R = vec(R, 9)
    out = np.empty(3)
    LIB.smc_rotation_vector(ptr(R), ptr(out))
    return out


def tilt_angle(R: np.ndarray) -> float:
    """Return the angle (rad) between the tip axis R e3 and the base axis e3."""
    return math.acos(max(-1.0, min(1.0, float(np.asarray(R)[2, 2]))))


def quaternion_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Return the rotation matrix of a unit quaternion [x, y, z, w] (normalised first)."""
    from .control._native import LIB, ptr, vec

    q = vec(q_xyzw, 4)
    out = np.empty((3, 3))
    LIB.smc_quaternion_to_matrix(ptr(q), ptr(out))
    return out


def quaternion_tilt(qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
    """Return the tilt angles (rad) of unit quaternions given by their x and y: (R e3)_z = 1 - 2 (qx^2 + qy^2)."""
    return np.arccos(np.clip(1.0 - 2.0 * (qx**2 + qy**2), -1.0, 1.0))
