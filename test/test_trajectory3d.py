"""3-D set-points (x, y, z) and the circle trajectory against their closed forms (softarm_ros/trajectory)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softarm_ros.errors import ScenarioError
from softarm_ros.paths import config_path
from softarm_ros.sim.scenario import load_scenario
from softarm_ros.trajectory import Circle, from_section

HOME = np.array([0.0, 0.0, 0.1720338])
SECTION = {
    "type": "circle",
    "center": [0.0, 0.0, 0.21],
    "radius": 0.005,
    "period": 4.0,
    "cycles": 2,
    "t0": 0.5,
    "move": 2.0,
    "blend": 1.0,
}


def test_setpoints_take_x_and_y_defaulting_to_the_axis():
    traj = from_section(
        {
            "type": "setpoints",
            "blend": 0.0,
            "points": [{"x": 0.003, "y": -0.002, "z": 0.195, "hold": 2.0}, {"z": 0.2, "hold": 1.0}],
        },
        home=HOME,
    )
    np.testing.assert_array_equal(traj.sample(1.0).position, [0.003, -0.002, 0.195])
    np.testing.assert_array_equal(traj.sample(2.5).position, [0.0, 0.0, 0.2])


@pytest.mark.parametrize(
    "point, words",
    [
        ({"x": 0.003, "hold": 1.0}, ["exactly one of"]),
        ({"x": "a", "z": 0.2, "hold": 1.0}, ["points[0].x", "finite"]),
        ({"y": math.nan, "z": 0.2, "hold": 1.0}, ["points[0].y"]),
        ({"position": [0, 0, 0.2], "x": 0.0, "hold": 1.0}, ["x and y go with z"]),
        ({"w": 1, "z": 0.2, "hold": 1.0}, ["unknown key 'w'", "x, y, z"]),
    ],
)
def test_bad_3d_points_name_the_key(point, words):
    with pytest.raises(ScenarioError) as err:
        from_section({"type": "setpoints", "points": [point]}, home=HOME)
    assert all(w in str(err.value) for w in words), str(err.value)


def test_circle_at_full_rate_is_the_closed_form():
    traj = from_section(SECTION, home=HOME)
    assert isinstance(traj, Circle)
    w, R, c = 2 * math.pi / 4.0, 0.005, np.array([0.0, 0.0, 0.21])
    t_full = traj.circle_start + traj.blend  # the rate is omega from here; phi = omega b / 2 there
    for t in np.linspace(t_full, t_full + traj.steady, 37):
        phi = w * traj.blend / 2 + w * (t - t_full)
        sp = traj.sample(t)
        u = np.array([math.cos(phi), math.sin(phi), 0.0])
        du = np.array([-math.sin(phi), math.cos(phi), 0.0])
        np.testing.assert_allclose(sp.position, c + R * u, atol=1e-15)
        np.testing.assert_allclose(sp.velocity, R * w * du, atol=1e-15)
        np.testing.assert_allclose(sp.acceleration, -R * w * w * u, atol=1e-15)  # centripetal, R omega^2


def test_circle_rates_are_the_derivatives_everywhere_and_c2():
    traj = from_section(SECTION, home=HOME)
    h = 1e-5
    for t in np.linspace(0.0, traj.end_time + 0.5, 1201):
        p0, p1 = traj.sample(t - h), traj.sample(t + h)
        sp = traj.sample(t)
        np.testing.assert_allclose((p1.position - p0.position) / (2 * h), sp.velocity, atol=2e-8)
        np.testing.assert_allclose((p1.velocity - p0.velocity) / (2 * h), sp.acceleration, atol=2e-6)
    # C2 at every junction: the move's end, the fades' ends, the end
    for t in (traj.circle_start, traj.circle_start + traj.blend, traj.circle_end - traj.blend, traj.circle_end):
        a, b = traj.sample(t - 1e-9), traj.sample(t + 1e-9)
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y, atol=1e-9)


def test_circle_starts_and_ends_at_rest_after_exactly_its_cycles():
    traj = from_section(SECTION, home=HOME)
    first = np.array([0.005, 0.0, 0.21])
    np.testing.assert_array_equal(traj.sample(0.0).position, HOME)
    np.testing.assert_allclose(traj.sample(traj.circle_start).position, first, atol=1e-15)
    end = traj.sample(traj.end_time + 1.0)
    np.testing.assert_allclose(end.position, first, atol=1e-15)  # 2 cycles: back at the first point
    assert not np.any(end.velocity) and not np.any(end.acceleration)
    assert traj.phase(traj.circle_end - traj.circle_start)[0] == pytest.approx(2 * 2 * math.pi, abs=1e-12)
    assert traj.circle_end == pytest.approx(0.5 + 2.0 + 2 * 4.0 + 1.0)  # the fades each add half a blend


def test_tilted_circle_lies_in_its_plane():
    sec = {**SECTION, "axis": [1.0, 1.0, 1.0], "cycles": 1.25}
    traj = from_section(sec, home=HOME)
    n = np.ones(3) / math.sqrt(3)
    c = np.array(SECTION["center"])
    for t in np.linspace(traj.circle_start, traj.end_time, 50):
        d = traj.sample(t).position - c
        assert abs(d @ n) < 1e-15 and np.linalg.norm(d) == pytest.approx(0.005, abs=1e-15)


@pytest.mark.parametrize(
    "change, words",
    [
        ({"radius": 0}, ["trajectory.radius", "> 0"]),
        ({"period": -1}, ["trajectory.period"]),
        ({"axis": [0, 0, 0]}, ["trajectory.axis"]),
        ({"center": [0, 0]}, ["trajectory.center"]),
        ({"blend": 9.0}, ["trajectory.blend", "cycles * period"]),
        ({"spin": 1}, ["unknown key 'spin'"]),
    ],
)
def test_bad_circle_sections_name_the_key(change, words):
    with pytest.raises(ScenarioError) as err:
        from_section({**SECTION, **change}, home=HOME)
    assert all(w in str(err.value) for w in words), str(err.value)


@pytest.mark.parametrize("name", ["circle", "waypoints3d"])
def test_shipped_3d_scenarios_load(name):
    sc = load_scenario(config_path(f"scenarios/{name}.yaml"))
    traj = sc.make_trajectory(HOME)
    assert traj.end_time < sc.duration
