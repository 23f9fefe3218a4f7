"""The one check of a pressure command (no ROS, no engine): the simulator's and the regulator bridge's rule.

:func:`check_command` is the rule every pressure command is checked by, in the simulator (:mod:`~.plant`) and the
regulator bridge (``softarm_ros.hil.safety``): the reasons of :data:`REJECT_REASONS`, counted in the diagnostics as
``rejected_<reason>`` (docs/graph.md "Diagnostics").
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["REJECT_REASONS", "check_command"]

REJECT_REASONS = ("wrong_length", "non_finite", "negative", "over_limit")


def check_command(values: Any, max_pressure: float, channels: int = 3) -> str:
    """Return why a pressure command (Pa, one value per chamber) is refused, one of :data:`REJECT_REASONS`, or ""
    when it is good: ``channels`` finite values, each in [0, ``max_pressure``].

    Plain floats, no numpy: the simulator runs it on every command (numpy's calls cost ten times as much).
    """
    if isinstance(values, (str, bytes)):
        return "wrong_length"
    try:
        if len(values) != channels:
            return "wrong_length"
        floats = [float(v) for v in values]
    except (TypeError, ValueError):
        return "wrong_length"  # not a sequence of numbers (a nested array, a string)
    for v in floats:
        if not math.isfinite(v):
            return "non_finite"
    if min(floats) < 0.0:
        return "negative"
    if max(floats) > max_pressure:
        return "over_limit"
    return ""
