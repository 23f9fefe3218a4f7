"""Scenario files for ``softarm simulate``: open loop (a pressure schedule) or closed loop (controller and trajectory).

```yaml
duration: 10.0                        # s, required
description: free text                # optional
overrides: {arm.viscosity: 150.0}     # any package parameter, validated like the config file
gains: controller_hardware.yaml       # optional: a gain set's parameter file (beside the scenario, else config/)
plant: {arm.youngs_modulus: 420e3}    # arm.* values of the simulated plant only (the controller
                                      # keeps the nominal model: robustness runs)
# open loop:
pressure:                             # piecewise-constant chamber pressures, Pa gauge
  - {t: 0.0, value: [30000, 30000, 30000]}
# or closed loop (both sections):
controller: {allocation: orientation_hold}   # controller.* values by short name ({} = defaults)
trajectory: {type: setpoints, points: [{z: 0.2, hold: 5.0}]}
# either way:
disturbance:                          # optional tip wrench pulses
  - {t: 5.0, duration: 0.5, force: [0, 0, 20], moment: [0, -1, 0], frame: body}
sensor: {dropouts: [[4.4, 4.5]]}      # optional: the emulated sensor takes no sample stamped in [t0, t1), s
faults: [{t: 4.0, kind: leak, chamber: 2, fraction: 0.2}]   # optional: plant faults (sim/faults.py)
hil: {emulator: true}                 # optional, closed loop: softarm bringup runs the regulator emulator (lag
                                      # and dead time from regulator.*) behind the regulator bridge (docs/hil.md)
```

Open and closed loop are mutually exclusive. Any key the package does not know is rejected with
its name; every error is a :class:`~softarm_ros.errors.ScenarioError` with a one-line message.
Precedence: package defaults < ``overrides`` < ``gains`` < ``controller:`` < ``--set``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..arm import ArmParameters
from ..config import (
    SPECS,
    Spec,
    check_value,
    load_parameters,
    load_yaml,
    parse_set,
    read_text,
    settings,
    validate,
)
from ..control import ControllerSettings, controller_defaults
from ..errors import ConfigError, ScenarioError
from ..model.params import SolverSettings
from ..paths import config_path
from ..trajectory import Trajectory, from_section
from .faults import FaultSchedule, parse_faults

__all__ = [
    "PLANT_PREFIX",
    "DisturbancePulse",
    "DisturbanceSchedule",
    "PressureSchedule",
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "scenario_from_text",
    "with_duration",
]

TOP_KEYS = (
    "duration",
    "description",
    "overrides",
    "plant",
    "pressure",
    "controller",
    "trajectory",
    "disturbance",
    "sensor",
    "gains",
    "faults",
    "hil",
)
_EPS = 1e-9  # s, time comparisons (schedules are evaluated at k dt)

# ``--set plant.arm.KEY=VALUE`` changes the simulated arm alone (the controller's nominal model stays).
PLANT_PREFIX = "plant."

# The fields of the file's own entries, as specs (the package parameters' rules: config.Spec, check_value).
TOP_FIELDS = {
    "duration": Spec("float", 0.0, None, lo_open=True, unit="s", doc="simulated time"),
    "description": Spec("str", doc="free text"),
}
PRESSURE_FIELDS = {
    "t": Spec("float", 0.0, None, unit="s", doc="from this time on"),
    "value": Spec("vec", None, None, unit="Pa", doc="[P1, P2, P3], gauge"),
}
PULSE_FIELDS = {
    "t": Spec("float", 0.0, None, unit="s", doc="start"),
    "duration": Spec("float", 0.0, None, lo_open=True, unit="s", doc="length"),
    "force": Spec("vec", None, None, unit="N", doc="tip force"),
    "moment": Spec("vec", None, None, unit="N m", doc="tip moment"),
    "frame": Spec("str", choices=("base", "body"), doc="the frame force and moment are given in"),
}


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _fields(
    item: Mapping[str, Any], specs: Mapping[str, Spec], where: str, required: Sequence[str] = (), sep: str = "."
) -> dict[str, Any]:
    """The entry's values checked against ``specs``: no unknown key, every required one, each value in its range."""
    for key in item:
        if key not in specs:
            raise ScenarioError(f"{where}: unknown key {key!r} (allowed: {', '.join(specs)})")
    for key in required:
        if key not in item:
            unit = specs[key].unit
            raise ScenarioError(f"{where}: missing '{key}'" + (f" ({unit})" if unit else ""))
    try:
        return {key: check_value(specs[key], value, f"{where}{sep}{key}") for key, value in item.items()}
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None


@dataclass(frozen=True)
class PressureSchedule:
    """Piecewise-constant chamber pressures: value[i] from times[i] on (zero before the first)."""

    times: tuple[float, ...]
    values: tuple[tuple[float, float, float], ...]

    def at(self, t: float) -> np.ndarray:
        """Return the pressures (Pa) in effect at t."""
        out = np.zeros(3)
        for ti, vi in zip(self.times, self.values):
            if t + _EPS >= ti:
                out = np.array(vi, dtype=float)
            else:
                break
        return out

    @property
    def max_value(self) -> float:
        """Largest pressure anywhere in the schedule (Pa)."""
        return max(max(v) for v in self.values)


@dataclass(frozen=True)
class DisturbancePulse:
    """A tip wrench (N, N m) in ``frame`` (base or body), active on [t, t + duration)."""

    t: float
    duration: float
    force: tuple[float, float, float]
    moment: tuple[float, float, float]
    frame: str

    def active(self, t: float) -> bool:
        """Whether the pulse acts at time t."""
        return self.t - _EPS <= t < self.t + self.duration - _EPS


@dataclass(frozen=True)
class DisturbanceSchedule:
    """The scenario's tip wrench pulses (overlapping pulses add; they must share a frame)."""

    pulses: tuple[DisturbancePulse, ...] = ()

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, str] | None:
        """Return (force, moment, frame) acting at t, or None."""
        active = [p for p in self.pulses if p.active(t)]
        if not active:
            return None
        force = np.sum([p.force for p in active], axis=0)
        moment = np.sum([p.moment for p in active], axis=0)
        return force, moment, active[0].frame


@dataclass
class Scenario:
    """A validated scenario: parameters, inputs and (closed loop) controller and trajectory sections."""

    duration: float
    params: dict[str, Any]  # nominal model, solver and controller parameters (validated, flat)
    plant_params: dict[str, Any]  # the simulated arm (params with the ``plant:`` values)
    pressure: PressureSchedule | None = None
    trajectory_section: dict[str, Any] | None = None
    disturbance: DisturbanceSchedule = field(default_factory=DisturbanceSchedule)
    sensor_dropouts: tuple[tuple[float, float], ...] = ()  # the sensor's dropouts [t0, t1), s
    faults: FaultSchedule = field(default_factory=FaultSchedule)  # the plant's faults (sim/faults.py)
    hil_emulator: bool = False  # softarm bringup runs the regulator emulator behind the bridge (docs/hil.md)
    path: Path | None = None
    description: str = ""
    text: str = ""

    @property
    def closed_loop(self) -> bool:
        """Whether the scenario runs the controller."""
        return self.trajectory_section is not None

    @property
    def dt(self) -> float:
        """The simulated arm's time step (``solver.dt`` of the plant), s."""
        return settings(SolverSettings, self.plant_params).dt

    @property
    def controller_settings(self) -> ControllerSettings:
        """The controller's settings (``controller.*``): its command range and its reset command."""
        return settings(ControllerSettings, self.params)

    @property
    def n_steps(self) -> int:
        """Number of solver steps: round(duration / solver.dt)."""
        return max(1, int(round(self.duration / self.dt)))

    def make_trajectory(self, home: np.ndarray) -> Trajectory:
        """Build the trajectory; ``home`` is the plant's initial tip position."""
        if self.trajectory_section is None:
            raise ScenarioError("open-loop scenario: there is no trajectory")
        base_dir = self.path.parent if self.path is not None else None
        return from_section(self.trajectory_section, home=home, base_dir=base_dir)


def _where(path: Path | None) -> str:
    return str(path) if path is not None else "scenario"


def _validated(values: Mapping[str, Any], base: Mapping[str, Any], where: str) -> dict[str, Any]:
    try:
        return validate(values, base=base, where=where)
    except ScenarioError:
        raise
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None


def _pressure(raw: Any, where: str, limits: ControllerSettings) -> PressureSchedule:
    if not isinstance(raw, list) or not raw:
        raise ScenarioError(f"{where}: pressure: expected a list of {{t: ..., value: [P1, P2, P3]}} entries")
    times: list[float] = []
    values: list[tuple[float, float, float]] = []
    for i, item in enumerate(raw):
        w = f"{where}: pressure[{i}]"
        if not isinstance(item, Mapping):
            raise ScenarioError(f"{w}: expected a mapping {{t: ..., value: [P1, P2, P3]}}")
        entry = _fields(item, PRESSURE_FIELDS, w, required=("t", "value"))
        t, v = entry["t"], entry["value"]
        if times and t <= times[-1]:
            raise ScenarioError(f"{w}.t = {t:g}: times must strictly increase")
        if min(v) < limits.p_min or max(v) > limits.p_max:
            raise ScenarioError(
                f"{w}.value = {v}: each pressure must be in [{limits.p_min:g}, {limits.p_max:g}] Pa "
                "(controller.p_min, controller.p_max; raise them in 'overrides' if intended)"
            )
        times.append(t)
        values.append((v[0], v[1], v[2]))
    return PressureSchedule(tuple(times), tuple(values))


def _disturbance(raw: Any, where: str) -> DisturbanceSchedule:
    if raw is None:
        return DisturbanceSchedule()
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}: disturbance: expected a list of pulses {{t, duration, force, moment, frame}}")
    pulses: list[DisturbancePulse] = []
    for i, item in enumerate(raw):
        w = f"{where}: disturbance[{i}]"
        if not isinstance(item, Mapping):
            raise ScenarioError(f"{w}: expected a mapping {{t, duration, force, moment, frame}}")
        frames = PULSE_FIELDS["frame"].choices
        if item.get("frame", "base") not in frames:  # before the generic check: its message names the two frames
            raise ScenarioError(f"{w}.frame = {item['frame']!r}: must be {' or '.join(frames)}")
        entry = {
            "force": [0.0, 0.0, 0.0],
            "moment": [0.0, 0.0, 0.0],
            "frame": "base",
            **_fields(item, PULSE_FIELDS, w, required=("t", "duration")),
        }
        f, m = entry["force"], entry["moment"]
        pulses.append(
            DisturbancePulse(entry["t"], entry["duration"], (f[0], f[1], f[2]), (m[0], m[1], m[2]), entry["frame"])
        )
    for i, a in enumerate(pulses):
        for j, b in enumerate(pulses[i + 1 :], start=i + 1):
            overlap = a.t < b.t + b.duration and b.t < a.t + a.duration
            if overlap and a.frame != b.frame:
                raise ScenarioError(f"{where}: disturbance[{i}] and [{j}] overlap in time with different frames")
    return DisturbanceSchedule(tuple(pulses))


SENSOR_KEYS = ("dropouts",)
DROPOUT = Spec("vec", 0.0, None, size=2, unit="s", doc="[t0, t1]: no sample stamped in [t0, t1)")


def _sensor(raw: Any, where: str) -> tuple[tuple[float, float], ...]:
    if raw is None:
        return ()
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"{where}: sensor: expected a mapping {{dropouts: [[t0, t1], ...]}}")
    for key in raw:
        if key not in SENSOR_KEYS:
            raise ScenarioError(
                f"{where}: sensor: unknown key {key!r} (allowed: {', '.join(SENSOR_KEYS)}; "
                "the sensor's parameters go in 'overrides' as sensor.*)"
            )
    items = raw.get("dropouts") or []
    if not isinstance(items, list):
        raise ScenarioError(f"{where}: sensor.dropouts: expected a list of [t0, t1] pairs, s")
    out: list[tuple[float, float]] = []
    for i, item in enumerate(items):
        w = f"{where}: sensor.dropouts[{i}]"
        try:
            t0, t1 = check_value(DROPOUT, item, w)
        except ConfigError as exc:
            raise ScenarioError(str(exc)) from None
        if not t1 > t0:
            raise ScenarioError(f"{w} = {item}: t1 must be later than t0")
        out.append((t0, t1))
    return tuple(out)


def gains_path(name: Any, path: Path | None, where: str) -> Path:
    """The file a scenario's ``gains: NAME`` names: beside the scenario, else the package's config/ (the gain sets
    shipped: controller_realtime.yaml, controller_hardware.yaml)."""
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError(
            f"{where}: gains = {name!r}: expected the name of a parameter file (e.g. controller_hardware.yaml)"
        )
    candidates = ([path.parent / name] if path is not None else []) + [config_path(name)]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ScenarioError(
        f"{where}: gains = {name!r}: no such file (looked in {', '.join(str(c.parent) for c in candidates)})"
    )


def _gains(name: Any, path: Path | None, params: dict[str, Any], where: str) -> dict[str, Any]:
    """Apply a gain set's parameter file (validated: a bad key or value names the file and the key)."""
    source = gains_path(name, path, where)
    try:
        return validate(load_parameters(source), base=params, where=str(source))
    except ConfigError as exc:
        raise ScenarioError(f"{where}: gains: {exc}") from None


HIL_FIELDS = {
    "emulator": Spec("bool", doc="softarm bringup runs the regulator emulator (regulator.* lag and dead time)"),
}


def _hil(raw: Any, where: str, closed: bool) -> bool:
    if raw is None:
        return False
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"{where}: hil: expected a mapping {{emulator: true}}")
    emulate = bool(_fields(raw, HIL_FIELDS, f"{where}: hil").get("emulator", False))
    if emulate and not closed:
        raise ScenarioError(
            f"{where}: hil.emulator: the regulator emulator sits behind the controller's bridge: a closed-loop "
            "scenario only (an open-loop one drives the plant's own regulator model, regulator.*)"
        )
    return emulate


def parse_scenario(doc: Any, path: Path | None = None, sets: Iterable[str] = (), text: str = "") -> Scenario:
    """Validate a parsed scenario document (and ``--set KEY=VALUE`` items) into a :class:`Scenario`.

    Parameters
    ----------
    doc:
        The parsed YAML document (the module docstring's format).
    path:
        The file it came from (in messages; the base of a trajectory's relative paths).
    sets:
        ``--set KEY=VALUE`` items, applied last; ``plant.arm.KEY=VALUE`` changes the simulated arm only.
    text:
        The file's text (kept for the recording's metadata).

    Returns
    -------
    The :class:`Scenario`; anything wrong is a one-line :class:`~softarm_ros.errors.ScenarioError`.
    """
    where = _where(path)
    if not isinstance(doc, Mapping):
        raise ScenarioError(
            f"{where}: expected a mapping with 'duration' and either 'pressure' (open loop) "
            "or 'controller' + 'trajectory' (closed loop)"
        )
    for key in doc:
        if key not in TOP_KEYS:
            raise ScenarioError(f"{where}: unknown key {key!r} (allowed: {', '.join(TOP_KEYS)})")
    top = _fields({k: doc[k] for k in TOP_FIELDS if k in doc}, TOP_FIELDS, where, required=("duration",), sep=": ")
    duration, description = top["duration"], top.get("description", "")

    open_loop = "pressure" in doc
    closed = [k for k in ("controller", "trajectory") if k in doc]
    if open_loop and closed:
        raise ScenarioError(
            f"{where}: 'pressure' (open loop) and '{closed[0]}' (closed loop) are mutually "
            "exclusive: give either a pressure schedule or a controller and a trajectory"
        )
    if not open_loop and not closed:
        raise ScenarioError(
            f"{where}: missing section: give 'pressure' (open loop) or 'controller' and 'trajectory' (closed loop)"
        )
    if closed and len(closed) < 2:
        missing = "trajectory" if closed[0] == "controller" else "controller"
        hint = " ('controller: {}' uses config/controller.yaml)" if missing == "controller" else ""
        raise ScenarioError(f"{where}: closed loop needs a '{missing}' section too{hint}")

    try:
        params = controller_defaults()
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None
    overrides = doc.get("overrides") or {}
    if not isinstance(overrides, Mapping):
        raise ScenarioError(f"{where}: overrides: expected a mapping of parameter: value")
    params = _validated(overrides, params, f"{where}: overrides")
    if "gains" in doc:
        params = _gains(doc["gains"], path, params, where)
    if closed:
        section = doc.get("controller") or {}
        if not isinstance(section, Mapping):
            raise ScenarioError(f"{where}: controller: expected a mapping of controller parameters (or {{}})")
        names = {k[len("controller.") :] for k in SPECS if k.startswith("controller.")}
        for key in section:
            if key not in names:
                raise ScenarioError(f"{where}: controller: unknown key {key!r} (allowed: {', '.join(sorted(names))})")
        params = _validated({f"controller.{k}": v for k, v in section.items()}, params, f"{where}: controller")
    set_items = [i for i in sets if not i.lstrip().startswith(PLANT_PREFIX)]
    plant_sets = [i.lstrip()[len(PLANT_PREFIX) :] for i in sets if i.lstrip().startswith(PLANT_PREFIX)]
    if set_items:
        try:
            parsed = dict(parse_set(i) for i in set_items)
        except ConfigError as exc:
            raise ScenarioError(str(exc)) from None
        params = _validated(parsed, params, "--set")
    try:
        limits = ControllerSettings.from_config(params)  # p_min < p_max checked
    except ConfigError as exc:
        raise ScenarioError(f"{where}: {exc}") from None

    plant = doc.get("plant") or {}
    if not isinstance(plant, Mapping):
        raise ScenarioError(f"{where}: plant: expected a mapping of arm.* parameters")
    if plant_sets:  # --set plant.arm.KEY=VALUE: the simulated arm only, after the file's plant section
        try:
            plant = {**plant, **dict(parse_set(i) for i in plant_sets)}
        except ConfigError as exc:
            raise ScenarioError(str(exc)) from None
    for key in plant:
        if not str(key).startswith("arm."):
            raise ScenarioError(
                f"{where}: plant: {key!r} is not an arm.* parameter (the plant section only "
                "changes the simulated arm, not the solver or the controller)"
            )
    plant_params = _validated(plant, params, f"{where}: plant")
    dt = settings(SolverSettings, plant_params).dt
    if dt > duration:
        raise ScenarioError(
            f"{where}: solver.dt = {dt:g} s is longer than duration = {duration:g} s: the run "
            "would be one step past its end (shorten solver.dt or lengthen the run)"
        )

    pressure = _pressure(doc["pressure"], where, limits) if open_loop else None
    traj = None
    if closed:
        if not isinstance(doc["trajectory"], Mapping):
            raise ScenarioError(
                f"{where}: trajectory: expected a mapping with a 'type' (setpoints, double_sine, waypoints)"
            )
        if not isinstance(doc["trajectory"].get("type"), str):
            raise ScenarioError(
                f"{where}: trajectory.type = {doc['trajectory'].get('type')!r}: must be the name of "
                "a trajectory type (setpoints, double_sine, waypoints)"
            )
        traj = dict(doc["trajectory"])
    scenario = Scenario(
        duration=duration,
        params=params,
        plant_params=plant_params,
        pressure=pressure,
        trajectory_section=traj,
        disturbance=_disturbance(doc.get("disturbance"), where),
        sensor_dropouts=_sensor(doc.get("sensor"), where),
        faults=parse_faults(doc.get("faults"), where, duration),
        hil_emulator=_hil(doc.get("hil"), where, bool(closed)),
        path=path,
        description=description,
        text=text,
    )
    if closed:
        # validate the trajectory now (a nominal home), so a bad section fails before any simulation
        try:
            scenario.make_trajectory(np.array([0.0, 0.0, settings(ArmParameters, params).length]))
        except ScenarioError as exc:
            raise ScenarioError(f"{where}: {exc}") from None
        except (TypeError, ValueError, KeyError, IndexError, AttributeError) as exc:  # a value of the wrong kind
            raise ScenarioError(
                f"{where}: trajectory: malformed section ({type(exc).__name__}: {_one_line(str(exc))})"
            ) from None
    return scenario


def with_duration(scenario: Scenario, duration: float | None) -> Scenario:
    """The scenario with its duration replaced (``--duration S``); ``None`` keeps it."""
    if duration is None:
        return scenario
    try:
        d = check_value(TOP_FIELDS["duration"], duration, "--duration")
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None
    return dataclasses.replace(scenario, duration=d)


def load_scenario(path: str | Path, sets: Sequence[str] = ()) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    path:
        The scenario file (YAML, the module docstring's format).
    sets:
        ``--set KEY=VALUE`` items, applied last (:func:`parse_scenario`).

    Returns
    -------
    The :class:`Scenario`; an unreadable or invalid file is a one-line :class:`~softarm_ros.errors.ScenarioError`.
    """
    path = Path(path)
    try:
        text = read_text(path, "scenario file")
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None
    return scenario_from_text(text, path, sets)


def scenario_from_text(text: str, path: str | Path | None = None, sets: Sequence[str] = ()) -> Scenario:
    """Parse and validate a scenario's text (a file's, or one a recording or a sweep task holds) as
    :func:`load_scenario` does.

    Parameters
    ----------
    text:
        The scenario (YAML, the module docstring's format).
    path:
        Where it comes from: the errors name it, and a trajectory's relative file is found beside it.
    sets:
        ``--set KEY=VALUE`` items, applied last (:func:`parse_scenario`).

    Returns
    -------
    The :class:`Scenario`; invalid text is a one-line :class:`~softarm_ros.errors.ScenarioError`.
    """
    path = Path(path) if path is not None else None
    where = _where(path)
    try:
        doc = load_yaml(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{where}: not valid YAML ({_one_line(str(exc))})") from None
    except RecursionError:
        raise ScenarioError(f"{where}: not valid YAML (nested too deeply)") from None
    if doc is None:
        raise ScenarioError(f"{where}: empty scenario file")
    return parse_scenario(doc, path=path, sets=sets, text=text)
