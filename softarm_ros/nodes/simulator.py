"""The simulator node: steps the rod engine at ``solver.dt`` and publishes the arm's state and sim time.

Publishes tip pose, twist and internal wrench, the backbone, ``/clock`` and ``/diagnostics``; subscribes
to the pressure command (or, ``simulator.input: pressure_measured``, to the regulator bridge's
measurements) and to the disturbance wrench. With the backbone it publishes the arm's markers
(``softarm_ros.viz``; the newest set-point drawn too). Modes (``simulator.mode``):

- ``realtime``: paced by the wall clock at ``simulator.rate_factor``; each step applies the newest
  good command. The command answering S_k is due at the step from S_{k+1} (one period of computation,
  as a real-time controller has; a faster answer applies earlier); a step due before that answer has
  arrived waits for it up to ``simulator.answer_wait`` of wall time past its due time (then goes ahead
  with the held command, a late period): the loop stays closed through the graph's jitter, and the sim
  clock stays within that wait of the wall clock (docs/graph.md, "Realtime pacing").
- ``fast``: as fast as the engine goes; each step applies the newest good command.
- ``lockstep``: after publishing state S_k the simulator waits for the command answering it (one
  command per published state) and only then steps to S_{k+1}: the order of docs/architecture.md's lockstep
  semantics, so the run is deterministic and equals the one-process runner.

Every command is checked (3 finite values, each in [0, simulator.max_pressure]); a bad one is
rejected, counted in diagnostics, and the last good command stays. The command-to-apply latency in the
diagnostics runs from a command's arrival (its callback) to the start of the step that applies it (the
periodic diagnostics over the newest 1000 commands, the final ones over the run). The node runs on rclpy's
EventsExecutor, so no callback takes message info; the disturbance messages it echoes itself are told
from inputs by their bytes. When commands stop arriving the
last one is held for ``simulator.command_timeout`` (sim time), then the chambers vent to zero; the
diagnostics say which. Nothing non-finite is ever published: a step that cannot converge keeps the
last state and is reported.

Nothing silent (docs/graph.md): a disturbance message beyond ``simulator.max_disturbance_force`` /
``max_disturbance_moment`` is rejected and counted like a bad command. A step the engine cannot solve (after its
own remedies) holds the last good state (republished at the new times: the clock goes on, the gap is counted),
publishes ERROR with the cause, retries every step with the newest inputs and resumes by itself once they are
solvable. ``/softarm/estop`` (latched) vents the chambers while asserted; releasing it resumes the commands. Every
step's loop age (how much older than S_k the state was that the applied command answered; from the controller
state's ``t``) feeds :class:`softarm_ros.control.loopcheck.LoopMonitor`: more than 1 % late or unanswered periods,
or a mean delay above ``simulator.max_loop_delay``, is WARN. ``simulator.status_file`` receives the final status
as JSON (bringup's exit status and summary).
"""

from __future__ import annotations

import json
import math
import os
import struct
import time
from collections import OrderedDict, deque
from typing import Any

import numpy as np
from rclpy.node import Node

from .. import config, contract
from ..bag import messages as M
from ..bag import packers as messages
from ..bag.packers import (
    decode_topic,
    pack_clock,
    pack_diagnostic_array,
    pack_stamped,
    state_messages,
    unpack_float64_data,
    wrench_from_dict,
)
from ..control.loopcheck import LoopMonitor
from ..errors import SolverError
from ..model import CosseratArm, Wrench
from ..sim.scenario import load_scenario
from ..viz import ArmGeometry, arm_markers
from . import common

RTF_LIMIT = 0.95  # realtime mode: a real-time factor below this share of simulator.rate_factor is WARN
NODE_KEYS = [k for k in config.SPECS if k.startswith("simulator.")]
ARM_KEYS = [k for k in config.SPECS if k.startswith(("arm.", "solver."))]
# Changing these at run time would need a new engine or a new loop: refused (read-only).
READ_ONLY = ARM_KEYS + ["simulator.mode", "simulator.input", "simulator.priority"]


def check_command(data: Any, max_pressure: float) -> tuple[np.ndarray | None, str]:
    """Return ``(pressures, "")`` for a good command, ``(None, reason)`` for a bad one."""
    if len(data) != 3:
        return None, "wrong_length"
    values = [float(v) for v in data]  # (plain floats: this runs every period, numpy's calls cost 10x)
    if not all(math.isfinite(v) for v in values):
        return None, "non_finite"
    if min(values) < 0.0:
        return None, "negative"
    if max(values) > max_pressure:
        return None, "over_limit"
    return np.array(values), ""


def _finite(state: Any) -> bool:
    """Whether every value of the state (node rows r, R, n, m, q, w and strains v, u) is finite."""
    return bool(np.isfinite(state.Y).all()) and bool(np.isfinite(state.S).all())


class SimulatorNode(Node):
    """Steps the engine and publishes the contract's state topics, /clock and /diagnostics."""

    def __init__(self) -> None:
        super().__init__("simulator")
        self.params = common.Parameters(self, ARM_KEYS + NODE_KEYS, common.node_defaults(), read_only=READ_ONLY)
        p = self.params.values
        self.arm = CosseratArm.from_config(p)
        self.dt = self.arm.solver.dt
        self.mode: str = p["simulator.mode"]
        self.pubs = {k: common.create_publisher(self, k)
                     for k in ("tip_pose", "tip_twist", "tip_wrench", "backbone", "clock", "diagnostics",
                               "disturbance")}
        # Our own disturbance echoes come back on the topic we subscribe to: they are not inputs. They are
        # recognised by their bytes (stamp included), which needs no message info: callbacks that take
        # message info crash rclpy's EventsExecutor (rclpy 9.1), the executor these nodes use.
        self._echoed: OrderedDict[bytes, int] = OrderedDict()  # echo bytes -> copies sent and not yet back
        source = p["simulator.input"]
        self._source = source
        self._cmd_sub = common.create_subscription(self, source, self._on_command, raw=True)
        common.create_subscription(self, "estop", self._on_estop, raw=True)
        # Read when the node needs them (common.Taps: no executor dispatch per message): the disturbance at each step,
        # the controller state (which state each command answered: its last value, t) when a command arrives and at
        # each step, the newest set-point when markers are drawn.
        self._taps = common.Taps(self)
        for key in ("disturbance", "controller_state", "setpoint"):
            self._taps.add(key)
        self.rejected: dict[str, int] = {"wrong_length": 0, "non_finite": 0, "negative": 0, "over_limit": 0,
                                         "disturbance_over_limit": 0}
        self.accepted = 0
        self.missed = 0  # lockstep steps that went ahead without their command
        self.solver_failures = 0  # steps that could not be solved (each one a step of a gap)
        self.failing_since: float | None = None  # sim time of the first failed step of the current gap
        self.fail_cause = ""
        self.gaps = 0  # gaps the simulator recovered from
        self.gap_time = 0.0  # sim time spent in gaps (held state)
        self.estop = False
        self.estops = 0
        tolerated = float(p["simulator.max_loop_delay"])
        # realtime: the command answering S_k is due one period later, at the step from S_{k+1} (the computation
        # delay of a real-time controller); lockstep and fast mode: at the step from S_k
        self._lag = 1 if self.mode == "realtime" else 0
        self.loop = LoopMonitor(tolerated if tolerated > 0 else math.inf, nominal=self._lag * self.dt)
        self._answered_t = -math.inf  # sim time of the newest state the controller reports answered
        self._fresh = False  # a good command arrived since the last step
        self._stale = 0  # steps since the last one with a new command (no controller state on the graph)
        # realtime: how long a due step waits for the answer to the state before it (closed loop, commands only)
        self._answer_wait = float(p["simulator.answer_wait"]) / float(p["simulator.rate_factor"])
        self._waits = 0  # realtime steps that waited for their answer
        self._wait_from: float | None = None  # wall time the current due step started waiting
        self._starved = False  # an answer did not come within the wait: step on without waiting until one does
        self._waited = 0.0  # wall time they waited in all, s
        self._via_command = False  # lockstep: this step was triggered by the command answering S_k
        # Test hook: steps whose disturbance force is at least this (N) fail as an unsolvable step would.
        self._fail_hook = float(os.environ.get("SOFTARM_TEST_FAIL_FORCE", "0") or 0.0)
        self.command = np.array(p["simulator.initial_pressure"], dtype=float)  # last good command
        self.command_t: float | None = None  # sim time of the last good command (None: none yet)
        self.command_state = "initial"
        self.disturbance: Wrench | None = None  # the latest from the disturbance topic
        scenario = load_scenario(p["simulator.scenario"]) if p["simulator.scenario"] else None
        self.schedule = scenario.disturbance if scenario is not None else None
        # An open-loop scenario drives the pressures itself (commands are then ignored).
        self.open_loop = scenario.pressure if scenario is not None and not scenario.closed_loop else None
        self._latencies: deque[float] = deque(maxlen=200000)  # command arrival -> start of the step applying it, s
        self._pending_rx: float | None = None  # arrival (monotonic s) of the newest good command not yet applied
        self._step_times: deque[float] = deque(maxlen=1000)
        first = self.open_loop.at(0.0) if self.open_loop is not None else self.command
        self.applied_disturbance = self.disturbance_at(0.0)  # the wrench the last state was solved with
        res = self.arm.reset(pressure=first, disturbance=self.applied_disturbance, t=0.0)
        self._last_diag = res.diagnostics
        self.k = 0
        self._k0 = 0  # step at which the wall clock was (re)started
        self.wall_start = time.monotonic()
        self._diag_every = max(1, int(round(p["simulator.diagnostics_period"] / self.dt)))
        self._finished = False
        self.done = False
        # Until the first command (the controller is up), S_0 is republished and the clock stands still.
        self.started = self.open_loop is not None or not (p["simulator.wait_for_command"] or self.mode == "lockstep")
        self._awaiting = self.mode == "lockstep" and not self.open_loop  # S_k published, waiting for its command
        self._await_since = time.monotonic()
        self._ready_since: float | None = None
        self._answered_first = False
        # /softarm/markers (issue 16): the arm for RViz/Foxglove, drawn from each backbone state (softarm_ros.viz)
        self.pubs["markers"] = common.create_publisher(self, "markers")
        self._marker_geometry = ArmGeometry.from_params(self.arm.params, p["simulator.max_pressure"])
        self._marker_pressure = np.array(first, dtype=float)  # what the drawn state was solved with
        self._marker_setpoint: bytes | None = None  # the newest set-point message, decoded when drawn
        self.get_logger().info(
            f"mode {self.mode}, dt {self.dt:g} s, {self.arm.solver.n_nodes + 1} nodes, input "
            f"{'scenario pressure schedule' if self.open_loop else source}, duration {p['simulator.duration']:g} s"
            + ("" if self.started else "; waiting for the first command")
        )
        if p["simulator.priority"] and self.mode == "fast":
            self.get_logger().warning("simulator.priority is ignored in fast mode (it steps without pause)")
        elif p["simulator.priority"]:
            common.raise_priority(self, int(p["simulator.priority"]))
        self._publish_state(res)
        self._align = False  # realtime: the next tick sets the wall clock's origin (see _on_realtime_tick)
        if self.mode == "realtime":
            self.create_timer(self.dt / p["simulator.rate_factor"], self._on_realtime_tick)
        elif self.mode == "fast" or self.open_loop is not None:
            self.create_timer(1e-4, self._on_fast_tick)
        self.create_timer(0.05, self._on_watchdog)

    def _subscriber_ready(self) -> bool:
        """Whether ``simulator.wait_for_subscriber`` (if any; comma-separated names) is subscribed and matched on
        every topic it takes (every simulator topic for a recorder; the tip topics and /clock for the controller)."""
        names = [n.strip() for n in self.params["simulator.wait_for_subscriber"].split(",") if n.strip()]
        if not names:
            return True
        if self._ready_since is None:
            for name in names:
                taken = 0
                for pub in self.pubs.values():
                    subs = self.get_subscriptions_info_by_topic(pub.topic_name)
                    if not any(common.owner(s.node_name) == name for s in subs):
                        continue
                    taken += 1
                    if pub.get_subscription_count() < len(subs):
                        self.get_logger().info(f"waiting for {name} to subscribe to {pub.topic_name} "
                                               f"({pub.get_subscription_count()} of {len(subs)} matched)",
                                               throttle_duration_sec=2.0)
                        return False
                if not taken:
                    self.get_logger().info(f"waiting for {name} to subscribe", throttle_duration_sec=2.0)
                    return False
            self._ready_since = time.monotonic()
        return time.monotonic() - self._ready_since > 0.5  # its other subscriptions match about as fast

    def _try_start(self) -> None:
        """Start once the first command is in and the awaited subscriber (if any) is matched."""
        if self.started or not self._answered_first or not self._subscriber_ready():
            return
        self._start()
        if self.mode == "lockstep" and self._awaiting:
            self._awaiting = False
            self._via_command = True
            self._advance(1)  # the first command answered S_0
            self._via_command = False
            self._awaiting = not self._finished
            self._await_since = time.monotonic()

    def _start(self) -> None:
        self.started = True
        self.wall_start = time.monotonic()
        self._k0 = self.k
        self._align = self.mode == "realtime"
        self.get_logger().info("first command received: clock started")

    # ------------------------------------------------------------------ inputs
    def _on_command(self, data: bytes) -> None:
        rx = time.monotonic()
        self._take_command(data, rx)
        if self.mode == "realtime":
            # what else waits (a backlog after a stall) is taken now: the newest good command is the one applied
            for msg in common.take_waiting(self._cmd_sub):
                self._take_command(msg, rx)
        if not self.started:
            self._answered_first = True
            self._try_start()
            return
        if self.mode == "realtime" and self.started and not self._finished:
            self._realtime_poll()  # the answer a due step may be waiting for
        if self.mode == "lockstep" and self._awaiting and not self._finished:
            # The answer to S_k (good, or bad and replaced by the last good command).
            self._awaiting = False
            self._via_command = True
            self._advance(1)
            self._via_command = False
            if not self._finished:
                self._awaiting = True
                self._await_since = time.monotonic()

    def _take_command(self, data: bytes, rx: float) -> None:
        """Check a pressure command: a good one becomes the command applied, a bad one is counted."""
        try:
            values = unpack_float64_data(data)
        except Exception:  # noqa: BLE001 - a malformed message is a rejected input, not a crash
            values = ()
        p, reason = check_command(values, float(self.params["simulator.max_pressure"]))
        if p is None:
            self.rejected[reason] += 1
            self.get_logger().warning(f"rejected pressure command ({reason}): {list(values)!r}",
                                      throttle_duration_sec=1.0)
        else:
            self.accepted += 1
            self.command = p
            self.command_t = self.t
            self.command_state = "ok"
            self._pending_rx = rx  # a newer command supersedes an unapplied older one: the newest is applied
            self._fresh = True

    def _on_controller_state(self, data: bytes) -> None:
        if len(data) >= 16:
            (t,) = struct.unpack_from("<d", data, len(data) - 8)  # the state's last value is t (its answered S_k)
            if math.isfinite(t) and t > self._answered_t:
                self._answered_t = t

    def _take_inputs(self, disturbance: bool = True) -> None:
        """Take the controller states (which state the newest command answers) and, unless told not to, the
        disturbance messages that have arrived (common.Taps)."""
        for data in self._taps.take("controller_state"):
            self._on_controller_state(data)
        if disturbance:
            for data in self._taps.take("disturbance"):
                self._on_disturbance_msg(data)

    def _on_estop(self, data: bytes) -> None:
        try:
            on = bool(decode_topic("estop", data)["data"])
        except Exception:  # noqa: BLE001 - a malformed estop is treated as asserted: the safe side
            on = True
        if on and not self.estop:
            self.estops += 1
            self.get_logger().warning(f"estop asserted at t = {self.t:.6g} s: venting the chambers")
        elif self.estop and not on:
            self.get_logger().info(f"estop released at t = {self.t:.6g} s: commands apply again")
        self.estop = on
        self._publish_diagnostics()

    def _on_disturbance_msg(self, data: bytes) -> None:
        key = bytes(data)
        left = self._echoed.get(key, 0)
        if left:  # one of our own echoes, back (each copy once): a user's message with the same bytes still counts
            if left == 1:
                del self._echoed[key]
            else:
                self._echoed[key] = left - 1
        else:
            self._on_disturbance(data)

    def _on_disturbance(self, data: bytes) -> None:
        w = wrench_from_dict(decode_topic("disturbance", data))
        if w is None:
            self.rejected["non_finite"] += 1
            self.get_logger().warning("rejected a non-finite disturbance", throttle_duration_sec=1.0)
            return
        f_max = float(self.params["simulator.max_disturbance_force"])
        m_max = float(self.params["simulator.max_disturbance_moment"])
        f, m = float(np.linalg.norm(w.force)), float(np.linalg.norm(w.moment))
        if f > f_max or m > m_max:
            self.rejected["disturbance_over_limit"] += 1
            self.get_logger().warning(
                f"rejected a disturbance of |F| = {f:.4g} N, |M| = {m:.4g} N m: the limits are "
                f"simulator.max_disturbance_force = {f_max:g} N and max_disturbance_moment = {m_max:g} N m",
                throttle_duration_sec=1.0)
            return
        zero = not any(w.force) and not any(w.moment)
        self.disturbance = None if zero else w  # a zero wrench is no wrench (as in the one-process runner)

    def applied_command(self) -> np.ndarray:
        """Return the pressures the next step applies: the last good command, held, then vented."""
        if self.open_loop is not None:
            return self.open_loop.at((self.k + 1) * self.dt)
        if self.estop:
            return np.zeros(3)  # vented while the estop is asserted
        timeout = float(self.params["simulator.command_timeout"])
        if self.command_t is None:
            return self.command
        age = self.t - self.command_t
        if age > timeout + 1e-12:
            if self.command_state != "vented":
                self.get_logger().warning(
                    f"no command for {age:.3f} s (> command_timeout {timeout:g} s): venting to zero")
            self.command_state = "vented"
            return np.zeros(3)
        if age > 1.5 * self.dt and self.command_state == "ok":
            self.command_state = "holding"
        return self.command

    def disturbance_at(self, t: float) -> Wrench | None:
        """Return the tip wrench at t: the scenario's schedule plus the latest disturbance message."""
        scheduled = self.schedule.at(t) if self.schedule is not None else None
        topic = self.disturbance
        if scheduled is None:
            return topic
        force, moment, frame = scheduled
        if topic is not None and topic.frame == frame:
            force, moment = force + np.asarray(topic.force), moment + np.asarray(topic.moment)
        elif topic is not None:
            self.get_logger().warning("a disturbance message in another frame than the scenario's pulse is "
                                      "ignored while the pulse acts", throttle_duration_sec=5.0)
        return Wrench(tuple(float(v) for v in force), tuple(float(v) for v in moment), frame)

    # ------------------------------------------------------------------ stepping
    def _advance(self, n: int) -> None:
        for _ in range(n):
            if self._finished:
                return
            self._take_inputs()
            u = self.applied_command()
            if self._pending_rx is not None:
                self._latencies.append(time.monotonic() - self._pending_rx)
                self._pending_rx = None
            self._count_period()
            t0 = time.perf_counter()
            try:
                disturbance = self.disturbance_at((self.k + 1) * self.dt)
                if self._fail_hook and disturbance is not None and np.linalg.norm(disturbance.force) >= self._fail_hook:
                    raise SolverError(f"test hook: |F| >= SOFTARM_TEST_FAIL_FORCE = {self._fail_hook:g} N")
                res = self.arm.step(pressure=u, disturbance=disturbance)
                if not _finite(res.state):
                    raise SolverError("the engine returned a non-finite state")
            except SolverError as exc:
                self._failed_step(exc)
                continue
            self.applied_disturbance = disturbance
            if self.failing_since is not None:
                self._recovered()
            self._step_times.append(time.perf_counter() - t0)
            self._last_diag = res.diagnostics
            self.k += 1
            self._publish_state(res)
            duration = float(self.params["simulator.duration"])
            if duration > 0.0 and self.t >= duration - 0.5 * self.dt:
                self._finish()

    def _count_period(self) -> None:
        """Feed the loop monitor the age of the command this step applies (closed loop only)."""
        if self.open_loop is not None:
            return
        if self.mode == "lockstep":
            age = 0.0 if self._via_command else self.dt  # a step without its answer applies the previous command
        elif math.isfinite(self._answered_t):
            age = max(0.0, self.t - self._answered_t)
        else:  # no controller state on the graph: each step since the last new command adds a period
            self._stale = 0 if self._fresh else self._stale + 1
            age = self._stale * self.dt
        self._fresh = False
        self.loop.period(age)

    def _failed_step(self, exc: Exception) -> None:
        """A step that could not be solved: hold the last good state at the new time, ERROR, retry next step."""
        self.solver_failures += 1
        first = self.failing_since is None
        if first:
            self.failing_since = self.t
            self._fail_wall = time.monotonic()
        self.fail_cause = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        self.k += 1  # the clock goes on; the held state is republished at the new time
        now = time.monotonic()
        if first:
            self._fail_logged = now
            self.get_logger().error(f"step to t = {self.t:.6g} s failed ({self.fail_cause}); holding the last good "
                                    "state and retrying every step with the newest inputs")
        elif now - self._fail_logged > 2.0:  # (rclpy's own throttle costs ~1 ms a call: too slow at 1 kHz)
            self._fail_logged = now
            self.get_logger().error(f"still failing after {self.t - self.failing_since:.3g} s of sim time "
                                    f"({self.solver_failures} failed steps): {self.fail_cause}")
        self._publish_state(self.arm.state, held=True)
        if first:
            self._publish_diagnostics()
        duration = float(self.params["simulator.duration"])
        if duration > 0.0 and self.t >= duration - 0.5 * self.dt:
            self._finish()

    def _recovered(self) -> None:
        gap = self.t - self.failing_since
        self.gaps += 1
        self.gap_time += gap + self.dt
        self.get_logger().warning(f"recovered at t = {self.t + self.dt:.6g} s after a gap of {gap + self.dt:.4g} s "
                                  f"of sim time (state held; {self.solver_failures} failed steps in total)")
        self.failing_since = None
        self._publish_diagnostics()

    def _on_realtime_tick(self) -> None:
        if not self.started or self._finished:
            return
        now = time.monotonic()
        if self._align:
            # The wall clock starts at a tick, so the ticks fall on the steps' due times (plus their jitter), and
            # a step is due at the tick nearest its time: a tick a little early or late then takes one step, not
            # none and two at the next tick (back-to-back states, of which the controller answers the newest).
            self._align = False
            self.wall_start, self._k0 = now, self.k
            return
        self._realtime_poll(now)

    def _answered(self) -> bool:
        """Whether the step from S_k has its answer: to S_{k-1} or later in realtime mode (controller state t), else
        a fresh command (no controller state on the graph)."""
        if math.isfinite(self._answered_t):
            return self._answered_t >= self.t - (self._lag + 0.25) * self.dt
        return self._fresh or self._stale + 1 <= self._lag

    def _realtime_poll(self, now: float | None = None) -> None:
        """Take the steps that are due (at a tick, or when an answer arrives while a due step waits for it).

        A due step whose answer is not in waits for it up to ``simulator.answer_wait``; an answered step goes
        ahead at once, so a loop that fell behind (a slow period) catches up at the pace of its answers. When an
        answer does not come within the wait, the steps go ahead without waiting (with the held command: late
        periods, up to 5 at once to catch up) until one comes again (a controller that stopped does not slow
        the simulation down).
        """
        now = time.monotonic() if now is None else now
        self._take_inputs(disturbance=False)  # (the step takes the disturbance itself)
        period = self.dt / float(self.params["simulator.rate_factor"])
        behind = self._k0 + int((now - self.wall_start) / period + 0.5) - self.k  # steps due and not taken
        if behind <= 0:
            return
        closed = self.open_loop is None and self._source == "pressure_cmd" and self._answer_wait > 0.0
        answered = self._answered()
        if closed and not answered and not self._starved and self.failing_since is None and not self.estop:
            if self._wait_from is None:
                self._wait_from = now
            if now - self._wait_from < self._answer_wait:
                return  # the answer's arrival (or the next tick) takes the step
            self._starved = True
            self.get_logger().warning(f"no answer to the state of t = {self.t - self._lag * self.dt:.6g} s within "
                                      f"simulator.answer_wait = {self._answer_wait * 1e3:g} ms: stepping on without "
                                      "waiting until an answer comes", throttle_duration_sec=2.0)
        if answered:
            self._starved = False
        if self._wait_from is not None:
            self._waits += 1
            self._waited += now - self._wait_from
            self._wait_from = None
        self._advance(1 if closed and answered else min(behind, 5))

    def _on_fast_tick(self) -> None:
        if not self.started:
            return
        end = time.perf_counter() + 0.005
        while time.perf_counter() < end and not self._finished:
            self._advance(1)

    def _on_watchdog(self) -> None:
        if self._finished:
            return
        self._take_inputs()
        if not self.started:
            self._try_start()
            if self.started:
                return  # the step answering S_0 was just taken; the wait for S_1 starts now
        waited = time.monotonic() - self._await_since
        if not self.started:
            # Discovery may still be in progress: resend S_0 until the controller answers.
            if waited > 0.25:
                self.get_logger().info("waiting for the first pressure command", throttle_duration_sec=5.0)
                self._publish_state(self.arm.state, republish=True)
                self._await_since = time.monotonic()
            return
        if not self._awaiting:
            return
        if waited > 0.2:
            self._publish_clock()  # /clock is best effort: a lost tick must not stall the set-point
        if waited > float(self.params["simulator.lockstep_timeout"]):
            self.missed += 1
            self.get_logger().warning(f"lockstep: no command for step {self.k} after {waited:.1f} s; "
                                      "going on with the held command", throttle_duration_sec=2.0)
            self._awaiting = False
            self._advance(1)
            self._awaiting = not self._finished
            self._await_since = time.monotonic()

    def _finish(self) -> None:
        self._finished = True
        self._publish_diagnostics(force=True)
        self.get_logger().info(f"finished: t = {self.t:.6g} s after {self.k} steps, "
                               f"real-time factor {self.real_time_factor():.3g}")
        self.done = True  # common.run stops spinning and exits 0

    # ------------------------------------------------------------------ outputs
    @property
    def t(self) -> float:
        """Sim time of the current state, k dt (the one-process runner's t_k, no accumulated round-off)."""
        return self.k * self.dt

    def _publish_clock(self) -> None:
        self.pubs["clock"].publish(pack_clock(M.seconds_to_ns(self.t)))

    def _publish_state(self, res: Any, republish: bool = False, held: bool = False) -> None:
        state = res.state if hasattr(res, "state") else res
        backbone = self.k % int(self.params["simulator.backbone_every"]) == 0
        # The clock first: a node on sim time then already reads t_k when the state of t_k arrives.
        for key, data in state_messages(state, self.t, backbone).items():
            self.pubs[key].publish(data)
        if backbone:
            self._publish_markers(state, getattr(res, "pressure", None))  # (drawn only when subscribed)
        w = self.applied_disturbance  # what S_k was solved with, like the one-process recording
        ns = M.seconds_to_ns(self.t)
        frames = contract.frames()
        if w is None:
            data = pack_stamped(ns, frames["base"], (0.0,) * 6)
        else:
            data = pack_stamped(ns, frames["tip" if w.frame == "body" else "base"],
                                [float(v) for v in (*w.force, *w.moment)])
        self._echoed[data] = self._echoed.get(data, 0) + 1
        while len(self._echoed) > 1000:
            self._echoed.popitem(last=False)
        self.pubs["disturbance"].publish(data)
        if not republish and self.k % self._diag_every == 0:
            self._publish_diagnostics()

    def _publish_markers(self, state: Any, pressure: Any) -> None:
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
                setpoint = messages.unpack_setpoint(self._marker_setpoint)[1]
            except (ValueError, struct.error):
                setpoint = None
            if setpoint is not None and not np.all(np.isfinite(setpoint)):
                setpoint = None  # nothing non-finite is published
        # S_0's markers (sent until the run starts) begin with a DELETEALL: the run starts on a clean display
        markers = arm_markers(state.r, state.R, self._marker_pressure, self._marker_geometry, setpoint,
                              start=self.k == 0)
        self.pubs["markers"].publish(messages.pack_marker_array(M.seconds_to_ns(self.t), contract.frames()["base"],
                                                                markers))

    def real_time_factor(self) -> float:
        """Return sim time / wall time since the clock started."""
        wall = time.monotonic() - self.wall_start
        return (self.k - self._k0) * self.dt / wall if wall > 0 and self.started else 0.0

    def latency_stats(self, window: int | None = None) -> tuple[float, float]:
        """Return the median and p99 of command-to-apply latency (arrival to step start, s), NaN without data.

        ``window``: over the newest ``window`` commands only (the periodic diagnostics: the statistics of a
        whole run, 60000 commands a minute, take milliseconds, a stall the stepping would pay every 0.1 s).
        """
        if not self._latencies:
            return math.nan, math.nan
        n = len(self._latencies)
        a = np.array(self._latencies if window is None or window >= n
                     else [self._latencies[i] for i in range(n - window, n)])
        return float(np.median(a)), float(np.percentile(a, 99))

    def _publish_diagnostics(self, force: bool = False) -> None:
        d = self._last_diag
        step = np.array(self._step_times) if self._step_times else np.zeros(1)
        med, p99 = self.latency_stats(None if force else 1000)  # the final diagnostics: over the whole run
        values = {
            "t": self.t,
            "step": self.k,
            "mode": self.mode,
            "iterations": d.iterations,
            "residual": float(d.residual),
            "lambda_L": float(d.lambda_L),
            "substeps": d.substeps,
            "step_time_mean": float(step.mean()),
            "step_time_max": float(step.max()),
            "real_time_factor": self.real_time_factor(),
            "command_state": self.command_state,
            "command": " ".join(repr(float(v)) for v in self.command),
            "accepted_inputs": self.accepted,
            "rejected_inputs": sum(self.rejected.values()),
            **{f"rejected_{k}": v for k, v in self.rejected.items()},
            "missed_commands": self.missed,
            "solver_failures": self.solver_failures,
            "latency_median": med,
            "latency_p99": p99,
            "latency_over": "run" if force else "newest 1000 commands",
            "solver_state": "failing" if self.failing_since is not None else "ok",
            "solver_error": self.fail_cause if self.failing_since is not None else "",
            "solver_gaps": self.gaps,
            "solver_gap_time": self.gap_time,
            "estop": self.estop,
            "estops": self.estops,
            "answer_waits": self._waits,
            "answer_wait_mean": self._waited / self._waits if self._waits else 0.0,
        }
        loop = self.loop.report(window=not force)
        values.update(loop.values())
        values["loop_over"] = "run" if force else "newest 1000 periods"
        level, message = self.status_level(loop)
        status = {"name": "softarm/simulator", "hardware_id": "softarm_sim", "level": level, "message": message,
                  "values": values}
        msg = M.diagnostic_array(M.seconds_to_ns(self.t), [status])
        self.pubs["diagnostics"].publish(pack_diagnostic_array(msg))

    def status_level(self, loop: Any) -> tuple[str, str]:
        """Return the diagnostics level and message: ERROR while failing, WARN for a loop problem, vent, estop."""
        if self.failing_since is not None:
            return "error", (f"step cannot be solved since t = {self.failing_since:.6g} s, state held: "
                             f"{self.fail_cause}")
        problems = loop.problems() if loop.periods >= 100 else []  # not on the first few periods
        if self.estop:
            problems.append("estop asserted: vented")
        if self.command_state == "vented":
            problems.append("no command: vented")
        if self.gaps:
            problems.append(f"recovered from {self.gaps} solver gaps ({self.gap_time:.3g} s held)")
        rtf = self.real_time_factor()
        slow = rtf < RTF_LIMIT * float(self.params["simulator.rate_factor"])
        if self.mode == "realtime" and self.k - self._k0 >= 1000 and slow:
            problems.append(f"real-time factor {rtf:.3g}: the loop does not keep up with the wall clock")
        if problems:
            return "warn", "; ".join(problems)
        return "ok", f"command {self.command_state}, {sum(self.rejected.values())} inputs rejected"

    def final_status(self) -> dict[str, Any]:
        """Return the run's final status (what ``simulator.status_file`` receives)."""
        loop = self.loop.report(window=False)
        level, message = self.status_level(loop)
        med, p99 = self.latency_stats()  # command-to-apply latency over the whole run (s)
        return {"node": "simulator", "level": level, "message": message, "t": self.t, "steps": self.k,
                "finished": self._finished,  # reached simulator.duration (bringup's end of the run)
                "persistent_error": self.failing_since is not None,
                "solver_error": self.fail_cause if self.failing_since is not None else "",
                "solver_failures": self.solver_failures, "solver_gaps": self.gaps, "solver_gap_time": self.gap_time,
                "rejected_inputs": sum(self.rejected.values()), "rejected": dict(self.rejected),
                "missed_commands": self.missed, "estops": self.estops, "real_time_factor": self.real_time_factor(),
                "latency_median": med, "latency_p99": p99,
                "loop": loop.values(), "loop_problems": loop.problems() if self.open_loop is None else []}

    def close(self) -> None:
        """Log the run's totals and the loop check; write the status file; destroy the taps' node."""
        self._taps.destroy()
        med, p99 = self.latency_stats()
        self.get_logger().info(
            f"stopped at t = {self.t:.6g} s ({self.k} steps), rejected {sum(self.rejected.values())}, "
            f"missed {self.missed}, RTF {self.real_time_factor():.3g}, latency median {med * 1e3:.3f} ms "
            f"p99 {p99 * 1e3:.3f} ms"
        )
        status = self.final_status()
        loop = self.loop.report(window=False)
        if self.open_loop is None:
            log = self.get_logger().info if loop.ok else self.get_logger().warning
            log(loop.line())
        if status["persistent_error"]:
            self.get_logger().error(f"ended with a persistent error: {status['message']}")
        path = self.params["simulator.status_file"]
        if path:
            with open(path, "w", encoding="utf-8") as fh:
                json.dump(status, fh, indent=1, default=str)


def main(args: list[str] | None = None) -> int:
    """Run the simulator node (``ros2 run softarm_ros simulator``)."""
    return common.run(SimulatorNode, args, executor="events")  # no message-info callbacks (see common._executor)


if __name__ == "__main__":
    raise SystemExit(main())
