"""``softarm bringup SCENARIO.yaml``: the ROS 2 graph of a scenario, one process per node, over real DDS.

The command only: its options and what it prints. The graph itself (node parameters, the processes, their
supervision, the final status files) is :mod:`softarm_ros.graph`.

Starts the simulator, controller and trajectory nodes (``python -m softarm_ros.nodes.<name> --ros-args
--params-file ...``, the parameters built from the scenario) and, with ``--record``, the recorder first;
forwards every node's log lines prefixed with its name; ends when the simulator reaches the duration
(it exits 0), or on Ctrl-C/SIGTERM, by stopping the nodes with SIGINT (the recorder last, so that the
file is complete; the recorder asks for SCHED_FIFO, ``--record-priority``, and runs normally where that is
refused). A node that dies on its own stops the rest, and bringup exits 1 with that node's
last log lines. DDS stays on loopback, on the user's ``ROS_DOMAIN_ID`` when it is set, else on a private domain
(:func:`softarm_ros.rosenv.user_ros_env`); the domain is printed.

Nothing silent (docs/graph.md): the recorder is a sink at normal scheduling (below the loop); in realtime mode the
controller runs the realtime gain set (``config/controller_realtime.yaml``; ``--gains``) unless the scenario sets
its own gains, and the simulator is told the loop delay those gains tolerate. The simulator and the controller
write their final status as JSON (``simulator.status_file``, ``controller_node.status_file``); the summary gives
their loop check (WARN above 1 % late or unanswered periods or above the tolerated delay) and bringup exits 3
when the simulator ended with a persistent error (a step it could not solve up to the end).

The emulated chain (docs/hil.md, "The emulated chain in bringup"): a scenario with ``hil: {emulator: true}``, or
``--emulate-regulators``, also runs the regulator emulator (``--tau`` and ``--dead-time`` from
``regulator.time_constant`` and ``regulator.dead_time``) on a pty private to the run and the regulator bridge on it,
the simulator on the measured pressures; the summary gives the emulator's counts.
"""

from __future__ import annotations

import argparse
import sys
from datetime import datetime
from pathlib import Path

from ..errors import ConfigError
from ..graph import LOOP_PRIORITY, RECORD_PRIORITY, GraphOptions, recording_summary, run_graph
from ..rosenv import user_ros_env

__all__ = ["add_arguments", "options", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the bringup options."""
    parser.add_argument("scenario", help="scenario file (closed loop: controller + trajectory sections)")
    parser.add_argument(
        "--record",
        nargs="?",
        const="",
        metavar="FILE.mcap",
        help="record the contract's topics to this MCAP file (bare --record: SCENARIO_YYYY_MM_DD-HH_MM_SS.mcap in the "
        "current directory, rosbag2's naming)",
    )
    parser.add_argument(
        "--record-priority",
        type=int,
        default=RECORD_PRIORITY,
        metavar="P",
        help="SCHED_FIFO priority of the recorder where permitted (1-98; in realtime mode below "
        "--loop-priority, else normal scheduling; 0: normal scheduling; default "
        f"{RECORD_PRIORITY}: a sink between the loop and everything else, docs/graph.md)",
    )
    parser.add_argument(
        "--gains",
        choices=("auto", "paper", "realtime"),
        default="auto",
        help="controller gain set: 'paper' (config/controller.yaml), 'realtime' (config/"
        "controller_realtime.yaml, a phase margin for the graph's loop delay); 'auto' (default): "
        "realtime in realtime mode, the paper's in lockstep and fast mode; a scenario's own "
        "gains and --set win",
    )
    parser.add_argument(
        "--loop-priority",
        type=int,
        default=LOOP_PRIORITY,
        metavar="P",
        help="realtime mode: SCHED_FIFO priority of the simulator and the controller where permitted "
        f"(simulator.priority, controller_node.priority; 0: normal scheduling; default "
        f"{LOOP_PRIORITY}; the README's Speed section says why)",
    )
    parser.add_argument("--duration", type=float, metavar="S", help="sim time to run (default: the scenario's)")
    parser.add_argument(
        "--mode",
        choices=("realtime", "fast", "lockstep"),
        default="realtime",
        help="simulator pacing (default realtime)",
    )
    parser.add_argument("--rate-factor", type=float, default=1.0, help="sim s per wall s in realtime mode")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a parameter")
    parser.add_argument("--log-lines", type=int, default=20, help="log lines shown of a node that died")
    parser.add_argument(
        "--emulate-regulators",
        action="store_true",
        help="run the regulator emulator (lag and dead time from regulator.*) and the bridge on it, the plant on "
        "the measured pressures, as a scenario's 'hil: {emulator: true}' does (docs/hil.md)",
    )
    _twin_argument(parser)


def _twin_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--twin",
        action="store_true",
        help="run the twin node beside the loop (needs sensor.rate: the emulated capture; docs/model.md 'The twin')",
    )


def options(args: argparse.Namespace) -> GraphOptions:
    """Return the graph's options from the parsed command line."""
    return GraphOptions(
        record=args.record,
        duration=args.duration,
        mode=args.mode,
        rate_factor=args.rate_factor,
        sets=args.set,
        log_lines=args.log_lines,
        record_priority=args.record_priority,
        loop_priority=args.loop_priority,
        gains=args.gains,
        emulate_regulators=args.emulate_regulators,
        twin=args.twin,
    )


def default_recording(scenario: str, now: datetime | None = None) -> str:
    """The file a bare ``--record`` writes: the scenario's stem and the start time, as rosbag2 names its bags."""
    stamp = (now or datetime.now()).strftime("%Y_%m_%d-%H_%M_%S")
    return f"{Path(scenario).stem}_{stamp}.mcap"


def run(args: argparse.Namespace) -> int:
    """Entry point of ``softarm bringup``."""
    if args.record == "":
        args.record = default_recording(args.scenario)
    for option, value in (("--record-priority", args.record_priority), ("--loop-priority", args.loop_priority)):
        if not 0 <= value <= 99:
            raise ConfigError(f"{option} must be in 0..99 (0: normal scheduling), got {value}")
    if args.record and args.mode == "realtime" and args.loop_priority and args.record_priority >= args.loop_priority:
        raise ConfigError(
            f"--record-priority {args.record_priority} must be below --loop-priority "
            f"{args.loop_priority}: the recorder is a sink and must not take the CPU from the loop"
        )
    domain, how = user_ros_env()
    print(
        f"bringup: ROS domain {domain} ({how}); watch it with: ROS_DOMAIN_ID={domain} "
        "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ros2 topic list",
        flush=True,
    )
    result = run_graph(args.scenario, options(args))
    for line in result.summary():
        print(f"bringup: {line}")
    recording_ok = True
    if args.record and result.status in (0, 3, 4):
        line, recording_ok = recording_summary(args.record)
        print(f"bringup: {line}")
    if result.status == 0:
        print(
            f"bringup: done ({result.reason}) in {result.wall_time:.1f} s wall"
            + (f"; recording in {args.record}" if args.record else "")
            + ("" if result.loop_ok else "; loop check WARN (docs/graph.md, Troubleshooting)")
            + ("" if recording_ok else "; recording WARN: messages lost")
            + (
                ""
                if result.feedback_ok
                else "; feedback WARN: the controller ran degraded or vented (docs/real-arm.md)"
            )
        )
    elif result.status in (1, 3, 4):
        print(f"bringup: {result.reason}", file=sys.stderr)
    return result.status
