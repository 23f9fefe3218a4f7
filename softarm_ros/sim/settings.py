"""The few values of other groups that scenarios, the command line and the calibration need before any engine or
controller exists, each as a small typed object built with :func:`softarm_ros.config.settings`.

The whole groups are the arm's (``arm.*``), the solver's (``solver.*``) and the controller's (``controller.*``)
settings; these read one or two of their keys (defaults: ``config/``, never written here).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ..errors import ConfigError

__all__ = ["ArmLength", "PressureLimits", "TimeStep"]


@dataclass(frozen=True)
class PressureLimits:
    """The chamber pressure range of the controller's commands (``controller.p_min``, ``controller.p_max``), Pa
    gauge: what a scenario's pressure schedule, a command line's pressures and a closed loop's start are held to."""

    GROUP: ClassVar[str] = "controller"
    p_min: float
    p_max: float

    def check(self) -> None:
        """Raise a ConfigError unless ``p_min < p_max``."""
        if not self.p_min < self.p_max:
            raise ConfigError(f"controller.p_min = {self.p_min:g} must be below controller.p_max = {self.p_max:g} (Pa)")

    @property
    def reset_pressure(self) -> float:
        """The controller's reset command per chamber, clip(0, p_min, p_max): where a closed loop starts, Pa."""
        return min(max(0.0, self.p_min), self.p_max)


@dataclass(frozen=True)
class TimeStep:
    """The solver's time step (``solver.dt``), s: a run's step count and its time axis."""

    GROUP: ClassVar[str] = "solver"
    dt: float


@dataclass(frozen=True)
class ArmLength:
    """The arm's reference length (``arm.length``, L0), m: the home height and the scale of relative errors."""

    GROUP: ClassVar[str] = "arm"
    length: float
