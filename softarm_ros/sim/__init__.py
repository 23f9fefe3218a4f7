"""One-process simulation (no ROS): scenario files, the lockstep runner of engine + controller + trajectory,
MCAP recording of a run (``recording.McapSink``) and the acceptance metrics.

Both loops step the engine by one rule, :class:`~.plant.Plant` (the runner's :class:`Lockstep` and the simulator
node's core, :class:`~.simulator.Simulator`, which has no ROS in it either).
"""

from __future__ import annotations

from .metrics import DisturbanceMetrics, StepMetrics, disturbance_metrics, step_metrics, tracking_metrics
from .runner import CSV_COLUMNS, Lockstep, RunResult, Sample, csv_row, make_arm, measurement, run_scenario
from .scenario import DisturbancePulse, DisturbanceSchedule, PressureSchedule, Scenario, load_scenario, parse_scenario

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
