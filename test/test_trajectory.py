"""Set-point generators: boundary conditions, C2 continuity, the paper's double sine, waypoint files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softarm_ros.errors import ScenarioError
from softarm_ros.trajectory import DoubleSine, QuinticSegment, SetpointSequence, Waypoints, from_section

HOME = np.array([0.0, 0.0, 0.1720338])


def _check_c2(traj, times, h=1e-6, tol_v=1e-6, tol_a=1e-5):
    """Velocity and acceleration are the derivatives of position and velocity (central differences
    across each time, so a jump in either fails), and acceleration's left and right limits agree."""
    for t in times:
        lo, hi = traj.sample(t - h), traj.sample(t + h)
        mid = traj.sample(t)
        np.testing.assert_allclose((hi.position - lo.position) / (2 * h), mid.velocity, atol=tol_v, rtol=1e-4)
        np.testing.assert_allclose((hi.velocity - lo.velocity) / (2 * h), mid.acceleration, atol=tol_a, rtol=1e-3)
        # a jump in position or velocity would break the difference checks above; one in acceleration this:
        np.testing.assert_allclose(hi.acceleration, lo.acceleration, atol=1e-3)


def test_quintic_meets_all_six_boundary_conditions():
    p0, v0, a0 = np.array([0.0, 1.0, 2.0]), np.array([0.1, -0.2, 0.0]), np.array([1.0, 0.0, -3.0])
    p1, v1, a1 = np.array([1.0, 0.0, 2.5]), np.array([0.0, 0.3, 0.0]), np.array([0.0, 2.0, 0.5])
    seg = QuinticSegment(2.0, 1.5, p0, v0, a0, p1, v1, a1)
    for t, (p, v, a) in ((2.0, (p0, v0, a0)), (3.5, (p1, v1, a1))):
        pp, vv, aa = seg.sample(t)
        np.testing.assert_allclose(pp, p, atol=1e-12)
        np.testing.assert_allclose(vv, v, atol=1e-12)
        np.testing.assert_allclose(aa, a, atol=1e-11)


def test_minimum_jerk_step_closed_form():
    # rest-to-rest minimum jerk: mid-point at half the step with the peak velocity 15/8 * step / T
    seq = SetpointSequence(HOME, [np.array([0.0, 0.0, 0.2])], [3.0], blend=0.4, t0=1.0)
    step = 0.2 - HOME[2]
    mid = seq.sample(1.2)
    assert mid.position[2] == pytest.approx(HOME[2] + step / 2, abs=1e-15)
    assert mid.velocity[2] == pytest.approx(15.0 / 8.0 * step / 0.4, rel=1e-12)
    assert mid.acceleration[2] == pytest.approx(0.0, abs=1e-12)
    # s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 at tau = 0.25
    tau = 0.25
    assert seq.sample(1.0 + tau * 0.4).position[2] == pytest.approx(
        HOME[2] + step * (10 * tau**3 - 15 * tau**4 + 6 * tau**5), abs=1e-15
    )
    assert seq.sample(0.5).position[2] == HOME[2]
    assert seq.sample(3.9).position[2] == 0.2


def test_setpoint_sequence_is_c2_and_holds():
    pts = [np.array([0.0, 0.0, 0.18]), np.array([0.0, 0.0, 0.2]), np.array([0.0, 0.0, 0.19])]
    seq = SetpointSequence(HOME, pts, [2.0, 2.0, 2.0], blend=0.3, t0=0.5)
    assert seq.events() == [(0.5, 2.5), (2.5, 4.5), (4.5, 6.5)]
    _check_c2(seq, [0.5, 0.6, 0.8, 2.5, 2.65, 2.8, 4.5, 4.7], tol_a=2e-4)
    for t, z in ((2.49, 0.18), (4.49, 0.2), (9.0, 0.19)):
        sp = seq.sample(t)
        assert sp.position[2] == z and not np.any(sp.velocity) and not np.any(sp.acceleration)


def test_raw_steps_with_zero_blend():
    seq = SetpointSequence(HOME, [np.array([0.0, 0.0, 0.18])], [1.0], blend=0.0, t0=0.5)
    assert seq.sample(0.4999).position[2] == HOME[2]
    assert seq.sample(0.5).position[2] == 0.18


def test_double_sine_is_the_papers_formula_after_the_fade():
    ds = DoubleSine(HOME, t0=0.5, move=2.0, fade=1.0)
    for tau in (1.0, 1.37, 2.5, 4.0, 7.77):
        sp = ds.sample(2.5 + tau)
        # z = 0.2 + 0.025/2 (sin(w1 t + 3 pi/2) + sin(w2 t + 3 pi/2)), w_i = 2 pi / T_i, T = 2, 3 (section 5.2)
        z = 0.2 + 0.025 / 2 * (
            math.sin(math.pi * tau + 1.5 * math.pi) + math.sin(2 * math.pi * tau / 3 + 1.5 * math.pi)
        )
        dz = 0.0125 * (
            math.pi * math.cos(math.pi * tau + 1.5 * math.pi)
            + 2 * math.pi / 3 * math.cos(2 * math.pi * tau / 3 + 1.5 * math.pi)
        )
        assert sp.position[2] == pytest.approx(z, abs=1e-15)
        assert sp.velocity[2] == pytest.approx(dz, abs=1e-14)
        assert sp.position[0] == 0.0 and sp.position[1] == 0.0


def test_double_sine_join_is_smooth_and_starts_at_0_175():
    ds = DoubleSine(HOME, t0=0.5, move=2.0, fade=1.0)
    start = ds.sample(2.5)
    np.testing.assert_allclose(start.position, [0.0, 0.0, 0.175], atol=1e-15)
    assert ds.sample(0.3).position[2] == HOME[2]
    _check_c2(ds, [0.5, 1.5, 2.5, 3.0, 3.5, 5.0], tol_a=2e-4)
    # the faded set-point stays between the lowest point and the paper's curve
    for t in np.linspace(2.5, 3.5, 41):
        tau = t - 2.5
        z_paper = 0.2 + 0.0125 * (
            math.sin(math.pi * tau + 1.5 * math.pi) + math.sin(2 * math.pi * tau / 3 + 1.5 * math.pi)
        )
        assert 0.175 - 1e-15 <= ds.sample(t).position[2] <= z_paper + 1e-15


def test_waypoints_pass_through_points_and_are_c2(tmp_path):
    path = tmp_path / "w.csv"
    path.write_text("t,x,y,z\n0.0,0,0,0.18\n1.0,0.001,0,0.19\n2.5,0,0.002,0.2\n4.0,0,0,0.185\n", encoding="utf-8")
    wp = Waypoints.from_csv(path)
    for t, p in ((0.0, [0, 0, 0.18]), (1.0, [0.001, 0, 0.19]), (2.5, [0, 0.002, 0.2]), (4.0, [0, 0, 0.185])):
        np.testing.assert_allclose(wp.sample(t).position, p, atol=1e-14)
    _check_c2(wp, [0.3, 1.0, 1.7, 2.5, 3.2, 4.0], tol_a=2e-4)
    end = wp.sample(10.0)
    assert end.position[2] == 0.185 and not np.any(end.velocity)


def test_waypoints_start_at_home(tmp_path):
    path = tmp_path / "w.csv"
    path.write_text("1.0,0,0,0.19\n2.0,0,0,0.2\n", encoding="utf-8")
    traj = from_section({"type": "waypoints", "file": "w.csv", "start": "home"}, home=HOME, base_dir=tmp_path)
    np.testing.assert_allclose(traj.sample(0.0).position, HOME)
    np.testing.assert_allclose(traj.sample(1.0).position, [0, 0, 0.19])


@pytest.mark.parametrize(
    ("section", "message"),
    [
        ({"type": "spiral"}, "unknown trajectory type"),
        ({"type": "setpoints", "points": [{"z": 0.2, "hold": 1.0}], "speed": 3}, "unknown key 'speed'"),
        ({"type": "setpoints", "points": []}, "trajectory.points"),
        ({"type": "setpoints", "points": [{"z": 0.2}]}, "missing 'hold'"),
        ({"type": "setpoints", "blend": 2.0, "points": [{"z": 0.2, "hold": 1.0}]}, "must be finite and >= blend"),
        ({"type": "double_sine", "move": 0}, "trajectory.move"),
        ({"type": "waypoints"}, "trajectory.file"),
        ({"type": "waypoints", "file": "/nonexistent/w.csv"}, "cannot read"),
    ],
)
def test_bad_sections_are_one_line_errors(section, message):
    with pytest.raises(ScenarioError, match=message) as info:
        from_section(section, home=HOME)
    assert "\n" not in str(info.value)
