"""The arm's ground floor: its parameters derive the physics once (eq. 10, 12) and its C is shared (that it imports
nothing above it, and the model and the controller not each other, is test_layers.py's: docs/architecture.md)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from softarm_ros import config
from softarm_ros.arm import ArmParameters
from softarm_ros.arm.rotations import quaternion_xyzw
from softarm_ros.control import SlidingModeController, TipWrenchEstimator, controller_defaults
from softarm_ros.control._native import TIP as CONTROL_TIP
from softarm_ros.model import CosseratArm
from softarm_ros.model.kernel import NODE_FIELDS, NY
from softarm_ros.model.state import NODE_LAYOUT, RodState


def test_the_derived_physics_is_eq_10_and_12():
    arm = config.settings(ArmParameters, {})
    E, nu, A, eta, I = 350e3, 0.48, 0.6e-3, 1500.0, np.array([3e-6, 3e-6, 6e-6])
    G = E / (2 * (1 + nu))
    assert arm.shear_modulus == G
    np.testing.assert_allclose(arm.linear_stiffness, [G * A, G * A, E * A], rtol=1e-15)
    np.testing.assert_allclose(arm.angular_stiffness, [E * I[0], E * I[1], G * I[2]], rtol=1e-15)
    np.testing.assert_allclose(arm.linear_damping, [eta * A, eta * A, 3 * eta * A], rtol=1e-15)
    np.testing.assert_allclose(arm.angular_damping, [3 * eta * I[0], 3 * eta * I[1], eta * I[2]], rtol=1e-15)
    assert arm.chamber_area == math.pi * 0.01**2 and arm.mass_per_length == 1100.0 * A
    d = 0.03
    np.testing.assert_allclose(
        arm.chamber_positions, [[-d, 0, 0], [d / 2, math.sqrt(3) * d / 2, 0], [d / 2, -math.sqrt(3) * d / 2, 0]]
    )


def test_the_model_the_controller_and_the_estimator_read_the_one_object():
    p = controller_defaults()
    arm = config.settings(ArmParameters, p)
    rod = CosseratArm(arm)._rod
    assert list(rod.Kl) == list(arm.linear_stiffness) and list(rod.Vt) == list(arm.angular_damping)
    assert list(rod.p) == list(arm.chamber_positions.ravel()) and rod.rhoA == arm.mass_per_length
    est = TipWrenchEstimator(arm)
    assert (est.EA, est.VA) == (arm.linear_stiffness[2], arm.linear_damping[2])
    assert np.array_equal(est.K_theta, arm.angular_stiffness) and np.array_equal(est.V_theta, arm.angular_damping)
    ctl = SlidingModeController.from_config(p)
    assert list(ctl.native.areas) == [arm.chamber_area] * 3
    assert np.array_equal(ctl.chambers.positions, arm.chamber_positions)


def test_the_model_s_and_the_controller_s_tip_measurements_carry_the_same_bits():
    """Both kernels include arm/rotations.h: the model's tip() and the controller's give one result."""
    rng = np.random.default_rng(3)
    for R in Rotation.random(300, random_state=17).as_matrix():
        Y = rng.standard_normal((4, NY))
        Y[-1, NODE_FIELDS["R"]] = R.reshape(9)
        model_tip = RodState(0.0, np.zeros(4), Y, np.zeros((4, 12))).tip_values()
        control_tip = np.empty(10)
        CONTROL_TIP(Y, NODE_LAYOUT, control_tip)
        assert np.array_equal(model_tip, control_tip)
        assert np.array_equal(model_tip[:4], quaternion_xyzw(R))
