"""The controller of a run or a node from its parameters: the paper's extension law, or ``controller.mode:
position3d`` on the static model of the nominal arm (control/position3d.py, which imports no model)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .. import config
from ..control import ControllerSettings, SlidingModeController, build_controller
from ..control.position3d import Position3DController
from ..model import CosseratArm

__all__ = ["controller_for", "is_position3d"]


def is_position3d(params: Mapping[str, Any]) -> bool:
    """Whether ``controller.mode`` is position3d."""
    return config.settings(ControllerSettings, params).mode == "position3d"


def controller_for(params: Mapping[str, Any]) -> SlidingModeController:
    """The extension law (the default: built exactly as before) or the 3-D position controller."""
    if not is_position3d(params):
        return build_controller(params)
    return Position3DController.from_config_with_model(params, CosseratArm.from_config(params))
