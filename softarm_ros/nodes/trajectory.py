"""The trajectory node: publishes the tip set-point (position, velocity, acceleration) of the trajectory library.

The trajectory comes from a scenario file's ``trajectory:`` section (``trajectory_node.scenario``) or
from the same section inline (``trajectory_node.section``, YAML); without either the set-point holds
the home position. ``start: home`` is the arm's initial tip position: the static solution at
``simulator.initial_pressure`` (the simulator's initial state), solved here with the same engine.

With a simulator on the graph (``/clock``) one set-point is published per clock tick, stamped with the
tick's time, so the controller finds the set-point of every state's time (lockstep); republished
ticks give the same set-point again. Without ``/clock`` messages it publishes at
``trajectory_node.rate`` on the node's clock.

A set-point outside the workspace (``workspace.z_min``, ``z_max``, ``radius``; docs/graph.md) is clamped to it
(:class:`softarm_ros.control.workspace.Workspace`, the rule the controller and the one-process runner apply),
counted and warned about.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import yaml
from rclpy.node import Node

from .. import config, contract
from ..control.node_core import step_time
from ..control.workspace import Workspace
from ..errors import ScenarioError
from ..messages.packers import pack_setpoint
from ..model import CosseratArm
from ..model.params import SolverSettings
from ..sim.scenario import load_scenario
from ..sim.simulator import SimulatorSettings
from ..trajectory import SetPoint, Trajectory, from_section
from . import common, parameters

NODE_KEYS = [k for k in config.SPECS if k.startswith("trajectory_node.")]
ARM_KEYS = [k for k in config.SPECS if k.startswith(("arm.", "solver.", "workspace."))] + ["simulator.initial_pressure"]


@dataclass(frozen=True)
class TrajectoryNodeSettings:
    """The trajectory node's own settings (``trajectory_node.*``, docs/parameters.md)."""

    GROUP: ClassVar[str] = "trajectory_node"

    scenario: str
    section: str
    rate: float
    wait_for_subscriber: str
    priority: int


class _Hold(Trajectory):
    def __init__(self, position: np.ndarray) -> None:
        self.position = np.asarray(position, dtype=float)
        self.end_time = 0.0

    def sample(self, t: float) -> SetPoint:
        return SetPoint(self.position.copy(), np.zeros(3), np.zeros(3))


def home_position(params: Mapping[str, Any]) -> np.ndarray:
    """Return the initial tip position: the static solution at ``simulator.initial_pressure``.

    Parameters
    ----------
    params : Mapping
        Flat validated ``arm.*``, ``solver.*`` and ``simulator.initial_pressure``.

    Returns
    -------
    numpy.ndarray
        (3,) m, base frame.
    """
    arm = CosseratArm.from_config(params)
    initial = config.settings(SimulatorSettings, params).initial_pressure.tolist()
    return np.array(arm.statics(pressure=initial).state.tip_position, dtype=float)


def load_trajectory(s: TrajectoryNodeSettings, home: np.ndarray) -> Trajectory:
    """Build the trajectory from the scenario file, the inline section, or hold ``home``.

    Parameters
    ----------
    s : TrajectoryNodeSettings
        The node's settings.
    home : numpy.ndarray
        The arm's initial tip position (a scenario's ``start: home``).

    Returns
    -------
    Trajectory
    """
    if s.scenario:
        scenario = load_scenario(s.scenario)
        if not scenario.closed_loop:
            raise ScenarioError(f"{s.scenario}: an open-loop scenario has no trajectory to publish")
        return scenario.make_trajectory(home)
    if s.section.strip():
        try:
            section = config.load_yaml(s.section)  # YAML 1.2 numbers, as in scenario files
        except yaml.YAMLError as exc:
            raise ScenarioError(f"trajectory_node.section: not valid YAML ({exc})") from None
        return from_section(section, home=home)
    return _Hold(home)


class TrajectoryNode(Node):
    """Publishes the set-point on every /clock tick (or at a fixed rate without sim time)."""

    def __init__(self) -> None:
        super().__init__("trajectory")
        self.params = parameters.Parameters(self, ARM_KEYS + NODE_KEYS, read_only=ARM_KEYS + NODE_KEYS)
        p = self.params.values
        self.settings = s = config.settings(TrajectoryNodeSettings, p)
        self.dt = config.settings(SolverSettings, p).dt  # the stamps' grid (every parameter here is read-only)
        home = home_position(p)
        self.trajectory = load_trajectory(s, home)
        self.frame = contract.frames()["base"]
        self.pub = common.create_publisher(self, "setpoint")
        self._gate = common.SubscriberGate(self, s.wait_for_subscriber, (self.pub,))
        self.ticks = 0
        # the box only: the computed workspace is the nominal arm's, which the controller node has and this node (given
        # the plant's arm.* for the home position) has not; the controller clamps to it (docs/graph.md, "Workspace")
        self.workspace = Workspace.from_config(p)
        self.clamped = 0
        common.create_subscription(self, "clock", self._on_clock, raw=True)
        self._timer = self.create_timer(1.0 / s.rate, self._on_timer)
        common.raise_priority(self, s.priority)
        self.get_logger().info(f"{type(self.trajectory).__name__} from home {np.round(home, 6).tolist()} m")

    def publish_at(self, ns: int) -> None:
        """Publish the set-point of time ``ns`` (ns), once the awaited subscriber (if any) is matched."""
        if not self._gate.ready():
            return
        sp = self.trajectory.sample(step_time(ns, self.dt))
        r, v, a, clamped = self.workspace.clamp(sp.position, sp.velocity, sp.acceleration)
        if clamped:
            self.clamped += 1
            w = self.workspace
            self.get_logger().warning(
                f"set-point {[round(float(x), 6) for x in sp.position]} m outside the workspace ({w.describe()}): "
                f"clamped to {[round(float(x), 6) for x in r]} "
                f"({self.clamped} so far)",
                throttle_duration_sec=1.0,
            )
        self.pub.publish(pack_setpoint(ns, self.frame, r, v, a))

    def _on_clock(self, data: bytes) -> None:
        if not self.ticks:
            self._timer.cancel()  # a simulator drives the clock: an idle 1 kHz timer would only cost CPU
        self.ticks += 1
        sec, nsec = struct.unpack_from("<iI", data, 4)  # rosgraph_msgs/Clock after the CDR encapsulation header
        self.publish_at(sec * 1_000_000_000 + nsec)

    def _on_timer(self) -> None:
        if self.ticks:
            return  # a simulator drives the clock
        self.publish_at(self.get_clock().now().nanoseconds)


def main(args: list[str] | None = None) -> int:
    """Run the trajectory node (``ros2 run softarm_ros trajectory``)."""
    return common.run(TrajectoryNode, args, executor="events")  # no message-info callbacks (see common._executor)


if __name__ == "__main__":
    raise SystemExit(main())
