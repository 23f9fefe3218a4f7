"""The emulated motion capture (softarm_ros.sim.sensor): rate and stamps on the grid, the capture frame and the
marker against poses computed by hand (a y-up capture frame, a yaw, an offset), the noise's std within its sampling
error, dropouts, latency, reproducibility, and bad values rejected with the key named."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softarm_ros import config
from softarm_ros.arm.hardware import SensorSettings
from softarm_ros.errors import ConfigError, ScenarioError
from softarm_ros.sim.scenario import scenario_from_text
from softarm_ros.sim.sensor import Sensor, sensor_for

DT = 0.001


def _sensor(dropouts=(), **values) -> Sensor:
    params = config.validate({f"sensor.{k}": v for k, v in values.items()})
    return Sensor(config.settings(SensorSettings, params), DT, dropouts)


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _matrix(q) -> np.ndarray:
    """R of a unit quaternion [x, y, z, w], written out."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _quaternion(axis, angle) -> list[float]:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return [*(a * math.sin(angle / 2)), math.cos(angle / 2)]


def _run(sensor: Sensor, n: int, r=(0.0, 0.0, 0.17), rot=None):
    rot = np.eye(3) if rot is None else rot
    return [s for k in range(n) if (s := sensor.observe(k * DT, r, rot)) is not None]


def test_the_defaults_are_the_truth_itself_and_no_sensor():
    assert config.settings(SensorSettings, config.package_defaults()).ideal
    assert sensor_for(config.package_defaults(), DT) is None
    assert sensor_for(config.package_defaults(), DT, [(1.0, 2.0)]) is not None  # a dropout makes one


@pytest.mark.parametrize("rate", [120.0, 100.0, 250.0, 240.0, 333.0])
def test_the_rate_and_the_stamps_are_on_the_grid(rate):
    samples = _run(_sensor(rate=rate), 2000)  # 2 s
    assert len(samples) == math.ceil(2.0 * rate - 1e-9)
    stamps = np.array([s.stamp for s in samples])
    k = np.round(stamps / DT)
    np.testing.assert_allclose(stamps, k * DT, rtol=0, atol=1e-15)  # steps of the grid
    late = stamps - np.arange(len(samples)) / rate  # sample j at the first step at or after j / rate
    assert late.min() >= -1e-12 and late.max() < DT
    assert [s.delivery for s in samples] == [s.stamp for s in samples]  # no latency


def test_rate_zero_is_every_step_and_exact():
    samples = _run(_sensor(), 50, r=(0.01, -0.02, 0.16))
    assert [s.stamp for s in samples] == [k * DT for k in range(50)]
    for s in samples:
        assert s.position.tolist() == [0.01, -0.02, 0.16]
        assert s.quaternion.tolist() == [0.0, 0.0, 0.0, 1.0]


def test_a_y_up_capture_frame_with_a_yaw_and_a_marker_offset_against_poses_by_hand():
    # the arm hangs along the base's +z; a y-up capture system has world y up, so base z = world -y: R_x(+90 deg)
    # takes z to -y; then a yaw of 0.3 rad about the world's vertical (y), the base 0.5 m off the capture origin
    yaw, t = 0.3, np.array([0.5, 1.2, -0.3])
    r_wb = _ry(yaw) @ _rx(math.pi / 2)
    q_wb = [0.0, 0.0, 0.0, 1.0]
    # R_y(yaw) R_x(90): the product of the two quaternions, by hand (q_y q_x)
    qy, qx = _quaternion([0, 1, 0], yaw), _quaternion([1, 0, 0], math.pi / 2)
    q_wb = [
        qy[3] * qx[0] + qy[0] * qx[3] + qy[1] * qx[2] - qy[2] * qx[1],
        qy[3] * qx[1] - qy[0] * qx[2] + qy[1] * qx[3] + qy[2] * qx[0],
        qy[3] * qx[2] + qy[0] * qx[1] - qy[1] * qx[0] + qy[2] * qx[3],
        qy[3] * qx[3] - qy[0] * qx[0] - qy[1] * qx[1] - qy[2] * qx[2],
    ]
    np.testing.assert_allclose(_matrix(q_wb), r_wb, atol=1e-15)
    offset = np.array([0.01, 0.0, 0.02])
    sensor = _sensor(world_to_base=[*t, *(2.0 * np.array(q_wb))], marker_offset=offset.tolist())  # q normalised
    # the base's axis straight down: the tip 0.17 m below the base in the world, no yaw effect on a vertical line
    s = sensor.observe(0.0, [0.0, 0.0, 0.17], np.eye(3))
    want = t + np.array([0.0, -0.17, 0.0]) + r_wb @ offset
    np.testing.assert_allclose(s.position, want, atol=1e-12)
    np.testing.assert_allclose(s.position[1], 1.2 - 0.17 - 0.02, atol=1e-12)  # the offset is along the tip's axis
    # a bent arm: r(L) off the axis, R(L) a tilt of 0.2 rad about base x then a twist of 0.1 about its own z
    r_l, rot_l = np.array([0.01, -0.02, 0.16]), _rx(0.2) @ _rz(0.1)
    s = sensor.observe(DT, r_l, rot_l)
    np.testing.assert_allclose(s.position, r_wb @ (r_l + rot_l @ offset) + t, atol=1e-12)
    np.testing.assert_allclose(_matrix(s.quaternion), r_wb @ rot_l, atol=1e-12)
    assert s.quaternion[3] >= 0.0
    np.testing.assert_allclose(np.linalg.norm(s.quaternion), 1.0, atol=1e-15)


def test_the_noise_has_its_std_on_each_axis_and_a_seed_reproduces_it():
    sp, so, n = 1e-4, 8.7e-4, 20000
    sensor = _sensor(position_noise=sp, orientation_noise=so, seed=5)
    r_l, rot_l = np.array([0.01, 0.0, 0.16]), _rx(0.3)
    samples = [sensor.observe(k * DT, r_l, rot_l) for k in range(n)]
    dp = np.array([s.position for s in samples]) - r_l
    # the error's rotation vector: log(R_meas R_true^T), from the matrix by hand (small angles: its skew part)
    rotvecs = []
    for s in samples:
        e = _matrix(s.quaternion) @ rot_l.T
        angle = math.acos(max(-1.0, min(1.0, (np.trace(e) - 1.0) / 2.0)))
        axis = np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])
        rotvecs.append(axis * (angle / (2.0 * math.sin(angle)) if angle > 1e-12 else 0.5))
    dr = np.array(rotvecs)
    for err, sigma in ((dp, sp), (dr, so)):
        # a sample std of n normal values has std sigma / sqrt(2 n); the mean sigma / sqrt(n): 4 of each
        np.testing.assert_allclose(err.std(axis=0), sigma, rtol=0, atol=4 * sigma / math.sqrt(2 * n))
        np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=4 * sigma / math.sqrt(n))
    again = _sensor(position_noise=sp, orientation_noise=so, seed=5)
    other = _sensor(position_noise=sp, orientation_noise=so, seed=6)
    for k in range(20):
        a, b = again.observe(k * DT, r_l, rot_l), other.observe(k * DT, r_l, rot_l)
        np.testing.assert_array_equal(a.position, samples[k].position)
        np.testing.assert_array_equal(a.quaternion, samples[k].quaternion)
        assert not np.array_equal(b.position, samples[k].position)


def test_dropouts_take_no_sample_and_the_grid_goes_on():
    full = _run(_sensor(rate=120.0), 1000)
    cut = _run(_sensor(dropouts=[(0.4, 0.5), (0.9, 0.95)], rate=120.0), 1000)
    inside = [s.stamp for s in full if 0.4 - 1e-12 <= s.stamp < 0.5 - 1e-12 or 0.9 - 1e-12 <= s.stamp < 0.95 - 1e-12]
    assert len(inside) == 12 + 6  # 120 Hz: 12 samples in 0.1 s, 6 in 0.05 s
    assert [s.stamp for s in cut] == [s.stamp for s in full if s.stamp not in inside]


def test_latency_delivers_late_with_the_stamp_of_the_pose():
    sensor = _sensor(rate=100.0, latency=0.005)
    got: list[tuple[float, float, float]] = []  # (delivery step's time, stamp, z)
    for k in range(100):
        t = k * DT
        sensor.observe(t, [0.0, 0.0, 0.17 + t], np.eye(3))  # a moving tip: its stamp tells which pose it is
        got += [(t, s.stamp, s.position[2]) for s in sensor.deliver(t)]
        for s in sensor.pending:
            assert s.delivery > t
    assert [g[1] for g in got] == pytest.approx([0.01 * j for j in range(10)], abs=1e-12)
    for t, stamp, z in got:
        assert t == pytest.approx(stamp + 0.005, abs=1e-12)
        assert z == pytest.approx(0.17 + stamp, abs=1e-12)  # the pose true at its stamp, not at its delivery


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("sensor.rate", -1.0),
        ("sensor.position_noise", -1e-4),
        ("sensor.orientation_noise", 4.0),
        ("sensor.latency", -0.001),
        ("sensor.seed", -3),
        ("sensor.world_to_base", [0.0, 0.0, 0.0, 1.0]),
        ("sensor.marker_offset", [0.0, 0.0]),
        ("sensor.frame_id", 3),
    ],
)
def test_bad_values_are_rejected_with_the_key_named(key, value):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        config.validate({key: value})


def test_a_zero_quaternion_and_bad_dropouts_are_rejected_with_their_names():
    with pytest.raises(ConfigError, match=r"sensor\.world_to_base.*quaternion"):
        _sensor(world_to_base=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    base = "duration: 1.0\npressure: [{t: 0.0, value: [0, 0, 0]}]\n"
    assert scenario_from_text(base + "sensor: {dropouts: [[0.4, 0.5]]}\n").sensor_dropouts == ((0.4, 0.5),)
    for section, match in (
        ("sensor: {dropouts: [[0.5, 0.4]]}", r"sensor\.dropouts\[0\].*later"),
        ("sensor: {dropouts: [[-0.1, 0.4]]}", r"sensor\.dropouts\[0\]"),
        ("sensor: {dropouts: [0.4]}", r"sensor\.dropouts\[0\]"),
        ("sensor: {rate: 100}", r"sensor: unknown key 'rate'"),
    ):
        with pytest.raises(ScenarioError, match=match):
            scenario_from_text(base + section + "\n")
