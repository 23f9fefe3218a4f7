"""The paper's PID sliding-mode tip controller (no ROS): control law, n_L estimate, pressure allocation.

Build one from validated parameters (``controller.*`` over the nominal ``arm.*``)::

    params = controller_defaults()            # config/arm.yaml + config/controller.yaml
    ctl = SlidingModeController.from_config(params)
    out = ctl.update(TipMeasurement(t, r, R, v, w, force=n_L), r_des, v_des, a_des)
    out.pressure                               # (3,) Pa, always inside [p_min, p_max]
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..arm.rotations import tilt_angle  # sim/runner.py imports it from here
from ..config import defaults, load_parameters, validate
from ..paths import config_path
from .allocation import Allocation, ChamberMap
from .estimator import TipWrenchEstimator
from .smc import ControllerSettings, ControlOutput, SlidingModeController, TipMeasurement

__all__ = [
    "Allocation",
    "ChamberMap",
    "ControlOutput",
    "ControllerSettings",
    "SlidingModeController",
    "TipMeasurement",
    "TipWrenchEstimator",
    "build_controller",
    "controller_defaults",
    "tilt_angle",
]


def controller_defaults(base: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Return ``base`` (default: config/arm.yaml) with config/controller.yaml's values merged in."""
    path = config_path("controller.yaml")
    return validate(load_parameters(path), base=defaults() if base is None else base, where=str(path))


def build_controller(params: Mapping[str, Any]) -> SlidingModeController:
    """:meth:`SlidingModeController.from_config`, the one entry; this name stays while sim/runner.py imports it."""
    return SlidingModeController.from_config(params)
