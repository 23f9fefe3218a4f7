"""Rotation conversions (tip pose, backbone, controller input) against scipy's independent implementation."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from softarm_ros.arm.rotations import quaternion_to_matrix, quaternion_xyzw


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


def test_a_batch_of_rotations_gives_each_one_the_bits_it_gets_alone():
    """The backbone's quaternions (a batch) and the tip pose's (one) come from one function: the backbone's last
    pose carries the tip pose's bits; and the batch matches scipy on every branch (half turns included)."""
    from softarm_ros.arm.rotations import quaternions_xyzw

    rots = Rotation.random(300, random_state=11).as_matrix()
    half = [Rotation.from_rotvec(axis * (np.pi - 1e-3)).as_matrix() for axis in np.eye(3)]
    Rs = np.concatenate([rots, np.array(half), np.eye(3)[None]])
    batch = np.array(quaternions_xyzw(Rs))
    assert np.array_equal(batch, np.array([quaternion_xyzw(R) for R in Rs]))
    ref = Rotation.from_matrix(Rs).as_quat()
    ref[ref[:, 3] < 0] *= -1.0
    np.testing.assert_allclose(batch, ref, atol=1e-12)


def test_the_tip_measurement_is_one_call_with_numpy_s_bits():
    """RodState.tip_values (one compiled call, what every loop feeds the controller): the tip quaternion is
    quaternion_xyzw(R(L)) and the base-frame twist is R(L) q(L), R(L) omega(L) to the last bit of numpy's matmul."""
    from softarm_ros.model.kernel import NODE_FIELDS, NY
    from softarm_ros.model.state import RodState

    rng = np.random.default_rng(5)
    for R in Rotation.random(500, random_state=13).as_matrix():
        Y = rng.standard_normal((3, NY))
        Y[-1, NODE_FIELDS["R"]] = R.reshape(9)
        st = RodState(0.0, np.zeros(3), Y, np.zeros((3, 12)))
        tip = st.tip_values()
        assert np.array_equal(tip[:4], quaternion_xyzw(R))
        assert np.array_equal(tip[4:7], R @ Y[-1, NODE_FIELDS["q"]])
        assert np.array_equal(tip[7:], R @ Y[-1, NODE_FIELDS["w"]])
        assert np.array_equal(st.tip_velocity, tip[4:7]) and np.array_equal(st.tip_quaternion, tip[:4])
