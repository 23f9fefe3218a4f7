"""A motion-capture system as a real arm has one: the tip's marker seen at a rate, late, noisy, in its own frame.

:class:`Sensor` is a pure function of the true tip pose on the step grid (docs/model.md, "The regulators and the
sensor"). A rigid body sits on the tip section at ``sensor.marker_offset`` (body frame of R(L)); the capture
system's world frame holds the base at ``sensor.world_to_base`` = [x, y, z, qx, qy, qz, qw] (p_world = R(q) p_base
+ [x, y, z], q normalised). Sample j is taken at the first step t_k at or after j / ``sensor.rate`` (0: every
step) and stamped t_k, the time its pose was true; it is delivered at t_k + ``sensor.latency``. Its position
carries white noise of std ``sensor.position_noise`` per axis and its orientation a random rotation exp([n]x) R,
n of std ``sensor.orientation_noise`` per axis (capture frame), from a ``numpy.random.Generator`` seeded with
``sensor.seed``. A scenario's ``sensor: {dropouts: [[t0, t1], ...]}`` takes no sample stamped in [t0, t1).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .. import config
from ..arm.hardware import SensorSettings
from ..errors import ConfigError

if TYPE_CHECKING:  # annotations only
    from scipy.spatial.transform import Rotation

    from .faults import FaultSchedule

__all__ = ["MocapSample", "Sensor", "sensor_for"]

_EPS = 1e-9  # s (and samples), comparisons of times on the grid k dt


class MocapSample(NamedTuple):
    """One pose of the capture system: when it was true, when it arrives, where the marker was (capture frame)."""

    stamp: float  # s, the time the pose was true (a step of the grid)
    delivery: float  # s, stamp + latency
    position: np.ndarray  # (3,), m
    quaternion: np.ndarray  # (4,) [x, y, z, w], w >= 0


class Sensor:
    """The emulated motion capture on the step grid of ``dt`` (see the module docstring).

    :meth:`observe` takes the true tip pose of each step in order and returns the sample taken at it (or None);
    the samples taken wait in :attr:`pending` until :meth:`deliver` hands out those due by a time.
    """

    def __init__(self, settings: SensorSettings, dt: float, dropouts: Sequence[tuple[float, float]] = ()) -> None:
        self.settings = settings
        self.dt = float(dt)
        self.dropouts = tuple((float(a), float(b)) for a, b in dropouts)
        from scipy.spatial.transform import Rotation  # on first use: a run without a sensor does not load scipy

        self._rotation_type = Rotation
        q = settings.world_to_base[3:]
        if not np.linalg.norm(q) > 1e-9:
            raise ConfigError(
                f"sensor.world_to_base = {settings.world_to_base.tolist()}: the quaternion [qx, qy, qz, qw] "
                "(the last 4 numbers) must not be zero"
            )
        self.rotation: Rotation = Rotation.from_quat(q)  # normalised by scipy
        self.translation = settings.world_to_base[:3].copy()
        self.rng = np.random.default_rng(settings.seed)
        self.pending: deque[MocapSample] = deque()
        self._next = 0  # the index j of the next sample due (at j / rate)
        self.taken = 0
        self.dropped = 0
        self.last: MocapSample | None = None  # the newest sample taken
        self.faults: FaultSchedule | None = (
            None  # the scenario's faults (sensor_freeze, marker_slip), set by the caller
        )

    def due(self, t: float) -> bool:
        """Whether a sample is taken at the step of time t (in step order; each step asked once)."""
        rate = self.settings.rate
        if rate == 0.0:
            return True
        if t * rate + _EPS < self._next:
            return False
        self._next = math.floor(t * rate + _EPS) + 1
        return True

    def dropped_at(self, t: float) -> bool:
        """Whether t falls in one of the scenario's dropouts [t0, t1)."""
        return any(a - _EPS <= t < b - _EPS for a, b in self.dropouts)

    def pose(self, r_l: Any, rot_l: Any, slip: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The marker's true pose in the capture frame: position, quaternion [x, y, z, w] (w >= 0), no noise;
        ``slip`` (m, tip frame): a marker slipped from ``sensor.marker_offset`` by that much (sim/faults.py)."""
        rot_l = np.asarray(rot_l, dtype=float)
        offset = self.settings.marker_offset if slip is None else self.settings.marker_offset + slip
        p_base = np.asarray(r_l, dtype=float) + rot_l @ offset
        p = self.rotation.apply(p_base) + self.translation
        rot = self.rotation * self._rotation_type.from_matrix(rot_l)
        return p, rot.as_quat(canonical=True)

    def observe(self, t: float, r_l: Any, rot_l: Any) -> MocapSample | None:
        """The sample taken at the step of time t from the true tip pose (r(L), R(L)), or None (not due, dropped)."""
        if not self.due(t):
            return None
        if self.dropped_at(t):
            self.dropped += 1
            return None
        s = self.settings
        faults = self.faults
        if faults and faults.frozen(t) and self.last is not None:  # the driver repeats its last pose, new stamps
            sample = MocapSample(t, t + s.latency, self.last.position, self.last.quaternion)
            self.pending.append(sample)
            self.taken += 1
            return sample
        p, q = self.pose(r_l, rot_l, faults.marker_shift(t) if faults else None)
        if s.position_noise > 0.0:
            p = p + self.rng.normal(0.0, s.position_noise, 3)
        if s.orientation_noise > 0.0:
            rotation = self._rotation_type
            noise = rotation.from_rotvec(self.rng.normal(0.0, s.orientation_noise, 3))
            q = (noise * rotation.from_quat(q)).as_quat(canonical=True)
        sample = MocapSample(t, t + s.latency, p, q)
        self.pending.append(sample)
        self.taken += 1
        self.last = sample
        return sample

    def deliver(self, t: float) -> list[MocapSample]:
        """The samples taken that have arrived by time t (delivery <= t), oldest first; they leave :attr:`pending`."""
        out: list[MocapSample] = []
        while self.pending and self.pending[0].delivery <= t + _EPS:
            out.append(self.pending.popleft())
        return out


def sensor_for(params: Mapping[str, Any], dt: float, dropouts: Sequence[tuple[float, float]] = ()) -> Sensor | None:
    """The emulated sensor of validated parameters (and a scenario's dropouts); None where it is the truth itself."""
    s = config.settings(SensorSettings, params)
    return None if s.ideal and not dropouts else Sensor(s, dt, dropouts)
