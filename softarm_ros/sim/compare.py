"""Re-simulate a recording: feed its recorded inputs through the model and compare the tip trajectories.

What is read (by the contract's topic names): the recorded tip poses (their stamps are the time grid),
the pressure input (``pressure_cmd``, or ``pressure_measured`` when recorded and chosen), the
disturbance wrench, and the arm parameters and initial pressure from the recording's metadata:

- ``softarm_plant`` (written by ``softarm simulate --out``): the plant's ``arm.*``/``solver.*`` values
  and the pressure of the initial static state;
- ``parameters:/simulator`` (written by the recorder for a ROS graph run): the simulator node's
  ``arm.*``, ``solver.*`` and ``simulator.initial_pressure``;
- else the scenario text stored in ``softarm_run`` / ``softarm`` (``plant:``/``overrides:`` applied),
- else the package defaults (``--config``); ``--set`` items always apply last.

Time semantics are the lockstep loop's (docs/architecture.md "Lockstep semantics"): S_0 = ``arm.reset`` at
the first pose stamp t_0; a command answering state S_k (the latest tip pose *published* before it,
by DDS source time, or for a one-process recording the same stamp) is held over t_k -> t_{k+1}; the
step to t_{k+1} gets the disturbance recorded for t_{k+1} (the wrench S_{k+1} was solved with). An
open-loop one-process recording stores at t_k the pressure S_k was solved with, so there the step to
t_{k+1} gets the pressure recorded for t_{k+1}. The model steps on t_0 + j dt (``solver.dt``) and is
compared with the recording at the recorded stamps (linear interpolation between steps when the
recording is not on the solver grid).
"""

from __future__ import annotations

import bisect
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .. import config, contract
from ..bag import BagReader
from ..bag.chunks import ReadLimits
from ..errors import CompareError, ConfigError, ScenarioError, SolverError
from ..figures import pyplot, save_figure
from ..messages import builders as msgs
from ..model import CosseratArm, Wrench
from ..model.params import SolverSettings
from .recording import ONE_PROCESS_SOURCE
from .scenario import scenario_from_text

__all__ = [
    "INPUTS",
    "CompareInputs",
    "CompareResult",
    "WallEstimate",
    "check_wall",
    "compare",
    "duration_text",
    "estimate",
    "load_inputs",
    "plot_comparison",
    "resimulate",
    "step_cost",
]

INPUTS = ("auto", "pressure_cmd", "pressure_measured")
PLANT_METADATA = "softarm_plant"  # written by sim.recording.McapSink
_TOL_NS = 1_000  # stamps within 1e-6 s count as the same instant (rounding of k dt to ns)
_PLANT_PREFIXES = ("arm.", "solver.")


@dataclass
class CompareInputs:
    """What a recording gives the re-simulation (times in integer ns of the recording's clock)."""

    path: Path
    pose_t: np.ndarray  # (n,) int64 stamps of the recorded tip poses, increasing
    pose_r: np.ndarray  # (n, 3) recorded tip positions, m
    input_topic: str
    input_t: np.ndarray  # (m,) int64: the state time each input belongs to
    input_p: np.ndarray  # (m, 3) Pa
    implicit_input: bool  # True: the input at t is the pressure the state at t was solved with (open loop)
    dist_t: np.ndarray  # (d,) int64
    dist: list[tuple[tuple[float, float, float], tuple[float, float, float], str] | None]
    params: dict[str, Any]
    param_source: str
    initial_pressure: list[float]
    initial_source: str
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # e.g. damaged chunks skipped (the CLI prints them)


@dataclass
class CompareResult:
    """Recorded against re-simulated tip positions at the recorded stamps."""

    inputs: CompareInputs
    t: np.ndarray  # (n,) s from the first pose
    recorded: np.ndarray  # (n, 3) m
    simulated: np.ndarray  # (n, 3) m
    steps: int
    wall_time: float = 0.0

    @property
    def error(self) -> np.ndarray:
        """Return simulated - recorded, (n, 3) m."""
        return self.simulated - self.recorded

    def summary(self) -> dict[str, Any]:
        """Return the numbers of the report (m): RMS and max of the position error, per axis and as a norm."""
        e = self.error
        norm = np.linalg.norm(e, axis=1)
        per_axis = {
            ax: {"rms": float(np.sqrt(np.mean(e[:, j] ** 2))), "max": float(np.max(np.abs(e[:, j])))}
            for j, ax in enumerate("xyz")
        }
        i = int(np.argmax(norm))
        inp = self.inputs
        return {
            "file": str(inp.path),
            "poses": int(len(self.t)),
            "start_s": float(inp.pose_t[0] / 1e9),
            "duration_s": float(self.t[-1]),
            "steps": self.steps,
            "dt": config.settings(SolverSettings, inp.params).dt,
            "input_topic": inp.input_topic,
            "input_semantics": "pressure of the state at t" if inp.implicit_input else "held from the state it answers",
            "inputs": int(len(inp.input_t)),
            "disturbances": int(len(inp.dist_t)),
            "parameters": inp.param_source,
            "initial_pressure": inp.initial_pressure,
            "initial_pressure_source": inp.initial_source,
            "rms_m": float(np.sqrt(np.mean(norm**2))),
            "max_m": float(norm[i]),
            "max_at_s": float(self.t[i]),
            "axes": per_axis,
            "recorded_range_m": float(np.max(np.ptp(self.recorded, axis=0))),
            "notes": list(inp.notes),
            "wall_time_s": self.wall_time,
        }

    def format(self) -> str:
        """Return the report as text."""
        s = self.summary()
        lines = [
            f"{s['file']}: {s['poses']} tip poses over {s['duration_s']:.6g} s, re-simulated in {s['steps']} steps "
            f"of {s['dt']:g} s ({s['wall_time_s']:.1f} s wall)",
            f"  input       {s['input_topic']} ({s['inputs']} messages, {s['input_semantics']}); "
            f"disturbance: {s['disturbances']} messages",
            f"  parameters  {s['parameters']}",
            f"  initial     {', '.join(f'{p:.6g}' for p in s['initial_pressure'])} Pa ({s['initial_pressure_source']})",
            "  tip position error, simulated - recorded (m):",
            f"    {'':4}{'rms':>12}{'max':>12}",
        ]
        for ax in "xyz":
            lines.append(f"    {ax:4}{s['axes'][ax]['rms']:12.3e}{s['axes'][ax]['max']:12.3e}")
        lines.append(f"    {'|r|':4}{s['rms_m']:12.3e}{s['max_m']:12.3e}   (max at t = {s['max_at_s']:.6g} s)")
        lines += [f"  note: {n}" for n in s["notes"]]
        return "\n".join(lines)

    def to_json(self) -> str:
        """Return the summary as JSON."""
        return json.dumps(self.summary(), indent=2)


# ------------------------------------------------------------------ reading the recording
def _yaml(text: str) -> Any:
    """A value McapSink wrote into the metadata (the flat plant values, the initial pressure), or None if unreadable:
    no parameter file (a node's recorded parameters go through ``config.parse_parameters``)."""
    try:
        return config.load_yaml(text)
    except (yaml.YAMLError, RecursionError):
        return None


def _plant_from_metadata(meta: list[tuple[str, dict[str, str]]]) -> tuple[dict[str, Any], list[float] | None, str]:
    """Return (arm/solver values, initial pressure or None, source) from the recording's metadata."""
    by_name = {name: values for name, values in meta}  # the last record of each name wins
    plant = by_name.get(PLANT_METADATA)
    if plant:
        values = _yaml(plant.get("parameters", "")) or {}
        initial = _yaml(plant.get("initial_pressure", ""))
        return dict(values), (list(initial) if isinstance(initial, list) else None), f"metadata {PLANT_METADATA}"
    for name, values in by_name.items():
        if not name.startswith("parameters:") or not name.rstrip("/").endswith("/simulator"):
            continue
        node = name.split(":", 1)[1]  # the recorder's record of a node's parameters: a parameter file's text
        try:
            params = config.parse_parameters(values.get("parameters", ""), f"metadata {name}", node)
        except ConfigError:
            continue
        plant_values = {k: v for k, v in params.items() if k.startswith(_PLANT_PREFIXES) and k in config.SPECS}
        initial = params.get("simulator.initial_pressure")  # presence-aware: absent, the run's start is unknown
        if plant_values:
            return plant_values, (list(initial) if isinstance(initial, list) else None), f"metadata {name}"
    for name in ("softarm_run", "softarm"):
        text = (by_name.get(name) or {}).get("scenario", "")
        if not text or text.startswith("<unreadable"):
            continue
        try:
            sc = scenario_from_text(text)
        except ScenarioError:
            continue
        values = {k: v for k, v in sc.plant_params.items() if k.startswith(_PLANT_PREFIXES)}
        if sc.closed_loop:  # the runner starts from the controller's reset command (bringup does the same)
            # presence-aware: a scenario that sets no initial pressure starts at the reset command, not the default
            initial = sc.params.get("simulator.initial_pressure", [sc.controller_settings.reset_pressure] * 3)
        else:
            initial = list(map(float, sc.pressure.at(0.0))) if sc.pressure is not None else None
        return (
            values,
            initial,
            (f"scenario text in metadata {name} (plant: and overrides: applied; --set of the run unknown)"),
        )
    return {}, None, ""


def _assign_to_states(pose_pub: np.ndarray, pose_t: np.ndarray, msg_pub: np.ndarray) -> np.ndarray:
    """Return, for each message, the stamp of the latest tip pose published at or before it (else t_0)."""
    order = np.argsort(pose_pub, kind="stable")
    pub_sorted = pose_pub[order]
    t_sorted = pose_t[order]
    # the latest *state* published by then: a republished older state must not move time back
    t_running = np.maximum.accumulate(t_sorted)
    idx = np.searchsorted(pub_sorted, msg_pub, side="right") - 1
    return np.where(idx >= 0, t_running[np.clip(idx, 0, None)], pose_t[0]).astype(np.int64)


def _read_limits(sets: Sequence[str], config_file: str | Path | None) -> ReadLimits:
    """The reader's bounds (``bag.*``): the package's, under ``--config`` and the ``--set bag.*`` items."""
    try:
        given = config.load_file(config_file) if config_file else {}
        bag_sets = [item for item in sets if item.partition("=")[0].strip().startswith("bag.")]
        return config.settings(ReadLimits, config.apply_sets(given, bag_sets))
    except ConfigError as exc:
        raise CompareError(str(exc)) from None


def load_inputs(
    path: str | Path, input_topic: str = "auto", sets: Sequence[str] = (), config_file: str | Path | None = None
) -> CompareInputs:
    """Read what the re-simulation needs from a recording (raises :class:`CompareError` if it is missing)."""
    path = Path(path)
    if input_topic not in INPUTS:
        raise CompareError(f"--input {input_topic!r}: must be one of {', '.join(INPUTS)}")
    names = {k: contract.topic(k).name for k in ("tip_pose", "pressure_cmd", "pressure_measured", "disturbance")}
    notes: list[str] = []
    with BagReader(path, _read_limits(sets, config_file)) as reader:
        reader.check_types({n: contract.topic(k).type for k, n in names.items()})  # else a KeyError below
        topics = reader.topics
        have = {k for k, n in names.items() if topics.get(n) is not None and topics[n].count > 0}
        if "tip_pose" not in have:
            raise CompareError(f"{path}: no {names['tip_pose']} messages (the recorded tip trajectory to compare)")
        if input_topic == "auto":
            key = "pressure_measured" if "pressure_measured" in have else "pressure_cmd"
        else:
            key = input_topic
        if key not in have:
            wanted = names[key] if input_topic != "auto" else f"{names['pressure_cmd']} or {names['pressure_measured']}"
            raise CompareError(f"{path}: no {wanted} messages (the pressure input to feed through the model)")
        damage = reader.damage_report()
        if damage:
            notes.append(damage)
        meta = list(reader.metadata)
        run_meta = reader.metadata_dict("softarm_run") or reader.metadata_dict("softarm")
        trust = reader.metadata_dict("softarm_trust")
        poses: dict[int, tuple[int, list[float]]] = {}  # stamp -> (first publish time, position)
        conflicting = 0  # tip poses of a stamp already recorded at another position (a second graph's)
        pose_pub_all: list[int] = []
        pose_t_all: list[int] = []
        inputs: list[tuple[int, list[float]]] = []
        dists: dict[int, Any] = {}
        frames = contract.frames()
        try:
            for m, data in reader.decoded(topics=[names["tip_pose"], names[key], names["disturbance"]]):
                if m.topic == names["tip_pose"]:
                    t = msgs.stamp_ns(data)
                    p = data["pose"]["position"]
                    r = [float(p["x"]), float(p["y"]), float(p["z"])]
                    first = poses.setdefault(t, (m.publish_time, r))
                    if first[1] != r:
                        conflicting += 1
                    pose_pub_all.append(m.publish_time)
                    pose_t_all.append(t)
                elif m.topic == names[key]:
                    inputs.append((m.publish_time, msgs.pressures(data)))
                else:
                    w = data["wrench"]
                    f = (float(w["force"]["x"]), float(w["force"]["y"]), float(w["force"]["z"]))
                    mo = (float(w["torque"]["x"]), float(w["torque"]["y"]), float(w["torque"]["z"]))
                    frame = "body" if data["header"]["frame_id"] == frames["tip"] else "base"
                    # a zero wrench is no wrench (the runner and the simulator node pass None)
                    dists[msgs.stamp_ns(data)] = None if not any(f) and not any(mo) else (f, mo, frame)
        except (KeyError, ValueError, TypeError) as exc:
            raise CompareError(f"{path}: a recorded message is not what the contract says ({exc})") from None
    warnings = [damage] if damage else []
    warnings += trust_warnings(np.array(pose_t_all, dtype=np.int64), conflicting, trust, names["tip_pose"])
    pose_t = np.array(sorted(poses), dtype=np.int64)
    pose_r = np.array([poses[t][1] for t in pose_t], dtype=float)
    input_t = _assign_to_states(
        np.array(pose_pub_all, dtype=np.int64),
        np.array(pose_t_all, dtype=np.int64),
        np.array([pub for pub, _ in inputs], dtype=np.int64),
    )
    order = np.argsort(input_t, kind="stable")
    input_t = input_t[order]
    input_p = np.array([inputs[i][1] for i in order], dtype=float)
    if not np.all(np.isfinite(input_p)):
        raise CompareError(f"{path}: {names[key]} holds non-finite pressures")
    dist_t = np.array(sorted(dists), dtype=np.int64)
    dist = [dists[t] for t in dist_t]
    if "disturbance" not in have:
        notes.append(f"no {names['disturbance']} recorded: re-simulated without a tip disturbance")
    # the input at t is the pressure S_k was solved with: an open loop's schedule, or (one process) the emulated
    # regulators' measurement (sim/runner.py: measured_pressure of the state at t_k); a bridge's measured pressures
    # and every command are held from the state they answer
    implicit = (run_meta.get("mode") == "open_loop" and key == "pressure_cmd") or (
        key == "pressure_measured" and run_meta.get("source") == ONE_PROCESS_SOURCE
    )

    # parameters: defaults < recording metadata < --config < --set
    values, initial, source = _plant_from_metadata(meta)
    try:
        params = config.defaults()
        if values:
            params = config.validate(values, base=params, where=f"{path} {source}")
        else:
            source = "package defaults (config/arm.yaml): the recording names no arm parameters"
        if config_file:
            params = {**params, **config.load_file(config_file)}
            source += f" < --config {config_file}"
        if sets:
            params = config.apply_sets(params, sets)
            source += " < --set " + " ".join(sets)
    except ConfigError as exc:
        raise CompareError(str(exc)) from None
    if initial is not None and len(initial) == 3 and all(math.isfinite(float(v)) for v in initial):
        initial_p = [float(v) for v in initial]
        initial_source = source.split(" < ")[0]
    else:
        i = max(0, int(np.searchsorted(input_t, pose_t[0] + _TOL_NS, side="right")) - 1)
        initial_p = [float(v) for v in input_p[i]]
        initial_source = f"the {names[key]} message of t_0 (the recording does not say)"
        notes.append("initial pressure not recorded: S_0 is taken as the static state for the first input")
    return CompareInputs(
        path,
        pose_t,
        pose_r,
        names[key],
        input_t,
        input_p,
        implicit,
        dist_t,
        dist,
        params,
        source,
        initial_p,
        initial_source,
        notes,
        warnings,
    )


def trust_warnings(stamps: np.ndarray, conflicting: int, trust: Mapping[str, str], topic: str) -> list[str]:
    """Warnings of foreign or backward data in a recording (docs/recordings.md): tip poses stamped before the one
    before them
    (in the order they were published), poses of one stamp at two positions, and what the recorder's
    ``softarm_trust`` metadata says (several publishers of a state topic, backward stamps).

    Parameters
    ----------
    stamps:
        The tip poses' header stamps, ns, in publication order.
    conflicting:
        Tip poses whose stamp was recorded before at another position.
    trust:
        The metadata record ``softarm_trust`` (empty: a recording made before it, or by another recorder).
    topic:
        The tip pose topic's name (for the text).

    Returns
    -------
    One line per finding; empty for a recording of one graph.
    """
    out = []
    back = int(np.sum(np.diff(stamps) < 0)) if len(stamps) > 1 else 0
    if back:
        out.append(
            f"{back} of {len(stamps)} {topic} messages are stamped before the one before them: the recording mixes "
            "data of more than one graph or a restarted simulator (docs/graph.md, \"Domains\"); the comparison is "
            "not of one run"
        )
    if conflicting:
        out.append(f"{conflicting} {topic} messages repeat a stamp at another position: foreign data in the recording")
    several = trust.get("state_topics_with_several_publishers", "")
    if several:
        out.append(f"the recorder saw more than one publisher on {several}: foreign data in the recording")
    return out


# ------------------------------------------------------------------ the re-simulation
PROBE_NODES = 20  # spatial steps of the timed probe of :func:`estimate` (at most the arm's own)
PROBE_FALLBACK_DT = 1e-3  # s: the probe's step where 20 nodes cannot solve the arm's own (the package default)
PROBE_STEPS = 5  # time steps it times (after its static start)
PROBE_RAMP_PA_S = 1e6  # Pa/s of the probe's pressure ramp (1 kPa per ms: a brisk command, not a jump)


@dataclass(frozen=True)
class WallEstimate:
    """What a re-simulation will cost, estimated before it allocates anything (docs/recordings.md, "Wall time")."""

    steps: int  # solver steps over the recording's span
    n_nodes: int
    step_s: float  # estimated wall time of one step, s
    wall_s: float  # the start (the arm built, its static state) and steps * step_s
    lower_bound: bool = False  # timed on the fallback step (:func:`step_cost`): the run takes longer

    def text(self) -> str:
        """``N steps of N nodes, about X s`` (``at least X s`` for a lower bound)."""
        about = "at least" if self.lower_bound else "about"
        return f"{self.steps} steps of {self.n_nodes} nodes, {about} {duration_text(self.wall_s)}"


def duration_text(seconds: float) -> str:
    """Seconds as a short human figure (``45 s``, ``12 min``, ``3.2 h``, ``11 days``)."""
    if seconds < 120:
        return f"{seconds:.2g} s" if seconds < 10 else f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.3g} days"


def step_cost(params: dict[str, Any], pressure: Sequence[float] | None = None) -> tuple[float, float, bool]:
    """The wall time of a re-simulation's start (the arm built, its static state solved) and of one solver step
    under ``params``, s, and whether that is a lower bound: timed on a probe of the same arm with at most
    :data:`PROBE_NODES` spatial steps over :data:`PROBE_STEPS` steps of a pressure ramp (:data:`PROBE_RAMP_PA_S`)
    after its static start, scaled by the node count (the shooting integrates over every node). Where the probe's
    coarse grid cannot solve the arm's ``solver.dt`` (a small step needs many nodes, and the fine grid's solver
    costs more per node), the probe steps on :data:`PROBE_FALLBACK_DT` instead and the figure is a lower bound.
    Raises :class:`SolverError` when neither probe solves."""
    import time as _time

    solver = config.settings(SolverSettings, params)
    n = int(solver.n_nodes)
    u = [float(v) for v in (pressure if pressure is not None else (0.0, 0.0, 0.0))]
    for dt in (float(solver.dt), PROBE_FALLBACK_DT):
        nodes = min(n, PROBE_NODES)
        try:
            wall = _time.perf_counter()
            probe = CosseratArm.from_config({**params, "solver.n_nodes": nodes, "solver.dt": dt})
            probe.reset(pressure=u, t=0.0)
            start = _time.perf_counter() - wall
            wall = _time.perf_counter()
            for k in range(PROBE_STEPS):
                probe.step(pressure=[v + PROBE_RAMP_PA_S * dt * (k + 1) for v in u])
        except SolverError:
            if dt == PROBE_FALLBACK_DT:
                raise
            continue
        scale = n / nodes
        return start * scale, (_time.perf_counter() - wall) / PROBE_STEPS * scale, dt != float(solver.dt)
    raise AssertionError("unreachable: the fallback probe returns or raises")


def estimate(inputs: CompareInputs) -> WallEstimate:
    """Estimate the wall time of :func:`resimulate` on ``inputs`` (its step count from the recorded span and
    ``solver.dt``, each step timed by :func:`step_cost`); nothing of the run's size is allocated."""
    solver = config.settings(SolverSettings, inputs.params)
    span = int(inputs.pose_t[-1]) - int(inputs.pose_t[0])
    steps = int(math.ceil(span / (float(solver.dt) * 1e9) - 1e-6)) if span > 0 else 0
    try:
        start, step, lower = step_cost(inputs.params, inputs.initial_pressure)
    except SolverError as exc:
        raise CompareError(f"{inputs.path}: the model cannot be solved at the start: {exc}") from None
    return WallEstimate(steps, int(solver.n_nodes), step, start + steps * step, lower)


def check_wall(est: WallEstimate, max_wall_s: float, force: bool, what: str, option: str = "--max-wall-time") -> None:
    """Refuse (one line) a run estimated above ``max_wall_s`` unless ``force``; ``what`` names the run."""
    if est.wall_s > max_wall_s and not force:
        raise CompareError(
            f"{what}: {est.text()} (estimated), more than {option} {max_wall_s:g} s: give a larger "
            f"{option}, or --force to run it anyway"
        )


def _latest(times: Sequence[int], t: int) -> int:
    """Index of the last time <= t (within the tolerance), -1 if none."""
    return bisect.bisect_right(times, t + _TOL_NS) - 1


def resimulate(inputs: CompareInputs, arm: Any = None, progress: bool = False) -> CompareResult:
    """Step the model through the recorded inputs on the solver grid; return it against the recording.

    ``progress``: a progress bar of the steps (tqdm, on stderr, on a terminal only).
    """
    import time as _time

    wall = _time.monotonic()
    arm = arm if arm is not None else CosseratArm.from_config(inputs.params)
    dt = float(arm.solver.dt)
    t0 = int(inputs.pose_t[0])
    span = int(inputs.pose_t[-1]) - t0
    n_steps = int(math.ceil(span / (dt * 1e9) - 1e-6)) if span > 0 else 0
    grid = [t0 + int(round(j * dt * 1e9)) for j in range(n_steps + 1)]
    in_t = inputs.input_t.tolist()
    d_t = inputs.dist_t.tolist()

    def wrench(t: int) -> Any:
        i = _latest(d_t, t)
        if i < 0:
            return None
        dist = inputs.dist[i]
        if dist is None:
            return None
        f, m, frame = dist
        return Wrench(f, m, frame)

    def pressure(t: int) -> list[float]:
        i = _latest(in_t, t)
        return [float(v) for v in inputs.input_p[max(i, 0)]]

    positions = np.empty((n_steps + 1, 3))
    j = -1
    bar: Any = None
    if progress and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=n_steps, unit="step", desc="re-simulating", file=sys.stderr, dynamic_ncols=True)
    try:
        res = arm.reset(pressure=list(inputs.initial_pressure), disturbance=wrench(grid[0]), t=0.0)
        positions[0] = res.state.tip_position
        for j in range(n_steps):
            if bar is not None and j % 100 == 0:
                bar.update(min(100, n_steps - j))
            # lockstep: the command answering S_j is held over t_j -> t_{j+1}; an open-loop recording's
            # pressure (and always the disturbance) is the one the state at t_{j+1} is solved with
            u = pressure(grid[j + 1] if inputs.implicit_input else grid[j])
            res = arm.step(pressure=u, disturbance=wrench(grid[j + 1]))
            positions[j + 1] = res.state.tip_position
    except SolverError as exc:
        raise CompareError(
            f"{inputs.path}: the re-simulation failed at step {j + 1} (t = {(grid[j + 1] - t0) * 1e-9:.6g} s): {exc}"
        ) from None
    finally:
        if bar is not None:
            bar.close()
    grid_s = (np.array(grid, dtype=np.int64) - t0) / 1e9
    t_s = (inputs.pose_t - t0) / 1e9
    on_grid = {g: i for i, g in enumerate(grid)}
    sim = np.empty_like(inputs.pose_r)
    for i, t in enumerate(inputs.pose_t.tolist()):
        k = on_grid.get(t)
        if k is None:  # a stamp off the solver grid: linear interpolation between the two steps around it
            sim[i] = [np.interp(t_s[i], grid_s, positions[:, a]) for a in range(3)]
        else:
            sim[i] = positions[k]
    return CompareResult(inputs, t_s, inputs.pose_r.copy(), sim, n_steps, _time.monotonic() - wall)


def compare(
    path: str | Path, input_topic: str = "auto", sets: Sequence[str] = (), config_file: str | Path | None = None
) -> CompareResult:
    """Read a recording, re-simulate it and return the comparison."""
    return resimulate(load_inputs(path, input_topic, sets, config_file))


def plot_comparison(result: CompareResult, out: str | Path, title: str = "") -> Path:
    """Draw recorded and simulated tip x, y, z and the error norm; save the figure; return its path."""
    plt = pyplot()

    t, rec, sim = result.t, result.recorded, result.simulated
    err = np.linalg.norm(result.error, axis=1)
    fig, axes = plt.subplots(4, 1, figsize=(8.0, 9.0), sharex=True)
    for j, ax in enumerate(axes[:3]):
        ax.plot(t, 1e3 * rec[:, j], color="k", lw=1.6, label="recorded")
        ax.plot(t, 1e3 * sim[:, j], color="C1", lw=1.0, ls="--", label="re-simulated")
        ax.set_ylabel(f"tip {'xyz'[j]} (mm)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    ax = axes[3]
    positive = err > 0
    if np.any(positive):
        ax.semilogy(t[positive], err[positive], color="C3", lw=1.0)
    else:
        ax.plot(t, err, color="C3", lw=1.0)
    s = result.summary()
    ax.set_ylabel("|error| (m)")
    ax.set_title(f"RMS {s['rms_m']:.3e} m, max {s['max_m']:.3e} m", fontsize=9)
    ax.grid(True, alpha=0.3, which="both")
    ax.set_xlabel("t (s)")
    fig.suptitle(title or result.inputs.path.name)
    fig.tight_layout()
    return save_figure(fig, out, "--plot", CompareError)
