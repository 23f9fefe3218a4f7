"""Every node's ROS parameters for a scenario: what ``softarm bringup`` writes to its params file and the launch
file passes to its nodes (no ROS import).

In realtime mode the controller runs the realtime gain set (``config/controller_realtime.yaml``) unless the scenario
sets its own gains, and the simulator is told the loop delay those gains tolerate (docs/graph.md). A scenario with
``hil: {emulator: true}`` (or bringup's ``--emulate-regulators``) runs the emulated chain: the regulator emulator
(:func:`regulator_emulation`: its lag and dead time from ``regulator.*``) behind the regulator bridge, the plant on
the measured pressures (docs/hil.md, "The emulated chain in bringup").
"""

from __future__ import annotations

import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..config import config_path, load_parameters, package_defaults, settings, validate_value
from ..control import ControllerSettings
from ..control.loopcheck import tolerated_delay
from ..errors import SoftarmError
from ..sim.regulator import RegulatorSettings
from ..sim.scenario import Scenario, gains_path, load_scenario

__all__ = [
    "GAIN_KEYS",
    "LOOP_PRIORITY",
    "RECORD_PRIORITY",
    "RegulatorEmulation",
    "node_parameters",
    "realtime_gains",
    "regulator_emulation",
    "with_loop_priority",
    "write_params_file",
]

# SCHED_FIFO priority of the recorder under ``--record``, below the loop's: the recorder is a sink (a reader queue of
# 5000 messages per topic, written in batches) and may lag and catch up, but at the loop's priority it takes the CPU
# from the 1 kHz loop on two cores (docs/benchmarks.md, "Recorder priority"). At normal scheduling on a loaded
# machine it is starved instead, and the publishers' history (keep_last 10) then drops what it has not fetched.
# So: between the two; in realtime mode only with the loop above it (a realtime loop at normal scheduling gets a
# recorder at normal scheduling); lockstep and fast mode do not wait on the wall clock, so there the recorder may
# take the CPU first and nothing is lost.
RECORD_PRIORITY = 10
LOOP_PRIORITY = 20  # realtime mode: the simulator and the controller (README, Speed)


def _nested(flat: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = list(value) if isinstance(value, (list, tuple)) else value
    return out


GAIN_KEYS = (
    "controller.c1",
    "controller.c2",
    "controller.c3",
    "controller.k1",
    "controller.k2",
    "controller.phi",
    "controller.saturation",
    "controller.max_loop_delay",
)


def realtime_gains() -> dict[str, Any]:
    """Return the realtime gain set (``config/controller_realtime.yaml``; its comments give the argument)."""
    path = config_path("controller_realtime.yaml")
    return {k: validate_value(k, v, str(path)) for k, v in load_parameters(path).items()}


def _own_gains(path: Path, sets: Sequence[str]) -> set[str]:
    """The controller keys a scenario file (its controller section and overrides) or a --set gives itself."""
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError, UnicodeDecodeError):
        doc = {}
    own: set[str] = set()
    if isinstance(doc, Mapping):
        if doc.get("gains"):  # the scenario's own gain set (gains: FILE) is its choice, whole
            own |= {
                k for k in load_parameters(gains_path(doc["gains"], path, str(path))) if k.startswith("controller.")
            }
        if isinstance(doc.get("controller"), Mapping):
            own |= {f"controller.{k}" for k in doc["controller"]}
        if isinstance(doc.get("overrides"), Mapping):
            own |= {str(k) for k in doc["overrides"] if str(k).startswith("controller.")}
    own |= {s.split("=", 1)[0].strip() for s in sets if s.strip().startswith("controller.")}
    return own


def node_parameters(
    scenario_path: str | Path,
    duration: float | None = None,
    mode: str = "realtime",
    rate_factor: float = 1.0,
    sets: Sequence[str] = (),
    gains: str = "auto",
    emulator_link: str | Path | None = None,
    emulate: bool = False,
    twin: bool = False,
) -> dict[str, dict[str, Any]]:
    """Return every node's flat ROS parameters for a scenario (the params file bringup writes).

    ``gains`` (see ``--gains``): in realtime mode ('auto') the realtime gain set replaces the paper's, key by key,
    where the scenario and ``sets`` do not give their own. The simulator gets ``simulator.max_loop_delay``, the
    delay the controller's gains tolerate (:func:`softarm_ros.control.loopcheck.tolerated_delay`).

    Parameters
    ----------
    scenario_path:
        A closed-loop scenario file.
    duration:
        Sim time to run (s); None: the scenario's.
    mode:
        ``realtime``, ``lockstep`` or ``fast`` (``simulator.mode``).
    rate_factor:
        Sim seconds per wall second in realtime mode.
    sets:
        ``--set KEY=VALUE`` items, as ``softarm simulate`` takes them.
    gains:
        ``auto``, ``realtime`` or ``paper``.
    emulator_link:
        The emulated chain (``hil.emulator``, or ``emulate``): the port of the regulator emulator the caller runs
        (bringup's private link), the bridge's ``bridge.port``; None: the ``bridge.port`` given (the launch file's
        ``bridge_port:=``, an emulator started by hand).
    emulate:
        Run the emulated chain whatever the scenario says (bringup's ``--emulate-regulators``).

    Returns
    -------
    ``{node name: {parameter: value}}`` for the simulator, the controller, the trajectory and (when the scenario
    sets a ``bridge.*`` parameter, or runs the emulated chain) the regulator bridge.
    """
    path = Path(scenario_path).resolve()
    sc = load_scenario(path, sets=sets)
    emulated = _emulated(sc, path, mode, emulate)
    if not sc.closed_loop:
        raise SoftarmError(
            f"{scenario_path}: bringup runs closed-loop scenarios (controller + trajectory); "
            "use 'softarm simulate' for an open-loop one"
        )
    run_for = sc.duration if duration is None else float(duration)
    if not run_for > 0:
        raise SoftarmError(f"--duration {duration!r}: must be > 0 (s)")
    validate_value("simulator.rate_factor", rate_factor, "--rate-factor")
    plant = {k: v for k, v in sc.plant_params.items() if k.startswith(("arm.", "solver."))}
    nominal = {k: v for k, v in sc.params.items() if k.startswith(("arm.", "controller.", "workspace."))}
    if gains == "realtime" or (gains == "auto" and mode == "realtime"):
        given = _own_gains(path, sets)
        nominal.update({k: v for k, v in realtime_gains().items() if k not in given})
    tolerated = tolerated_delay(settings(ControllerSettings, nominal), dt=sc.dt)
    # The one-process runner starts from the controller's reset command, clip(0, p_min, p_max) per chamber.
    limits = sc.controller_settings
    p0 = limits.reset_pressure
    # presence-aware: a scenario that sets no initial pressure starts at the reset command, not the default
    initial = list(sc.params.get("simulator.initial_pressure", [p0, p0, p0]))

    def own(prefix: str) -> dict[str, Any]:  # node parameters a scenario sets in 'overrides'
        return {k: v for k, v in sc.params.items() if k.startswith(prefix)}

    out = {
        "simulator": {
            **plant,
            **{k: v for k, v in sc.plant_params.items() if k.startswith(("regulator.", "sensor."))},
            **own("simulator."),
            "simulator.mode": mode,
            "simulator.rate_factor": float(rate_factor),
            "simulator.duration": run_for,
            "simulator.scenario": str(path),
            "simulator.initial_pressure": initial,
            "simulator.max_pressure": limits.p_max,
            "simulator.max_loop_delay": float(min(tolerated, 10.0)),
        },
        "controller": {
            **nominal,
            # its models of the capture system and the regulators, and the tip estimator (measured feedback,
            # force_source: setpoint): the scenario's nominal values, as the one-process loop gives them
            **{k: v for k, v in sc.params.items() if k.startswith(("estimator.", "sensor.", "regulator."))},
            "solver.dt": sc.dt,  # the states' grid: its loop check counts a period per step (not per default 1 ms)
            **own("controller_node."),
            "controller_node.sync": "exact" if mode == "lockstep" else "latest",
        },
        "trajectory": {
            **plant,
            **{k: v for k, v in sc.params.items() if k.startswith("workspace.")},
            **own("trajectory_node."),
            "use_sim_time": True,  # (its fallback timer then waits for /clock instead of stamping wall time)
            "simulator.initial_pressure": initial,
            "trajectory_node.scenario": str(path),
        },
    }
    if settings(ControllerSettings, nominal).feedback == "measured":
        # the poses are stamped on the simulator's clock (the time they were true): the controller's updates too
        out["controller"]["use_sim_time"] = True
    if twin or bool(sc.params.get("twin.enabled", False)):
        if float(sc.params.get("sensor.rate", 0.0)) <= 0.0:
            raise SoftarmError(
                f"{scenario_path}: the twin (--twin, twin.enabled) needs the capture's poses: set sensor.rate "
                "(the simulator's emulated motion capture; docs/model.md, 'The twin')"
            )
        out["twin"] = {
            **{
                k: v
                for k, v in sc.params.items()
                if k.startswith(("arm.", "estimator.", "sensor.", "regulator.", "twin."))
            },
            "solver.dt": sc.dt,
            "use_sim_time": True,  # the poses are stamped on the simulator's clock; the pressures timed by it too
        }
    # A scenario (or --set) that sets any bridge.* parameter runs the regulator bridge in the graph, configured and
    # activated (bridge.autostart: inactive to start it inactive), the plant on its measured pressures (docs/hil.md)
    bridge = own("bridge.")
    if emulated:
        bridge = _emulated_bridge(bridge, path, emulator_link)
    if bridge:
        out["regulator_bridge"] = {**bridge, "bridge.autostart": bridge.get("bridge.autostart", "active")}
        out["simulator"].setdefault("simulator.input", "pressure_measured")
    if emulated:
        # The controller's model of the chain it drives: the regulators' dead time and the bridge's sample and hold
        # at bridge.rate (half a period on average), as `softarm calibrate --regulator` finds it on commanded against
        # measured pressures (docs/hil.md, "The emulated chain in bringup")
        rate = float(out["regulator_bridge"].get("bridge.rate", package_defaults()["bridge.rate"]))
        dead = float(sc.params.get("regulator.dead_time", package_defaults()["regulator.dead_time"]))
        out["controller"]["regulator.dead_time"] = dead + 0.5 / rate
    # A controller on measured feedback updates at its own rate, not once a state: its commands are that far apart
    # by design, not counted late by the simulator's loop check (simulator.command_period)
    if settings(ControllerSettings, nominal).feedback == "measured":
        out["simulator"].setdefault("simulator.command_period", 1.0 / settings(ControllerSettings, nominal).rate)
    # On the measured pressures the simulator's clock waits until the bridge applies a command, and the controller
    # answers S_0 once (a republished state gets no second answer): that first command must not go out before the
    # bridge's subscription is matched, else neither waits for the other's next message (docs/hil.md)
    # only the run's own source is obeyed on the simulator's input: another publisher there is rejected and named
    measured = out["simulator"].get("simulator.input") == "pressure_measured"
    out["simulator"].setdefault("simulator.command_sources", BRIDGE_NODE if measured else "controller")
    # the run's identity: the controller says it in its /diagnostics, the simulator takes only its process's commands
    run_id = secrets.token_hex(6)
    out["simulator"].setdefault("simulator.run_id", run_id)
    out["controller"].setdefault("controller_node.run_id", run_id)
    if out["simulator"].get("simulator.input") == "pressure_measured":
        ctl = out["controller"]
        ctl["controller_node.wait_for_subscriber"] = with_subscriber(
            str(ctl.get("controller_node.wait_for_subscriber", "")), BRIDGE_NODE
        )
    return out


BRIDGE_NODE = "regulator_bridge"  # the regulator bridge's node name (softarm_ros/nodes/regulator_bridge.py)

# The emulated chain's bridge timeouts unless the scenario sets its own: the emulator is a Python process on a
# shared machine and may be off-CPU for longer than a real board takes to answer (docs/hil.md, test_hil_loop.py)
EMULATED_BRIDGE = {"bridge.reply_timeout": 0.25, "bridge.watchdog_timeout": 0.5}


@dataclass(frozen=True)
class RegulatorEmulation:
    """The regulator emulator of the emulated chain: ``softarm regulator-emulator``'s options from ``regulator.*``.

    ``tau`` (``--tau``, s) and ``dead_time`` (``--dead-time``, s) are the scenario's ``regulator.time_constant`` and
    ``regulator.dead_time``; ``resolution`` (``--resolution``, Pa: the emulator quantises the set-point) its
    ``regulator.resolution``. ``regulator.noise`` is not passed on: the plant steps on the measured pressures, so
    the emulator's sensor noise would reach the rod as pressure (docs/hil.md).
    """

    tau: float
    dead_time: float
    resolution: float

    def arguments(self) -> list[str]:
        """Return the emulator's command-line options for this lag, dead time and resolution."""
        return ["--tau", repr(self.tau), "--dead-time", repr(self.dead_time), "--resolution", repr(self.resolution)]


def _emulated(sc: Scenario, path: Path, mode: str, emulate: bool) -> bool:
    """Whether the scenario runs the emulated chain; it needs realtime mode (the emulator lives on the wall clock)."""
    if not (sc.hil_emulator or emulate):
        return False
    if mode != "realtime":
        raise SoftarmError(
            f"{path}: the regulator emulator (hil.emulator) runs on the wall clock: the emulated chain needs "
            f"--mode realtime, not {mode}"
        )
    return True


def _emulated_bridge(bridge: Mapping[str, Any], path: Path, link: str | Path | None) -> dict[str, Any]:
    """The bridge's parameters in the emulated chain: on the emulator's port, the line protocol."""
    out = {**EMULATED_BRIDGE, **bridge}
    transport = out.get("bridge.transport", "serial")
    if transport != "serial":
        raise SoftarmError(
            f"{path}: hil.emulator emulates regulators on the line protocol: bridge.transport must be serial, "
            f"not {transport}"
        )
    if link is not None:
        if "bridge.port" in bridge:
            raise SoftarmError(
                f"{path}: hil.emulator runs its own regulator emulator on a private port: leave bridge.port "
                f"unset (it is {bridge['bridge.port']!r}), or drop hil.emulator to use that port"
            )
        out["bridge.port"] = str(link)
    elif "bridge.port" not in bridge:
        raise SoftarmError(
            f"{path}: hil.emulator: softarm bringup starts the regulator emulator; elsewhere start "
            "'softarm regulator-emulator --link PATH' yourself and set bridge.port=PATH (docs/hil.md)"
        )
    return out


def regulator_emulation(
    scenario_path: str | Path, sets: Sequence[str] = (), emulate: bool = False
) -> RegulatorEmulation | None:
    """Return the regulator emulator a scenario's emulated chain runs, or None when it runs none.

    Parameters
    ----------
    scenario_path:
        A scenario file.
    sets:
        ``--set KEY=VALUE`` items (``regulator.*`` among them change the emulator).
    emulate:
        Whether the emulated chain runs whatever the scenario says (bringup's ``--emulate-regulators``).

    Returns
    -------
    The emulator's lag, dead time and resolution (:class:`RegulatorEmulation`), or None without ``hil.emulator``.
    """
    sc = load_scenario(Path(scenario_path), sets=sets)
    if not (sc.hil_emulator or emulate):
        return None
    r = settings(RegulatorSettings, sc.plant_params)
    return RegulatorEmulation(r.time_constant, r.dead_time, r.resolution)


def with_subscriber(names: str, name: str) -> str:
    """Return a ``*.wait_for_subscriber`` value (comma-separated node names) with ``name`` added."""
    have = [n.strip() for n in names.split(",") if n.strip()]
    return ",".join(have if name in have else [*have, name])


def write_params_file(params: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    """Write ROS 2 parameter YAML with one section per node."""
    doc = {f"/{node}": {"ros__parameters": _nested(values)} for node, values in params.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=True), encoding="utf-8")
    return path


def with_loop_priority(params: dict[str, dict[str, Any]], mode: str, priority: int) -> dict[str, dict[str, Any]]:
    """In realtime mode, run the simulator and the controller at SCHED_FIFO ``priority`` (0: leave them); a
    ``--set`` of either parameter wins (``trajectory_node.priority`` is the trajectory's, left at normal scheduling:
    at the loop's it did not help on a loaded 2-core machine, measured). Lockstep and fast mode do not wait on the
    wall clock: left alone."""
    if mode == "realtime" and priority:
        params["simulator"].setdefault("simulator.priority", int(priority))
        params["controller"].setdefault("controller_node.priority", int(priority))
        if "regulator_bridge" in params:  # the bridge beside the loop: at its priority, or its DDS threads starve
            params["regulator_bridge"].setdefault("bridge.priority", int(priority))
    return params
