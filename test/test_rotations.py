"""Rotation conversions (tip pose, backbone, controller input) against scipy's independent implementation."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from softarm_ros.control import quaternion_to_matrix
from softarm_ros.model.rotations import quaternion_xyzw


def test_quaternions_match_scipy_on_random_rotations():
    rots = Rotation.random(200, random_state=7)
    for R, q_ref in zip(rots.as_matrix(), rots.as_quat()):  # scipy's order is also [x, y, z, w]
        q = quaternion_xyzw(R)
        q_ref = q_ref if q_ref[3] >= 0 else -q_ref  # the same sign convention (w >= 0)
        np.testing.assert_allclose(q, q_ref, atol=1e-12)
        np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-12)


def test_near_half_turn_rotations_take_every_branch():
    # Shepperd's method switches branch on the largest diagonal element; half turns about each axis exercise them.
    for axis in np.eye(3):
        R = Rotation.from_rotvec(axis * (np.pi - 1e-3)).as_matrix()
        q = quaternion_xyzw(R)
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), R, atol=1e-12)
        assert q[3] >= 0
