"""The simulated plant on the step grid (no ROS).

:class:`Plant` is the rule both loops step the rod engine by, the one-process runner (:class:`~.runner.Lockstep`)
and the simulator node (through :class:`~.simulator.Simulator`): docs/architecture.md "Lockstep semantics".
Time is the grid t_k = t_0 + k dt (``solver.dt``, never accumulated). S_0 is ``arm.reset`` for the initial
pressure and the disturbance at t_0; the step S_k -> S_{k+1} takes the pressure given (an open-loop schedule's
value at t_{k+1}: :meth:`Plant.scheduled_pressure`) and the disturbance at t_{k+1}. The disturbance at t is the
scenario's schedule plus the latest external wrench (the node's disturbance topic, :attr:`Plant.external`), in the
schedule's frame (docs/graph.md "Inputs and their limits"). With a :class:`~.regulator.Regulator` the pressure given is
the regulators' command and the rod gets their applied pressure at t_{k+1} (docs/model.md, "The regulators and the
sensor"); without one (the ideal regulators, the default) the rod gets the pressure given, untouched.

:func:`.commands.check_command` (its own module, which the regulator bridge imports without the engine) is the rule
every pressure command is checked by.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ..errors import SolverError
from ..model import Wrench

if TYPE_CHECKING:  # annotations only: stepping the plant needs no scenario parser
    from .faults import FaultSchedule
    from .regulator import Regulator
    from .scenario import DisturbanceSchedule, PressureSchedule

__all__ = ["Plant", "PlantStep", "finite_state", "wrench_tuple"]


def finite_state(state: Any) -> bool:
    """Whether every value of a rod state (node rows r, R, n, m, q, w and strains v, u) is finite."""
    return bool(np.isfinite(state.Y).all()) and bool(np.isfinite(state.S).all())


def wrench_tuple(w: Wrench | None) -> tuple[np.ndarray, np.ndarray, str] | None:
    """A wrench as the runner's samples hold it, ``(force, moment, frame)`` arrays, None for none."""
    return None if w is None else (np.array(w.force, dtype=float), np.array(w.moment, dtype=float), w.frame)


class PlantStep(NamedTuple):
    """One step of the plant: the engine's result (``state``, ``diagnostics``) and the wrench it was solved with."""

    result: Any
    disturbance: tuple[np.ndarray, np.ndarray, str] | None


class Plant:
    """The rod engine stepped on the grid t_k = t_0 + k dt with the scheduled inputs (see the module docstring).

    ``strict``: a step that returns a non-finite state raises :class:`SolverError` (the simulator node holds the
    last good state instead); ``fail_force`` > 0 (a test hook) makes a step whose disturbance force is at least
    that (N) fail as an unsolvable step would. A step that raises leaves ``k`` and the state as they were.
    ``regulator``: the chambers' regulators between the pressure given and the rod (None: ideal, see the module
    docstring); :attr:`measured` is then their measured pressure of the current state.
    """

    def __init__(
        self,
        arm: Any,
        disturbance: DisturbanceSchedule | None = None,
        pressure: PressureSchedule | None = None,
        strict: bool = False,
        fail_force: float = 0.0,
        log: Any = None,
        regulator: Regulator | None = None,
    ) -> None:
        self.arm = arm
        self.schedule = disturbance
        self.pressure = pressure
        self.dt = float(arm.solver.dt)
        self.t0 = 0.0
        self.k = 0
        self.external: Wrench | None = None  # the latest external wrench (the disturbance topic), added to the schedule
        self.applied: Wrench | None = None  # the wrench the current state was solved with
        self.strict = strict
        self.fail_force = float(fail_force)
        self.regulator = regulator
        self.faults: FaultSchedule | None = None  # the scenario's plant faults (sim/faults.py), set by the caller
        self.gravity = np.zeros(3)  # G of the simulated arm, m/s^2 (a payload's weight), set with the faults
        self.log = log  # warns of an external wrench ignored (rclpy-like: ``warning(msg, throttle_duration_sec=)``)

    def time(self, k: int) -> float:
        """Sim time of step k: t_0 + k dt."""
        return self.t0 + k * self.dt

    def scheduled_pressure(self) -> np.ndarray:
        """The open-loop schedule's pressure for the step to t_{k+1} (its value at t_{k+1})."""
        assert self.pressure is not None, "no pressure schedule (closed loop)"
        return self.pressure.at(self.time(self.k + 1))

    def disturbance_at(self, t: float) -> Wrench | None:
        """Return the tip wrench at t: the schedule's plus the external one (ignored, with a warning, while a pulse in
        another frame acts)."""
        scheduled = self.schedule.at(t) if self.schedule is not None else None
        topic = self.external
        mass = self.faults.payload(t) if self.faults else 0.0
        if mass:  # a payload's weight, base frame (with the external wrench, in the schedule's frame if base)
            weight = mass * self.gravity
            if topic is None:
                topic = Wrench((float(weight[0]), float(weight[1]), float(weight[2])), (0.0, 0.0, 0.0), "base")
            elif topic.frame == "base":
                f = np.asarray(topic.force, dtype=float) + weight
                topic = Wrench((float(f[0]), float(f[1]), float(f[2])), topic.moment, "base")
        if scheduled is None:
            return topic
        force, moment, frame = scheduled
        if topic is not None and topic.frame == frame:
            force, moment = force + np.asarray(topic.force), moment + np.asarray(topic.moment)
        elif topic is not None and self.log is not None:
            self.log.warning(
                "a disturbance message in another frame than the scenario's pulse is ignored while the pulse acts",
                throttle_duration_sec=5.0,
            )
        return Wrench(
            (float(force[0]), float(force[1]), float(force[2])),
            (float(moment[0]), float(moment[1]), float(moment[2])),
            frame,
        )

    def reset(self, pressure: Any, t0: float = 0.0) -> Any:
        """S_0: the static solution for ``pressure`` and the disturbance at t_0; return the engine's result."""
        self.t0, self.k = float(t0), 0
        self.applied = self.disturbance_at(self.t0)
        if self.regulator is not None:
            pressure = self.regulator.reset(pressure).tolist()
        return self.arm.reset(pressure=pressure, disturbance=self.applied, t=self.t0)

    def step(self, pressure: Any) -> Any:
        """S_k -> S_{k+1} with ``pressure`` and the disturbance at t_{k+1}; return the engine's result."""
        disturbance = self.disturbance_at(self.time(self.k + 1))
        if self.fail_force and disturbance is not None and np.linalg.norm(disturbance.force) >= self.fail_force:
            raise SolverError(f"test hook: |F| >= SOFTARM_TEST_FAIL_FORCE = {self.fail_force:g} N")
        regulator = self.regulator
        if regulator is not None:  # a failed step leaves the regulators as they were, as the state
            saved = regulator.snapshot()
            applied = regulator.step(pressure).tolist()
            if self.faults:
                applied = self._faulty(regulator, saved, applied)
            try:
                res = self.arm.step(applied, disturbance)
                if self.strict and not finite_state(res.state):
                    raise SolverError("the engine returned a non-finite state")
            except BaseException:
                regulator.restore(saved)
                raise
        else:
            if self.faults:  # ideal regulators: a leak only (a stuck regulator needs the regulator model)
                pressure = (
                    np.asarray(pressure, dtype=float) * self.faults.leak_factors(self.time(self.k + 1))
                ).tolist()
            res = self.arm.step(pressure, disturbance)
            if self.strict and not finite_state(res.state):
                raise SolverError("the engine returned a non-finite state")
        self.k += 1
        self.applied = disturbance
        return res

    def _faulty(self, regulator: Regulator, saved: tuple[Any, ...], applied: list[float]) -> list[float]:
        """The pressures the rod feels through the scheduled faults at t_{k+1} (sim/faults.py): a stuck regulator
        holds its output of the step before, a leak loses its share downstream of the regulator's sensor."""
        assert self.faults is not None
        t = self.time(self.k + 1)
        for i in self.faults.stuck_chambers(t):
            regulator.hold(i, float(saved[0][i]))
        return (np.asarray(regulator.applied, dtype=float) * self.faults.leak_factors(t)).tolist()

    @property
    def measured(self) -> np.ndarray | None:
        """The regulators' measured pressure of the current state, Pa (None: ideal regulators, no model)."""
        return None if self.regulator is None else self.regulator.measured
