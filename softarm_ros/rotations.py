"""Rotations, one module for the model, the controller, the messages and the plots (quaternions ROS order [x, y, z, w]).

- :func:`quaternion_xyzw` / :func:`quaternions_xyzw`: rotation matrix to quaternion (Shepperd's method).
- These, :func:`quaternion_to_matrix` and :func:`rotation_vector` (the log map) are the controller kernel's
  (``_smc.c``), so the controller, the tip measurement (``RodState.tip_values``) and these helpers compute them
  once, the same way; the kernel is loaded on the first call (this module imports neither ``model`` nor
  ``control``, which both import it).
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


def quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Return the unit quaternion [x, y, z, w] (w >= 0) of a rotation matrix (Shepperd's method)."""
    from .control._native import LIB, ptr, vec

    R = vec(R, 9)
    out = np.empty(4)
    LIB.smc_matrices_to_quaternions(ptr(R), 1, ptr(out))
    return out


def quaternions_xyzw(R: np.ndarray) -> list[list[float]]:
    """Return the unit quaternions [x, y, z, w] (w >= 0) of rotation matrices (n, 3, 3), as lists of floats.

    One compiled function (``smc_matrix_to_quaternion``) for one matrix or many, and for the tip measurement
    (``RodState.tip_values``), so the tip pose and the backbone's last pose carry the same bits.
    """
    from .control._native import LIB, ptr

    R = np.ascontiguousarray(R, dtype=float).reshape(-1, 9)
    out = np.empty((len(R), 4))
    LIB.smc_matrices_to_quaternions(ptr(R), len(R), ptr(out))
    return out.tolist()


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
