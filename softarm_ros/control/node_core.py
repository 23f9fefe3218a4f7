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

``controller.feedback: measured`` (docs/graph.md "Measured feedback"): no tip state is awaited. The node hands in the
capture driver's poses (:meth:`~ControllerCore.take_pose`, capture frame, header stamps) and calls
:meth:`~ControllerCore.tick` on a timer at ``controller.rate`` with its clock. Each tick fuses the poses stamped by
then and runs one update at that instant with the newest set-point, by the one-process loop's rules
(``sim.runner.Lockstep``'s measured update, :class:`~.measured.MeasuredTip`'s policy): tracking, the estimate;
waiting or degraded, the set-point; vent, nothing is published (the regulator bridge's watchdog vents).
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict, deque
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any, Protocol

import numpy as np

from .. import config
from ..arm import ArmParameters
from ..errors import ConfigError
from ..modes import Mode
from .loopcheck import LoopMonitor, LoopReport, tolerated_delay
from .measured import FeedbackState, MeasuredTip
from .smc import ControllerSettings, ControlOutput, SlidingModeController, TipMeasurement
from .tip_estimator import TipEstimate
from .workspace import ClampedWorkspace, Workspace

__all__ = ["TIP_KEYS", "ControllerCore", "Outputs", "Sync", "step_time"]

TIP_KEYS = ("tip_pose", "tip_twist", "tip_wrench")
_KEEP_PARTIAL = 50  # incomplete states kept (the oldest is dropped beyond)
_KEEP_SETPOINTS = 200  # exact sync: set-points kept for states still to come
# s: a set-point stamped further ahead of the run's newest time (tip state or tick) is not the run's (a stray
# publisher, a wall-clock stamp on a sim-time graph, 2038): rejected. The trajectory stamps each set-point with the
# clock tick it answers, at most a period or two ahead of the newest state.
SETPOINT_LEAD = 1.0
_DIAGNOSTICS_PERIOD = 0.1  # s of sim time between two diagnostics
_SETPOINT_HORIZON = 0.1  # s: measured feedback, a set-point is extrapolated at most this far to the update instant
_KEEP_POSES = 1000  # measured feedback: poses waiting for the clock to reach their stamp (the oldest dropped beyond)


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

    def publish_estimate(self, ns: int, estimate: TipEstimate) -> None:
        """Measured feedback: publish an update's tip estimate (base frame), stamped ``ns``, the control instant."""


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
    measured : MeasuredTip, optional
        ``controller.feedback: measured``: the registration, estimator and dropout policy between the pose stream
        and the law (then :meth:`take_pose` and :meth:`tick` drive the updates; no tip state is awaited).
    """

    def __init__(
        self,
        controller: SlidingModeController,
        workspace: Workspace | ClampedWorkspace,
        tolerated: float,
        sync: Sync | str,
        dt: float,
        out: Outputs,
        log: Any,
        ready: Callable[[], bool] | None = None,
        measured: MeasuredTip | None = None,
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
        self.frame = ""  # the frame set-points must be given in ("": any; the node sets the contract's base frame)
        self.rejected = {"setpoint_wrong_frame": 0, "setpoint_stamp_outside_run": 0, "state_foreign": 0}
        self._now_ns = -1  # the run's newest time seen (tip stamp or tick), ns
        self.estop = False
        self.estop_answers = 0
        self.skipped = 0  # states never answered (a newer one was answered instead)
        # measured feedback (docs/graph.md "Measured feedback")
        self.measured_tip = measured
        self._poses: deque[tuple[int, Any, Any]] = deque()  # (stamp ns, position, quaternion) not yet fused
        # s: a tick this much before an update's due instant is taken as that instant. 0 (the one-process loop's
        # rule) on a clock whose ticks fall on the schedule (sim time); the node sets half a period on the wall clock,
        # where a timer's jitter would otherwise skip the update to the next tick.
        self.jitter = 0.0
        self.bad_poses = 0  # malformed or non-finite poses, dropped
        self.dropped_poses = 0  # poses that waited too long for the clock to reach their stamp
        self.missed_periods = 0  # controller periods with no tick (the timer fell behind)
        self.late_setpoints = 0  # updates whose newest set-point was older than _SETPOINT_HORIZON
        self.twin_model: tuple[float, float] | None = None  # (E, tip mass) the twin handed over (take_model)
        self.twin_model_updates = 0
        self._t_tick: float | None = None  # the newest tick's instant with a set-point, s
        self._t_first: float | None = None  # the first update's instant (the controller's schedule starts there)
        self._t_call: float | None = None  # the newest update or hold instant
        self._t_start: float | None = None  # the first tick with a set-point
        self._t_diag: float | None = None  # the newest diagnostics' instant
        self._feedback: FeedbackState | None = None  # the policy's state at the newest update
        self._seen = (0, 0, 0)  # outliers, frozen and bad poses at the previous diagnostics
        self._seen_now = (0, 0, 0)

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
            ``controller.*``, ``workspace.*`` and the nominal ``arm.*`` (``controller.feedback: measured``: also
            ``estimator.*``, the controller's ``sensor.*`` and ``regulator.*``).
        sync, dt, out, log, ready
            As for the constructor.

        Returns
        -------
        ControllerCore
            Raises ConfigError on measured feedback without a wrench source or a measurement noise.
        """
        controller = SlidingModeController.from_config(params)
        tolerated = tolerated_delay(controller.settings, dt=dt)
        measured = None
        if controller.settings.feedback == "measured":
            if controller.settings.force_source == "plant":
                raise ConfigError(
                    "controller.feedback = measured needs controller.force_source = setpoint or estimate: a pose "
                    "stream carries no tip wrench (docs/real-arm.md, \"Connecting a real capture driver\")"
                )
            try:
                measured = MeasuredTip.from_config(params)
            except ValueError as exc:
                raise ConfigError(str(exc)) from exc
        return cls(controller, Workspace.from_config(params), tolerated, sync, dt, out, log, ready, measured)

    def retune(self, params: Mapping[str, Any]) -> None:
        """Take new gains and limits between two updates: the controller keeps its integral, schedule and command.

        Parameters
        ----------
        params : Mapping
            The complete validated parameters, as for :meth:`from_config`.
        """
        gains = ControllerSettings.from_config(params)
        if gains.rate != self.controller.settings.rate and self._t_first is not None:
            self._t_first = self._t_call  # a new rate restarts the schedule at the last update (retuned())
        arm = config.settings(ArmParameters, params)
        if self.twin_model is not None:  # the twin's fit stays the model (take_model)
            arm = replace(arm, youngs_modulus=self.twin_model[0], tip_mass=self.twin_model[1])
        self.controller = self.controller.retuned(gains, arm)
        self.tolerated = tolerated_delay(gains, dt=self.dt)
        self.loop.tolerated = self.tolerated

    def take_model(self, youngs_modulus: float, tip_mass: float) -> bool:
        """The twin's fitted arm (``twin_parameters``, docs/model.md "The twin"): the controller's model takes it,
        bumplessly (:meth:`SlidingModeController.handed_over` at the newest set-point); non-finite or non-positive
        values are refused. Return whether it was taken."""
        if not (math.isfinite(youngs_modulus) and youngs_modulus > 0 and math.isfinite(tip_mass) and tip_mass >= 0):
            self.log.warning("ignored a non-finite or non-positive model from the twin", throttle_duration_sec=1.0)
            return False
        if self._last_setpoint is None:
            return False
        _, r, v, a = self._last_setpoint
        arm = replace(self.controller.arm, youngs_modulus=float(youngs_modulus), tip_mass=float(tip_mass))
        self.controller = self.controller.handed_over(arm, r, v, a)
        self.twin_model = (float(youngs_modulus), float(tip_mass))
        self.twin_model_updates += 1
        return True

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

    def take_setpoint(self, ns: int, r: Any, v: Any, a: Any, frame: str | None = None) -> None:
        """Take the set-point stamped ``ns``: position, velocity, acceleration (a non-finite one is ignored).

        ``frame`` (its header's frame_id; None: not checked) must be :attr:`frame`, and ``ns`` not negative nor more
        than :data:`SETPOINT_LEAD` ahead of the run's newest time: else it is rejected and counted (:attr:`rejected`).
        """
        if frame is not None and self.frame and frame != self.frame:
            self.rejected["setpoint_wrong_frame"] += 1
            self.log.warning(
                f"rejected a set-point in frame {frame!r} (set-points are in {self.frame!r}; "
                f"{self.rejected['setpoint_wrong_frame']} so far)",
                throttle_duration_sec=1.0,
            )
            return
        if ns < 0 or (self._now_ns >= 0 and ns > self._now_ns + int(SETPOINT_LEAD * 1e9)):
            self.rejected["setpoint_stamp_outside_run"] += 1
            self.log.warning(
                f"rejected a set-point stamped {ns * 1e-9:.9g} s: outside the run's time (newest "
                f"{max(self._now_ns, 0) * 1e-9:.9g} s, at most {SETPOINT_LEAD:g} s ahead; "
                f"{self.rejected['setpoint_stamp_outside_run']} so far)",
                throttle_duration_sec=1.0,
            )
            return
        if not all(np.all(np.isfinite(x)) for x in (r, v, a)):
            self.log.warning("ignored a non-finite set-point", throttle_duration_sec=1.0)
            return
        r, v, a, clamped = self.workspace.clamp(r, v, a)
        if clamped:
            self.clamped += 1
            w = self.workspace
            self.log.warning(
                f"set-point outside the workspace ({w.describe()}): "
                f"clamped to {[round(float(x), 6) for x in r]} ({self.clamped} so far)",
                throttle_duration_sec=1.0,
            )
        self._setpoints[ns] = (r, v, a)
        while len(self._setpoints) > _KEEP_SETPOINTS:
            self._setpoints.popitem(last=False)
        if self._last_setpoint is None or ns >= self._last_setpoint[0]:
            self._last_setpoint = (ns, r, v, a)

    def reject_state(self, who: str) -> None:
        """A tip message of ``who``, not this run's simulator: rejected and counted."""
        self.rejected["state_foreign"] += 1
        self.log.warning(
            f"rejected a tip state of {who} ({self.rejected['state_foreign']} so far)", throttle_duration_sec=1.0
        )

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
        if self.measured_tip is not None:
            return False  # measured feedback: the law is fed the pose stream, never a tip state
        if ns > self._newest_ns:
            self._newest_ns = ns
            self._now_ns = max(self._now_ns, ns)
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

    # ------------------------------------------------------------------ measured feedback
    def take_pose(self, ns: int, position: Any, quaternion: Any) -> None:
        """Take one pose of the capture driver (measured feedback; ignored otherwise).

        Parameters
        ----------
        ns : int
            Its header stamp, ns: when the pose was true, on the node's clock.
        position, quaternion : sequence of float
            The marker's position (m) and orientation (x y z w) in the capture frame. A malformed or non-finite
            pose is counted (``bad_poses``) and dropped when the clock reaches its stamp.

        The pose is fused at the first tick at or after its stamp (:meth:`tick`), as the one-process loop fuses the
        poses delivered by t_k before its update at t_k; a pose stamped ahead of the clock waits for it.
        """
        if self.measured_tip is None:
            return
        self._poses.append((int(ns), position, quaternion))
        if len(self._poses) > _KEEP_POSES:
            self._poses.popleft()
            self.dropped_poses += 1
            self.log.warning(
                f"{self.dropped_poses} poses dropped: stamped ahead of the controller's clock (is the capture driver "
                "on the same clock? use_sim_time; docs/real-arm.md, \"Connecting a real capture driver\")",
                throttle_duration_sec=5.0,
            )

    def reject_pose(self, why: str) -> None:
        """Count a pose message the node could not decode (``bad_poses``) and warn (throttled)."""
        self.bad_poses += 1
        self.log.warning(f"dropped a malformed pose ({why}; {self.bad_poses} so far)", throttle_duration_sec=1.0)

    def _fuse(self, t: float) -> None:
        """Fuse the waiting poses stamped at or before t, in their order of arrival."""
        m = self.measured_tip
        assert m is not None
        later: deque[tuple[int, Any, Any]] = deque()
        while self._poses:
            ns, position, quaternion = pose = self._poses.popleft()
            stamp = step_time(ns, self.dt)
            if stamp > t:
                later.append(pose)
                continue
            try:
                m.take(stamp, position, quaternion)
            except (ValueError, TypeError) as exc:  # counted and dropped: a driver's bad pose never stops the loop
                self.reject_pose(str(exc))
        self._poses = later

    def _instant(self, t: float) -> float | None:
        """The control instant of a tick at t: t when an update is due; the due instant when the tick came early by
        less than :attr:`jitter` (a wall-clock timer's); None when no update is due."""
        c = self.controller
        if c.due(t):
            return t
        if self._t_first is None or self.jitter <= 0.0:
            return None
        due = self._t_first + c.updates * c.period
        return due if due - t < self.jitter and c.due(due) else None

    def tick(self, now_ns: int) -> bool:
        """One control update at the node's clock ``now_ns`` (measured feedback; the timer at ``controller.rate``).

        The rules of the one-process loop's measured update: the poses stamped by now are fused; when an update is
        due, the policy says what the law is fed (tracking: the estimate; waiting or degraded: the set-point, the
        integral held) and the command goes out with the controller state and the estimate; when venting the
        controller holds zero and nothing is published (the regulator bridge's watchdog vents). An asserted estop
        commands zero. Diagnostics go out every 0.1 s of the clock.

        Parameters
        ----------
        now_ns : int
            The node's clock, ns (sim time under ``use_sim_time``, else wall time).

        Returns
        -------
        bool
            Whether a command was published.
        """
        m = self.measured_tip
        if m is None:
            raise RuntimeError("tick() drives controller.feedback = measured only")
        self._now_ns = max(self._now_ns, int(now_ns))
        t = step_time(now_ns, self.dt)
        if self._t_tick is not None and t <= self._t_tick:
            if t < self._t_tick:
                self.log.warning(
                    f"the clock went back ({t:.6f} s after {self._t_tick:.6f} s): tick ignored",
                    throttle_duration_sec=1.0,
                )
            return False
        self._fuse(t)
        published = False
        if self._last_setpoint is not None and self.ready():
            self._t_tick = t  # one update an instant (a tick before the first set-point may come again at it)
            published = self._measured_update(now_ns, t)
        if self._t_diag is None or t - self._t_diag >= _DIAGNOSTICS_PERIOD - 1e-9:
            self._t_diag = t
            self.out.publish_diagnostics(now_ns, self.diagnostic_status())
        return published

    def _measured_update(self, now_ns: int, t: float) -> bool:
        m = self.measured_tip
        assert m is not None and self._last_setpoint is not None
        if self._t_start is None:
            self._t_start = t
        t_u = self._instant(t)
        if t_u is None:
            return False
        c = self.controller
        r, v, a = self._setpoint_at(t_u)
        before = c.updates
        meas, state = m.measurement(t_u, r, v)
        self._on_feedback(state, t_u)
        self._t_call = t_u
        if meas is None:  # vent: zero held, the integral held; nothing published
            c.hold(t_u)
            return False
        if self.estop:
            out = c.hold(t_u)
            self.estop_answers += 1
        else:
            out = c.update(meas, r, v, a)
            if self._t_first is None:
                self._t_first = t_u
        if before:
            self.missed_periods += max(0, c.updates - before - 1)
        if not np.all(np.isfinite(out.pressure)):  # the library promises this; never publish NaN anyway
            self.log.error("controller returned a non-finite command; not published")
            return False
        self.answered += 1
        self.out.publish_answer(out, float(r[2]), t_u)
        if m.last is not None:
            self.out.publish_estimate(now_ns + int(round((t_u - t) * 1e9)), m.last)
        return True

    def _setpoint_at(self, t_u: float) -> Setpoint:
        """The set-point of the update instant ``t_u`` (measured feedback): the one stamped t_u, else the newest
        stamped before it carried to t_u by its velocity and acceleration, at most _SETPOINT_HORIZON (a trajectory
        publisher behind the clock: each set-point says when it holds; the message carries v and a for this)."""
        ns_u = int(round(t_u * 1e9))
        exact = self._setpoints.get(ns_u)
        if exact is not None:
            return exact
        before = [ns for ns in self._setpoints if ns <= ns_u]
        if not before:  # all stamped after t_u (the publisher ahead of the clock): the earliest
            return next(iter(self._setpoints.values())) if self._setpoints else self._last_setpoint[1:]  # type: ignore[index]
        ns = max(before)
        r, v, a = self._setpoints[ns]
        h = ns_u - ns
        if h <= 0:
            return r, v, a
        late = h * 1e-9
        if late > _SETPOINT_HORIZON:
            self.late_setpoints += 1
            self.log.warning(
                f"the newest set-point is {late * 1e3:.3g} ms older than the update at t = {t_u:.6g} s: carried "
                f"{_SETPOINT_HORIZON * 1e3:g} ms by its velocity, then held ({self.late_setpoints} so far)",
                throttle_duration_sec=1.0,
            )
            late = _SETPOINT_HORIZON
        return r + v * late + a * (0.5 * late * late), v + a * late, a

    def _on_feedback(self, state: FeedbackState, t: float) -> None:
        """Log the policy's transitions: tracking (info), degraded (WARN), vent (ERROR, once an episode)."""
        previous, self._feedback = self._feedback, state
        if state is previous:
            return
        m = self.measured_tip
        assert m is not None
        est = m.last
        gap = f"{est.horizon:.3g} s" if est is not None else "ever"
        s = m.settings
        if state is FeedbackState.TRACKING:
            self.log.info(f"tracking: the law is fed the estimate of the pose stream ({m.received} poses so far)")
        elif state is FeedbackState.DEGRADED:
            self.log.warning(
                f"degraded: no pose fused for {gap} (> estimator.max_horizon = {s.max_horizon:g} s): the law is fed "
                f"the set-point, its integral held; venting after {s.vent_after:g} s more"
            )
        elif state is FeedbackState.VENT:
            self.log.error(
                f"vent: no pose fused for {gap} (stale for estimator.vent_after = {s.vent_after:g} s): no command "
                "is published; the regulator bridge's watchdog vents the chambers"
            )

    def _feedback_problems(self, final: bool) -> tuple[str, list[str]]:
        """The measured feedback's level (``ok``, ``warn``, ``error``) and what is wrong (docs/graph.md)."""
        m = self.measured_tip
        assert m is not None
        e = m.estimator.counters
        state, s = m.state, m.settings
        level, problems = "ok", []
        if state is FeedbackState.VENT:
            level = "error"
            problems.append(f"venting: no pose fused for estimator.vent_after = {s.vent_after:g} s")
        elif state is FeedbackState.DEGRADED:
            level = "warn"
            problems.append(f"degraded: no pose fused for more than estimator.max_horizon = {s.max_horizon:g} s")
        elif (
            state is FeedbackState.WAITING
            and self._t_start is not None
            and self._t_tick is not None
            and self._t_tick - self._t_start >= s.vent_after
        ):
            level = "warn"
            ahead = f"; {len(self._poses)} stamped ahead of the clock" if self._poses else ""
            problems.append(f"waiting: no pose fused {self._t_tick - self._t_start:.3g} s after the start{ahead}")
        seen = (e.outliers, e.frozen, self.bad_poses)
        self._seen_now = seen
        base = (0, 0, 0) if final else self._seen
        new = [n - b for n, b in zip(seen, base)]
        for count, what in zip(new, ("outliers rejected", "frozen (repeated) poses", "malformed poses dropped")):
            if count > 0:
                problems.append(f"{count} {what}")
        if final and m.counters.vent:
            level = "error"
            problems.append(f"vented for {m.counters.vent} updates")
        elif final and m.counters.degraded:
            problems.append(f"degraded for {m.counters.degraded} updates")
        if problems and level == "ok":
            level = "warn"
        return level, problems

    def feedback_summary(self) -> dict[str, Any]:
        """Measured feedback: :meth:`MeasuredTip.summary` and the core's own counts (JSON-ready); {} otherwise."""
        if self.measured_tip is None:
            return {}
        return {
            **self.measured_tip.summary(),
            "bad_poses": self.bad_poses,
            "dropped_poses": self.dropped_poses,
            "poses_waiting": len(self._poses),
            "missed_periods": self.missed_periods,
            "late_setpoints": self.late_setpoints,
            "twin_model_updates": self.twin_model_updates,
            "twin_model": list(self.twin_model) if self.twin_model is not None else None,
        }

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
    def status_level(self, report: LoopReport, final: bool = False) -> tuple[str, str]:
        """Return the diagnostics level (``ok``, ``warn``; ``error`` when venting on measured feedback) and message
        of the controller (``final``: over the whole run)."""
        problems = report.problems() if report.periods >= 100 else []
        level = "ok"
        if self.measured_tip is not None:
            level, feedback = self._feedback_problems(final)
            problems += feedback
        if self.estop:
            problems.append("estop asserted: commanding zero")
        if sum(self.rejected.values()):
            bad = ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in self.rejected.items() if n)
            problems.append(f"rejected inputs not of this run: {bad}")
        if problems:
            return ("warn" if level == "ok" else level), "; ".join(problems)
        if self.measured_tip is not None:
            return "ok", f"{self.measured_tip.state.value}: {self.answered} updates, {self.clamped} set-points clamped"
        return "ok", f"{self.answered} states answered, {self.clamped} set-points clamped"

    def diagnostic_status(self, final: bool = False) -> dict[str, Any]:
        """Return the diagnostic status ``softarm/controller`` (``final``: the loop check over the whole run).

        On measured feedback it carries the policy's state (``feedback``) and :meth:`feedback_summary`'s counts;
        outliers, frozen and malformed poses make it WARN in the status after they are seen (the run's status: any).
        """
        report = self.loop.report(window=not final)
        level, message = self.status_level(report, final)
        if not final:
            self._seen = self._seen_now
        values = {
            "answered": self.answered,
            "skipped_states": self.skipped,
            "clamped_setpoints": self.clamped,
            "estop": self.estop,
            "estop_answers": self.estop_answers,
            "nonfinite_updates": self.controller.nonfinite,
            "rejected_inputs": sum(self.rejected.values()),
            **{f"rejected_{k}": v for k, v in self.rejected.items()},
            **report.values(),
            "loop_over": "run" if final else "newest 1000 periods",
        }
        if self.measured_tip is not None:
            summary = self.feedback_summary()
            values["feedback"] = summary.pop("state")
            values.update(summary)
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
        level, message = self.status_level(report, final=True)
        status = {
            "node": "controller",
            "level": level,
            "message": message,
            "answered": self.answered,
            "skipped_states": self.skipped,
            "clamped_setpoints": self.clamped,
            "rejected_inputs": sum(self.rejected.values()),
            "rejected": dict(self.rejected),
            "loop": report.values(),
            "loop_problems": report.problems(),
            "persistent_error": False,
        }
        if self.measured_tip is not None:
            status["feedback"] = self.feedback_summary()
        return status

    def close(self, status_file: str = "") -> None:
        """Log the totals and the loop check; write the run's status to ``status_file`` (if not empty)."""
        last = max(self._last_done, 0) * 1e-9 if self.measured_tip is None else (self._t_call or 0.0)
        self.log.info(
            f"answered {self.answered} {'states' if self.measured_tip is None else 'updates'}, last t = {last:.6g} s, "
            f"non-finite updates {self.controller.nonfinite}, set-points clamped {self.clamped}"
        )
        report = self.loop.report(window=False)
        if self.measured_tip is not None:
            f = self.feedback_summary()
            self.log.info(
                f"measured feedback ({f['state']} at the end): {f['poses_received']} poses, {f['fused']} fused, "
                f"{f['outliers']} outliers, {f['frozen']} frozen, {f['bad_poses']} malformed; updates tracking "
                f"{f['updates_tracking']} (hold {f['updates_hold']}), waiting {f['updates_waiting']}, degraded "
                f"{f['updates_degraded']}, vent {f['updates_vent']}; longest gap {f['longest_gap_s']:.3g} s"
            )
        if self.measured_tip is None or report.periods:  # no tip states on a pose stream: no state age
            (self.log.info if report.ok else self.log.warning)(report.line("state age", p99=False))
        if status_file:
            with open(status_file, "w", encoding="utf-8") as fh:
                json.dump(self.final_status(), fh, indent=1)
