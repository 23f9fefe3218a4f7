"""The controller node: the PID sliding-mode controller of ``softarm_ros.control`` on the ROS graph.

Subscribes to the tip pose, twist and internal wrench (all stamped with the sim time of the state they
describe), the set-point, the measured pressures and the estop; publishes one pressure command and one controller
state for each state it answers, and ``/diagnostics`` (``softarm/controller``). Which states get an answer, with
which set-point, and every check (workspace, estop, loop check) are the rules of the ROS-free core,
:class:`softarm_ros.control.node_core.ControllerCore`: this node decodes messages, takes what waits on its
subscriptions, and publishes what the core hands it.

``controller.feedback: measured`` (a real arm: docs/graph.md "Measured feedback", docs/real-arm.md): no tip state is
subscribed to. The node subscribes to the contract's ``mocap_pose`` (remap it onto a capture driver's topic:
``--ros-args -r /softarm/mocap/pose:=/vrpn_mocap/arm/pose``; best effort, as drivers publish), and a timer at
``controller.rate`` on the wall clock (on ``use_sim_time``: every ``/clock`` tick, the core's schedule picking the
updates) drives :meth:`~softarm_ros.control.node_core.ControllerCore.tick`; each update also publishes the estimate
the law was fed (``tip_estimate``, ``tip_estimate_twist``).

``controller_node.sync``: ``latest`` (real time) or ``exact`` (lockstep), :class:`~softarm_ros.control.node_core.Sync`.
Gains and limits are ROS parameters with descriptors; a change is validated (range, and p_min < p_max) and applied
between two updates, the controller's integral and schedule kept (:meth:`~ControllerCore.retune`). The final status
goes to ``controller_node.status_file``.
"""

from __future__ import annotations

import functools
import struct
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from .. import config, contract
from ..arm.rotations import quaternion_xyzw
from ..control import ControllerSettings
from ..control.node_core import TIP_KEYS, ControllerCore, Sync
from ..messages import builders as M
from ..messages.packers import (
    decode_topic,
    header_frame,
    pack_diagnostic_array,
    pack_labelled,
    pack_stamped,
    unpack_clock,
    unpack_float64_data,
    unpack_setpoint,
    unpack_stamped,
)
from ..model.params import SolverSettings
from ..sim.controllers import controller_for, is_position3d
from ..sim.workspace import workspace_for
from . import common, parameters, rclpy_private

NODE_KEYS = [k for k in config.SPECS if k.startswith(("controller.", "controller_node."))]
ARM_KEYS = [k for k in config.SPECS if k.startswith(("arm.", "workspace."))] + ["solver.dt"]
# the controller's models of the capture system and the regulators, and the tip estimator (measured feedback; the
# regulators' lag and dead time also for force_source: setpoint): what `softarm register` and `calibrate` fit
MODEL_KEYS = [k for k in config.SPECS if k.startswith(("estimator.", "sensor.", "regulator."))]
READ_ONLY = (
    ARM_KEYS
    + MODEL_KEYS
    + [
        "controller_node.sync",
        "controller_node.priority",
        "controller.feedback",
        "controller.mode",
    ]
)
TIP_FLOATS = {"tip_pose": 7, "tip_twist": 6, "tip_wrench": 6}  # float64 fields after the header
POSE_FLOATS = 7  # PoseStamped: position, quaternion x y z w
# bringup's run id (controller_node.run_id) is said in the diagnostics every ANNOUNCE_PERIOD s of wall time from the
# start until ANNOUNCE_AFTER s after the first answer (then in the periodic diagnostics): the simulator holds a command
# of a process it has not heard say its run id, so the first command waits for it (docs/graph.md, "Domains")
ANNOUNCE_PERIOD = 0.1
ANNOUNCE_AFTER = 1.0


@dataclass(frozen=True)
class ControllerNodeSettings:
    """The controller node's own settings (``controller_node.*``, docs/parameters.md)."""

    GROUP: ClassVar[str] = "controller_node"

    sync: Sync
    wait_for_subscriber: str
    priority: int
    status_file: str
    run_id: str


def state_values(out: Any, z_des: float, t_state: float) -> dict[str, float]:
    """Return the controller state published for plotting (the one-process recording's labels, and ``t``)."""
    return {**M.controller_state_values(out, z_des), "t": t_state}


def estimate_messages(ns: int, frame: str, estimate: Any) -> tuple[bytes, bytes]:
    """Return the CDR bytes of ``tip_estimate`` (PoseStamped) and ``tip_estimate_twist`` (TwistStamped) of a
    :class:`~softarm_ros.control.tip_estimator.TipEstimate`, stamped ``ns`` in ``frame`` (the one-process recording's
    messages, bit for bit)."""
    q = quaternion_xyzw(estimate.rotation)
    pose = pack_stamped(ns, frame, [*map(float, estimate.position), *map(float, q)])
    twist = pack_stamped(ns, frame, [*map(float, estimate.velocity), *map(float, estimate.angular_velocity)])
    return pose, twist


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
            self, ARM_KEYS + NODE_KEYS + MODEL_KEYS, check=_check, on_change=self._on_change, read_only=READ_ONLY
        )
        p = self.params.values
        self.settings = s = config.settings(ControllerNodeSettings, p)
        self.pub_cmd = common.create_publisher(self, "pressure_cmd")
        self.pub_state = common.create_publisher(self, "controller_state")
        # no command before the awaited subscriber (the recorder under bringup --record) takes them all
        self._gate = common.SubscriberGate(self, s.wait_for_subscriber, (self.pub_cmd, self.pub_state))
        self.core = ControllerCore.from_config(p, s.sync, _step(p), self, self.get_logger(), self._gate.ready)
        self.core.workspace = workspace_for(p)  # workspace.source: computed needs the model (sim/workspace.py)
        if is_position3d(p):  # the 3-D law needs the static model (sim/controllers.py), as the one-process runner
            self.core.controller = controller_for(p)
        self.core.frame = contract.frames()["base"]  # the trajectory's set-points are in the base frame
        self.pub_diag = common.create_publisher(self, "diagnostics")
        common.create_subscription(self, "estop", self._on_estop, raw=True)
        self._taps = common.Taps(self)
        if self.core.measured_tip is not None:
            self._start_measured()
        else:
            self._start_state(s)
        common.create_subscription(self, "pressure_measured", self._on_measured, raw=True)
        common.create_subscription(self, "twin_parameters", self._on_twin, raw=True)  # the twin's fitted arm
        common.raise_priority(self, s.priority)
        self._first_answer: float | None = None  # monotonic time of the first answer (the announcements end after)
        if (
            s.run_id
        ):  # say the run id until 1 s after the first answer: the simulator then knows this process's commands
            self._announcer = self.create_timer(
                ANNOUNCE_PERIOD, self._announce, clock=Clock(clock_type=ClockType.STEADY_TIME)
            )
        c = self.core.controller.settings
        feed = "a pose stream (feedback measured)" if self.core.measured_tip is not None else f"sync {s.sync.value}"
        self.get_logger().info(
            f"gains c1={c.c1:g} c2={c.c2:g} c3={c.c3:g} k1={c.k1:g} k2={c.k2:g} phi={c.phi:g}, "
            f"allocation {c.allocation}, n_L from {c.force_source}, {feed}; "
            f"tolerated loop delay {self.core.tolerated * 1e3:.3g} ms"
        )

    def _start_state(self, s: ControllerNodeSettings) -> None:
        """Feedback state: answer the simulator's tip states (docs/graph.md "The loop")."""
        # Each tip message is an event (the last of a state's three completes it and triggers the answer). In latest
        # sync the set-point is taken when a state is answered (common.Taps: no executor dispatch per set-point);
        # in exact sync (lockstep) the set-point of t_k may come after the state: its arrival is an event too.
        events = (*TIP_KEYS, "setpoint") if s.sync is Sync.EXACT else TIP_KEYS
        self._tapped = () if s.sync is Sync.EXACT else ("setpoint",)
        for key in self._tapped:
            self._taps.add(key)
        self._event_subs = {
            key: common.create_subscription(self, key, functools.partial(self._on_event, key), raw=True)
            for key in events
        }
        # controller_node.run_id: the tip states are taken from taps that give each message's publisher, and only
        # those of the process that says the run id in its /diagnostics (the simulator's) are taken; the dispatched
        # subscriptions only wake the node (docs/graph.md, "Run identity")
        self._state_taps = {key: self._taps.add(key) for key in TIP_KEYS} if s.run_id else {}
        self._ids = self._taps.add("diagnostics") if s.run_id else None
        self._run_prefixes: set[bytes] = set()
        self._other_runs: dict[bytes, str] = {}
        self._prefix_since: dict[bytes, float] = {}
        self._pending: list[tuple[str, bytes, bytes, float]] = []  # (key, message, participant, arrival)
        if s.run_id:
            self.create_timer(0.01, self._take_leftovers)

    def _start_measured(self) -> None:
        """Feedback measured: the capture driver's poses, a timer at controller.rate (docs/graph.md "Measured
        feedback"); the set-point is taken at each tick, the newest one used."""
        self._tapped = ("setpoint",)
        self._taps.add("setpoint")
        self._event_subs = {}
        self.pub_est = common.create_publisher(self, "tip_estimate")
        self.pub_est_twist = common.create_publisher(self, "tip_estimate_twist")
        self._base = contract.frames()["base"]
        self._frame_id = self.core.measured_tip.sensor.frame_id if self.core.measured_tip is not None else ""
        self._frames_seen: set[str] = set()
        self._pose_sub = common.create_subscription(self, "mocap_pose", self._on_pose, raw=True)
        sim_time = bool(self.get_parameter("use_sim_time").value)
        self._timer: Any = None
        self._kick: Any = None
        if sim_time:
            # On sim time every /clock tick is a tick of the core, whose schedule picks the updates (the one-process
            # loop's rule at every step): a timer on the sim clock fires off its period when the clock runs at the
            # simulator's pace. The first update is also tried on the steady clock: a simulator holds its clock at
            # S_0 until the first command comes (simulator.wait_for_command).
            common.create_subscription(self, "clock", self._on_clock, raw=True)
            self._kick = self.create_timer(0.05, self._on_kick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self._start_timer()
        self.get_logger().info(
            f"feedback measured: poses on {self._pose_sub.topic_name} (capture frame {self._frame_id!r}, "
            f"registered by sensor.world_to_base and sensor.marker_offset), updates at "
            f"{self.core.controller.settings.rate:g} Hz on the {'sim' if sim_time else 'wall'} clock; "
            f"no tip state is awaited"
        )

    def _start_timer(self) -> None:
        """(Re)create the update timer at controller.rate (the wall clock)."""
        if self._timer is not None:
            self.destroy_timer(self._timer)
        period = 1.0 / self.core.controller.settings.rate
        # a timer's tick may come a little before its update's instant: taken as that instant
        self.core.jitter = 0.5 * period
        self._timer = self.create_timer(period, self._on_timer)

    # ------------------------------------------------------------------ parameters
    def _on_change(self, changes: dict[str, Any]) -> None:
        """Apply new gains/limits (the core keeps the controller's integral, schedule and command)."""
        p = self.params.values
        rate = self.core.controller.settings.rate
        self.core.retune(p)
        self.settings = config.settings(ControllerNodeSettings, p)
        if getattr(self, "_timer", None) is not None and self.core.controller.settings.rate != rate:  # measured
            self._start_timer()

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
        if self._ids is not None and key in self._state_taps:  # a wake-up: the states and their senders are the taps'
            rclpy_private.take_waiting(self._event_subs[key])
            complete = self._take_states(wait=0.002)
        else:
            complete = self._store(key, data)
        if complete or key == "setpoint":
            if complete and self.core.sync is Sync.LATEST and self._ids is None:
                for k, sub in self._event_subs.items():
                    for msg in rclpy_private.take_waiting(sub):
                        self._store(k, msg)
            for tapped in self._tapped:
                for msg in self._taps.take(tapped):
                    self._store(tapped, msg)
            self.core.serve()

    def _take_leftovers(self) -> None:
        """States whose wake-up came before them on the taps (or waited for their process's word)."""
        if self._take_states(wait=0.0):
            for tapped in self._tapped:
                for msg in self._taps.take(tapped):
                    self._store(tapped, msg)
            self.core.serve()

    def _take_states(self, wait: float) -> bool:
        """Take the tip messages waiting on the taps (up to ``wait`` s for one): this run's simulator's are stored,
        another run's rejected and counted, a process not heard from yet waits; return whether a state completed."""
        for key in self._state_taps:  # the wake-ups' own copies (the taps' are the ones taken)
            rclpy_private.take_waiting(self._event_subs[key])
        self._learn_runs()
        got = [
            (k, d, bytes(i["publisher_gid"]["data"])[:12])
            for k, t in self._state_taps.items()
            for d, i in rclpy_private.take_waiting(t, info=True)
        ]
        if not got and wait > 0.0:
            end = time.perf_counter() + wait
            while not got and time.perf_counter() < end:
                got = [
                    (k, d, bytes(i["publisher_gid"]["data"])[:12])
                    for k, t in self._state_taps.items()
                    for d, i in rclpy_private.take_waiting(t, info=True)
                ]
        now = time.monotonic()
        items, self._pending = [*self._pending, *((k, d, p, now) for k, d, p in got)], []
        complete = False
        for key, data, prefix, _first in items:
            if prefix in self._run_prefixes:
                complete = self._store(key, data) or complete
            elif prefix in self._other_runs:
                self.core.reject_state(f"a simulator of run {self._other_runs[prefix]}")
            elif now - self._prefix_since.setdefault(prefix, now) < 2.0:
                self._pending.append((key, data, prefix, _first))
            elif self._run_prefixes:
                self.core.reject_state("a publisher that never said this run's id")
            else:
                complete = self._store(key, data) or complete  # no simulator said a run id: as before
        return complete

    def _learn_runs(self) -> None:
        """Which processes said which run id in their /diagnostics (common.learn_runs)."""
        assert self._ids is not None
        common.learn_runs(self._ids, self.settings.run_id, self._run_prefixes, self._other_runs)

    def _on_pose(self, data: bytes) -> None:
        """A capture driver's pose (capture frame): decoded and handed to the core; a malformed one is counted."""
        try:
            ns, frame, values = unpack_stamped(data, POSE_FLOATS)
        except (ValueError, struct.error, UnicodeDecodeError) as exc:
            self.core.reject_pose(f"not a PoseStamped: {exc}")
            return
        if frame not in self._frames_seen:
            self._frames_seen.add(frame)
            if frame != self._frame_id:
                self.get_logger().warning(
                    f"poses in frame {frame!r}, sensor.frame_id is {self._frame_id!r}: sensor.world_to_base is "
                    "taken as that frame's transform to the base (docs/real-arm.md, \"Connecting a real capture "
                    "driver\")"
                )
        self.core.take_pose(ns, values[:3], values[3:])

    def _on_twin(self, data: bytes) -> None:
        """The twin's fitted arm (t, E, tip mass): the core's model takes it, bumplessly (ControllerCore.take_model)."""
        try:
            values = unpack_float64_data(data)
        except (ValueError, struct.error):
            return
        if len(values) == 3 and self.core.take_model(values[1], values[2]) and self.core.twin_model_updates == 1:
            self.get_logger().info(
                f"the twin's model taken: E {values[1]:.4g} Pa, tip mass {values[2]:.4g} kg (then at each hand-over)"
            )

    def _on_kick(self) -> None:
        """Tick at the clock's time until the first command is out (then this timer ends)."""
        if self.core.answered:
            self._kick.cancel()
            return
        self._on_tick()

    def _on_clock(self, data: bytes) -> None:
        """Sim time: a tick of the core at each /clock time."""
        try:
            ns = unpack_clock(data)
        except (ValueError, struct.error):
            return
        self._on_tick(ns)

    def _on_timer(self) -> None:
        """The update timer (no argument: rclpy hands a callback that takes one a TimerInfo)."""
        self._on_tick()

    def _on_tick(self, ns: int | None = None) -> None:
        """One tick of the core at ``ns`` (default: the node's clock now), after what is waiting on the pose and
        set-point topics."""
        if not isinstance(ns, int):
            ns = None  # a timer's call (rclpy hands a timer callback with a parameter its TimerInfo): the clock now
        for msg in rclpy_private.take_waiting(self._pose_sub):
            self._on_pose(msg)
        for msg in self._taps.take("setpoint"):
            self._store("setpoint", msg)
        self.core.tick(self.get_clock().now().nanoseconds if ns is None else ns)

    def _store(self, key: str, data: bytes) -> bool:
        """Decode a message and hand it to the core; return whether it completed a state."""
        if key == "setpoint":
            try:
                ns, r, v, a = unpack_setpoint(data)
                frame = header_frame(data)
            except (ValueError, struct.error, UnicodeDecodeError):
                self.get_logger().warning("ignored a malformed set-point", throttle_duration_sec=1.0)
                return False
            self.core.take_setpoint(ns, r, v, a, frame)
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
        """Publish the core's diagnostic status, stamped ``ns`` (with the run id, when there is one)."""
        if self.settings.run_id:
            status = {**status, "values": {**status["values"], "run_id": self.settings.run_id}}
        self.pub_diag.publish(pack_diagnostic_array(M.diagnostic_array(ns, [status])))

    def _announce(self) -> None:
        """Until 1 s after the first answer: the diagnostics with the run id, every ANNOUNCE_PERIOD of wall time."""
        now = time.monotonic()
        if self.core.answered and self._first_answer is None:
            self._first_answer = now
        if self._first_answer is not None and now - self._first_answer > ANNOUNCE_AFTER:
            self._announcer.cancel()
            return
        status = {
            "name": "softarm/controller/run",
            "hardware_id": "softarm_controller",
            "level": "ok",
            "message": f"run {self.settings.run_id}",
            "values": {},
        }
        self.publish_diagnostics(self.get_clock().now().nanoseconds, status)

    def publish_estimate(self, ns: int, estimate: Any) -> None:
        """Publish the tip estimate an update was fed (base frame), stamped ``ns``, the control instant."""
        pose, twist = estimate_messages(ns, self._base, estimate)
        self.pub_est.publish(pose)
        self.pub_est_twist.publish(twist)

    def close(self) -> None:
        """Destroy the taps' node; log the totals and the loop check and write the status file (the core)."""
        self._taps.destroy()
        self.core.close(self.settings.status_file)


def main(args: list[str] | None = None) -> int:
    """Run the controller node (``ros2 run softarm_ros controller``)."""
    return common.run(ControllerNode, args, executor="events")  # no message-info callbacks (see common._executor)


if __name__ == "__main__":
    raise SystemExit(main())
