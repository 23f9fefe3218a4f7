"""The workspace clamp (control/workspace.py; docs/graph.md, "Workspace"): a set-point outside is put on the
boundary, and only the clamped components of its velocity and acceleration are zeroed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softarm_ros.control.workspace import Workspace

W = Workspace.from_config({"workspace.z_min": 0.165, "workspace.z_max": 0.25, "workspace.radius": 0.02})
V, A = [0.1, -0.2, 0.3], [1.0, 2.0, -3.0]


def test_radial_clamp_scales_x_y_onto_the_radius_and_zeroes_their_rates_only():
    """Outside the radius, inside the height range: (x, y) scaled onto the circle (direction kept), z and its
    velocity and acceleration untouched, v_x, v_y, a_x, a_y zero.

    With the radial branch zeroing the z rates instead of the x, y ones it failed: v = (0.1, -0.2, 0)."""
    r, v, a, clamped = W.clamp([0.03, 0.04, 0.2], V, A)
    assert clamped
    assert math.hypot(r[0], r[1]) == pytest.approx(0.02, rel=1e-15)
    np.testing.assert_allclose(r[:2], [0.012, 0.016], rtol=1e-15)  # 0.02 x (0.6, 0.8)
    assert r[2] == 0.2
    assert v.tolist() == [0.0, 0.0, 0.3] and a.tolist() == [0.0, 0.0, -3.0]


def test_height_clamp_zeroes_the_z_rates_only():
    """Above z_max and below z_min, inside the radius: z on the bound, v_z and a_z zero, x, y and their rates kept."""
    for z, bound in ((5.0, 0.25), (-1.0, 0.165)):
        r, v, a, clamped = W.clamp([0.001, -0.002, z], V, A)
        assert clamped and r.tolist() == [0.001, -0.002, bound]
        assert v.tolist() == [0.1, -0.2, 0.0] and a.tolist() == [1.0, 2.0, 0.0]


def test_both_clamps_zero_every_rate_and_inside_nothing_changes():
    r, v, a, clamped = W.clamp([0.0, -0.5, 1.0], V, A)
    assert clamped and r.tolist() == [0.0, -0.02, 0.25]
    assert v.tolist() == [0.0, 0.0, 0.0] and a.tolist() == [0.0, 0.0, 0.0]
    inside = [0.01, 0.01, 0.2]
    r, v, a, clamped = W.clamp(inside, V, A)
    assert not clamped and r.tolist() == inside and v.tolist() == V and a.tolist() == A
    assert W.contains(inside) and not W.contains([0.03, 0.04, 0.2])
