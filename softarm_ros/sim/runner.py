"""The one-process runner: engine + controller + trajectory stepped in lockstep (docs/architecture.md).

At sim time t_k = k dt the plant holds state S_k (S_0 = ``arm.reset`` for the initial inputs). The
trajectory gives the set-point at t_k; the controller (when t_k is on its own period) computes u_k
from S_k's tip measurements and that set-point; the plant then steps with pressure u_k (held
between controller periods) and the disturbance at t_{k+1} to S_{k+1}. Each :class:`Sample`
describes one t_k: the state, the inputs it was solved with, the set-point and the command issued
at t_k. :class:`Lockstep` is that per-step logic around the :class:`~.plant.Plant` (the plant's rule, which the
simulator node's core steps by too); :func:`run_scenario` drives it and feeds the samples to sinks (CSV rows,
MCAP messages). Everything is deterministic: no wall-clock value enters a sample.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .. import config
from ..arm import ArmParameters
from ..arm.hardware import RegulatorSettings, SensorSettings
from ..control import (
    ControlOutput,
    SlidingModeController,
    TipMeasurement,
    tilt_angle,
)
from ..control.measured import FeedbackState, MeasuredTip
from ..control.position3d import Position3DController
from ..control.tip_estimator import EstimatorSettings, TipEstimate
from ..errors import ConfigError
from ..model import CosseratArm
from ..model.state import NODE_LAYOUT, RodState
from ..trajectory import SetPoint, Trajectory
from ..twin import Twin, TwinSettings
from .controllers import controller_for, is_position3d
from .plant import Plant, PlantStep, wrench_tuple
from .regulator import Regulator, regulator_for
from .scenario import DisturbanceSchedule, PressureSchedule, Scenario
from .sensor import MocapSample, Sensor, sensor_for
from .workspace import workspace_for

__all__ = [
    "CSV_COLUMNS",
    "MEASURED_COLUMNS",
    "MOCAP_COLUMNS",
    "ESTIMATE_COLUMNS",
    "NO_MOCAP",
    "Lockstep",
    "RunResult",
    "Sample",
    "SampleSink",
    "csv_columns",
    "csv_row",
    "make_arm",
    "measurement",
    "run_scenario",
]


def make_arm(params: dict[str, Any]) -> Any:
    """Build the rod engine for the (plant) parameters."""
    return CosseratArm.from_config(params)


def measurement(state: Any, pressure: np.ndarray | None = None, tip: np.ndarray | None = None) -> TipMeasurement:
    """What the controller sees of a plant state: tip pose, twist and the internal tip wrench.

    The tip rotation is given as the tip quaternion, which the controller turns into a matrix as the
    controller node does from the tip pose message (which carries a quaternion), so that both loops
    feed the controller identical numbers. The arrays are the state's own (read, not kept) and views
    of ``tip``: ``state.tip_values()`` (quaternion, velocity, angular velocity), computed here if not given.
    :class:`Lockstep` hands the engine's states to ``SlidingModeController.update_state`` instead, which reads
    these values from the node rows in the kernel (the same bits, without the views and this object).
    """
    tip = state.tip_values() if tip is None else tip
    return TipMeasurement(
        state.t,
        state.tip_position,
        None,
        tip[4:7],
        tip[7:],
        state.tip_force,
        state.tip_moment,
        pressure,
        tip[:4],
    )


@dataclass(slots=True)
class Sample:
    """Everything known at one t_k."""

    k: int
    t: float
    state: Any  # RodState S_k
    pressure: np.ndarray  # the pressures S_k was solved with, Pa
    disturbance: tuple[np.ndarray, np.ndarray, str] | None  # the wrench S_k was solved with
    diagnostics: Any
    setpoint: SetPoint | None = None
    control: ControlOutput | None = None  # the command issued at t_k (applied over [t_k, t_k+1])
    tip: np.ndarray | None = None  # state.tip_values() (quaternion, velocity, angular velocity), once computed
    measured_pressure: np.ndarray | None = None  # the regulators' measurement at t_k, Pa (None: ideal regulators)
    mocap: tuple[MocapSample, ...] = ()  # the emulated sensor's samples delivered at t_k (stamped when true)
    mocap_latest: MocapSample | None = None  # the newest delivered by t_k (NO_MOCAP: none yet; None: no sensor)
    estimate: TipEstimate | None = None  # feedback measured: the tip estimated at the newest update (None: none yet)
    feedback: FeedbackState | None = None  # feedback measured: what the law was fed at its newest update
    three_d: bool = False  # controller.mode position3d: the CSV's POSITION3D_COLUMNS follow

    @property
    def command(self) -> np.ndarray:
        """The pressures the plant gets for the next step."""
        return self.pressure if self.control is None else self.control.pressure

    def disturbance_base(self) -> tuple[np.ndarray, np.ndarray]:
        """The disturbance (force, moment) in the base frame (body pulses rotated by R_L)."""
        if self.disturbance is None:
            return np.zeros(3), np.zeros(3)
        f, m, frame = self.disturbance
        if frame == "body":
            R = np.asarray(self.state.tip_rotation)
            return R @ f, R @ m
        return np.asarray(f, float), np.asarray(m, float)


class Lockstep:
    """One step of the lockstep loop: the plant, and (closed loop) the controller and set-point."""

    def __init__(
        self,
        arm: Any,
        disturbance: DisturbanceSchedule | None = None,
        pressure: PressureSchedule | None = None,
        controller: SlidingModeController | None = None,
        trajectory: Trajectory | Callable[[np.ndarray], Trajectory] | None = None,
        regulator: Regulator | None = None,
        sensor: Sensor | None = None,
        measured: MeasuredTip | None = None,
        twin: Twin | None = None,
    ) -> None:
        if (controller is None) != (trajectory is None):
            raise ValueError("closed loop needs both a controller and a trajectory")
        if controller is None and pressure is None:
            raise ValueError("open loop needs a pressure schedule")
        self.arm = arm
        self.disturbance = disturbance or DisturbanceSchedule()
        self.pressure = pressure
        self.plant = Plant(arm, self.disturbance, pressure, regulator=regulator)
        self.controller = controller
        self.sensor = sensor
        # controller.feedback: measured: the law is fed what the sensor delivers, through the estimator
        self.measured = measured
        if measured is not None and (controller is None or sensor is None):
            raise ValueError("measured feedback needs a controller and an emulated sensor")
        self.bad_poses = 0
        # twin.enabled: the twin beside the loop (twin/core.py): its fit handed to the controller, its faults acted on
        self.twin = twin
        if twin is not None and measured is None:
            raise ValueError("the twin needs measured feedback (controller.feedback: measured)")
        self.vented_by_twin = False
        self._handover_at = 0.0
        self.mocap_latest: MocapSample | None = NO_MOCAP if sensor is not None else None
        self._trajectory = trajectory
        self.trajectory: Trajectory | None = trajectory if isinstance(trajectory, Trajectory) else None
        self.k = 0
        self.dt = float(arm.solver.dt)
        self.last: Sample | None = None
        self.workspace: Any = None  # sim/workspace.py's workspace_for: set-points clamped to it (as the nodes do)
        self.clamped = 0

        # The engine's states (RodState) go to the controller's fused update (update_state: the measurement read
        # from the node rows in the kernel, the same bits as measurement() + update()); other states, and a
        # controller whose update() is its own (a wrapper, a fault injector), to measurement() + update().
        fused = (
            controller is not None
            and measured is None
            and controller.feedforward is None
            and type(controller).update is SlidingModeController.update
        )
        self._fused_state: Any = RodState if fused else None
        self._three_d = isinstance(controller, Position3DController)
        self._layout = NODE_LAYOUT

    def time(self, k: int) -> float:
        """Sim time of step k (k dt, no accumulated round-off)."""
        return k * self.dt

    def start(self, t0: float = 0.0) -> Sample:
        """Solve S_0 (static for the initial inputs) and issue the first command."""
        self.k = 0
        self._t0 = float(t0)
        if self.controller is not None:
            self.controller.reset()
            p0 = self.controller.last.pressure
        else:
            assert self.pressure is not None  # (checked in __init__: open loop has a schedule)
            p0 = self.pressure.at(t0)
        res = self.plant.reset(list(map(float, p0)), t0)
        if self.trajectory is None and self._trajectory is not None:
            self.trajectory = self._trajectory(np.array(res.state.tip_position))  # type: ignore[operator]
        return self._sample(res, p0, wrench_tuple(self.plant.applied))

    def _sample(self, res: Any, pressure: np.ndarray, dist: Any) -> Sample:
        t = self._t0 + self.time(self.k)
        state = res.state
        # the engine's own read-only copy of the pressures it solved with (the same values as ``pressure``)
        sample = Sample(self.k, t, state, res.pressure, dist, res.diagnostics)
        sample.three_d = self._three_d
        if self.plant.regulator is not None:
            sample.measured_pressure = self.plant.regulator.measured
        sensor = self.sensor
        if sensor is not None:
            sensor.observe(t, state.tip_position, state.tip_rotation)
            delivered = sensor.deliver(t)
            if delivered:
                sample.mocap = tuple(delivered)
                self.mocap_latest = delivered[-1]
            sample.mocap_latest = self.mocap_latest
        controller, trajectory = self.controller, self.trajectory
        if controller is not None and trajectory is not None:
            sp = trajectory.sample(t)
            if self.workspace is not None:
                r, v, a, clamped = self.workspace.clamp(sp.position, sp.velocity, sp.acceleration)
                if clamped:
                    sp, self.clamped = SetPoint(r, v, a), self.clamped + 1
            sample.setpoint = sp
            if self.measured is not None:
                sample.tip = state.tip_values()
                sample.control = self._measured_update(sample, controller, sp)
            elif type(state) is self._fused_state:
                sample.tip = tip = np.empty(10)
                sample.control = controller.update_state(
                    t, state.Y, self._layout, sp.position, sp.velocity, sp.acceleration, tip
                )
            else:
                sample.tip = tip = state.tip_values()
                meas = measurement(state, pressure, tip)
                meas.t = t
                sample.control = controller.update(meas, sp.position, sp.velocity, sp.acceleration)
        self.last = sample
        return sample

    def _measured_update(self, sample: Sample, controller: SlidingModeController, sp: SetPoint) -> ControlOutput:
        """The law fed the estimate of the poses delivered by t_k (control/measured.py's policy)."""
        measured = self.measured
        assert measured is not None
        for m in sample.mocap:
            try:
                measured.take(m.stamp, m.position, m.quaternion)
            except ValueError:
                self.bad_poses += 1  # counted, not fused (the sensor emulator makes none: a driver could)
        t = sample.t
        if self.twin is not None:
            controller = self._twin(sample, controller, sp)
        if not controller.due(t):
            sample.estimate, sample.feedback = measured.last, measured.state
            return controller.last.held(t, False)
        meas, state = measured.measurement(t, sp.position, sp.velocity)
        sample.estimate, sample.feedback = measured.last, state
        if meas is None or self.vented_by_twin:  # vent: zero command, the integral held
            return controller.hold(t)
        return controller.update(meas, sp.position, sp.velocity, sp.acceleration)

    def _twin(self, sample: Sample, controller: SlidingModeController, sp: SetPoint) -> SlidingModeController:
        """Feed the twin what a real arm gives at t_k (the measured pressures, the poses delivered, the command of
        t_{k-1}); hand its fit to the controller every ``twin.update_period`` once determined; vent on a stuck
        regulator (docs/model.md, "The twin")."""
        twin = self.twin
        assert twin is not None
        t = sample.t
        twin.setpoint(t, sp.velocity, sp.acceleration)
        if self.last is not None:
            twin.command(self.last.t, self.last.command)
        measured = sample.measured_pressure if sample.measured_pressure is not None else sample.pressure
        twin.measured_pressure(t, measured)
        for m in sample.mocap:
            try:
                twin.pose(m.stamp, m.position, m.quaternion)
            except ValueError:
                pass  # counted by the controller's estimator (bad_poses)
        if any(f.kind == "stuck_regulator" for f in twin.faults):
            self.vented_by_twin = True
        if twin.settings.adapt and t >= self._handover_at - 1e-9:
            self._handover_at = t + twin.settings.update_period
            if twin.determined() and twin.at_rest(t):
                controller = controller.handed_over(
                    twin.handover(controller.arm), sp.position, sp.velocity, sp.acceleration
                )
                self.controller = controller
        return controller

    def plant_step(self, pressure: np.ndarray) -> PlantStep:
        """Advance the plant one dt with ``pressure`` and the disturbance at t_{k+1}."""
        res = self.plant.step(np.asarray(pressure, dtype=float).tolist())
        self.k = self.plant.k
        return PlantStep(res, wrench_tuple(self.plant.applied))

    def advance(self) -> Sample:
        """S_k → S_{k+1} with the command issued at t_k; return sample k+1."""
        assert self.last is not None, "call start() first"
        if self.controller is not None:
            u = self.last.command
        else:
            u = self.plant.scheduled_pressure()
        res, dist = self.plant_step(u)
        return self._sample(res, u, dist)


class SampleSink(Protocol):
    """Something that consumes samples (a CSV table, an MCAP writer)."""

    def add(self, sample: Sample) -> None:
        """Take one sample."""


OPEN_COLUMNS = [
    "t",
    "tip_x",
    "tip_y",
    "tip_z",
    "qx",
    "qy",
    "qz",
    "qw",
    "vx",
    "vy",
    "vz",
    "tilt_deg",
    "p1",
    "p2",
    "p3",
    "dist_fx",
    "dist_fy",
    "dist_fz",
    "dist_mx",
    "dist_my",
    "dist_mz",
    "iterations",
    "residual",
]
CLOSED_COLUMNS = [
    "x_des",
    "y_des",
    "z_des",
    "vz_des",
    "az_des",
    "e1",
    "e2",
    "sigma",
    "integral",
    "fz_cmd",
    "fz",
    "mx_cmd",
    "my_cmd",
    "moment_fraction",
    "p1_cmd",
    "p2_cmd",
    "p3_cmd",
    "saturated",
    "nonfinite",
]
CSV_COLUMNS = OPEN_COLUMNS + CLOSED_COLUMNS
# With a regulator model or an emulated sensor (docs/model.md, "The regulators and the sensor") the table adds the
# measurement after the truth; a run with neither has only the columns above, as without the models.
MEASURED_COLUMNS = ["p1_measured", "p2_measured", "p3_measured"]
MOCAP_COLUMNS = ["mocap_stamp", "mocap_x", "mocap_y", "mocap_z", "mocap_qx", "mocap_qy", "mocap_qz", "mocap_qw"]
# controller.feedback: measured adds the estimate the law was fed (base frame), its horizon (s since the last fused
# pose) and the policy's state as a number (FEEDBACK_CODES)
ESTIMATE_COLUMNS = ["est_x", "est_y", "est_z", "est_vx", "est_vy", "est_vz", "est_horizon", "feedback_state"]
FEEDBACK_CODES = {
    FeedbackState.WAITING: 0.0,
    FeedbackState.TRACKING: 1.0,
    FeedbackState.DEGRADED: 2.0,
    FeedbackState.VENT: 3.0,
}
# controller.mode: position3d adds the set-point's lateral rates and the law's lateral internals (3-D errors)
POSITION3D_COLUMNS = ["vx_des", "vy_des", "ax_des", "ay_des", "ex", "ey", "vex", "vey", "integral_x", "integral_y"]
_NO_ESTIMATE = [math.nan] * 7
# the sensor's newest sample before its first delivery: NaN in every column
NO_MOCAP = MocapSample(math.nan, math.nan, np.full(3, math.nan), np.full(4, math.nan))


def csv_columns(scenario: Scenario) -> list[str]:
    """The CSV columns of a scenario's run: the truth, then (with the models) the measurement."""
    columns = CSV_COLUMNS if scenario.closed_loop else OPEN_COLUMNS
    if regulator_for(scenario.plant_params, scenario.dt) is not None:
        columns = columns + MEASURED_COLUMNS
    if sensor_for(scenario.plant_params, scenario.dt, scenario.sensor_dropouts) is not None:
        columns = columns + MOCAP_COLUMNS
    if scenario.closed_loop and scenario.controller_settings.feedback == "measured":
        columns = columns + ESTIMATE_COLUMNS
    if scenario.closed_loop and is_position3d(scenario.params):
        columns = columns + POSITION3D_COLUMNS
    return list(columns)


def csv_row(sample: Sample, closed_loop: bool) -> list[float]:
    """The CSV values of one sample (columns :data:`OPEN_COLUMNS` [+ :data:`CLOSED_COLUMNS`] [+
    :data:`MEASURED_COLUMNS`] [+ :data:`MOCAP_COLUMNS`]: :func:`csv_columns`)."""
    st = sample.state
    r = st.tip_position
    tip = st.tip_values() if sample.tip is None else sample.tip
    q, v = tip[:4], tip[4:7]
    f, m = sample.disturbance_base()
    d = sample.diagnostics
    row = [
        sample.t,
        r[0],
        r[1],
        r[2],
        q[0],
        q[1],
        q[2],
        q[3],
        v[0],
        v[1],
        v[2],
        math.degrees(tilt_angle(st.tip_rotation)),
        *sample.pressure,
        *f,
        *m,
        float(getattr(d, "iterations", 0)),
        float(getattr(d, "residual", 0.0)),
    ]
    if closed_loop:
        sp, c = sample.setpoint, sample.control
        assert sp is not None and c is not None
        row += [
            sp.position[0],
            sp.position[1],
            sp.position[2],
            sp.velocity[2],
            sp.acceleration[2],
            c.e1[2],
            c.e2[2],
            c.sigma[2],
            c.integral[2],
            c.fz_cmd,
            c.fz,
            c.moment_cmd[0],
            c.moment_cmd[1],
            c.moment_fraction,
            *c.pressure,
            float(c.saturated),
            float(c.nonfinite),
        ]
    if sample.measured_pressure is not None:
        row += list(sample.measured_pressure)
    mocap = sample.mocap_latest
    if mocap is not None:
        row += [mocap.stamp, *mocap.position, *mocap.quaternion]
    if sample.feedback is not None:
        e = sample.estimate
        row += _NO_ESTIMATE if e is None else [*e.position, *e.velocity, e.horizon]
        row.append(FEEDBACK_CODES[sample.feedback])
    if sample.three_d and closed_loop:
        sp, c = sample.setpoint, sample.control
        assert sp is not None and c is not None
        row += [*sp.velocity[:2], *sp.acceleration[:2], *c.e1[:2], *c.e2[:2], *c.integral[:2]]
    return [float(x) for x in row]


@dataclass
class RunResult:
    """A finished run: the CSV table (columns and rows) and a summary."""

    columns: list[str]
    rows: list[list[float]]
    closed_loop: bool
    n_steps: int
    nonfinite: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        """One column as an array."""
        j = self.columns.index(name)
        return np.array([row[j] for row in self.rows])

    def write_csv(self, path: Any) -> None:
        """Write the table (header + one row per step; floats as shortest round-trip repr)."""
        with open(path, "w", encoding="utf-8", newline="") as fh:
            fh.write(",".join(self.columns) + "\n")
            for row in self.rows:
                fh.write(",".join(repr(x) for x in row) + "\n")


def run_scenario(
    scenario: Scenario,
    sinks: Sequence[SampleSink] = (),
    progress: Callable[[int, int], None] | None = None,
    arm: Any = None,
    keep_rows: bool = True,
) -> RunResult:
    """Run a scenario to its end in one process (plant, controller and trajectory in lockstep).

    Parameters
    ----------
    scenario:
        The validated scenario (:func:`~softarm_ros.sim.scenario.load_scenario`): open loop (its pressure schedule)
        or closed loop (its controller and trajectory); ``n_steps`` steps of the plant's ``dt``.
    sinks:
        Each gets every sample (S_0 included), in step order (e.g. a :class:`~softarm_ros.sim.recording.CsvSink`).
    progress:
        Called as ``progress(k, n)`` once S_k is in, for k = 0 .. n.
    arm:
        The engine to step (default: one built from ``scenario.plant_params``).
    keep_rows:
        False keeps no table in memory (the rows then go only to the sinks): constant memory for runs of any
        length.

    Returns
    -------
    The :class:`RunResult`: the CSV columns and (``keep_rows``) rows, one per step, and the count of non-finite
    values.
    """
    arm = arm if arm is not None else make_arm(scenario.plant_params)
    regulator = regulator_for(scenario.plant_params, scenario.dt)
    sensor = sensor_for(scenario.plant_params, scenario.dt, scenario.sensor_dropouts)
    if scenario.closed_loop:
        controller = controller_for(scenario.params)
        loop = Lockstep(
            arm,
            scenario.disturbance,
            controller=controller,
            trajectory=scenario.make_trajectory,
            regulator=regulator,
            sensor=sensor,
            measured=measured_tip(scenario, sensor),
            twin=twin_for(scenario),
        )
        if "workspace.z_min" in scenario.params:
            loop.workspace = workspace_for(scenario.params)
    else:
        loop = Lockstep(arm, scenario.disturbance, pressure=scenario.pressure, regulator=regulator, sensor=sensor)
    if scenario.faults:  # the plant's faults (sim/faults.py): in the plant, its regulators and its sensor
        loop.plant.faults, loop.plant.gravity = scenario.faults, np.asarray(arm.params.gravity, dtype=float)
        if sensor is not None:
            sensor.faults = scenario.faults
    closed = scenario.closed_loop
    columns = csv_columns(scenario)
    n = scenario.n_steps
    rows: list[list[float]] = []
    sample = loop.start()
    for k in range(n + 1):
        if k:
            sample = loop.advance()
        if keep_rows:
            rows.append(csv_row(sample, closed))
        for sink in sinks:
            sink.add(sample)
        if progress is not None:
            progress(k, n)
    nonfinite = loop.controller.nonfinite if loop.controller is not None else 0
    extra: dict[str, Any] = {"clamped_setpoints": loop.clamped}
    if loop.measured is not None:
        extra["feedback"] = {**loop.measured.summary(), "bad_poses": loop.bad_poses}
    if loop.twin is not None:
        extra["twin"] = twin_summary(loop.twin, scenario)
    return RunResult(list(columns), rows, closed, n, nonfinite, extra)


def twin_for(scenario: Scenario) -> Twin | None:
    """The twin of a scenario with ``twin.enabled`` (its model the nominal arm, its knowledge of the capture and the
    regulators the nominal ``sensor.*`` and ``regulator.*``); None otherwise."""
    p = scenario.params
    settings = config.settings(TwinSettings, p)
    if not settings.enabled:
        return None
    if scenario.controller_settings.feedback != "measured":
        raise ConfigError("twin.enabled needs controller.feedback = measured (the twin fits what a real arm gives)")
    return Twin(
        settings,
        config.settings(ArmParameters, p),
        config.settings(SensorSettings, p),
        config.settings(RegulatorSettings, p),
        config.settings(EstimatorSettings, p),
    )


def twin_summary(twin: Twin, scenario: Scenario) -> dict[str, Any]:
    """The twin's summary with each scheduled fault's detection: the first fault of its kind (and chamber) the
    twin named at or after it (``t_detected`` None: missed)."""
    out = twin.summary()
    named = list(twin.faults)
    scheduled = []
    for f in scenario.faults.faults:
        hit = next(
            (
                n
                for n in named
                if n.kind == f.kind and (not f.chamber or n.chamber == f.chamber) and n.t_detected >= f.t - 1e-9
            ),
            None,
        )
        entry = {**f.describe(), "t_fault": f.t, "t_detected": None if hit is None else hit.t_detected}
        entry.pop("t")
        scheduled.append(entry)
    out["scheduled"] = scheduled
    # each fault named with the scheduled fault it found (t_fault None: nothing of its kind was scheduled there)
    for entry, n in zip(out["faults"], named):
        cause = next(
            (
                f
                for f in reversed(scenario.faults.faults)
                if n.kind == f.kind and (not f.chamber or n.chamber == f.chamber) and n.t_detected >= f.t - 1e-9
            ),
            None,
        )
        entry["t_fault"] = None if cause is None else cause.t
    return out


def measured_tip(scenario: Scenario, sensor: Sensor | None) -> MeasuredTip | None:
    """The estimator between the emulated sensor and the law when the scenario's controller runs on
    ``feedback: measured`` (its registration and noise are the controller's ``sensor.*``, the nominal parameters,
    as ``softarm register`` writes them); None on ``feedback: state``. Raises ConfigError when there is no sensor."""
    if scenario.controller_settings.feedback != "measured":
        return None
    if sensor is None:
        raise ConfigError(
            "controller.feedback = measured needs the emulated motion capture: set sensor.rate, "
            "sensor.position_noise and sensor.orientation_noise above 0 (docs/real-arm.md)"
        )
    try:
        return MeasuredTip.from_config(scenario.params)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
