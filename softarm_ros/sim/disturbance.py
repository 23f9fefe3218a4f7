"""The disturbance topic's message as the model's tip wrench (here, not in :mod:`softarm_ros.messages`, which
imports no model)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from .. import contract
from ..model import Wrench

__all__ = ["wrench_from_dict"]


def _xyz(v: Mapping[str, float]) -> tuple[float, float, float]:
    return float(v["x"]), float(v["y"]), float(v["z"])


def wrench_from_dict(msg: Mapping[str, Any]) -> Wrench | None:
    """Return the disturbance of a decoded WrenchStamped, or None if it is not finite.

    Parameters
    ----------
    msg:
        The decoded ``geometry_msgs/WrenchStamped`` dict (:func:`softarm_ros.messages.packers.decode_topic`).

    Returns
    -------
    The :class:`~softarm_ros.model.Wrench` in the body frame when the header's frame is the contract's tip frame,
    else in the base frame; None when a component is not finite.
    """
    f = _xyz(msg["wrench"]["force"])
    m = _xyz(msg["wrench"]["torque"])
    if not all(math.isfinite(v) for v in f + m):
        return None
    frame = "body" if msg["header"]["frame_id"] == contract.frames()["tip"] else "base"
    return Wrench(f, m, frame)
