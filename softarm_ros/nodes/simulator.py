"""The simulator node: the ROS side of :class:`softarm_ros.sim.simulator.Simulator` (messages and parameters only).

Publishes the tip pose, twist and wrench, the backbone, the markers (``softarm_ros.viz``), ``/clock``,
``/diagnostics`` and the disturbance applied (an echo, told from inputs by its bytes: no callback takes message
info on rclpy's EventsExecutor); subscribes to the pressure command (or ``pressure_measured``, and then
``/diagnostics``, whose regulator bridge status tells the core when the bridge applies the commands) and the estop,
and takes the disturbance, controller state and set-point when it needs them (``common.Taps``, docs/graph.md
"Realtime pacing"). Every rule (modes, pacing, checks, hold-then-vent, solver failures, diagnostics) is the core's.
"""

from __future__ import annotations

import os
import struct
import time
from collections import OrderedDict
from typing import Any

import numpy as np
from rclpy.node import Node

from .. import config, contract
from ..hil.bridge import applies_commands
from ..messages import builders as M
from ..messages.packers import (
    decode_topic,
    encode_topic,
    pack_clock,
    pack_diagnostic_array,
    pack_marker_array,
    pack_stamped,
    state_messages,
    unpack_float64_data,
    unpack_setpoint,
)
from ..sim.disturbance import wrench_from_dict
from ..sim.simulator import Simulator, SimulatorSettings
from ..viz import ArmGeometry, arm_markers
from . import common, parameters, rclpy_private

NODE_KEYS = [k for k in config.SPECS if k.startswith("simulator.")]
ARM_KEYS = [k for k in config.SPECS if k.startswith(("arm.", "solver."))]
# the plant's regulators and sensor (docs/model.md, "The regulators and the sensor"), built with the core
MODEL_KEYS = [k for k in config.SPECS if k.startswith(("regulator.", "sensor."))]
# Changing these at run time would need a new engine, new models or a new loop: refused (read-only).
READ_ONLY = ARM_KEYS + MODEL_KEYS + ["simulator.mode", "simulator.input", "simulator.priority"]
# simulator.command_sources (bringup: the controller, or the regulator bridge on pressure_measured): a message on the
# input from any other publisher is rejected and counted, and the publisher named (another run on the domain, a stray
# `ros2 topic pub`: docs/graph.md, "Domains"). The messages are taken from a tap that gives each one's publisher gid
# (the EventsExecutor's callbacks get no message info); the dispatched subscription only wakes the node.
ANNOUNCE_PERIOD = 0.1  # s of wall time between two announcements of the run id, until ANNOUNCE_AFTER after the start
ANNOUNCE_AFTER = 1.0
PUBLISHER_CHECK_PERIOD = 0.5  # s of wall time between two looks at the input topic's publishers
GRAPH_REFRESH = 0.02  # s: at most this often the graph is asked again about a publisher it did not name
UNVERIFIED_GRACE = 2.0  # s a publisher the graph does not list yet (discovery lags) is taken, counted as unverified
TAP_WAIT = 0.002  # s a wake-up waits for its message on the tap (a copy to a second reader arrives microseconds later)
LEFTOVER_PERIOD = 0.01  # s: a message the wake-up did not find on the tap is taken by this timer
_UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # rmw's node name for an endpoint whose node it has not heard of yet
STATE_KEYS = ("tip_pose", "tip_twist", "tip_wrench", "backbone", "clock", "diagnostics", "disturbance")


def _command_values(data: bytes) -> Any:
    try:
        return unpack_float64_data(data)
    except Exception:  # noqa: BLE001 - a malformed message is a rejected input (wrong_length), not a crash
        return ()


class SimulatorNode(Node):
    """Steps the engine (the core) and publishes the contract's state topics, /clock and /diagnostics."""

    def __init__(self) -> None:
        super().__init__("simulator")
        self.params = parameters.Parameters(
            self,
            ARM_KEYS + MODEL_KEYS + NODE_KEYS,
            on_change=lambda changes: self.core.reconfigure(changes),  # the core's settings follow a change
            read_only=READ_ONLY,
        )
        p = self.params.values
        s = config.settings(SimulatorSettings, p)  # built once: the node reads it, then hands it to the core
        self.pubs = {k: common.create_publisher(self, k) for k in STATE_KEYS}
        self.pubs["markers"] = common.create_publisher(self, "markers")  # the arm drawn (docs/visualization.md)
        self._echoed: OrderedDict[bytes, int] = OrderedDict()  # echo bytes -> copies sent and not yet back
        self._cmd_sub = common.create_subscription(self, s.input, self._on_command, raw=True)
        common.create_subscription(self, "estop", self._on_estop, raw=True)
        if s.input == "pressure_measured":  # the bridge's diagnostics say when it applies the commands
            common.create_subscription(self, "diagnostics", self._on_diagnostics, raw=True)
        self._taps = common.Taps(self)
        for key in ("disturbance", "controller_state", "setpoint"):
            self._taps.add(key)
        self._sources = tuple(n.strip() for n in s.command_sources.split(",") if n.strip())
        self._senders = self._taps.add(s.input) if self._sources else None  # the input again, with publisher gids
        self._trusted: dict[bytes, str] = {}  # publisher gid -> its node (one of the sources)
        self._foreign: dict[bytes, str] = {}  # publisher gid -> its node (not a source)
        self._unknown_since: dict[bytes, float] = {}  # gid -> when first seen, for a publisher the graph did not name
        self._graph_checked = -1.0
        # simulator.run_id: a publisher is the run's when its process (its gid's participant prefix, the first 12
        # bytes under rmw_fastrtps) says the run id in its /diagnostics; until one says, its commands wait
        self._run_id = s.run_id if self._sources and s.input == "pressure_cmd" else ""  # (a bridge says none)
        self._prefix_since: dict[bytes, float] = {}  # participant -> when its first command came (not yet placed)
        self._ids = self._taps.add("diagnostics") if self._run_id else None  # /diagnostics again, with publisher gids
        self._run_prefixes: set[bytes] = set()  # participants that said this run's id
        self._other_runs: dict[bytes, str] = {}  # participant -> the other run id it said
        self._pending: list[tuple[bytes, bytes, float]] = []  # (message, publisher gid, arrival) waiting for a word
        gate = common.SubscriberGate(self, s.wait_for_subscriber, self.pubs.values(), settle=0.5)
        self.core = core = Simulator(
            p,
            self,
            self.get_logger(),
            gate.ready,
            float(os.environ.get("SOFTARM_TEST_FAIL_FORCE", "0") or 0.0),
            settings=s,
        )
        self.arm, self.dt, self.mode = core.arm, core.dt, core.mode
        if core.sensor is not None:  # the emulated motion capture, beside the truth
            self.pubs["mocap_pose"] = common.create_publisher(self, "mocap_pose")
            self._mocap_frame = core.sensor.settings.frame_id
        if core.publishes_measured:  # the regulator model's, when no bridge publishes them
            self.pubs["pressure_measured"] = common.create_publisher(self, "pressure_measured")
        self._realtime = self.mode == "realtime"
        self._said_run_id = s.run_id
        self._started_at: float | None = None
        if s.run_id:  # the controller takes only the states of the process that says its run's id
            self._announcer = self.create_timer(ANNOUNCE_PERIOD, self._announce)
        self._marker_geometry = ArmGeometry.from_params(self.arm.params, s.max_pressure)
        self._marker_pressure = np.array(core.initial_pressure, dtype=float)  # what the drawn state was solved with
        self._marker_setpoint: bytes | None = None  # the newest set-point message, decoded when drawn
        self.get_logger().info(
            f"mode {self.mode}, dt {self.dt:g} s, {self.arm.solver.n_nodes + 1} nodes, input "
            f"{'scenario pressure schedule' if core.open_loop else s.input}, duration "
            f"{s.duration:g} s" + ("" if core.started else "; waiting for the first command")
        )
        if s.priority and self.mode == "fast":
            self.get_logger().warning("simulator.priority is ignored in fast mode (it steps without pause)")
        elif s.priority:
            common.raise_priority(self, s.priority)
        core.publish(core.first)
        if self._realtime:
            self.create_timer(self.dt / s.rate_factor, core.realtime_tick)
        elif self.mode == "fast" or core.open_loop is not None:
            self.create_timer(1e-4, core.fast_tick)
        self.create_timer(0.05, core.watchdog)
        if self._sources:
            self.create_timer(PUBLISHER_CHECK_PERIOD, self._check_publishers)
            self.create_timer(LEFTOVER_PERIOD, self._take_leftovers)

    @property
    def done(self) -> bool:
        """Whether the run is over (``common.run`` then stops spinning and exits 0)."""
        return self.core.done

    # ------------------------------------------------------------------ inputs
    def _on_command(self, data: bytes) -> None:
        rx = time.monotonic()
        if self._senders is not None:  # a wake-up: the messages and their senders are the tap's
            rclpy_private.take_waiting(self._cmd_sub)
            if self._take_verified(rx, TAP_WAIT):
                self.core.commanded()
            return
        take = self.core.take_command
        take(_command_values(data), rx)
        if self._realtime:  # what else waits (a backlog after a stall) is taken now: the newest good one is applied
            for msg in rclpy_private.take_waiting(self._cmd_sub):
                take(_command_values(msg), rx)
        self.core.commanded()

    def _take_leftovers(self) -> None:
        """Messages of the tap whose wake-up came before them (or whose wake-up was dropped)."""
        if self._take_verified(time.monotonic(), 0.0):
            self.core.commanded()

    def _take_verified(self, rx: float, wait: float) -> int:
        """Take the input's messages from the tap (waiting up to ``wait`` s for one): a source's go to the core, any
        other publisher's are rejected; return how many were taken."""
        assert self._senders is not None
        got = rclpy_private.take_waiting(self._senders, info=True)
        if not got and wait > 0.0:
            end = time.perf_counter() + wait
            while not got and time.perf_counter() < end:
                got = rclpy_private.take_waiting(self._senders, info=True)
        taken = 0
        if self._ids is not None:
            self._learn_runs()
            waiting, self._pending = self._pending, []
            items = [(data, gid, first) for data, gid, first in waiting]
            items += [(data, bytes(info["publisher_gid"]["data"])[:16], rx) for data, info in got]
            for data, gid, first in items:
                verdict, who = self._run_sender(gid, first)
                if verdict == "wait":
                    self._pending.append((data, gid, first))
                elif verdict == "ok":
                    self.core.take_command(_command_values(data), rx)
                    taken += 1
                else:
                    self.core.reject_foreign(who)
            return taken
        for data, info in got:
            ok, who = self._sender(info)
            if ok:
                self.core.take_command(_command_values(data), rx)
                taken += 1
            else:
                self.core.reject_foreign(who)
        return taken

    def _learn_runs(self) -> None:
        """Which processes said which run id in their /diagnostics (common.learn_runs)."""
        assert self._ids is not None
        common.learn_runs(self._ids, self._run_id, self._run_prefixes, self._other_runs)

    def _run_sender(self, gid: bytes, first: float) -> tuple[str, str]:
        """Whether a command's publisher is this run's ("ok"), another's ("reject") or not known yet ("wait"; after
        UNVERIFIED_GRACE: rejected if this run's controller is known, else judged by node name, counted unverified)."""
        prefix = gid[:12]
        if prefix in self._run_prefixes:
            return "ok", "this run's"
        if prefix in self._other_runs:
            name = self._foreign.get(gid) or self._trusted.get(gid) or "a publisher"
            return "reject", f"{name} of run {self._other_runs[prefix]}"
        since = self._prefix_since.setdefault(prefix, first)
        if time.monotonic() - since < UNVERIFIED_GRACE:
            return "wait", ""
        if self._run_prefixes:
            return "reject", f"publisher {gid.hex()} (it never said this run's id {self._run_id})"
        info = {"publisher_gid": {"data": gid}}
        ok, who = self._sender(info)
        return ("ok" if ok else "reject"), who

    def _sender(self, info: dict[str, Any]) -> tuple[bool, str]:
        """Whether a message's publisher (its message info's gid) is one of the sources; and who it is."""
        gid = bytes(info["publisher_gid"]["data"])[:16]
        if gid in self._trusted:
            return True, self._trusted[gid]
        now = time.monotonic()
        if gid not in self._foreign and now - self._graph_checked > GRAPH_REFRESH:
            self._refresh_publishers()
            if gid in self._trusted:
                return True, self._trusted[gid]
        if gid in self._foreign:
            return False, self._foreign[gid]
        first = self._unknown_since.setdefault(gid, now)
        if now - first < UNVERIFIED_GRACE:
            self.core.unverified += 1
            return True, "a publisher not yet named by the graph"
        return False, f"publisher {gid.hex()} (no node named for it)"

    def _refresh_publishers(self) -> list[str]:
        """Sort the input topic's publishers into sources and foreign ones (by node name and namespace); return the
        foreign ones' names."""
        self._graph_checked = time.monotonic()
        ns = self.get_namespace()
        now: set[str] = set()
        if self._ids is not None:
            self._learn_runs()
        for i in self.get_publishers_info_by_topic(self._cmd_sub.topic_name):
            if i.node_name == _UNKNOWN_NODE:
                continue
            gid = bytes(i.endpoint_gid)[:16]
            other = self._other_runs.get(gid[:12])
            if other is not None:  # a source's name, but another run's process
                self._foreign[gid] = name = f"{i.node_namespace.rstrip('/')}/{i.node_name} (run {other})"
                now.add(name)
            elif common.owner(i.node_name) in self._sources and i.node_namespace == ns:
                self._trusted[gid] = i.node_name
            else:
                self._foreign[gid] = name = f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                now.add(name)
        return sorted(now)

    def _check_publishers(self) -> None:
        """Tell the core the publishers on the input topic that are not among its sources (seen so far)."""
        self.core.take_foreign_publishers(self._cmd_sub.topic_name, self._refresh_publishers())

    def _on_diagnostics(self, data: bytes) -> None:
        """pressure_measured, until the clock starts: hand the core what a regulator bridge's status says."""
        if self.core.bridge_applying:
            return
        try:
            statuses = decode_topic("diagnostics", data)["status"]
        except Exception:  # noqa: BLE001 - a malformed diagnostics message says nothing about the bridge
            return
        for status in statuses:
            applying = applies_commands(status)
            if applying is not None:
                self.core.take_bridge_status(applying, f"{status.get('name', '')}: {status.get('message', '')}")

    def take_inputs(self, disturbance: bool = True) -> None:
        """Hand the core the controller states (each one's last value is t, the state it answered) and, unless told
        not to, the disturbance messages that are not our own echoes."""
        answered = self.core.answered
        for data in self._taps.take("controller_state"):
            if len(data) >= 16:
                answered(struct.unpack_from("<d", data, len(data) - 8)[0])
        if disturbance:
            for data in self._taps.take("disturbance"):
                key = bytes(data)
                left = self._echoed.get(key, 0)
                if not left:  # an input (a user's message with the bytes of an echo still counts)
                    self.core.take_disturbance(wrench_from_dict(decode_topic("disturbance", data)))
                elif left == 1:  # one of our own echoes, back (each copy once)
                    del self._echoed[key]
                else:
                    self._echoed[key] = left - 1

    def _on_estop(self, data: bytes) -> None:
        try:
            on = bool(decode_topic("estop", data)["data"])
        except Exception:  # noqa: BLE001 - a malformed estop is treated as asserted: the safe side
            on = True
        self.core.set_estop(on)

    # ------------------------------------------------------------------ outputs
    def publish_clock(self) -> None:
        """Publish /clock at the current sim time."""
        self.pubs["clock"].publish(pack_clock(M.seconds_to_ns(self.core.t)))

    def publish_state(self, res: Any, republish: bool = False) -> None:
        """Publish a state (an engine result, or a held or republished state) and the disturbance it was solved
        with, at the current sim time; the clock first (a node on sim time then reads t_k when S_k arrives)."""
        state = res.state if hasattr(res, "state") else res
        k, t = self.core.plant.k, self.core.t
        backbone = k % self.core.settings.backbone_every == 0  # (follows a change at run time)
        for key, data in state_messages(state, t, backbone).items():
            self.pubs[key].publish(data)
        if backbone:
            self._publish_markers(state, getattr(res, "pressure", None), k, t)  # (drawn only when subscribed)
        w = self.core.plant.applied  # what S_k was solved with, like the one-process recording
        ns = M.seconds_to_ns(t)
        frames = contract.frames()
        if w is None:
            data = pack_stamped(ns, frames["base"], (0.0,) * 6)
        else:
            data = pack_stamped(
                ns, frames["tip" if w.frame == "body" else "base"], [float(v) for v in (*w.force, *w.moment)]
            )
        self._echoed[data] = self._echoed.get(data, 0) + 1
        while len(self._echoed) > 1000:
            self._echoed.popitem(last=False)
        self.pubs["disturbance"].publish(data)

    def _publish_markers(self, state: Any, pressure: Any, k: int, t: float) -> None:
        """Publish the markers of ``state`` (solved with ``pressure``; None: a republished state, the last one)."""
        if pressure is not None:
            self._marker_pressure = np.asarray(pressure, dtype=float)
        newest = self._taps.newest("setpoint")
        if newest is not None:
            self._marker_setpoint = newest
        if not self.pubs["markers"].get_subscription_count():
            return  # nobody draws them: the loop saves their cost (about that of the backbone message)
        setpoint = None
        if self._marker_setpoint is not None:
            try:
                setpoint = unpack_setpoint(self._marker_setpoint)[1]
            except (ValueError, struct.error):
                setpoint = None
            if setpoint is not None and not np.all(np.isfinite(setpoint)):
                setpoint = None  # nothing non-finite is published
        # S_0's markers (sent until the run starts) begin with a DELETEALL: the run starts on a clean display
        markers = arm_markers(state.r, state.R, self._marker_pressure, self._marker_geometry, setpoint, start=k == 0)
        self.pubs["markers"].publish(pack_marker_array(M.seconds_to_ns(t), contract.frames()["base"], markers))

    def publish_diagnostics(self, force: bool = False) -> None:
        """Publish the core's diagnostic status (``force``: the final one, over the run), with the run id if any."""
        status = self.core.diagnostic_status(force)
        if self._said_run_id:
            status["values"]["run_id"] = self._said_run_id
        msg = M.diagnostic_array(M.seconds_to_ns(self.core.t), [status])
        self.pubs["diagnostics"].publish(pack_diagnostic_array(msg))

    def _announce(self) -> None:
        """Until 1 s after the clock started: the run id on /diagnostics (the controller then knows these states)."""
        now = time.monotonic()
        if self.core.started and self._started_at is None:
            self._started_at = now
        if self._started_at is not None and now - self._started_at > ANNOUNCE_AFTER:
            self._announcer.cancel()
            return
        status = {
            "name": "softarm/simulator/run",
            "hardware_id": "softarm_sim",
            "level": "ok",
            "message": f"run {self._said_run_id}",
            "values": {"run_id": self._said_run_id},
        }
        msg = M.diagnostic_array(M.seconds_to_ns(self.core.t), [status])
        self.pubs["diagnostics"].publish(pack_diagnostic_array(msg))

    def publish_measurement(self, samples: list[Any], measured: Any) -> None:
        """Publish the emulated sensor's samples (stamped when true, capture frame) and the measured pressures."""
        for m in samples:
            values = [*m.position.tolist(), *m.quaternion.tolist()]
            self.pubs["mocap_pose"].publish(pack_stamped(M.seconds_to_ns(m.stamp), self._mocap_frame, values))
        if measured is not None:
            self.pubs["pressure_measured"].publish(encode_topic("pressure_measured", M.pressure_array(measured)))

    def close(self) -> None:
        """Destroy the taps' node; log the run's totals and write the status file (the core)."""
        self._taps.destroy()
        self.core.close()


def main(args: list[str] | None = None) -> int:
    """Run the simulator node (``ros2 run softarm_ros simulator``)."""
    return common.run(SimulatorNode, args, executor="events")  # no message-info callbacks (see common._executor)


if __name__ == "__main__":
    raise SystemExit(main())
