"""One-process simulation (no ROS): scenario files, the lockstep runner of engine + controller + trajectory,
MCAP recording of a run (``recording.McapSink``) and the acceptance metrics.

Both loops step the engine by one rule, :class:`~.plant.Plant` (the runner's :class:`Lockstep` and the simulator
node's core, :class:`~.simulator.Simulator`, which has no ROS in it either).
"""

from __future__ import annotations

import importlib
from typing import Any

# The names below are loaded on first use (PEP 562), so that ``softarm_ros.sim.commands`` (the command check the
# regulator bridge uses) comes without the engine, the controller and the scenarios.
_SOURCES = {
    "metrics": ("DisturbanceMetrics", "StepMetrics", "disturbance_metrics", "step_metrics", "tracking_metrics"),
    "runner": ("CSV_COLUMNS", "Lockstep", "RunResult", "Sample", "csv_row", "make_arm", "measurement", "run_scenario"),
    "scenario": (
        "DisturbancePulse",
        "DisturbanceSchedule",
        "PressureSchedule",
        "Scenario",
        "load_scenario",
        "parse_scenario",
    ),
}
_WHERE = {name: module for module, names in _SOURCES.items() for name in names}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "CSV_COLUMNS",
    "DisturbanceMetrics",
    "DisturbancePulse",
    "DisturbanceSchedule",
    "Lockstep",
    "PressureSchedule",
    "RunResult",
    "Sample",
    "Scenario",
    "StepMetrics",
    "csv_row",
    "disturbance_metrics",
    "load_scenario",
    "make_arm",
    "measurement",
    "parse_scenario",
    "run_scenario",
    "step_metrics",
    "tracking_metrics",
]
