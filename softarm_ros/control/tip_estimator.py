"""The tip's state from a motion-capture pose stream: registration, a Kalman filter, a dropout policy.

A real arm gives the tip pose at 100-240 Hz, late and noisy, in the capture system's frame; the law needs the tip
position, velocity and acceleration, orientation and angular velocity now (docs/model.md, "The tip estimator").

- :func:`to_base` registers a pose of the capture frame into the base frame with the conventions of
  ``sensor.world_to_base`` and ``sensor.marker_offset`` (docs/model.md, "The regulators and the sensor").
- :class:`TipEstimator` fuses each pose at its header stamp and predicts to the control instant:
  position by a linear Kalman filter per axis on a constant-acceleration model (white jerk of spectral density
  ``process_noise`` squared), orientation by a multiplicative filter per axis of the rotation vector on a
  constant-angular-velocity model. The three axes share one model and one measurement noise, so they share one
  covariance: one 3x3 (and one 2x2) covariance propagates all three axes, and the innovation's Mahalanobis
  distance is |nu|^2 / S with S a scalar, gated against the chi-square quantile of 3 degrees of freedom.

Plain numpy rather than filterpy (compared in docs/model.md, "The tip estimator", with the cost of an update of
each): with a shared covariance an update is a few 3x3 products for all three axes at once, where filterpy's
``KalmanFilter`` holds one general filter per axis, and the gate, the frozen-pose check and the dropout policy
would be written around it all the same. The arm's rotations give the quaternions' matrices and scipy the gate's
quantile (``scipy.special.gammaincinv``: the chi-square distribution's inverse).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any, ClassVar

import numpy as np

from ..arm.rotations import quaternion_to_matrix

__all__ = ["Counters", "EstimatorSettings", "TipEstimate", "TipEstimator", "TrackStatus", "to_base"]


class TrackStatus(str, Enum):
    """The dropout policy's state (docs/model.md, "The tip estimator")."""

    OK = "ok"  # a sample fused within hold_after of the control instant
    HOLD = "hold"  # none for longer: the state predicted, the horizon still within max_horizon
    STALE = "stale"  # beyond max_horizon: the caller degrades (or vents)


@dataclass(frozen=True)
class EstimatorSettings:
    """The tip estimator (``estimator.*``)."""

    GROUP: ClassVar[str] = "estimator"
    process_noise: float  # m s^-5/2, the square root of the white jerk's spectral density
    angular_process_noise: float  # rad s^-3/2, of the white angular acceleration
    position_noise: float  # m, the measurement's std per axis; 0: the sensor's
    orientation_noise: float  # rad, per axis of the rotation vector; 0: the sensor's
    gate: float  # probability of the chi-square gate (3 degrees of freedom)
    outlier_restart: int  # outliers in a row that restart the track
    hold_after: float  # s without a fused sample before HOLD
    max_horizon: float  # s of prediction before STALE
    vent_after: float  # s of STALE before the controller vents
    hold_extrapolation: str  # beyond hold_after: "acceleration" (the model), "velocity" or "position"
    initial_velocity: float  # m/s, std of the first velocity (zero)
    initial_acceleration: float  # m/s^2, std of the first acceleration (zero)
    initial_angular_velocity: float  # rad/s, std of the first angular velocity (zero)


@dataclass(frozen=True)
class TipEstimate:
    """The tip's state predicted to a control instant (base frame)."""

    t: float  # s, the control instant
    position: np.ndarray  # (3,) m
    velocity: np.ndarray  # (3,) m/s
    acceleration: np.ndarray  # (3,) m/s^2
    rotation: np.ndarray  # (3, 3) R_L
    angular_velocity: np.ndarray  # (3,) rad/s, base frame
    status: TrackStatus
    horizon: float  # s from the last fused sample's stamp to t
    position_std: float  # m, per axis, of the prediction
    velocity_std: float  # m/s, per axis
    orientation_std: float  # rad, per axis of the rotation vector
    angular_velocity_std: float  # rad/s, per axis
    frozen: bool  # the last sample received repeated its predecessor exactly


@dataclass
class Counters:
    """What the estimator refused and why (for /diagnostics)."""

    fused: int = 0
    out_of_order: int = 0  # stamp at or before the last sample's
    outliers: int = 0  # beyond the chi-square gate
    frozen: int = 0  # identical to the previous sample
    restarts: int = 0  # a sample after STALE, or outlier_restart outliers in a row, restarted the track


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    return quaternion_to_matrix(q)  # the arm's compiled rotations (a scipy Rotation per pose costs more)


def _finite(name: str, value: Any, size: int) -> np.ndarray:
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.size != size:
        raise ValueError(f"tip estimator: {name} must hold {size} numbers, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"tip estimator: {name} = {a.tolist()} is not finite")
    return a


def _unit_quaternion(name: str, q: Any) -> np.ndarray:
    q = _finite(name, q, 4)
    n = float(np.linalg.norm(q))
    if not n > 1e-9:
        raise ValueError(f"tip estimator: {name} = {q.tolist()} is not a rotation (zero quaternion)")
    return q / n


def to_base(position: Any, quaternion: Any, world_to_base: Any, marker_offset: Any) -> tuple[np.ndarray, np.ndarray]:
    """The tip pose (r(L), R(L)) in the base frame from a marker pose in the capture frame.

    Inverts the conventions of docs/model.md, "The regulators and the sensor": p_world = R_w p_marker + t_w with
    ``world_to_base`` = [t_w, q_w], the marker's orientation R_world = R_w R_L and p_marker = r_L + R_L offset.
    """
    p = _finite("position", position, 3)
    q = _unit_quaternion("quaternion", quaternion)
    w2b = _finite("world_to_base", world_to_base, 7)
    offset = _finite("marker_offset", marker_offset, 3)
    r_w = _quat_to_matrix(_unit_quaternion("world_to_base quaternion", w2b[3:]))
    rot_l = r_w.T @ _quat_to_matrix(q)
    r_l = r_w.T @ (p - w2b[:3]) - rot_l @ offset
    return r_l, rot_l


def _expm(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula exp([w]x) (numpy: a scipy Rotation per call would cost more than the whole update)."""
    th = float(np.linalg.norm(w))
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-8:
        return np.eye(3) + k + 0.5 * (k @ k)
    return np.eye(3) + (math.sin(th) / th) * k + ((1.0 - math.cos(th)) / (th * th)) * (k @ k)


def _rotvec(rot: np.ndarray) -> np.ndarray:
    """log(R) as a rotation vector, for the small rotations of an innovation (angle below pi)."""
    c = min(1.0, max(-1.0, 0.5 * (float(np.trace(rot)) - 1.0)))
    th = math.acos(c)
    v = 0.5 * np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if th < 1e-8:
        return v
    if th > math.pi - 1e-6:  # near pi the antisymmetric part vanishes: from the symmetric part
        from scipy.spatial.transform import Rotation

        return np.asarray(Rotation.from_matrix(rot).as_rotvec())
    return v * (th / math.sin(th))


def _transition(h: float) -> np.ndarray:
    """Constant acceleration over h: [p, v, a] -> [p + v h + a h^2/2, v + a h, a]."""
    return np.array([[1.0, h, 0.5 * h * h], [0.0, 1.0, h], [0.0, 0.0, 1.0]])


def _jerk_noise(h: float, q: float) -> np.ndarray:
    """The covariance a white jerk of spectral density q adds over h (the discretised Wiener-acceleration model)."""
    h2, h3 = h * h, h * h * h
    return q * np.array(
        [[h3 * h2 / 20.0, h2 * h2 / 8.0, h3 / 6.0], [h2 * h2 / 8.0, h3 / 3.0, h2 / 2.0], [h3 / 6.0, h2 / 2.0, h]]
    )


def _angular_noise(h: float, q: float) -> np.ndarray:
    """The covariance a white angular acceleration of spectral density q adds to [angle, rate] over h."""
    return q * np.array([[h**3 / 3.0, h * h / 2.0], [h * h / 2.0, h]])


class TipEstimator:
    """Tip position, velocity, acceleration, orientation and angular velocity from time-stamped base-frame poses.

    :meth:`update` fuses one pose at its stamp (returns whether it was fused); :meth:`estimate` predicts the
    state to a control instant without changing it. ``position_noise`` and ``orientation_noise`` are the
    sensor's (``sensor.*``), used where the estimator's own are 0.
    """

    def __init__(self, settings: EstimatorSettings, position_noise: float = 0.0, orientation_noise: float = 0.0):
        self.settings = s = settings
        sigma_p = s.position_noise or float(position_noise)
        sigma_r = s.orientation_noise or float(orientation_noise)
        if not (sigma_p > 0.0 and sigma_r > 0.0):
            raise ValueError(
                "tip estimator: no measurement noise: set estimator.position_noise and estimator.orientation_noise "
                f"(or the sensor's) above 0 (got {sigma_p:g} m, {sigma_r:g} rad)"
            )
        from scipy.special import gammaincinv  # on first use; scipy.stats' import alone costs more than a run

        self.r_pos = sigma_p * sigma_p
        self.r_rot = sigma_r * sigma_r
        self.q_pos = s.process_noise**2
        self.q_rot = s.angular_process_noise**2
        # the chi-square quantile of 3 degrees of freedom (3 axes, one scalar innovation covariance):
        # P(3/2, x/2) = gate, so x = 2 P^-1(3/2, gate) with P the regularised lower incomplete gamma function
        self.gate_d2 = 2.0 * float(gammaincinv(1.5, s.gate))
        self.counters = Counters()
        self._stamp: float | None = None  # the last fused sample's stamp
        self._last_seen: float | None = None  # the last sample's stamp (fused or not)
        self._last_pose: tuple[np.ndarray, np.ndarray] | None = None
        self._frozen = False
        self._outliers_in_a_row = 0
        self.x = np.zeros((3, 3))  # rows p, v, a; columns x, y, z
        self.p = np.zeros((3, 3))  # the shared covariance of [p, v, a]
        self.rot = np.eye(3)
        self.omega = np.zeros(3)
        self.p_rot = np.zeros((2, 2))  # the shared covariance of [angle error, rate]

    @property
    def last_stamp(self) -> float | None:
        """The last fused pose's stamp, s (None before any)."""
        return self._stamp

    @property
    def started(self) -> bool:
        """Whether a sample has been fused."""
        return self._stamp is not None

    def _start(self, stamp: float, r: np.ndarray, rot: np.ndarray) -> None:
        s = self.settings
        self._outliers_in_a_row = 0
        self.x = np.zeros((3, 3))
        self.x[0] = r
        self.p = np.diag([self.r_pos, s.initial_velocity**2, s.initial_acceleration**2])
        self.rot = rot.copy()
        self.omega = np.zeros(3)
        self.p_rot = np.diag([self.r_rot, s.initial_angular_velocity**2])
        self._stamp = stamp

    def _status(self, horizon: float) -> TrackStatus:
        s = self.settings
        if horizon > s.max_horizon:
            return TrackStatus.STALE
        return TrackStatus.HOLD if horizon > s.hold_after else TrackStatus.OK

    def update(self, stamp: float, position: Any, rotation: Any) -> bool:
        """Fuse the tip pose true at ``stamp`` (base frame; rotation a 3x3 matrix or a quaternion [x, y, z, w]).

        Returns whether it was fused; a stamp not after the last one's, a repeat of the previous pose and an
        outlier are not (counted in :attr:`counters`). A sample after STALE, or the ``outlier_restart``-th outlier in a
        row, restarts the track from itself.
        NaN or infinite input raises ValueError.
        """
        t = float(stamp)
        if not math.isfinite(t):
            raise ValueError(f"tip estimator: stamp = {stamp!r} is not finite")
        r = _finite("position", position, 3)
        rot_in = np.asarray(rotation, dtype=float)
        if rot_in.shape == (3, 3):
            rot = _finite("rotation", rot_in, 9).reshape(3, 3)
            if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-6):
                raise ValueError(f"tip estimator: rotation = {rot.tolist()} is not orthonormal")
        else:
            rot = _quat_to_matrix(_unit_quaternion("quaternion", rot_in))
        if self._last_seen is not None and t <= self._last_seen:
            self.counters.out_of_order += 1
            return False
        self._last_seen = t
        last = self._last_pose
        self._last_pose = (r, rot)
        self._frozen = last is not None and bool(np.array_equal(last[0], r) and np.array_equal(last[1], rot))
        if self._frozen:
            # a driver repeating its last pose brings no new information: not fused, so HOLD and STALE follow
            self.counters.frozen += 1
            return False
        if self._stamp is None or self._status(t - self._stamp) is TrackStatus.STALE:
            if self._stamp is not None:
                self.counters.restarts += 1
            self._start(t, r, rot)
            self.counters.fused += 1
            return True
        h = t - self._stamp
        f = _transition(h)
        x = f @ self.x
        p = f @ self.p @ f.T + _jerk_noise(h, self.q_pos)
        nu = r - x[0]
        s_pos = p[0, 0] + self.r_pos
        fr = np.array([[1.0, h], [0.0, 1.0]])
        p_rot = fr @ self.p_rot @ fr.T + _angular_noise(h, self.q_rot)
        rot_pred = _expm(self.omega * h) @ self.rot
        nu_rot = _rotvec(rot @ rot_pred.T)  # base-frame rotation from the prediction to the measurement
        s_rot = p_rot[0, 0] + self.r_rot
        if float(nu @ nu) / s_pos > self.gate_d2 or float(nu_rot @ nu_rot) / s_rot > self.gate_d2:
            self.counters.outliers += 1
            self._outliers_in_a_row += 1
            if self._outliers_in_a_row < self.settings.outlier_restart:
                return False
            # the gate would lock the track out of the truth for good (a motion the model cannot follow): restart
            self.counters.restarts += 1
            self._start(t, r, rot)
            self.counters.fused += 1
            return True
        self._outliers_in_a_row = 0
        k = p[:, 0] / s_pos  # the gain of H = [1, 0, 0], the same for every axis
        self.x = x + np.outer(k, nu)
        self.p = p - np.outer(k, p[0])
        kr = p_rot[:, 0] / s_rot
        self.rot = _expm(kr[0] * nu_rot) @ rot_pred  # the angle error is folded into R and reset to zero
        self.omega = self.omega + kr[1] * nu_rot
        self.p_rot = p_rot - np.outer(kr, p_rot[0])
        self._stamp = t
        self.counters.fused += 1
        return True

    def estimate(self, t: float) -> TipEstimate | None:
        """The state predicted to the control instant t (at or after the last fused stamp); None before any sample.

        The model's prediction runs at most ``hold_after`` ahead; beyond it (HOLD) it carries on as
        ``hold_extrapolation`` says: with the acceleration (the model), with the velocity (acceleration 0), or
        holding the position and orientation (rates 0). It runs at most ``max_horizon`` ahead: beyond it the
        status is STALE and the state is the one at the bound (held). The std are the model's over the horizon.
        """
        if self._stamp is None:
            return None
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"tip estimator: control instant t = {t!r} is not finite")
        horizon = t - self._stamp
        if horizon < -1e-12:
            raise ValueError(
                f"tip estimator: control instant t = {t:.6f} s is before the last fused stamp {self._stamp:.6f} s"
            )
        horizon = max(horizon, 0.0)
        status = self._status(horizon)
        s = self.settings
        h = min(horizon, s.max_horizon)
        h0 = h if s.hold_extrapolation == "acceleration" else min(h, s.hold_after)
        x = _transition(h0) @ self.x
        omega = self.omega.copy()
        rotation = _expm(omega * h0) @ self.rot
        if h > h0 and s.hold_extrapolation == "velocity":
            x[0] = x[0] + x[1] * (h - h0)
            x[2] = 0.0
            rotation = _expm(omega * (h - h0)) @ rotation
        elif h > h0:  # "position": held where the model put it at hold_after
            x[1:] = 0.0
            omega[:] = 0.0
        p = _transition(h) @ self.p @ _transition(h).T + _jerk_noise(h, self.q_pos)
        fr = np.array([[1.0, h], [0.0, 1.0]])
        p_rot = fr @ self.p_rot @ fr.T + _angular_noise(h, self.q_rot)
        return TipEstimate(
            t=t,
            position=x[0],
            velocity=x[1],
            acceleration=x[2],
            rotation=rotation,
            angular_velocity=omega,
            status=status,
            horizon=horizon,
            position_std=math.sqrt(p[0, 0]),
            velocity_std=math.sqrt(p[1, 1]),
            orientation_std=math.sqrt(p_rot[0, 0]),
            angular_velocity_std=math.sqrt(p_rot[1, 1]),
            frozen=self._frozen,
        )
