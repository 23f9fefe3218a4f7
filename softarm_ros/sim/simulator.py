"""The simulator node's core, with no ROS in it: stepping, lockstep, pacing, hold-then-vent, the checks of its inputs.

:class:`Simulator` steps a :class:`~.plant.Plant` (the rule the one-process runner steps by, docs/architecture.md
"Lockstep semantics") with the parameters ``simulator.*`` (docs/parameters.md) and tells its outputs (the node:
:class:`Outputs`) when to publish. The node (``softarm_ros.nodes.simulator``) translates messages and parameters
only: it hands in the decoded inputs (:meth:`Simulator.take_command`, :meth:`~Simulator.answered`,
:meth:`~Simulator.take_disturbance`, :meth:`~Simulator.set_estop`) and calls the timers' methods.

- Modes (docs/graph.md "The loop"): ``lockstep`` publishes S_k and steps only on the command answering it (at most
  ``simulator.lockstep_timeout`` of wall time, then on the held command, counted as missed); ``realtime`` paces the
  steps by the wall clock (docs/graph.md "Realtime pacing": one period of nominal lag, ``simulator.answer_wait``,
  the starved mode, a backlog taken up to 5 steps at once); ``fast`` steps as fast as the engine goes. An open-loop
  scenario drives the pressures itself.
- Commands (docs/graph.md "Inputs and their limits"): each is checked (:func:`~.commands.check_command`); a bad one is
  counted and the last good one stays. It is held for ``simulator.command_timeout`` of sim time, then the chambers
  vent; an asserted estop vents them (docs/graph.md "Estop"). Disturbances beyond the limits are rejected.
  On ``pressure_measured`` the clock starts only once a regulator bridge says it applies the controller's
  commands (:meth:`Simulator.take_bridge_status`, docs/hil.md): until then the measured pressures are those of a
  vented device that no command has reached yet, and the loop is not closed. The measured pressures went through
  the regulators already, so the plant's own regulator model (``regulator.*``) is not applied to them again.
- A step the engine cannot solve holds the last good state (republished at the new times), is ERROR, is retried
  every step and recovers by itself (docs/graph.md "Diagnostics"; the model's own remedies: docs/model.md).
- With a regulator model or an emulated sensor (docs/model.md, "The regulators and the sensor") each new state's
  measurement goes to :meth:`Outputs.publish_measurement`: the sensor's samples delivered by then and, when no
  regulator bridge runs (``simulator.input: pressure_cmd``), the regulators' measured pressures.
- Each step's loop age feeds a :class:`~softarm_ros.control.loopcheck.LoopMonitor`; :meth:`Simulator.diagnostic_status`
  and :meth:`~Simulator.final_status` are the diagnostics and the status file (with ``finished``).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from .. import config
from ..control.loopcheck import LoopMonitor, LoopReport
from ..errors import SolverError
from ..model import CosseratArm, Wrench
from .commands import check_command
from .plant import Plant
from .regulator import regulator_for
from .scenario import load_scenario
from .sensor import MocapSample, sensor_for

__all__ = ["RTF_LIMIT", "Level", "Outputs", "Simulator", "SimulatorSettings"]

RTF_LIMIT = 0.95  # realtime mode: a real-time factor below this share of simulator.rate_factor is WARN


@dataclass(frozen=True)
class SimulatorSettings:
    """The simulator node's settings (``simulator.*``, docs/parameters.md): its mode, input, limits and pacing."""

    GROUP: ClassVar[str] = "simulator"
    mode: str
    rate_factor: float
    input: str
    command_timeout: float
    answer_wait: float
    lockstep_timeout: float
    initial_pressure: np.ndarray
    max_pressure: float
    duration: float
    backbone_every: int
    diagnostics_period: float
    wait_for_command: bool
    wait_for_subscriber: str
    scenario: str
    priority: int
    max_disturbance_force: float
    max_disturbance_moment: float
    max_loop_delay: float
    command_period: float
    status_file: str
    command_sources: str
    run_id: str


class Outputs(Protocol):
    """What the core asks of the node."""

    def take_inputs(self, disturbance: bool = True) -> None:
        """Hand in the controller states and (unless told not to) the disturbances that have arrived."""

    def publish_state(self, res: Any, republish: bool = False) -> None:
        """Publish the state (an engine result, or a state: held or republished) at the current time."""

    def publish_clock(self) -> None:
        """Publish /clock at the current time."""

    def publish_diagnostics(self, force: bool = False) -> None:
        """Publish the diagnostics (``force``: the final ones, over the run)."""

    def publish_measurement(self, samples: list[MocapSample], measured: np.ndarray | None) -> None:
        """Publish the sensor's samples delivered now and the measured pressures (None: not this node's to
        publish); called only with a sensor or a regulator model (:attr:`Simulator.measuring`)."""


class _StdLog:
    """An rclpy-like logger on :mod:`logging` (``throttle_duration_sec`` ignored), for use without ROS."""

    def __init__(self) -> None:
        self._log = logging.getLogger("softarm_ros.simulator")

    def info(self, msg: str, **_: Any) -> None:
        self._log.info(msg)

    def warning(self, msg: str, **_: Any) -> None:
        self._log.warning(msg)

    def error(self, msg: str, **_: Any) -> None:
        self._log.error(msg)


@dataclass(frozen=True)
class Level:
    """A diagnostics level (``ok``, ``warn``, ``error``) and its message."""

    level: str
    message: str


class Simulator:
    """The simulator's rules (module docstring).

    Parameters
    ----------
    p:
        The node's validated parameter values (``arm.*``, ``solver.*``, ``simulator.*``): the edge, read once into
        the engine and :attr:`settings`; a change at run time comes in through :meth:`reconfigure`.
    out:
        The node's outputs (:class:`Outputs`).
    log:
        An rclpy-like logger (default: :mod:`logging`).
    ready:
        Whether the awaited subscriber is in (``simulator.wait_for_subscriber``); default: always.
    fail_force:
        The test hook of :class:`~.plant.Plant`.
    settings:
        The ``simulator.*`` settings of ``p`` when the caller has built them already (default: built here).
    """

    def __init__(
        self,
        p: Mapping[str, Any],
        out: Outputs,
        log: Any = None,
        ready: Any = None,
        fail_force: float = 0.0,
        *,
        settings: SimulatorSettings | None = None,
    ) -> None:
        self._params = dict(p)
        self.settings = s = config.settings(SimulatorSettings, p) if settings is None else settings
        self.out = out
        self.log = log if log is not None else _StdLog()
        self.ready = ready if ready is not None else (lambda: True)
        self.mode: str = s.mode
        self.source: str = s.input
        self.rejected: dict[str, int] = {
            "wrong_length": 0,
            "non_finite": 0,
            "negative": 0,
            "over_limit": 0,
            "disturbance_over_limit": 0,
            "foreign_publisher": 0,
        }
        self.unverified = 0  # commands from a publisher the graph did not name yet (taken: discovery may lag)
        self.accepted = 0
        self.missed = 0  # lockstep steps that went ahead without their command
        self.solver_failures = 0  # steps that could not be solved (each one a step of a gap)
        self.failing_since: float | None = None  # sim time of the first failed step of the current gap
        self.fail_cause = ""
        self.gaps = 0  # gaps the simulator recovered from
        self.gap_time = 0.0  # sim time spent in gaps (held state)
        self.estop = False
        self.estops = 0
        self.foreign_publishers: set[str] = set()  # every node seen publishing on the input that is not its source
        self.foreign_now: list[str] = []  # those publishing there at the newest look
        self.vents = 0  # times the chambers were vented for want of a command (simulator.command_timeout)
        self.vented_steps = 0  # steps taken vented that way
        self.first_vent_t: float | None = None  # sim time of the first such vent
        scenario = load_scenario(s.scenario) if s.scenario else None
        # An open-loop scenario drives the pressures itself (commands are then ignored).
        self.open_loop = scenario.pressure if scenario is not None and not scenario.closed_loop else None
        self.arm = CosseratArm.from_config(p)
        # On the measured pressures the regulators (a bridge's device, or its emulator) have lagged them already: the
        # plant applies them as they come, not through its own regulator model again (docs/hil.md)
        own_regulators = self.source == "pressure_cmd" or self.open_loop is not None
        self.plant = Plant(
            self.arm,
            scenario.disturbance if scenario is not None else None,
            self.open_loop,
            strict=True,
            fail_force=fail_force,
            log=self.log,
            regulator=regulator_for(p, self.arm.solver.dt) if own_regulators else None,
        )
        self.dt = self.plant.dt
        self.sensor = sensor_for(p, self.dt, scenario.sensor_dropouts if scenario is not None else ())
        # the measured pressures are the bridge's where one runs (the simulator then steps on them)
        self.publishes_measured = self.plant.regulator is not None and self.source == "pressure_cmd"
        self.measuring = self.sensor is not None or self.publishes_measured
        tolerated = s.max_loop_delay
        # realtime: the command answering S_k is due one period later, at the step from S_{k+1} (the computation
        # delay of a real-time controller); lockstep and fast mode: at the step from S_k
        self._lag = 1 if self.mode == "realtime" else 0
        self.loop = LoopMonitor(tolerated if tolerated > 0 else math.inf, nominal=self._lag * self.dt)
        # how far apart new commands are by design (a controller on measured feedback): not counted as late
        self._command_slack = max(0.0, s.command_period - self.dt)
        self._answered_t = -math.inf  # sim time of the newest state the controller reports answered
        self._fresh = False  # a good command arrived since the last step
        self._stale = 0  # steps since the last one with a new command (no controller state on the graph)
        # realtime: how long a due step waits for the answer to the state before it (closed loop, commands only)
        self._answer_wait = s.answer_wait / s.rate_factor
        self._waits = 0  # realtime steps that waited for their answer
        self._wait_from: float | None = None  # wall time the current due step started waiting
        self._starved = False  # an answer did not come within the wait: step on without waiting until one does
        self._waited = 0.0  # wall time they waited in all, s
        self._via_command = False  # lockstep: this step was triggered by the command answering S_k
        self.command = np.array(s.initial_pressure, dtype=float)  # last good command
        self.command_t: float | None = None  # sim time of the last good command (None: none yet)
        self.command_state = "initial"
        self._latencies: deque[float] = deque(maxlen=200000)  # command arrival -> start of the step applying it, s
        self._pending_rx: float | None = None  # arrival (monotonic s) of the newest good command not yet applied
        self._step_times: deque[float] = deque(maxlen=1000)
        self.initial_pressure = self.open_loop.at(0.0) if self.open_loop is not None else self.command
        self.first = self.plant.reset(self.initial_pressure)  # S_0
        self._last_diag = self.first.diagnostics
        self._k0 = 0  # step at which the wall clock was (re)started
        self.wall_start = time.monotonic()
        self._diag_every = max(1, int(round(s.diagnostics_period / self.dt)))
        self.finished = False
        self.finished_wall: float | None = None
        self.started_wall: float | None = None  # time.time() the clock started (None: an open loop, or not yet)
        self.done = False
        # Until the first command (the controller is up), S_0 is republished and the clock stands still.
        self.started = self.open_loop is not None or not (s.wait_for_command or self.mode == "lockstep")
        self._awaiting = self.mode == "lockstep" and not self.open_loop  # S_k published, waiting for its command
        self._await_since = time.monotonic()
        self._answered_first = False
        # pressure_measured: the measured pressures close the loop only once a regulator bridge applies the
        # controller's commands (its diagnostics: link state active or watchdog); before that the vented device's
        self.bridge_applying = self.source != "pressure_measured" or self.open_loop is not None
        self.bridge_status = "no regulator bridge diagnostics yet"
        self._align = False  # realtime: the next tick sets the wall clock's origin (see realtime_tick)

    def reconfigure(self, changes: Mapping[str, Any]) -> None:
        """Take parameter changes made at run time (validated ``{key: value}``): the limits, timeouts, pacing and
        duration read from :attr:`settings` at each use follow them; what the constructor derived stays."""
        self._params.update(changes)
        self.settings = config.settings(SimulatorSettings, self._params)

    @property
    def k(self) -> int:
        """The current step: the state is S_k."""
        return self.plant.k

    @property
    def t(self) -> float:
        """Sim time of the current state, k dt (the one-process runner's t_k, no accumulated round-off)."""
        return self.plant.k * self.dt

    def publish(self, res: Any) -> None:
        """Publish a new state (and, every ``simulator.diagnostics_period``, the diagnostics)."""
        self.out.publish_state(res)
        if self.measuring:
            self._measure(res.state if hasattr(res, "state") else res)
        if self.plant.k % self._diag_every == 0:
            self.out.publish_diagnostics()

    def _measure(self, state: Any) -> None:
        """The sensor sees the state of t_k; its samples due by t_k and the measured pressures go out."""
        samples: list[MocapSample] = []
        sensor = self.sensor
        if sensor is not None:
            sensor.observe(self.t, state.tip_position, state.tip_rotation)
            samples = sensor.deliver(self.t)
        self.out.publish_measurement(samples, self.plant.measured if self.publishes_measured else None)

    # ------------------------------------------------------------------ start
    def _try_start(self) -> None:
        """Start once the first command is in, (pressure_measured) the bridge applies the controller's commands, and
        the awaited subscriber (if any) is matched."""
        if self.started or not self._answered_first or not self.bridge_applying or not self.ready():
            return
        self.started = True
        self.started_wall = time.time()
        self.wall_start = time.monotonic()
        self._k0 = self.plant.k
        self._align = self.mode == "realtime"
        self.log.info("first command received: clock started")
        if self.mode == "lockstep" and self._awaiting:
            self._answer_step()  # the first command answered S_0

    def _answer_step(self) -> None:
        """Lockstep: the step answered by its command (or gone ahead without it); then wait for the next one."""
        self._awaiting = False
        self._via_command = True
        self.advance(1)
        self._via_command = False
        self._awaiting = not self.finished
        self._await_since = time.monotonic()

    # ------------------------------------------------------------------ inputs
    def take_command(self, values: Any, rx: float) -> None:
        """Check a pressure command (decoded; ``()`` if it could not be): a good one becomes the command applied, a
        bad one is counted. ``rx``: its arrival (monotonic s). Call :meth:`commanded` after a batch."""
        reason = check_command(values, self.settings.max_pressure)
        if reason:
            self.rejected[reason] += 1
            self.log.warning(f"rejected pressure command ({reason}): {list(values)!r}", throttle_duration_sec=1.0)
        else:
            self.accepted += 1
            self.command = np.array(values, dtype=float)
            self.command_t = self.t
            self.command_state = "ok"
            self._pending_rx = rx  # a newer command supersedes an unapplied older one: the newest is applied
            self._fresh = True

    def commanded(self) -> None:
        """Commands arrived: start, take the realtime steps waiting for them, or the lockstep step they answer."""
        if not self.started:
            self._answered_first = True
            self._try_start()
            return
        if self.finished:
            return
        if self.mode == "realtime":
            self.realtime_poll()  # the answer a due step may be waiting for
        elif self.mode == "lockstep" and self._awaiting:
            self._answer_step()  # the answer to S_k (good, or bad and replaced by the last good command)

    def reject_foreign(self, who: str) -> None:
        """A command from ``who``, a publisher that is not one of ``simulator.command_sources``: rejected, counted."""
        self.rejected["foreign_publisher"] += 1
        self.log.warning(
            f"rejected a command from {who}: not this run's ({self.settings.command_sources}); "
            f"{self.rejected['foreign_publisher']} so far",
            throttle_duration_sec=1.0,
        )

    def take_foreign_publishers(self, topic: str, nodes: list[str]) -> None:
        """The nodes publishing on the input ``topic`` now that are not this run's source (the node's look at the
        graph): a new one is logged; all are counted in the diagnostics and the final status."""
        new = [n for n in nodes if n not in self.foreign_publishers]
        if new:
            self.log.warning(
                f"foreign publisher(s) on {topic}: {', '.join(new)} (not this run's "
                f"{'controller' if self.source == 'pressure_cmd' else 'regulator bridge'}): the commands applied may "
                "not be the loop's; counted in /diagnostics and the final status"
            )
        self.foreign_publishers.update(nodes)
        changed = nodes != self.foreign_now
        self.foreign_now = list(nodes)
        if changed:
            self.out.publish_diagnostics()

    def take_bridge_status(self, applying: bool, message: str) -> None:
        """A regulator bridge's diagnostics (pressure_measured): whether it applies the controller's commands (its
        link state ``active``, or ``watchdog`` after it: :func:`~softarm_ros.hil.bridge.applies_commands`) and its
        message. Once one has, the measured pressures close the loop: the clock may
        start (a bridge that stops applying later is the bridge's watchdog and diagnostics' business)."""
        if self.bridge_applying:
            return
        self.bridge_status = message
        if applying:
            self.bridge_applying = True
            self.log.info(f"the regulator bridge applies the commands ({message}): the loop is closed")
            self._try_start()

    def answered(self, t: float) -> None:
        """The controller reports having answered the state of sim time ``t`` (its controller state's ``t``)."""
        if math.isfinite(t) and t > self._answered_t:
            self._answered_t = t

    def take_disturbance(self, w: Wrench | None) -> None:
        """A disturbance from the topic (None: not finite): within the limits it replaces the last one."""
        if w is None:
            self.rejected["non_finite"] += 1
            self.log.warning("rejected a non-finite disturbance", throttle_duration_sec=1.0)
            return
        f_max, m_max = self.settings.max_disturbance_force, self.settings.max_disturbance_moment
        f, m = float(np.linalg.norm(w.force)), float(np.linalg.norm(w.moment))
        if f > f_max or m > m_max:
            self.rejected["disturbance_over_limit"] += 1
            self.log.warning(
                f"rejected a disturbance of |F| = {f:.4g} N, |M| = {m:.4g} N m: the limits are "
                f"simulator.max_disturbance_force = {f_max:g} N and max_disturbance_moment = {m_max:g} N m",
                throttle_duration_sec=1.0,
            )
            return
        zero = not any(w.force) and not any(w.moment)
        self.plant.external = None if zero else w  # a zero wrench is no wrench (as in the one-process runner)

    def set_estop(self, on: bool) -> None:
        """The estop (asserted: vent while it is)."""
        if on and not self.estop:
            self.estops += 1
            self.log.warning(f"estop asserted at t = {self.t:.6g} s: venting the chambers")
        elif self.estop and not on:
            self.log.info(f"estop released at t = {self.t:.6g} s: commands apply again")
        self.estop = on
        self.out.publish_diagnostics()

    def applied_command(self) -> np.ndarray:
        """Return the pressures the next step applies: the last good command, held, then vented."""
        if self.open_loop is not None:
            return self.plant.scheduled_pressure()
        if self.estop:
            return np.zeros(3)  # vented while the estop is asserted
        timeout = self.settings.command_timeout
        if self.command_t is None:
            return self.command
        age = self.t - self.command_t
        if age > timeout + 1e-12:
            if self.command_state != "vented":
                self.log.warning(f"no command for {age:.3f} s (> command_timeout {timeout:g} s): venting to zero")
                self.vents += 1
                if self.first_vent_t is None:
                    self.first_vent_t = self.t
            self.command_state = "vented"
            self.vented_steps += 1
            return np.zeros(3)
        if age > 1.5 * self.dt and self.command_state == "ok":
            self.command_state = "holding"
        return self.command

    # ------------------------------------------------------------------ stepping
    def advance(self, n: int) -> None:
        """Take up to ``n`` steps (fewer once the run is over)."""
        plant = self.plant
        for _ in range(n):
            if self.finished:
                return
            self.out.take_inputs()
            u = self.applied_command()
            if self._pending_rx is not None:
                self._latencies.append(time.monotonic() - self._pending_rx)
                self._pending_rx = None
            self._count_period()
            t0 = time.perf_counter()
            try:
                res = plant.step(u)
            except SolverError as exc:
                self._failed_step(exc)
                continue
            if self.failing_since is not None:
                self._recovered()
            self._step_times.append(time.perf_counter() - t0)
            self._last_diag = res.diagnostics
            self.publish(res)
            duration = self.settings.duration
            if duration > 0.0 and self.t >= duration - 0.5 * self.dt:
                self._finish()

    def _count_period(self) -> None:
        """Feed the loop monitor the age of the command this step applies (closed loop only)."""
        if self.open_loop is not None:
            return
        if self.mode == "lockstep":
            age = 0.0 if self._via_command else self.dt  # a step without its answer applies the previous command
        elif math.isfinite(self._answered_t):
            age = max(0.0, self.t - self._answered_t - self._command_slack)
        else:  # no controller state on the graph: each step since the last new command adds a period, beyond the
            # command period by design (simulator.command_period: a pose-fed controller, the regulator bridge)
            self._stale = 0 if self._fresh else self._stale + 1
            age = max(0.0, self._stale * self.dt - self._command_slack)
        self._fresh = False
        self.loop.period(age)

    def _failed_step(self, exc: Exception) -> None:
        """A step that could not be solved: hold the last good state at the new time, ERROR, retry next step."""
        self.solver_failures += 1
        first = self.failing_since is None
        if first:
            self.failing_since = self.t
        self.fail_cause = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        self.plant.k += 1  # the clock goes on; the held state is republished at the new time
        now = time.monotonic()
        if first:
            self._fail_logged = now
            self.log.error(
                f"step to t = {self.t:.6g} s failed ({self.fail_cause}); holding the last good "
                "state and retrying every step with the newest inputs"
            )
        elif now - self._fail_logged > 2.0:  # (rclpy's own throttle is too slow to call every step at 1 kHz)
            self._fail_logged = now
            since = self.failing_since
            assert since is not None  # (set above on the first failed step)
            self.log.error(
                f"still failing after {self.t - since:.3g} s of sim time "
                f"({self.solver_failures} failed steps): {self.fail_cause}"
            )
        self.publish(self.arm.state)
        if first:
            self.out.publish_diagnostics()
        duration = self.settings.duration
        if duration > 0.0 and self.t >= duration - 0.5 * self.dt:
            self._finish()

    def _recovered(self) -> None:
        """The step to the current state was solved after a gap."""
        before = (self.plant.k - 1) * self.dt  # the last held state's time
        since = self.failing_since
        assert since is not None  # (called only while failing)
        gap = before - since
        self.gaps += 1
        self.gap_time += gap + self.dt
        self.log.warning(
            f"recovered at t = {before + self.dt:.6g} s after a gap of {gap + self.dt:.4g} s "
            f"of sim time (state held; {self.solver_failures} failed steps in total)"
        )
        self.failing_since = None
        self.out.publish_diagnostics()

    def realtime_tick(self) -> None:
        """The realtime timer (every period of wall time)."""
        if not self.started or self.finished:
            return
        now = time.monotonic()
        if self._align:
            # The wall clock starts at a tick, so the ticks fall on the steps' due times (plus their jitter), and
            # a step is due at the tick nearest its time: a tick a little early or late then takes one step, not
            # none and two at the next tick (back-to-back states, of which the controller answers the newest).
            self._align = False
            self.wall_start, self._k0 = now, self.plant.k
            return
        self.realtime_poll(now)

    def _answered(self) -> bool:
        """Whether the step from S_k has its answer: to S_{k-1} or later in realtime mode (controller state t), else
        a fresh command (no controller state on the graph)."""
        if math.isfinite(self._answered_t):
            return self._answered_t >= self.t - (self._lag + 0.25) * self.dt
        return self._fresh or self._stale + 1 <= self._lag

    def realtime_poll(self, now: float | None = None) -> None:
        """Take the steps that are due (at a tick, or when an answer arrives while a due step waits for it).

        A due step whose answer is not in waits for it up to ``simulator.answer_wait``; an answered step goes
        ahead at once, so a loop that fell behind (a slow period) catches up at the pace of its answers. When an
        answer does not come within the wait, the steps go ahead without waiting (with the held command: late
        periods, up to 5 at once to catch up) until one comes again (a controller that stopped does not slow
        the simulation down).
        """
        now = time.monotonic() if now is None else now
        self.out.take_inputs(False)  # (the step takes the disturbance itself)
        period = self.dt / self.settings.rate_factor
        behind = self._k0 + int((now - self.wall_start) / period + 0.5) - self.plant.k  # steps due and not taken
        if behind <= 0:
            return
        closed = self.open_loop is None and self.source == "pressure_cmd" and self._answer_wait > 0.0
        answered = self._answered()
        if closed and not answered and not self._starved and self.failing_since is None and not self.estop:
            if self._wait_from is None:
                self._wait_from = now
            if now - self._wait_from < self._answer_wait:
                return  # the answer's arrival (or the next tick) takes the step
            self._starved = True
            self.log.warning(
                f"no answer to the state of t = {self.t - self._lag * self.dt:.6g} s within "
                f"simulator.answer_wait = {self._answer_wait * 1e3:g} ms: stepping on without "
                "waiting until an answer comes",
                throttle_duration_sec=2.0,
            )
        if answered:
            self._starved = False
        if self._wait_from is not None:
            self._waits += 1
            self._waited += now - self._wait_from
            self._wait_from = None
        self.advance(1 if closed and answered else min(behind, 5))

    def fast_tick(self) -> None:
        """The fast mode's timer: step for 5 ms."""
        if not self.started:
            return
        end = time.perf_counter() + 0.005
        while time.perf_counter() < end and not self.finished:
            self.advance(1)

    def watchdog(self) -> None:
        """Every 50 ms of wall time: start when ready; resend S_0 until then; lockstep: a step whose command is late."""
        if self.finished:
            return
        self.out.take_inputs()
        if not self.started:
            self._try_start()
            if self.started:
                return  # the step answering S_0 was just taken; the wait for S_1 starts now
        waited = time.monotonic() - self._await_since
        if not self.started:
            # Discovery may still be in progress: resend S_0 until the controller answers.
            if waited > 0.25:
                if self._answered_first and not self.bridge_applying:
                    self.log.info(
                        "measured pressures in, waiting for the regulator bridge to apply the controller's commands "
                        f"(until it does they do not close the loop; bridge: {self.bridge_status})",
                        throttle_duration_sec=5.0,
                    )
                else:
                    self.log.info("waiting for the first pressure command", throttle_duration_sec=5.0)
                self.out.publish_state(self.arm.state, republish=True)
                self._await_since = time.monotonic()
            return
        if not self._awaiting:
            return
        if waited > 0.2:
            self.out.publish_clock()  # /clock is best effort: a lost tick must not stall the set-point
        if waited > self.settings.lockstep_timeout:
            self.missed += 1
            self.log.warning(
                f"lockstep: no command for step {self.plant.k} after {waited:.1f} s; going on with the held command",
                throttle_duration_sec=2.0,
            )
            self._awaiting = False
            self.advance(1)
            self._awaiting = not self.finished
            self._await_since = time.monotonic()

    def _finish(self) -> None:
        self.finished = True
        self.finished_wall = time.time()
        self.out.publish_diagnostics(force=True)
        self.log.info(
            f"finished: t = {self.t:.6g} s after {self.plant.k} steps, real-time factor {self.real_time_factor():.3g}"
        )
        self.done = True  # the node's spinning stops and it exits 0

    # ------------------------------------------------------------------ reports
    def real_time_factor(self) -> float:
        """Return sim time / wall time since the clock started."""
        wall = time.monotonic() - self.wall_start
        return (self.plant.k - self._k0) * self.dt / wall if wall > 0 and self.started else 0.0

    def latency_stats(self, window: int | None = None) -> tuple[float, float]:
        """Return the median and p99 of command-to-apply latency (arrival to step start, s), NaN without data.

        ``window``: over the newest ``window`` commands only (the periodic diagnostics: the statistics of a
        whole run, 60000 commands a minute, would stall the stepping every 0.1 s).
        """
        if not self._latencies:
            return math.nan, math.nan
        n = len(self._latencies)
        a = np.array(
            self._latencies if window is None or window >= n else [self._latencies[i] for i in range(n - window, n)]
        )
        return float(np.median(a)), float(np.percentile(a, 99))

    def diagnostic_status(self, force: bool = False) -> dict[str, Any]:
        """Return the diagnostic status (name, hardware_id, level, message, values; docs/graph.md "Diagnostics"):
        over the newest 1000 periods, or (``force``, the final one) over the run."""
        d = self._last_diag
        step = np.array(self._step_times) if self._step_times else np.zeros(1)
        med, p99 = self.latency_stats(None if force else 1000)  # the final diagnostics: over the whole run
        values = {
            "t": self.t,
            "step": self.plant.k,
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
            "vents": self.vents,
            "vented_time": self.vented_steps * self.dt,
            "foreign_publishers": " ".join(sorted(self.foreign_publishers)),
            "foreign_publishers_now": len(self.foreign_now),
            "unverified_commands": self.unverified,
            "answer_waits": self._waits,
            "answer_wait_mean": self._waited / self._waits if self._waits else 0.0,
        }
        loop = self.loop.report(window=not force)
        values.update(loop.values())
        values["loop_over"] = "run" if force else "newest 1000 periods"
        level = self.status_level(loop)
        return {
            "name": "softarm/simulator",
            "hardware_id": "softarm_sim",
            "level": level.level,
            "message": level.message,
            "values": values,
        }

    def status_level(self, loop: LoopReport) -> Level:
        """Return the diagnostics level and message: ERROR while failing, WARN for a loop problem, vent, estop."""
        if self.failing_since is not None:
            return Level(
                "error", f"step cannot be solved since t = {self.failing_since:.6g} s, state held: {self.fail_cause}"
            )
        problems = loop.problems() if loop.periods >= 100 else []  # not on the first few periods
        if self.estop:
            problems.append("estop asserted: vented")
        if self.command_state == "vented":
            problems.append("no command: vented")
        if self.foreign_publishers:
            problems.append(f"foreign publishers on the input: {', '.join(sorted(self.foreign_publishers))}")
        if self.gaps:
            problems.append(f"recovered from {self.gaps} solver gaps ({self.gap_time:.3g} s held)")
        rtf = self.real_time_factor()
        slow = rtf < RTF_LIMIT * self.settings.rate_factor
        if self.mode == "realtime" and self.plant.k - self._k0 >= 1000 and slow:
            problems.append(f"real-time factor {rtf:.3g}: the loop does not keep up with the wall clock")
        if problems:
            return Level("warn", "; ".join(problems))
        return Level("ok", f"command {self.command_state}, {sum(self.rejected.values())} inputs rejected")

    def final_status(self) -> dict[str, Any]:
        """Return the run's final status (what ``simulator.status_file`` receives)."""
        loop = self.loop.report(window=False)
        level = self.status_level(loop)
        med, p99 = self.latency_stats()  # command-to-apply latency over the whole run (s)
        return {
            "node": "simulator",
            "level": level.level,
            "message": level.message,
            "t": self.t,
            "steps": self.plant.k,
            "finished": self.finished,  # reached simulator.duration (bringup's end of the run)
            "finished_wall": self.finished_wall,  # time.time() it did (None: it did not)
            "started_wall": self.started_wall,  # time.time() the clock started
            "persistent_error": self.failing_since is not None,
            "solver_error": self.fail_cause if self.failing_since is not None else "",
            "solver_failures": self.solver_failures,
            "solver_gaps": self.gaps,
            "solver_gap_time": self.gap_time,
            "rejected_inputs": sum(self.rejected.values()),
            "rejected": dict(self.rejected),
            "missed_commands": self.missed,
            "estops": self.estops,
            "vents": self.vents,
            "vented_time": self.vented_steps * self.dt,
            "first_vent_t": self.first_vent_t,
            "foreign_publishers": sorted(self.foreign_publishers),
            "unverified_commands": self.unverified,
            "real_time_factor": self.real_time_factor(),
            "latency_median": med,
            "latency_p99": p99,
            "loop": loop.values(),
            "loop_problems": loop.problems() if self.open_loop is None else [],
        }

    def close(self) -> None:
        """Log the run's totals and the loop check; write ``simulator.status_file`` (if any)."""
        med, p99 = self.latency_stats()
        self.log.info(
            f"stopped at t = {self.t:.6g} s ({self.plant.k} steps), rejected {sum(self.rejected.values())}, "
            f"missed {self.missed}, RTF {self.real_time_factor():.3g}, latency median {med * 1e3:.3f} ms "
            f"p99 {p99 * 1e3:.3f} ms"
        )
        status = self.final_status()
        loop = self.loop.report(window=False)
        if self.open_loop is None:
            (self.log.info if loop.ok else self.log.warning)(loop.line())
        if status["persistent_error"]:
            self.log.error(f"ended with a persistent error: {status['message']}")
        path = self.settings.status_file
        if path:
            with open(path, "w", encoding="utf-8") as fh:
                json.dump(status, fh, indent=1, default=str)
