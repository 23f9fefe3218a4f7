"""A recording through the twin, offline (``softarm twin RECORDING.mcap``; docs/model.md, "The twin").

The same :class:`~softarm_ros.twin.core.Twin` as the one-process loop's, fed from the recording in the loop's order
(sim/runner.py ``Lockstep._twin``): at each step t_k the set-point's velocity and acceleration, the command of
t_{k-1}, the measured pressures of t_k, then the capture poses delivered at t_k (their log time; the pose's stamp
is when it was true). Only what a real arm gives is read: ``/softarm/setpoint``, ``/softarm/pressure_cmd``,
``/softarm/pressure_measured`` (the commands where there is none: ideal regulators) and ``/softarm/mocap/pose``
(or a topic given); never the truth topics. A graph's recording logs at wall time: the recorded ``/clock`` maps its
headerless topics onto sim time. The twin's parameters are the recording's scenario (its text in the metadata) with
``--config`` and ``--set`` over it, or the package defaults.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import config, contract
from ..arm import ArmParameters
from ..arm.hardware import RegulatorSettings, SensorSettings
from ..bag import BagReader
from ..control.tip_estimator import EstimatorSettings
from ..errors import ScenarioError, SoftarmError
from ..messages import builders as msgs
from ..model.params import SolverSettings
from ..sim.scenario import scenario_from_text
from .core import Twin, TwinSettings

__all__ = ["replay_twin", "twin_parameters"]

# the order of a step's inputs in the loop (sim/runner.py Lockstep._twin)
_SETPOINT, _COMMAND, _MEASURED, _POSE = range(4)


def twin_parameters(path: str | Path, sets: Sequence[str] = (), config_file: str | None = None) -> dict[str, Any]:
    """The nominal parameters the twin of a recording takes: its scenario's (the text in the metadata, the
    controller's model: plant.* left out), else the package defaults; then ``config_file`` and ``sets``."""
    with BagReader(path) as reader:
        text = reader.metadata_dict("softarm_run").get("scenario", "")
    params: dict[str, Any] = config.package_defaults()
    if text and not text.startswith("<unreadable"):
        try:
            params = dict(scenario_from_text(text).params)
        except ScenarioError as exc:
            raise SoftarmError(f"{path}: the scenario in its metadata does not load ({exc}): give --config") from None
    if config_file:
        params.update(config.load_file(config_file))
    return config.apply_sets(params, list(sets))


def _events(reader: BagReader, dt_ns: int, pose_topic: str) -> Iterator[tuple[int, int, Any]]:
    """The recording's inputs as (step time ns, order, value), in the loop's order."""
    names = {k: contract.topic(k).name for k in ("setpoint", "pressure_cmd", "pressure_measured", "clock")}
    topics = reader.topics
    if pose_topic not in topics:
        raise SoftarmError(f"no {pose_topic} in the recording: the twin needs the capture's poses (--pose-topic)")
    if names["pressure_cmd"] not in topics:
        raise SoftarmError(f"no {names['pressure_cmd']} in the recording: the twin needs the commands")
    measured = names["pressure_measured"] if names["pressure_measured"] in topics else None
    clock: list[tuple[int, int]] = []
    if names["clock"] in topics:
        for m, d in reader.decoded(topics=[names["clock"]]):
            c = d["clock"]
            clock.append((m.log_time, int(c["sec"]) * 1_000_000_000 + int(c["nanosec"])))
    wall = clock and any(log != sim for log, sim in clock[:100])  # a graph's recording: logged at wall time
    log, sim = (np.array([c[0] for c in clock]), np.array([c[1] for c in clock])) if wall else (None, None)

    def on_sim(log_ns: int) -> int:
        if log is None or sim is None:
            return log_ns
        return int(round(float(np.interp(log_ns, log, sim)) / dt_ns)) * dt_ns

    wanted = [names["setpoint"], names["pressure_cmd"], pose_topic] + ([measured] if measured else [])
    out: list[tuple[int, int, Any]] = []
    for m, d in reader.decoded(topics=wanted):
        if m.topic == names["setpoint"]:
            _, v, a = msgs.setpoint_values(d)
            out.append((msgs.stamp_ns(d), _SETPOINT, (v, a)))
        elif m.topic == names["pressure_cmd"]:
            t = on_sim(m.log_time)
            out.append((t + dt_ns, _COMMAND, (t, msgs.pressures(d))))  # fed at the next step, as the loop does
            if measured is None:
                out.append((t, _MEASURED, msgs.pressures(d)))
        elif m.topic == measured:
            out.append((on_sim(m.log_time), _MEASURED, msgs.pressures(d)))
        else:
            p, q = d["pose"]["position"], d["pose"]["orientation"]
            pose = (msgs.stamp_ns(d), (p["x"], p["y"], p["z"]), (q["x"], q["y"], q["z"], q["w"]))
            out.append((on_sim(m.log_time), _POSE, pose))
    # (time, order): the loop's order within a step; sorted() is stable, so the recording's own order otherwise
    yield from sorted(out, key=lambda e: (e[0], e[1]))


def replay_twin(path: str | Path, params: dict[str, Any], pose_topic: str | None = None) -> tuple[Twin, dict[str, Any]]:
    """Run a recording through the twin; return it and its summary (:meth:`Twin.summary`, the poses that could not
    be taken counted)."""
    settings = config.settings(TwinSettings, params)
    twin = Twin(
        settings,
        config.settings(ArmParameters, params),
        config.settings(SensorSettings, params),
        config.settings(RegulatorSettings, params),
        config.settings(EstimatorSettings, params),
    )
    dt_ns = int(round(config.settings(SolverSettings, params).dt * 1e9))
    bad = 0
    with BagReader(path) as reader:
        for t_ns, kind, value in _events(reader, dt_ns, pose_topic or contract.topic("mocap_pose").name):
            t = t_ns * 1e-9
            if kind == _SETPOINT:
                twin.setpoint(t, value[0], value[1])
            elif kind == _COMMAND:
                twin.command(value[0] * 1e-9, value[1])
            elif kind == _MEASURED:
                twin.measured_pressure(t, value)
            else:
                try:
                    twin.pose(value[0] * 1e-9, value[1], value[2])
                except ValueError:
                    bad += 1
    summary = twin.summary()
    summary["bad_poses"] = bad
    return twin, summary
