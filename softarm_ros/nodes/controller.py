"""The controller node: the PID sliding-mode controller of ``softarm_ros.control`` on the ROS graph.

Subscribes to the tip pose, twist and internal wrench (all stamped with the sim time of the state they
describe), the set-point, the measured pressures and the estop; publishes one pressure command and one controller
state for each state it answers, and ``/diagnostics`` (``softarm/controller``). Which states get an answer, with
which set-point, and every check (workspace, estop, loop check) are the rules of the ROS-free core,
:class:`softarm_ros.control.node_core.ControllerCore`: this node decodes messages, takes what waits on its
subscriptions, and publishes what the core hands it.

``controller_node.sync``: ``latest`` (real time) or ``exact`` (lockstep), :class:`~softarm_ros.control.node_core.Sync`.
Gains and limits are ROS parameters with descriptors; a change is validated (range, and p_min < p_max) and applied
between two updates, the controller's integral and schedule kept (:meth:`~ControllerCore.retune`). The final status
goes to ``controller_node.status_file``.
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from rclpy.node import Node

from .. import config
from ..control import ControllerSettings
from ..control.node_core import TIP_KEYS, ControllerCore, Sync
from ..messages import builders as M
from ..messages.packers import decode_topic, pack_diagnostic_array, pack_labelled, unpack_setpoint, unpack_stamped
from ..model.params import SolverSettings
from . import common, parameters, rclpy_private

NODE_KEYS = [k for k in config.SPECS if k.startswith(("controller.", "controller_node."))]
ARM_KEYS = [k for k in config.SPECS if k.startswith(("arm.", "workspace."))] + ["solver.dt"]
READ_ONLY = ARM_KEYS + ["controller_node.sync", "controller_node.priority"]
TIP_FLOATS = {"tip_pose": 7, "tip_twist": 6, "tip_wrench": 6}  # float64 fields after the header


@dataclass(frozen=True)
class ControllerNodeSettings:
    """The controller node's own settings (``controller_node.*``, docs/parameters.md)."""

    GROUP: ClassVar[str] = "controller_node"

    sync: Sync
    wait_for_subscriber: str
    priority: int
    status_file: str


def state_values(out: Any, z_des: float, t_state: float) -> dict[str, float]:
    """Return the controller state published for plotting (the one-process recording's labels, and ``t``)."""
    return {**M.controller_state_values(out, z_des), "t": t_state}


def _check(values: dict[str, Any]) -> None:
    ControllerSettings.from_config(values)  # p_min < p_max


def _step(values: dict[str, Any]) -> float:
    """The simulator's step (``solver.dt``, the stamps' grid); the node declares no other solver parameter."""
    return config.settings(SolverSettings, values).dt


class ControllerNode(Node):
    """Runs the controller on every complete tip state and publishes the pressure command."""

    def __init__(self) -> None:
        super().__init__("controller")
        self.params = parameters.Parameters(
            self, ARM_KEYS + NODE_KEYS, check=_check, on_change=self._on_change, read_only=READ_ONLY
        )
        p = self.params.values
        self.settings = s = config.settings(ControllerNodeSettings, p)
        self.pub_cmd = common.create_publisher(self, "pressure_cmd")
        self.pub_state = common.create_publisher(self, "controller_state")
        # no command before the awaited subscriber (the recorder under bringup --record) takes them all
        self._gate = common.SubscriberGate(self, s.wait_for_subscriber, (self.pub_cmd, self.pub_state))
        self.core = ControllerCore.from_config(p, s.sync, _step(p), self, self.get_logger(), self._gate.ready)
        self.pub_diag = common.create_publisher(self, "diagnostics")
        common.create_subscription(self, "estop", self._on_estop, raw=True)
        # Each tip message is an event (the last of a state's three completes it and triggers the answer). In latest
        # sync the set-point is taken when a state is answered (common.Taps: no executor dispatch per set-point);
        # in exact sync (lockstep) the set-point of t_k may come after the state: its arrival is an event too.
        self._taps = common.Taps(self)
        events = (*TIP_KEYS, "setpoint") if s.sync is Sync.EXACT else TIP_KEYS
        self._tapped = () if s.sync is Sync.EXACT else ("setpoint",)
        for key in self._tapped:
            self._taps.add(key)
        self._event_subs = {
            key: common.create_subscription(self, key, functools.partial(self._on_event, key), raw=True)
            for key in events
        }
        common.create_subscription(self, "pressure_measured", self._on_measured, raw=True)
        common.raise_priority(self, s.priority)
        c = self.core.controller.settings
        self.get_logger().info(
            f"gains c1={c.c1:g} c2={c.c2:g} c3={c.c3:g} k1={c.k1:g} k2={c.k2:g} phi={c.phi:g}, "
            f"allocation {c.allocation}, n_L from {c.force_source}, sync {s.sync.value}; "
            f"tolerated loop delay {self.core.tolerated * 1e3:.3g} ms"
        )

    # ------------------------------------------------------------------ parameters
    def _on_change(self, changes: dict[str, Any]) -> None:
        """Apply new gains/limits (the core keeps the controller's integral, schedule and command)."""
        p = self.params.values
        self.core.retune(p)
        self.settings = config.settings(ControllerNodeSettings, p)

    # ------------------------------------------------------------------ inputs
    def _on_estop(self, data: bytes) -> None:
        try:
            on = bool(decode_topic("estop", data)["data"])
        except Exception:  # noqa: BLE001 - a malformed estop is treated as asserted: the safe side
            on = True
        self.core.set_estop(on)

    def _on_measured(self, data: bytes) -> None:
        try:
            p = np.array(M.pressures(decode_topic("pressure_measured", data)), dtype=float)
        except (ValueError, KeyError):
            return
        self.core.take_measured(p)

    def _on_event(self, key: str, data: bytes) -> None:
        """Hand the core a tip or set-point message; when a state may be answerable, let the core answer.

        A completed state first takes what else is waiting on the tip subscriptions: after a stall (a loaded
        machine) the backlog is handled in this one callback, and only the newest state gets an answer in real
        time (the executor's later events find nothing to take).
        """
        complete = self._store(key, data)
        if complete or key == "setpoint":
            if complete and self.core.sync is Sync.LATEST:
                for k, sub in self._event_subs.items():
                    for msg in rclpy_private.take_waiting(sub):
                        self._store(k, msg)
            for tapped in self._tapped:
                for msg in self._taps.take(tapped):
                    self._store(tapped, msg)
            self.core.serve()

    def _store(self, key: str, data: bytes) -> bool:
        """Decode a message and hand it to the core; return whether it completed a state."""
        if key == "setpoint":
            try:
                ns, r, v, a = unpack_setpoint(data)
            except (ValueError, struct.error):
                self.get_logger().warning("ignored a malformed set-point", throttle_duration_sec=1.0)
                return False
            self.core.take_setpoint(ns, r, v, a)
            return False
        try:
            ns, _, values = unpack_stamped(data, TIP_FLOATS[key])
        except (ValueError, struct.error):
            self.get_logger().warning(f"ignored a malformed {key} message", throttle_duration_sec=1.0)
            return False
        return self.core.take_tip(key, ns, values)

    # ------------------------------------------------------------------ outputs (the core's Outputs)
    def publish_answer(self, out: Any, z_des: float, t: float) -> None:
        """Publish the controller state, then the command (the simulator takes the state when the command comes)."""
        values = state_values(out, z_des, t)
        self.pub_state.publish(pack_labelled(list(values), [float(v) for v in values.values()]))
        self.pub_cmd.publish(pack_labelled([M.CHAMBER_LABEL], [float(v) for v in out.pressure], 3, 3))

    def publish_diagnostics(self, ns: int, status: dict[str, Any]) -> None:
        """Publish the core's diagnostic status, stamped ``ns``."""
        self.pub_diag.publish(pack_diagnostic_array(M.diagnostic_array(ns, [status])))

    def close(self) -> None:
        """Destroy the taps' node; log the totals and the loop check and write the status file (the core)."""
        self._taps.destroy()
        self.core.close(self.settings.status_file)


def main(args: list[str] | None = None) -> int:
    """Run the controller node (``ros2 run softarm_ros controller``)."""
    return common.run(ControllerNode, args, executor="events")  # no message-info callbacks (see common._executor)


if __name__ == "__main__":
    raise SystemExit(main())
