"""What a real arm adds around the rod: its chambers' pressure regulators and the motion capture that sees its tip.

The settings of both live here, on the ground floor, because two floors read them: the simulated plant emulates
them (``sim/regulator.py``, ``sim/sensor.py``) and the controller models them (the regulators' lag it compensates,
the capture frame it registers poses from: ``control/feedforward.py``, ``control/measured.py``). docs/model.md,
"The regulators and the sensor", gives the conventions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

__all__ = ["IDENTITY_POSE", "RegulatorSettings", "SensorSettings"]

IDENTITY_POSE = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # [x, y, z, qx, qy, qz, qw]: the base frame itself


@dataclass(frozen=True)
class RegulatorSettings:
    """The regulators' model (``regulator.*``): every chamber's regulator alike."""

    GROUP: ClassVar[str] = "regulator"
    time_constant: float  # tau, s; 0: no lag
    dead_time: float  # Td, s, rounded to whole steps; 0: none
    noise: float  # std of the measurement's white noise, Pa; 0: none
    resolution: float  # quantisation step of the applied pressure, Pa; 0: none
    seed: int  # of the measurement noise's generator

    @property
    def ideal(self) -> bool:
        """Whether the regulators apply and measure the command exactly (today's plant)."""
        return self.time_constant == 0.0 and self.dead_time == 0.0 and self.noise == 0.0 and self.resolution == 0.0


@dataclass(frozen=True)
class SensorSettings:
    """The motion capture (``sensor.*``)."""

    GROUP: ClassVar[str] = "sensor"
    rate: float  # Hz; 0: a sample every step
    position_noise: float  # m, std per axis
    orientation_noise: float  # rad, std per axis of the error's rotation vector
    latency: float  # s from the pose being true to its delivery
    seed: int  # of the noise
    world_to_base: np.ndarray  # [x, y, z, qx, qy, qz, qw]: the base in the capture frame
    marker_offset: np.ndarray  # m, the rigid body's origin in the tip section's frame
    frame_id: str  # the capture frame's name (the pose messages' header)

    @property
    def ideal(self) -> bool:
        """Whether the sensor is the truth itself: every step, no noise, no delay, the base frame, the tip."""
        return (
            self.rate == 0.0
            and self.position_noise == 0.0
            and self.orientation_noise == 0.0
            and self.latency == 0.0
            and bool(np.array_equal(self.world_to_base, IDENTITY_POSE))
            and not self.marker_offset.any()
        )
