"""The law's tip measurement from a motion-capture pose stream (``controller.feedback: measured``).

A real arm gives the marker's pose in the capture frame, late, noisy and at its own rate; the law needs the tip's
position, velocity, orientation and angular velocity in the base frame at each control instant. :class:`MeasuredTip`
registers every pose into the base frame (:func:`~.tip_estimator.to_base` with the controller's ``sensor.world_to_base``
and ``sensor.marker_offset``: what ``softarm register`` fits), fuses it at its header stamp
(:class:`~.tip_estimator.TipEstimator`) and predicts to the control instant. The dropout policy (docs/model.md,
"Control from a measured pose"):

- ``tracking``: a pose fused within ``estimator.max_horizon`` (OK, or HOLD: predicted beyond ``hold_after`` as
  ``hold_extrapolation`` says): the law is fed the estimate.
- ``degraded``: no pose fused for longer (STALE), or none yet (``waiting``): the law is fed the set-point itself,
  so its feedback is zero and the integral held; what is left is the feedforward (``force_source: setpoint``) and the
  held integral: the arm stays where the model puts it, without a kick. WARN.
- ``vent``: stale for ``estimator.vent_after`` (from the last fused stamp + ``max_horizon``): the command is zero
  (the one-process loop), the controller node stops commanding and the regulator bridge's watchdog vents. ERROR.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import config
from ..arm.hardware import SensorSettings
from ..modes import Mode
from .smc import TipMeasurement
from .tip_estimator import EstimatorSettings, TipEstimate, TipEstimator, TrackStatus, to_base

__all__ = ["FeedbackState", "MeasuredTip", "PolicyCounters"]

_ZERO3 = np.zeros(3)


class FeedbackState(Mode):
    """What the law is fed (module docstring)."""

    WAITING = "waiting"  # no pose yet: the set-point
    TRACKING = "tracking"  # the estimate (OK or HOLD)
    DEGRADED = "degraded"  # STALE: the set-point, the integral held
    VENT = "vent"  # stale for vent_after: zero command


@dataclass
class PolicyCounters:
    """How long the law ran on what (control updates), for the end-of-run summary and /diagnostics."""

    tracking: int = 0
    hold: int = 0  # of tracking: beyond hold_after
    waiting: int = 0
    degraded: int = 0
    vent: int = 0
    stale_episodes: int = 0  # transitions into degraded after tracking
    longest_gap: float = 0.0  # s, the longest prediction horizon seen


class MeasuredTip:
    """Registration, estimator and dropout policy between a pose stream and the law (module docstring).

    Parameters
    ----------
    estimator : the estimator's settings (``estimator.*``).
    sensor : the controller's knowledge of the capture system (``sensor.*``): world_to_base, marker_offset and,
        where ``estimator.position_noise`` / ``orientation_noise`` are 0, the measurement noise.
    """

    def __init__(self, estimator: EstimatorSettings, sensor: SensorSettings) -> None:
        self.settings = estimator
        self.sensor = sensor
        self.estimator = TipEstimator(estimator, sensor.position_noise, sensor.orientation_noise)
        self.counters = PolicyCounters()
        self.state = FeedbackState.WAITING
        self.last: TipEstimate | None = None
        self._stale_since: float | None = None
        self.received = 0

    @classmethod
    def from_config(cls, params: Mapping[str, Any]) -> MeasuredTip:
        """Build from validated flat parameters (``estimator.*`` and the controller's ``sensor.*``)."""
        return cls(config.settings(EstimatorSettings, params), config.settings(SensorSettings, params))

    def take(self, stamp: float, position: Any, quaternion: Any) -> bool:
        """Fuse one pose of the capture frame (the marker's position, m, and quaternion [x, y, z, w]) true at ``stamp``
        (s, the header stamp). Returns whether it was fused (see :meth:`TipEstimator.update`). Raises ValueError on
        a non-finite or malformed pose (the caller counts and drops it)."""
        r_l, rot_l = to_base(position, quaternion, self.sensor.world_to_base, self.sensor.marker_offset)
        self.received += 1
        return self.estimator.update(stamp, r_l, rot_l)

    def measurement(self, t: float, r_des: Any, v_des: Any) -> tuple[TipMeasurement | None, FeedbackState]:
        """What the law is fed at the control instant t (s), and the policy's state.

        Parameters
        ----------
        t : the control instant (at or after the last fused stamp).
        r_des, v_des : the set-point's position and velocity (fed in place of the tip when degraded).

        Returns
        -------
        (measurement, state): the measurement None only when venting (the caller commands zero).
        """
        c = self.counters
        est = self.estimator.estimate(t)
        self.last = est
        if est is None:
            self.state = FeedbackState.WAITING
            c.waiting += 1
            return self._setpoint(t, r_des, v_des), self.state
        c.longest_gap = max(c.longest_gap, est.horizon)
        if est.status is not TrackStatus.STALE:
            self._stale_since = None
            self.state = FeedbackState.TRACKING
            c.tracking += 1
            c.hold += est.status is TrackStatus.HOLD
            return TipMeasurement(t, est.position, est.rotation, est.velocity, est.angular_velocity), self.state
        if self._stale_since is None:
            self._stale_since = t
            c.stale_episodes += 1
        if est.horizon - self.settings.max_horizon >= self.settings.vent_after:  # stale since last stamp + max_horizon
            self.state = FeedbackState.VENT
            c.vent += 1
            return None, self.state
        self.state = FeedbackState.DEGRADED
        c.degraded += 1
        return self._setpoint(t, r_des, v_des), self.state

    @staticmethod
    def _setpoint(t: float, r_des: Any, v_des: Any) -> TipMeasurement:
        """The set-point as the measurement: the law's feedback is zero, its integral held (e1 = 0)."""
        return TipMeasurement(t, np.array(r_des, dtype=float), np.eye(3), np.array(v_des, dtype=float), _ZERO3)

    def summary(self) -> dict[str, Any]:
        """The estimator's and the policy's counts (JSON-ready)."""
        e = self.estimator.counters
        c = self.counters
        return {
            "state": self.state.value,
            "poses_received": self.received,
            "fused": e.fused,
            "outliers": e.outliers,
            "frozen": e.frozen,
            "out_of_order": e.out_of_order,
            "restarts": e.restarts,
            "updates_tracking": c.tracking,
            "updates_hold": c.hold,
            "updates_waiting": c.waiting,
            "updates_degraded": c.degraded,
            "updates_vent": c.vent,
            "stale_episodes": c.stale_episodes,
            "longest_gap_s": round(c.longest_gap, 6),
        }
