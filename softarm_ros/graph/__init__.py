"""The ROS 2 graph of a scenario, without importing ROS at module level: node parameters and process supervision.

Used by ``softarm bringup`` and ``softarm demo`` (the commands: arguments and printing), the launch file
(``launch/softarm.launch.py``: the same parameters) and the graph benchmarks (``softarm_ros.bench.graph``).
Results are data: :class:`GraphResult` (how the run ended, the nodes' final status files), the recorder's count in
the recording's metadata (:func:`recording_summary`); nothing is read back from log text.

- :mod:`.params`: every node's ROS parameters for a scenario (:func:`node_parameters`), the realtime gain set,
  the loop's and the recorder's SCHED_FIFO priorities, the emulated chain's regulator emulator
  (:func:`regulator_emulation`);
- :mod:`.process`: a node (or the regulator emulator) as a supervised child process (:class:`NodeProcess`), its
  argv and environment;
- :mod:`.supervisor`: :func:`run_graph` with :class:`GraphOptions`, returning a :class:`GraphResult`;
- :mod:`.status`: the nodes' final status files, the recording's summary and the emulator's command counts.

The nodes run as child processes (``python -m softarm_ros.nodes.<name>``); only a recorded run imports a node
module here, :mod:`softarm_ros.nodes.recorder`, for the recorder's command line and node name.
"""

from __future__ import annotations

from .params import (
    GAIN_KEYS,
    LOOP_PRIORITY,
    RECORD_PRIORITY,
    RegulatorEmulation,
    node_parameters,
    realtime_gains,
    regulator_emulation,
    with_loop_priority,
    write_params_file,
)
from .process import NodeProcess, child_env, emulator_command, node_command
from .status import emulator_status, reached_end, read_status, read_statuses, recording_summary
from .supervisor import GraphOptions, GraphResult, run_graph

__all__ = [
    "GAIN_KEYS",
    "LOOP_PRIORITY",
    "RECORD_PRIORITY",
    "GraphOptions",
    "GraphResult",
    "NodeProcess",
    "RegulatorEmulation",
    "child_env",
    "emulator_command",
    "emulator_status",
    "node_command",
    "node_parameters",
    "reached_end",
    "read_status",
    "read_statuses",
    "realtime_gains",
    "recording_summary",
    "regulator_emulation",
    "run_graph",
    "with_loop_priority",
    "write_params_file",
]
