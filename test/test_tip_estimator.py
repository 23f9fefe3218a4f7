"""The tip estimator (control/tip_estimator.py; docs/model.md, "The tip estimator") against known truths: an
analytic trajectory sampled like a motion-capture system, the filter's steady-state covariance from the discrete
algebraic Riccati equation, a known registration transform, and the dropout policy's states."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are
from scipy.spatial.transform import Rotation

from softarm_ros import config
from softarm_ros.control.tip_estimator import (
    EstimatorSettings,
    TipEstimator,
    TrackStatus,
    _jerk_noise,
    _transition,
    to_base,
)
from softarm_ros.errors import ConfigError

RATE = 120.0  # Hz, the sensor
NOISE = 1e-4  # m, per axis
ANGLE_NOISE = math.radians(0.05)  # rad
LATENCY = 0.005  # s
DT = 1e-3  # s, the control instants


def _settings(**over):
    params = config.package_defaults()
    params.update({f"estimator.{k}": v for k, v in over.items()})
    return config.settings(EstimatorSettings, params)


def _estimator(**over):
    return TipEstimator(_settings(**over), NOISE, ANGLE_NOISE)


def _run(est, truth, duration, rng=None, gap=(math.inf, math.inf), start=1.0):
    """Feed samples stamped j/RATE, delivered LATENCY later, and estimate at each control instant k DT.

    Returns the control instants from ``start`` on, their estimates and the horizons (t - the last stamp fused).
    """
    stamps = np.arange(0.0, duration, 1.0 / RATE)
    stamps = stamps[(stamps < gap[0]) | (stamps >= gap[1])]
    j, out = 0, []
    for k in range(round(duration / DT)):
        t = k * DT
        while j < len(stamps) and stamps[j] + LATENCY <= t + 1e-12:
            p, rot = truth(stamps[j])
            if rng is not None:
                p = p + rng.normal(0.0, NOISE, 3)
                rot = Rotation.from_rotvec(rng.normal(0.0, ANGLE_NOISE, 3)).as_matrix() @ rot
            est.update(stamps[j], p, rot)
            j += 1
        e = est.estimate(t)
        if e is not None and t >= start:
            out.append(e)
    return out


A, W = 0.005, 2.0 * math.pi  # m, rad/s: 5 mm at 1 Hz (and 0.5 Hz on y)


def _sine(t):
    p = np.array([A * math.sin(W * t), 0.5 * A * math.cos(0.5 * W * t), 0.2 + A * math.sin(W * t + 0.3)])
    return p, np.eye(3)


def _sine_velocity(t):
    return np.array([A * W * math.cos(W * t), -0.25 * A * W * math.sin(0.5 * W * t), A * W * math.cos(W * t + 0.3)])


def _steady_state_std(s, horizons):
    """The filter's own predicted std of position and velocity at the given horizons, from the DARE.

    The prior covariance P of the sample-to-sample filter (period 1/RATE, H = [1, 0, 0], R = NOISE^2) solves
    P = F P F' - F P H'(H P H' + R)^-1 H P F' + Q; the posterior is P - K H P, predicted over h by F(h), Q(h).
    """
    q = s.process_noise**2
    f, qd, h = _transition(1.0 / RATE), _jerk_noise(1.0 / RATE, q), np.array([[1.0, 0.0, 0.0]])
    prior = solve_discrete_are(f.T, h.T, qd, np.array([[NOISE**2]]))
    k = prior[:, 0] / (prior[0, 0] + NOISE**2)
    post = prior - np.outer(k, prior[0])
    var = np.array([(_transition(x) @ post @ _transition(x).T + _jerk_noise(x, q)).diagonal()[:2] for x in horizons])
    return np.sqrt(var.mean(axis=0)), post


def test_a_sine_at_120_hz_is_estimated_within_the_filters_own_steady_state_covariance():
    est = _estimator()
    out = _run(est, _sine, 10.0, np.random.default_rng(1))
    ep = np.array([e.position - _sine(e.t)[0] for e in out])
    ev = np.array([e.velocity - _sine_velocity(e.t) for e in out])
    horizons = np.array([e.horizon for e in out])
    assert LATENCY - 1e-9 <= horizons.min() and horizons.max() <= LATENCY + 1.0 / RATE + DT
    (sp, sv), post = _steady_state_std(est.settings, horizons)
    # the recursion's covariance is the Riccati equation's (after the start-up)
    assert est.p == pytest.approx(post, rel=1e-3)
    assert np.mean([e.position_std**2 for e in out]) == pytest.approx(sp**2, rel=1e-3)
    # each axis: the RMS error within the std the filter claims, 25 % for the RMS of correlated errors and a
    # sine's jerk, which is not white (measured: 0.87 of it in position, 0.69 in velocity)
    rms_p, rms_v = np.sqrt((ep**2).mean(axis=0)), np.sqrt((ev**2).mean(axis=0))
    assert np.all(rms_p <= 1.25 * sp), (rms_p, sp)
    assert np.all(rms_v <= 1.25 * sv), (rms_v, sv)
    # and the estimate beats the raw samples (0.1 mm) it is made of, though predicted over 5-14 ms
    assert np.all(rms_p < NOISE * 1.1)
    assert all(e.status is TrackStatus.OK for e in out)
    assert est.counters.fused == 1200 and est.counters.outliers == 0


def test_a_constant_velocity_is_tracked_without_bias():
    v = np.array([0.01, -0.02, 0.005])  # m/s

    def line(t):
        return np.array([0.0, 0.0, 0.2]) + v * t, np.eye(3)

    # noise-free: a constant-acceleration model predicts a line exactly, so the start-up error decays to nothing
    exact = _run(_estimator(), line, 5.0, start=3.0)
    assert max(np.abs(e.position - line(e.t)[0]).max() for e in exact) < 1e-9
    assert max(np.abs(e.velocity - v).max() for e in exact) < 1e-7
    # noisy: the mean error is a small fraction of the filter's std (no lag on a ramp)
    out = _run(_estimator(), line, 20.0, np.random.default_rng(2), start=2.0)
    ep = np.array([e.position - line(e.t)[0] for e in out])
    ev = np.array([e.velocity - v for e in out])
    assert np.all(np.abs(ep.mean(axis=0)) < 0.1 * out[-1].position_std)
    assert np.all(np.abs(ev.mean(axis=0)) < 0.1 * out[-1].velocity_std)


def test_an_outlier_of_10_mm_is_rejected_and_counted():
    rng = np.random.default_rng(3)
    clean, spiked = _estimator(), _estimator()
    for j in range(240):
        p = np.array([0.0, 0.0, 0.2]) + rng.normal(0.0, NOISE, 3)
        t = j / RATE
        assert clean.update(t, p, np.eye(3))
        if j == 200:
            assert not spiked.update(t, p + [0.01, 0.0, 0.0], np.eye(3))
        else:
            assert spiked.update(t, p, np.eye(3))
    assert spiked.counters.outliers == 1 and clean.counters.outliers == 0
    a, b = clean.estimate(2.0), spiked.estimate(2.0)
    assert np.abs(a.position - b.position).max() < 2e-5  # one sample fewer, not a 10 mm pull
    # the gate is the chi-square quantile of 3 dof: 21.1 at 0.9999
    assert spiked.gate_d2 == pytest.approx(21.108, abs=1e-3)


def _still(t):
    return np.array([0.0, 0.0, 0.2]), np.eye(3)


def test_a_100_ms_dropout_holds_then_recovers_and_a_1_s_dropout_goes_stale():
    s = _settings()
    assert s.hold_after < 0.1 < s.max_horizon < 1.0  # the defaults tell the two apart
    est = _estimator()
    out = _run(est, _sine, 4.0, np.random.default_rng(4), gap=(2.0, 2.1))
    status = {round(e.t, 3): e.status for e in out}
    assert status[1.99] is TrackStatus.OK
    assert status[2.05] is TrackStatus.HOLD and status[2.1] is TrackStatus.HOLD
    assert status[2.12] is TrackStatus.OK  # the first sample after, stamped 2.1 + delivered 5 ms later
    assert est.counters.restarts == 0
    held = [e for e in out if 2.0 <= e.t < 2.11]
    # predicted through the gap within the std the filter claims for it (which grows with the horizon)
    assert all(np.abs(e.position - _sine(e.t)[0]).max() < 4.0 * e.position_std for e in held)
    assert max(e.position_std for e in held) > 5.0 * held[0].position_std

    est = _estimator()
    out = _run(est, _sine, 4.0, np.random.default_rng(4), gap=(2.0, 3.0))
    status = {round(e.t, 3): e.status for e in out}
    assert status[2.1] is TrackStatus.HOLD
    assert status[2.3] is TrackStatus.STALE and status[2.99] is TrackStatus.STALE
    stale = [e for e in out if e.status is TrackStatus.STALE]
    assert all(np.array_equal(e.position, stale[0].position) for e in stale)  # held at the bound, not extrapolated
    assert status[3.01] is TrackStatus.OK and est.counters.restarts == 1


@pytest.mark.parametrize("mode", ["acceleration", "velocity", "position"])
def test_a_hold_extrapolates_as_stated(mode):
    omega = np.array([0.1, -0.2, 0.3])  # rad/s

    def moving(t):
        return _sine(t)[0], Rotation.from_rotvec(omega * t).as_matrix()

    est = _estimator(hold_extrapolation=mode)
    _run(est, moving, 2.0, np.random.default_rng(6), start=10.0)
    t0, h0, x, rot, w = est._stamp, est.settings.hold_after, est.x, est.rot, est.omega
    h = 0.2  # HOLD
    e = est.estimate(t0 + h)
    assert e.status is TrackStatus.HOLD
    if mode == "acceleration":  # the model: p + v h + a h^2/2
        p, v, a, r, wr = x[0] + x[1] * h + x[2] * h * h / 2, x[1] + x[2] * h, x[2], Rotation.from_rotvec(w * h), w
    elif mode == "velocity":  # the model to hold_after, then the velocity on
        p0, v0 = x[0] + x[1] * h0 + x[2] * h0 * h0 / 2, x[1] + x[2] * h0
        p, v, a, r, wr = p0 + v0 * (h - h0), v0, 0.0 * x[2], Rotation.from_rotvec(w * h), w
    else:  # the model to hold_after, then held
        p, v, a, r, wr = (
            x[0] + x[1] * h0 + x[2] * h0 * h0 / 2,
            0.0 * x[1],
            0.0 * x[2],
            Rotation.from_rotvec(w * h0),
            0 * w,
        )
    assert e.position == pytest.approx(p, abs=1e-12) and e.velocity == pytest.approx(v, abs=1e-12)
    assert e.acceleration == pytest.approx(a, abs=1e-12) and e.angular_velocity == pytest.approx(wr, abs=1e-12)
    assert e.rotation == pytest.approx(r.as_matrix() @ rot, abs=1e-12)
    # STALE: held at max_horizon
    late = est.estimate(t0 + 10.0)
    assert late.status is TrackStatus.STALE
    assert np.array_equal(late.position, est.estimate(t0 + est.settings.max_horizon).position)


def test_a_frozen_pose_is_flagged_counted_and_not_fused():
    est = _estimator()
    p, rot = np.array([0.0, 0.0, 0.2]), np.eye(3)
    assert est.update(0.0, p, rot)
    assert est.update(0.01, p + 1e-5, rot)
    for j in range(2, 200):
        assert not est.update(j * 0.01, p + 1e-5, rot)  # the driver repeats its last pose, newer stamps
    assert est.counters.frozen == 198 and est.counters.fused == 2
    e = est.estimate(1.99)
    assert e.frozen and e.status is TrackStatus.STALE
    assert est.update(2.0, p + 2e-5, rot) and not est.estimate(2.0).frozen


def test_out_of_order_and_duplicate_stamps_are_rejected_and_counted():
    est = _estimator()
    assert est.update(1.0, [0.0, 0.0, 0.2], np.eye(3))
    assert est.update(1.01, [0.0, 0.0, 0.2001], np.eye(3))
    x, p = est.x.copy(), est.p.copy()
    assert not est.update(1.01, [0.0, 0.0, 0.3], np.eye(3))  # duplicate
    assert not est.update(1.005, [0.0, 0.0, 0.3], np.eye(3))  # older
    assert est.counters.out_of_order == 2 and est.counters.fused == 2
    assert np.array_equal(est.x, x) and np.array_equal(est.p, p)
    with pytest.raises(ValueError, match="before the last fused stamp"):
        est.estimate(1.0)


@pytest.mark.parametrize(
    "stamp, position, rotation, what",
    [
        (math.nan, [0.0, 0.0, 0.2], [0, 0, 0, 1], "stamp"),
        (0.1, [0.0, math.nan, 0.2], [0, 0, 0, 1], "position"),
        (0.1, [0.0, 0.0, 0.2], [0, math.inf, 0, 1], "quaternion"),
        (0.1, [0.0, 0.0, 0.2], [0, 0, 0, 0], "quaternion"),
        (0.1, [0.0, 0.0], [0, 0, 0, 1], "position"),
        (0.1, [0.0, 0.0, 0.2], np.full((3, 3), math.nan), "rotation"),
        (0.1, [0.0, 0.0, 0.2], 2.0 * np.eye(3), "orthonormal"),
    ],
)
def test_bad_input_raises_a_clear_error_and_never_gives_a_nan_estimate(stamp, position, rotation, what):
    est = _estimator()
    assert est.estimate(0.0) is None  # nothing yet: no estimate at all rather than a made-up one
    est.update(0.0, [0.0, 0.0, 0.2], [0, 0, 0, 1])
    with pytest.raises(ValueError, match=what):
        est.update(stamp, position, rotation)
    with pytest.raises(ValueError, match="not finite"):
        est.estimate(math.nan)
    e = est.estimate(0.01)
    assert all(np.all(np.isfinite(a)) for a in (e.position, e.velocity, e.acceleration, e.rotation))


def test_a_constant_rotation_rate_is_estimated():
    omega = np.array([0.0, 0.5, 0.2])  # rad/s, base frame

    def spin(t):
        return np.array([0.0, 0.0, 0.2]), Rotation.from_rotvec(omega * t).as_matrix()

    out = _run(_estimator(), spin, 10.0, np.random.default_rng(5), start=3.0)
    angle = np.array([Rotation.from_matrix(e.rotation @ spin(e.t)[1].T).as_rotvec() for e in out])
    rate = np.array([e.angular_velocity - omega for e in out])
    # within the std the filter claims, per axis (25 % as for the position)
    s_angle = math.sqrt(np.mean([e.orientation_std**2 for e in out]))
    s_rate = math.sqrt(np.mean([e.angular_velocity_std**2 for e in out]))
    assert np.all(np.sqrt((angle**2).mean(axis=0)) <= 1.25 * s_angle), (np.sqrt((angle**2).mean(axis=0)), s_angle)
    assert np.all(np.sqrt((rate**2).mean(axis=0)) <= 1.25 * s_rate), (np.sqrt((rate**2).mean(axis=0)), s_rate)


def test_to_base_recovers_the_tip_from_a_y_up_yawed_offset_capture_frame():
    from softarm_ros.arm.hardware import SensorSettings
    from softarm_ros.sim.sensor import Sensor

    # the base in a y-up capture frame: z_base along +y_world, then a 0.3 rad yaw, 0.5 m away
    q_w = (Rotation.from_euler("y", 0.3) * Rotation.from_euler("x", -math.pi / 2)).as_quat()
    world_to_base = np.concatenate([[0.5, 0.1, -0.2], q_w])
    offset = np.array([0.01, -0.02, 0.03])
    r_l = np.array([0.004, -0.003, 0.21])
    rot_l = Rotation.from_rotvec([0.1, -0.05, 0.2]).as_matrix()
    # the forward map as docs/model.md writes it
    r_w = Rotation.from_quat(q_w).as_matrix()
    p_world = r_w @ (r_l + rot_l @ offset) + world_to_base[:3]
    q_world = Rotation.from_matrix(r_w @ rot_l).as_quat()
    r, rot = to_base(p_world, q_world, world_to_base, offset)
    assert r == pytest.approx(r_l, abs=1e-12) and rot == pytest.approx(rot_l, abs=1e-12)
    # and the emulated sensor's pose registers back (the two modules share one convention)
    params = config.package_defaults()
    params.update({"sensor.world_to_base": world_to_base.tolist(), "sensor.marker_offset": offset.tolist()})
    p, q = Sensor(config.settings(SensorSettings, params), 1e-3).pose(r_l, rot_l)
    r, rot = to_base(p, q, world_to_base, offset)
    assert r == pytest.approx(r_l, abs=1e-12) and rot == pytest.approx(rot_l, abs=1e-12)
    with pytest.raises(ValueError, match="world_to_base"):
        to_base(p, q, [0, 0, 0, 0, 0, 0, 0], offset)


def test_settings_are_validated_and_noise_is_required():
    with pytest.raises(ConfigError, match="estimator.gate"):
        config.validate({"estimator.gate": 1.0})
    with pytest.raises(ConfigError, match="estimator.max_horizon"):
        config.validate({"estimator.max_horizon": 0.0})
    with pytest.raises(ValueError, match="no measurement noise"):
        TipEstimator(_settings())  # an ideal sensor and no noise of its own
    est = TipEstimator(_settings(position_noise=2e-4, orientation_noise=1e-3), NOISE, ANGLE_NOISE)
    assert est.r_pos == pytest.approx(4e-8) and est.r_rot == pytest.approx(1e-6)  # its own win over the sensor's


def test_the_emulated_sensor_through_registration_feeds_the_estimator():
    """sim/sensor.py's samples (a y-up capture frame, an offset marker, 120 Hz, noise, latency) registered by
    to_base and fused: the estimate at each control step tracks the truth as the filter claims."""
    from softarm_ros.arm.hardware import SensorSettings
    from softarm_ros.sim.sensor import Sensor

    q_w = (Rotation.from_euler("y", 0.3) * Rotation.from_euler("x", -math.pi / 2)).as_quat()
    world_to_base = np.concatenate([[0.5, 0.1, -0.2], q_w])
    offset = np.array([0.0, 0.0, 0.02])
    params = config.package_defaults()
    params.update(
        {
            "sensor.rate": RATE,
            "sensor.position_noise": NOISE,
            "sensor.orientation_noise": ANGLE_NOISE,
            "sensor.latency": LATENCY,
            "sensor.world_to_base": world_to_base.tolist(),
            "sensor.marker_offset": offset.tolist(),
        }
    )
    sensor = Sensor(config.settings(SensorSettings, params), DT)
    est = TipEstimator(_settings(), sensor.settings.position_noise, sensor.settings.orientation_noise)
    tilt = 0.05  # rad, about x: small enough that the marker's lever adds little to the motion

    def tip(t):
        return _sine(t)[0], Rotation.from_rotvec([tilt * math.sin(W * t), 0.0, 0.0]).as_matrix()

    errors, stds = [], []
    for k in range(6000):
        t = k * DT
        sensor.observe(t, *tip(t))
        for sample in sensor.deliver(t):
            est.update(sample.stamp, *to_base(sample.position, sample.quaternion, world_to_base, offset))
        e = est.estimate(t)
        if e is not None and t >= 1.0:
            errors.append(e.position - tip(t)[0])
            stds.append(e.position_std)
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    claimed = math.sqrt(np.mean(np.square(stds)))
    # the orientation noise moves the registered tip by offset x noise (0.02 m x 0.87 mrad = 0.017 mm per
    # axis), which the filter does not model: 10 % more than its claim on top of the 25 %
    assert np.all(rms <= 1.25 * 1.1 * claimed), (rms, claimed)
    assert est.counters.outliers == 0 and est.counters.fused == sensor.taken
