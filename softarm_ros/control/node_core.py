"""The controller node's core, with no ROS in it: which tip state gets an answer, with which set-point, and what.

The node (``softarm_ros.nodes.controller``) translates messages and parameters only: it hands in the decoded
inputs (:meth:`ControllerCore.take_tip`, :meth:`~ControllerCore.take_setpoint`, :meth:`~ControllerCore.take_measured`,
:meth:`~ControllerCore.set_estop`), calls :meth:`~ControllerCore.serve` when a state may be answerable, and
publishes what the core hands its outputs (:class:`Outputs`). The rules (docs/graph.md "The loop"):

- A state S_k is complete when its three tip messages (pose, twist, wrench, stamped t_k) are in. A state as old as,
  or older than, the last one answered is ignored: a republished state never gets a second answer (the
  simulator's lockstep counts on one answer per state).
- :class:`Sync` ``latest`` (real time) answers only the newest complete state, with the newest set-point; an older
  state, complete or not, is dropped, so no stale commands queue up. ``exact`` (lockstep) answers every state,
  with the set-point stamped t_k, and drops a state whose set-point will not come (a newer one is in).
- Each answer is one controller update at t_k (:func:`step_time`: the one-process runner's k dt, bit for bit);
  the library decides whether t_k is on its own period and otherwise returns the held command.
- Nothing silent (docs/graph.md "Workspace", "Estop", "Diagnostics"): a set-point outside the workspace is clamped,
  counted and warned about; an asserted estop makes every answer a zero command with the integral held; the loop
  check (states never answered, how much older each answered state was than the newest received, against the
  delay the gains tolerate) feeds the diagnostics and the status file.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np

from .. import config
from ..arm import ArmParameters
from ..modes import Mode
from .loopcheck import LoopMonitor, LoopReport, tolerated_delay
from .smc import ControllerSettings, ControlOutput, SlidingModeController, TipMeasurement
from .workspace import Workspace

__all__ = ["TIP_KEYS", "ControllerCore", "Outputs", "Sync", "step_time"]

TIP_KEYS = ("tip_pose", "tip_twist", "tip_wrench")
_KEEP_PARTIAL = 50  # incomplete states kept (the oldest is dropped beyond)
_KEEP_SETPOINTS = 200  # exact sync: set-points kept for states still to come
_DIAGNOSTICS_PERIOD = 0.1  # s of sim time between two diagnostics


class Sync(Mode):
    """Which states get an answer (``controller_node.sync``)."""

    LATEST = "latest"  # real time: the newest complete state, with the newest set-point
    EXACT = "exact"  # lockstep: every state, with the set-point of its own time


def step_time(ns: int, dt: float) -> float:
    """Return the sim time of a stamp as ``k * dt`` when it is on the step grid, else ``ns * 1e-9``.

    Parameters
    ----------
    ns : int
        The stamp, ns.
    dt : float
        The simulator's step, s.

    Returns
    -------
    float
        The time, s: on the grid bit-equal to the one-process runner's t_k.
    """
    k = round(ns / (dt * 1e9))
    return k * dt if abs(ns - k * dt * 1e9) < 1000.0 else ns * 1e-9


class Outputs(Protocol):
    """What the core asks of the node."""

    def publish_answer(self, out: ControlOutput, z_des: float, t: float) -> None:
        """Publish the controller state (first: the simulator reads it when the command comes), then the command."""

    def publish_diagnostics(self, ns: int, status: dict[str, Any]) -> None:
        """Publish one diagnostic status, stamped ``ns``."""


Setpoint = tuple[np.ndarray, np.ndarray, np.ndarray]  # position, velocity, acceleration (base frame)


class ControllerCore:
    """The controller node's rules (module docstring).

    Parameters
    ----------
    controller : SlidingModeController
        The controller; replaced on a retune (:meth:`retune`), its run state carried over.
    workspace : Workspace
        The set-points are clamped to it.
    tolerated : float
        The loop delay the gains tolerate, s (:func:`~softarm_ros.control.loopcheck.tolerated_delay`).
    sync : Sync or str
        ``latest`` or ``exact``.
    dt : float
        The simulator's step, s (the stamps' grid).
    out : Outputs
        Where answers and diagnostics go.
    log : Any
        An rclpy-like logger (``info``, ``warning``, ``error``, each taking ``throttle_duration_sec``).
    ready : callable, optional
        Whether answers may be published (the awaited subscriber is in); until then complete states wait.
    """

    def __init__(
        self,
        controller: SlidingModeController,
        workspace: Workspace,
        tolerated: float,
        sync: Sync | str,
        dt: float,
        out: Outputs,
        log: Any,
        ready: Callable[[], bool] | None = None,
    ) -> None:
        self.controller = controller
        self.workspace = workspace
        self.sync = Sync(sync)
        self.dt = float(dt)
        self.out = out
        self.log = log
        self.ready = ready if ready is not None else (lambda: True)
        self.tolerated = float(tolerated)
        self.loop = LoopMonitor(self.tolerated)
        self._partial: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()  # stamp ns -> tip message values
        self._setpoints: OrderedDict[int, Setpoint] = OrderedDict()  # stamp ns -> set-point
        self._last_setpoint: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._waiting: list[int] = []  # complete states waiting for their answer, oldest first
        self._states: dict[int, dict[str, np.ndarray]] = {}
        self._last_done = -1  # stamp (ns) of the last state answered
        self._prev_answered: int | None = None
        self._newest_ns = -1  # the newest tip stamp received (how old an answered state is: the loop check)
        self._diag_every = max(1, int(round(_DIAGNOSTICS_PERIOD / self.dt)))
        self.measured: np.ndarray | None = None  # the newest measured chamber pressures, Pa
        self.answered = 0
        self.clamped = 0  # set-points clamped to the workspace
        self.estop = False
        self.estop_answers = 0
        self.skipped = 0  # states never answered (a newer one was answered instead)

    @classmethod
    def from_config(
        cls,
        params: Mapping[str, Any],
        sync: Sync | str,
        dt: float,
        out: Outputs,
        log: Any,
        ready: Callable[[], bool] | None = None,
    ) -> ControllerCore:
        """Build the controller, the workspace and the tolerated delay from flat validated parameters.

        Parameters
        ----------
        params : Mapping
            ``controller.*``, ``workspace.*`` and the nominal ``arm.*``.
        sync, dt, out, log, ready
            As for the constructor.

        Returns
        -------
        ControllerCore
        """
        controller = SlidingModeController.from_config(params)
        tolerated = tolerated_delay(controller.settings, dt=dt)
        return cls(controller, Workspace.from_config(params), tolerated, sync, dt, out, log, ready)

    def retune(self, params: Mapping[str, Any]) -> None:
        """Take new gains and limits between two updates: the controller keeps its integral, schedule and command.

        Parameters
        ----------
        params : Mapping
            The complete validated parameters, as for :meth:`from_config`.
        """
        gains = ControllerSettings.from_config(params)
        self.controller = self.controller.retuned(gains, config.settings(ArmParameters, params))
        self.tolerated = tolerated_delay(gains, dt=self.dt)
        self.loop.tolerated = self.tolerated

    # ------------------------------------------------------------------ inputs
    def set_estop(self, on: bool) -> None:
        """Assert (True) or release the estop; a change is logged."""
        if on != self.estop:
            if on:
                self.log.warning("estop asserted: commanding zero pressure, integral held")
            else:
                self.log.info("estop released: control resumes")
        self.estop = on

    def take_measured(self, pressure: np.ndarray) -> None:
        """Take measured chamber pressures (Pa); non-finite ones are ignored."""
        if np.all(np.isfinite(pressure)):
            self.measured = pressure

    def take_setpoint(self, ns: int, r: Any, v: Any, a: Any) -> None:
        """Take the set-point stamped ``ns``: position, velocity, acceleration (a non-finite one is ignored)."""
        if not all(np.all(np.isfinite(x)) for x in (r, v, a)):
            self.log.warning("ignored a non-finite set-point", throttle_duration_sec=1.0)
            return
        r, v, a, clamped = self.workspace.clamp(r, v, a)
        if clamped:
            self.clamped += 1
            w = self.workspace
            self.log.warning(
                f"set-point outside the workspace (z in [{w.z_min:g}, {w.z_max:g}] m, radius {w.radius:g} m): "
                f"clamped to {[round(float(x), 6) for x in r]} ({self.clamped} so far)",
                throttle_duration_sec=1.0,
            )
        self._setpoints[ns] = (r, v, a)
        while len(self._setpoints) > _KEEP_SETPOINTS:
            self._setpoints.popitem(last=False)
        if self._last_setpoint is None or ns >= self._last_setpoint[0]:
            self._last_setpoint = (ns, r, v, a)

    def take_tip(self, key: str, ns: int, values: Any) -> bool:
        """Take one tip message of the state stamped ``ns``.

        Parameters
        ----------
        key : str
            ``tip_pose`` (position, quaternion x y z w), ``tip_twist`` (velocity, angular velocity) or
            ``tip_wrench`` (force, moment).
        ns : int
            The state's stamp, ns.
        values : sequence of float
            The message's values after its header.

        Returns
        -------
        bool
            Whether it completed a state (then :meth:`serve` may answer it).
        """
        if ns > self._newest_ns:
            self._newest_ns = ns
        if ns <= self._last_done:
            return False  # already answered (a republished state)
        parts = self._partial.setdefault(ns, {})
        parts[key] = np.array(values)
        while len(self._partial) > _KEEP_PARTIAL:
            self._partial.popitem(last=False)
        if len(parts) < len(TIP_KEYS):
            return False
        del self._partial[ns]
        if self.sync is Sync.LATEST:
            # Real time: an older state not yet complete is stale now; never answer it (no queued stale commands).
            for old in [k for k in self._partial if k < ns]:
                del self._partial[old]
        self._waiting.append(ns)
        self._waiting.sort()
        self._states[ns] = parts
        return True

    def _setpoint_for(self, ns: int) -> Setpoint | None:
        if self.sync is Sync.EXACT:
            return self._setpoints.get(ns)
        if self._last_setpoint is None:
            return None
        return self._last_setpoint[1:]

    def serve(self) -> None:
        """Answer the complete states that can be answered now (see the module docstring for which)."""
        if self.sync is Sync.LATEST and len(self._waiting) > 1:
            newest = self._waiting[-1]
            for ns in self._waiting[:-1]:  # only the newest complete state gets an answer
                if ns != newest:  # (a republished S_0 may be waiting twice)
                    self._states.pop(ns, None)
            del self._waiting[:-1]
        if not self.ready():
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
    def _answer(self, ns: int, parts: dict[str, np.ndarray], sp: Setpoint) -> None:
        pose, twist, wrench = parts["tip_pose"], parts["tip_twist"], parts["tip_wrench"]
        meas = TipMeasurement(
            t=step_time(ns, self.dt),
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
            self.log.error("controller returned a non-finite command; not published")
            return
        self._last_done = ns
        self.answered += 1
        self.out.publish_answer(out, float(sp[0][2]), meas.t)
        if self.answered % self._diag_every == 0:
            self.out.publish_diagnostics(ns, self.diagnostic_status())

    def _count_period(self, ns: int, t: float) -> None:
        """Loop check: states skipped since the last answer, and how old this one is on the sim clock."""
        dt = self.dt
        if self._prev_answered is not None:
            missed = int(round((ns - self._prev_answered) * 1e-9 / dt)) - 1
            for _ in range(max(0, min(missed, 10_000))):
                self.skipped += 1
                self.loop.period(dt)  # a state never answered: its period ran on the previous command
        self._prev_answered = ns
        # how old S_k is when it is answered: the newest state received then (on the sim's own time grid)
        newest = step_time(self._newest_ns, dt) if self.sync is Sync.LATEST and self._newest_ns > ns else t
        self.loop.period(max(0.0, newest - t))

    # ------------------------------------------------------------------ reports
    def status_level(self, report: LoopReport) -> tuple[str, str]:
        """Return the diagnostics level (``ok`` or ``warn``) and message of the controller."""
        problems = report.problems() if report.periods >= 100 else []
        if self.estop:
            problems.append("estop asserted: commanding zero")
        if problems:
            return "warn", "; ".join(problems)
        return "ok", f"{self.answered} states answered, {self.clamped} set-points clamped"

    def diagnostic_status(self, final: bool = False) -> dict[str, Any]:
        """Return the diagnostic status ``softarm/controller`` (``final``: the loop check over the whole run)."""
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
        return {
            "name": "softarm/controller",
            "hardware_id": "softarm_controller",
            "level": level,
            "message": message,
            "values": values,
        }

    def final_status(self) -> dict[str, Any]:
        """Return the run's status (``controller_node.status_file``: what bringup reads)."""
        report = self.loop.report(window=False)
        level, message = self.status_level(report)
        return {
            "node": "controller",
            "level": level,
            "message": message,
            "answered": self.answered,
            "skipped_states": self.skipped,
            "clamped_setpoints": self.clamped,
            "loop": report.values(),
            "loop_problems": report.problems(),
            "persistent_error": False,
        }

    def close(self, status_file: str = "") -> None:
        """Log the totals and the loop check; write the run's status to ``status_file`` (if not empty)."""
        self.log.info(
            f"answered {self.answered} states, last t = {max(self._last_done, 0) * 1e-9:.6g} s, "
            f"non-finite updates {self.controller.nonfinite}, set-points clamped {self.clamped}"
        )
        report = self.loop.report(window=False)
        (self.log.info if report.ok else self.log.warning)(report.line("state age", p99=False))
        if status_file:
            with open(status_file, "w", encoding="utf-8") as fh:
                json.dump(self.final_status(), fh, indent=1)
