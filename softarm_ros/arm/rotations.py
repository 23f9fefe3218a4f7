"""Rotations, one module for the model, the controller, the messages and the plots (quaternions ROS order [x, y, z, w]).

- :func:`quaternion_xyzw` / :func:`quaternions_xyzw`: rotation matrix to quaternion (Shepperd's method).
- These, :func:`quaternion_to_matrix` and :func:`rotation_vector` (the log map) are ``rotations.h``'s, the C that
  the model's and the controller's kernels include too, so the controller, the tip measurement
  (``RodState.tip_values``) and these helpers compute them once, the same way (compiled as ``arm._rotations``).
- :func:`tilt_angle` (of a matrix) and :func:`quaternion_tilt` (of quaternions' x and y): the angle between the tip
  axis R e3 and the base axis e3.
"""

from __future__ import annotations

import importlib
import math

import numpy as np

# the compiled functions (arm/_rotations.c), installed by setup.py
_rotations = importlib.import_module("softarm_ros.arm._rotations")

__all__ = [
    "quaternion_tilt",
    "quaternion_to_matrix",
    "quaternion_xyzw",
    "quaternions_xyzw",
    "rotation_vector",
    "tilt_angle",
]


def _vec(x: object, n: int) -> np.ndarray:
    """A fresh C-contiguous float64 copy of x, flattened to n values."""
    return np.array(x, dtype=np.float64).reshape(n)


def quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Return the unit quaternion of a rotation matrix (Shepperd's method).

    Parameters
    ----------
    R : (3, 3) rotation matrix (any array of 9 values, row-major).

    Returns
    -------
    (4,) float64 array [x, y, z, w], w >= 0.
    """
    out = np.empty(4)
    _rotations.matrices_to_quaternions(_vec(R, 9), out)
    return out


def quaternions_xyzw(R: np.ndarray) -> list[list[float]]:
    """Return the unit quaternions of rotation matrices, as lists of floats.

    One compiled function for one matrix or many, and for the tip measurement (``RodState.tip_values``), so the
    tip pose and the backbone's last pose carry the same bits.

    Parameters
    ----------
    R : (n, 3, 3) rotation matrices (any array of 9 n values).

    Returns
    -------
    n lists [x, y, z, w], w >= 0.
    """
    R = np.ascontiguousarray(R, dtype=float).reshape(-1, 9)
    out = np.empty((len(R), 4))
    _rotations.matrices_to_quaternions(R, out)
    return out.tolist()


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Return the rotation vector (axis × angle, rad) of a rotation matrix (the log map).

    Parameters
    ----------
    R : (3, 3) rotation matrix.

    Returns
    -------
    (3,) float64 array.
    """
    out = np.empty(3)
    _rotations.rotation_vector(_vec(R, 9), out)
    return out


def tilt_angle(R: np.ndarray) -> float:
    """Return the angle (rad) between the tip axis R e3 and the base axis e3."""
    return math.acos(max(-1.0, min(1.0, float(np.asarray(R)[2, 2]))))


def quaternion_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Return the rotation matrix of a quaternion.

    Parameters
    ----------
    q_xyzw : (4,) quaternion [x, y, z, w] (normalised first).

    Returns
    -------
    (3, 3) float64 rotation matrix.
    """
    out = np.empty((3, 3))
    _rotations.quaternion_to_matrix(_vec(q_xyzw, 4), out)
    return out


def quaternion_tilt(qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
    """Return the tilt angles (rad) of unit quaternions given by their x and y: (R e3)_z = 1 - 2 (qx^2 + qy^2)."""
    return np.arccos(np.clip(1.0 - 2.0 * (qx**2 + qy**2), -1.0, 1.0))
