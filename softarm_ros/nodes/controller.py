"""The controller node: the PID sliding-mode controller of ``softarm_ros.control`` on the ROS graph.

Subscribes to the tip pose, twist and internal wrench (all stamped with the sim time of the state they
describe), the set-point and the measured pressures; when the three tip messages of one time t_k are
in, it runs one controller update for t_k (the library decides whether t_k is on its own period and
otherwise returns the held command) and publishes exactly one pressure command and one controller
state. A state older than, or as old as, the last one handled is ignored, so a republished state
never gets a second answer (the simulator's lockstep counts on one answer per state).

``controller_node.sync``: ``latest`` (real time) uses the newest set-point and answers only the newest
complete state (an older one, complete or not, is dropped: no stale commands queue up); ``exact``
(lockstep) answers every state, with the set-point stamped t_k. Gains and limits are ROS parameters with
descriptors; a change is validated (range, and p_min < p_max) and applied between two updates, the
controller's integral and schedule kept.

Nothing silent (docs/graph.md): a set-point outside the workspace (``workspace.*``) is clamped to it, counted and
warned about; ``/softarm/estop`` asserted makes every answer a zero command with the integral held (released:
control resumes from there); the loop check (share of states not answered, how much older each answered state was than
the newest one received, against the delay the gains tolerate, :func:`softarm_ros.control.loopcheck.tolerated_delay`) is
published on ``/diagnostics`` (``softarm/controller``), logged at the end and written to
``controller_node.status_file``.
"""

from __future__ import annotations

import functools
import json
import struct
from collections import OrderedDict
from typing import Any

import numpy as np
from rclpy.node import Node

from .. import config
from ..control import ControllerSettings, SlidingModeController, TipMeasurement
from ..control.loopcheck import LoopMonitor, tolerated_delay
from ..control.workspace import Workspace
from ..messages import builders as M
from ..messages.packers import decode_topic, pack_diagnostic_array, pack_labelled, unpack_setpoint, unpack_stamped
from . import common

NODE_KEYS = [k for k in config.SPECS if k.startswith(("controller.", "controller_node."))]
ARM_KEYS = [k for k in config.SPECS if k.startswith(("arm.", "workspace."))] + ["solver.dt"]
READ_ONLY = ARM_KEYS + ["controller_node.sync", "controller_node.priority"]
TIP_KEYS = ("tip_pose", "tip_twist", "tip_wrench")
TIP_FLOATS = {"tip_pose": 7, "tip_twist": 6, "tip_wrench": 6}  # float64 fields after the header


def state_values(out: Any, z_des: float, t_state: float) -> dict[str, float]:
    """Return the controller state published for plotting (the one-process recording's labels, and ``t``)."""
    return {**M.controller_state_values(out, z_des), "t": t_state}


def _check(values: dict[str, Any]) -> None:
    ControllerSettings.from_config(values)  # p_min < p_max


class ControllerNode(Node):
    """Runs the controller on every complete tip state and publishes the pressure command."""

    def __init__(self) -> None:
        super().__init__("controller")
        self.params = common.Parameters(
            self,
            ARM_KEYS + NODE_KEYS,
            common.node_defaults(),
            check=_check,
            on_change=self._on_change,
            read_only=READ_ONLY,
        )
        self.controller = SlidingModeController(ControllerSettings.from_config(self.params.values), self.params.values)
        self.sync = self.params["controller_node.sync"]
        self.pub_cmd = common.create_publisher(self, "pressure_cmd")
        self.pub_state = common.create_publisher(self, "controller_state")
        # no command before the awaited subscriber (the recorder under bringup --record) takes them all
        self._gate = common.SubscriberGate(
            self, self.params["controller_node.wait_for_subscriber"], (self.pub_cmd, self.pub_state)
        )
        self._partial: OrderedDict[int, dict[str, Any]] = OrderedDict()  # stamp ns -> tip message values
        self._setpoints: OrderedDict[int, tuple] = OrderedDict()  # stamp ns -> (r, v, a)
        self._last_setpoint: tuple | None = None
        self._waiting: list[int] = []  # complete states waiting for their set-point (exact sync)
        self._states: dict[int, dict[str, Any]] = {}
        self._last_done = -1  # stamp (ns) of the last state answered
        self.measured: np.ndarray | None = None
        self.answered = 0
        self.workspace = Workspace.from_config(self.params.values)
        self.clamped = 0  # set-points clamped to the workspace
        self.estop = False
        self.estop_answers = 0
        self.skipped = 0  # states never answered (a newer one was answered instead)
        self.tolerated = tolerated_delay(self.params.values, dt=float(self.params["solver.dt"]))
        self.loop = LoopMonitor(self.tolerated)
        self.pub_diag = common.create_publisher(self, "diagnostics")
        self._newest_ns = -1  # the newest tip stamp received (how old an answered state is: the loop check)
        self._diag_every = max(1, int(round(0.1 / float(self.params["solver.dt"]))))
        common.create_subscription(self, "estop", self._on_estop, raw=True)
        # Each tip message is an event (the last of a state's three completes it and triggers the answer). In latest
        # sync the set-point is taken when a state is answered (common.Taps: no executor dispatch per set-point);
        # in exact sync (lockstep) the set-point of t_k may come after the state: its arrival is an event too.
        self._taps = common.Taps(self)
        events = (*TIP_KEYS, "setpoint") if self.sync == "exact" else TIP_KEYS
        self._tapped = () if self.sync == "exact" else ("setpoint",)
        for key in self._tapped:
            self._taps.add(key)
        self._event_subs = {
            key: common.create_subscription(self, key, functools.partial(self._on_event, key), raw=True)
            for key in events
        }
        common.create_subscription(self, "pressure_measured", self._on_measured, raw=True)
        common.raise_priority(self, int(self.params["controller_node.priority"]))
        s = self.controller.settings
        self.get_logger().info(
            f"gains c1={s.c1:g} c2={s.c2:g} c3={s.c3:g} k1={s.k1:g} k2={s.k2:g} phi={s.phi:g}, "
            f"allocation {s.allocation}, n_L from {s.force_source}, sync {self.sync}; "
            f"tolerated loop delay {self.tolerated * 1e3:.3g} ms"
        )

    # ------------------------------------------------------------------ parameters
    def _on_change(self, changes: dict[str, Any]) -> None:
        """Apply new gains/limits: a new controller that keeps the old one's integral, schedule and command."""
        p = self.params.values
        self.controller = self.controller.retuned(ControllerSettings.from_config(p), p)
        self.tolerated = tolerated_delay(self.params.values, dt=float(self.params["solver.dt"]))
        self.loop.tolerated = self.tolerated

    def _on_estop(self, data: bytes) -> None:
        try:
            on = bool(decode_topic("estop", data)["data"])
        except Exception:  # noqa: BLE001 - a malformed estop is treated as asserted: the safe side
            on = True
        if on != self.estop:
            if on:
                self.get_logger().warning("estop asserted: commanding zero pressure, integral held")
            else:
                self.get_logger().info("estop released: control resumes")
        self.estop = on

    # ------------------------------------------------------------------ inputs
    def _on_measured(self, data: bytes) -> None:
        try:
            p = np.array(M.pressures(decode_topic("pressure_measured", data)), dtype=float)
        except (ValueError, KeyError):
            return
        if np.all(np.isfinite(p)):
            self.measured = p

    def _on_event(self, key: str, data: bytes) -> None:
        """Store a tip or set-point message; answer when a state is complete (with the newest set-point taken).

        A completed state first takes what else is waiting on the tip subscriptions: after a stall (a loaded
        machine) the backlog is handled in this one callback, and only the newest state gets an answer in real
        time (the executor's later events find nothing to take).
        """
        complete = self._store(key, data)
        if complete or key == "setpoint":
            if complete and self.sync == "latest":
                for k, sub in self._event_subs.items():
                    for msg in common.take_waiting(sub):
                        self._store(k, msg)
            for tapped in self._tapped:
                for msg in self._taps.take(tapped):
                    self._store(tapped, msg)
            self._serve_waiting()

    def _store(self, key: str, data: bytes) -> bool:
        """Store a message; return whether it completed a state."""
        if key == "setpoint":
            self._store_setpoint(data)
            return False
        return self._store_tip(key, data)

    def _store_setpoint(self, data: bytes) -> None:
        try:
            ns, r, v, a = unpack_setpoint(data)
        except (ValueError, struct.error):
            self.get_logger().warning("ignored a malformed set-point", throttle_duration_sec=1.0)
            return
        if not all(np.all(np.isfinite(x)) for x in (r, v, a)):
            self.get_logger().warning("ignored a non-finite set-point", throttle_duration_sec=1.0)
            return
        r, v, a, clamped = self.workspace.clamp(r, v, a)
        if clamped:
            self.clamped += 1
            w = self.workspace
            self.get_logger().warning(
                f"set-point outside the workspace (z in [{w.z_min:g}, {w.z_max:g}] m, radius {w.radius:g} m): "
                f"clamped to {[round(float(x), 6) for x in r]} ({self.clamped} so far)",
                throttle_duration_sec=1.0,
            )
        self._setpoints[ns] = (r, v, a)
        while len(self._setpoints) > 200:
            self._setpoints.popitem(last=False)
        if self._last_setpoint is None or ns >= self._last_setpoint[0]:
            self._last_setpoint = (ns, r, v, a)

    def _store_tip(self, key: str, data: bytes) -> bool:
        try:
            ns, _, values = unpack_stamped(data, TIP_FLOATS[key])
        except (ValueError, struct.error):
            self.get_logger().warning(f"ignored a malformed {key} message", throttle_duration_sec=1.0)
            return False
        if ns > self._newest_ns:
            self._newest_ns = ns
        if ns <= self._last_done:
            return False  # already answered (a republished state)
        parts = self._partial.setdefault(ns, {})
        parts[key] = np.array(values)
        while len(self._partial) > 50:
            self._partial.popitem(last=False)
        if len(parts) == len(TIP_KEYS):
            del self._partial[ns]
            if self.sync == "latest":
                # Real time: an older state not yet complete is stale now; never answer it (no queued stale commands).
                for old in [k for k in self._partial if k < ns]:
                    del self._partial[old]
            self._waiting.append(ns)
            self._waiting.sort()
            self._states[ns] = parts
            return True
        return False

    def _setpoint_for(self, ns: int) -> tuple | None:
        if self.sync == "exact":
            return self._setpoints.get(ns)
        if self._last_setpoint is None:
            return None
        return self._last_setpoint[1:]

    def _serve_waiting(self) -> None:
        if self.sync == "latest" and len(self._waiting) > 1:
            newest = self._waiting[-1]
            for ns in self._waiting[:-1]:  # only the newest complete state gets an answer
                if ns != newest:  # (a republished S_0 may be waiting twice)
                    self._states.pop(ns, None)
            del self._waiting[:-1]
        if not self._gate.ready():
            return  # the states wait (the simulator republishes S_0 until it is answered)
        while self._waiting:
            ns = self._waiting[0]
            if ns <= self._last_done:
                self._waiting.pop(0)
                self._states.pop(ns, None)
                continue
            sp = self._setpoint_for(ns)
            if sp is None:
                if self._last_setpoint is not None and self._last_setpoint[0] > ns:
                    # exact sync, but the set-point of t_k will not come (its clock tick was lost and the
                    # simulator went on): drop the stale state rather than block on it.
                    self._waiting.pop(0)
                    self._states.pop(ns, None)
                    continue
                return
            self._waiting.pop(0)
            self._answer(ns, self._states.pop(ns), sp)

    # ------------------------------------------------------------------ the update
    def _answer(self, ns: int, parts: dict[str, Any], sp: tuple) -> None:
        pose, twist, wrench = parts["tip_pose"], parts["tip_twist"], parts["tip_wrench"]
        meas = TipMeasurement(
            t=common.step_time(ns, float(self.params["solver.dt"])),
            position=pose[:3],
            rotation=None,  # built from the quaternion by the controller's kernel, as the one-process runner does
            quaternion=pose[3:7],
            velocity=twist[:3],
            angular_velocity=twist[3:],
            force=wrench[:3],
            moment=wrench[3:],
            pressure=self.measured if self.measured is not None else self.controller.last.pressure,
        )
        self._count_period(ns, meas.t)
        if self.estop:
            out = self.controller.hold(meas.t)
            self.estop_answers += 1
        else:
            out = self.controller.update(meas, *sp)
        if not np.all(np.isfinite(out.pressure)):  # the library promises this; never publish NaN anyway
            self.get_logger().error("controller returned a non-finite command; not published")
            return
        self._last_done = ns
        self.answered += 1
        # the state first: the simulator takes it when the command arrives, to know which state the command answers
        values = state_values(out, float(sp[0][2]), meas.t)
        self.pub_state.publish(pack_labelled(list(values), [float(v) for v in values.values()]))
        self.pub_cmd.publish(pack_labelled([M.CHAMBER_LABEL], [float(v) for v in out.pressure], 3, 3))
        if self.answered % self._diag_every == 0:
            self._publish_diagnostics(ns)

    def _count_period(self, ns: int, t: float) -> None:
        """Loop check: states skipped since the last answer, and how old this one is on the sim clock."""
        dt = float(self.params["solver.dt"])
        if self._prev_answered is not None:
            missed = int(round((ns - self._prev_answered) * 1e-9 / dt)) - 1
            for _ in range(max(0, min(missed, 10_000))):
                self.skipped += 1
                self.loop.period(dt)  # a state never answered: its period ran on the previous command
        self._prev_answered = ns
        # how old S_k is when it is answered: the newest state received then (on the sim's own time grid)
        newest = common.step_time(self._newest_ns, dt) if self.sync == "latest" and self._newest_ns > ns else t
        self.loop.period(max(0.0, newest - t))

    _prev_answered: int | None = None

    def status_level(self, report: Any) -> tuple[str, str]:
        """Return the diagnostics level and message of the controller."""
        problems = report.problems() if report.periods >= 100 else []
        if self.estop:
            problems.append("estop asserted: commanding zero")
        if problems:
            return "warn", "; ".join(problems)
        return "ok", f"{self.answered} states answered, {self.clamped} set-points clamped"

    def _publish_diagnostics(self, ns: int, final: bool = False) -> None:
        report = self.loop.report(window=not final)
        level, message = self.status_level(report)
        values = {
            "answered": self.answered,
            "skipped_states": self.skipped,
            "clamped_setpoints": self.clamped,
            "estop": self.estop,
            "estop_answers": self.estop_answers,
            "nonfinite_updates": self.controller.nonfinite,
            **report.values(),
            "loop_over": "run" if final else "newest 1000 periods",
        }
        status = {
            "name": "softarm/controller",
            "hardware_id": "softarm_controller",
            "level": level,
            "message": message,
            "values": values,
        }
        self.pub_diag.publish(pack_diagnostic_array(M.diagnostic_array(ns, [status])))

    def close(self) -> None:
        """Log the totals and the loop check; write the status file; destroy the taps' node."""
        self._taps.destroy()
        self.get_logger().info(
            f"answered {self.answered} states, last t = {max(self._last_done, 0) * 1e-9:.6g} s, "
            f"non-finite updates {self.controller.nonfinite}, set-points clamped {self.clamped}"
        )
        report = self.loop.report(window=False)
        log = self.get_logger().info if report.ok else self.get_logger().warning
        log(report.line("state age", p99=False))
        path = self.params["controller_node.status_file"]
        if path:
            level, message = self.status_level(report)
            with open(path, "w", encoding="utf-8") as fh:
                json.dump(
                    {
                        "node": "controller",
                        "level": level,
                        "message": message,
                        "answered": self.answered,
                        "skipped_states": self.skipped,
                        "clamped_setpoints": self.clamped,
                        "loop": report.values(),
                        "loop_problems": report.problems(),
                        "persistent_error": False,
                    },
                    fh,
                    indent=1,
                )


def main(args: list[str] | None = None) -> int:
    """Run the controller node (``ros2 run softarm_ros controller``)."""
    return common.run(ControllerNode, args, executor="events")  # no message-info callbacks (see common._executor)


if __name__ == "__main__":
    raise SystemExit(main())
