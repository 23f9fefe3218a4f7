"""Write a one-process run as it goes: an MCAP recording with the ROS graph's topics, and a CSV table.

Messages are built by :mod:`softarm_ros.messages.builders` (the one place that does so), topic names,
types and QoS come from the contract, and every message is stamped (and logged) with the sim time
of the state it describes, so the file is the same whatever the wall clock did.

Both sinks stream: each step is written when it is taken and handed to the OS at least every
``flush_interval`` seconds of wall time, so memory stays constant and a stopped run leaves files
complete up to its last step (the MCAP file gets its summary when the sink is closed).
"""

from __future__ import annotations

import errno
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml

from .. import config, contract
from ..arm import ArmParameters
from ..arm.hardware import SensorSettings
from ..arm.rotations import quaternion_xyzw, quaternions_xyzw
from ..bag import BagWriter, run_metadata
from ..control import ControllerSettings
from ..control.measured import FeedbackState
from ..control.workspace import Workspace
from ..errors import OutputWriteError
from ..messages import QosProfile, encode
from ..messages import builders as msgs
from ..messages.packers import pack_marker_array  # the encoding path the simulator node publishes with
from ..viz import ArmGeometry, arm_markers, workspace_marker
from .runner import Sample, csv_row
from .workspace import computed_workspace

__all__ = ["BACKBONE_EVERY", "ONE_PROCESS_SOURCE", "CsvSink", "McapSink"]

BACKBONE_EVERY = 10  # steps between backbone messages (100 Hz at dt = 1 ms): 21 poses per message

ONE_PROCESS_SOURCE = "softarm simulate"  # the run metadata's source of a one-process recording


class McapSink:
    """A :class:`~softarm_ros.sim.runner.SampleSink` that records samples to MCAP."""

    KEYS = (
        "clock",
        "tip_pose",
        "tip_twist",
        "tip_wrench",
        "backbone",
        "markers",
        "pressure_cmd",
        "disturbance",
        "setpoint",
        "controller_state",
    )

    def __init__(
        self,
        path: str | os.PathLike[str],
        closed_loop: bool,
        scenario_path: Any = None,
        overwrite: bool = True,
        backbone_every: int = BACKBONE_EVERY,
        params: Mapping[str, Any] | None = None,
        flush_interval: float = 0.5,
    ) -> None:
        """``params``: the plant's parameters; their ``arm.*``/``solver.*`` values go into the metadata."""
        self.path = Path(path)
        self.writer = BagWriter(path, overwrite=overwrite, fsync=False, flush_interval=flush_interval)
        self.closed_loop = closed_loop
        self.backbone_every = max(1, int(backbone_every))
        self.base, self.tip = contract.frames()["base"], contract.frames()["tip"]
        self._topics = {}
        for key in self.KEYS:
            if not closed_loop and key in ("setpoint", "controller_state"):
                continue
            t = contract.topic(key)
            self.writer.add_topic(t.name, t.type, [QosProfile.from_spec(t.qos)])
            self._topics[key] = t
        self.writer.add_metadata(
            "softarm_run",
            run_metadata(scenario_path, mode="closed_loop" if closed_loop else "open_loop", source=ONE_PROCESS_SOURCE),
        )
        plant = {k: v for k, v in (params or {}).items() if k.startswith(("arm.", "solver."))}
        self._plant = yaml.safe_dump(plant, sort_keys=True) if plant else ""
        # the markers' colour scale as bringup gives the graph's simulator (simulator.max_pressure = p_max)
        full = params or {}  # config.settings fills what a run's parameters lack from the package defaults
        scale = config.settings(ControllerSettings, full).p_max
        self._geometry = ArmGeometry.from_params(config.settings(ArmParameters, full), scale)
        self._mocap_frame = config.settings(SensorSettings, full).frame_id
        # workspace.source: computed: the reachable set's boundary as a marker in the first message (cached per arm)
        self._workspace: Any = None
        if config.settings(Workspace, full).source == "computed":
            ws = computed_workspace(full)[0]
            self._workspace = workspace_marker(ws.tips[ws.triangles])

    def __enter__(self) -> McapSink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _put(self, key: str, message: dict[str, Any], stamp: int) -> None:
        t = self._topics.get(key)
        if t is None:  # a measurement's topic (the models': docs/model.md), declared with its first message
            t = contract.topic(key)
            self.writer.add_topic(t.name, t.type, [QosProfile.from_spec(t.qos)])
            self._topics[key] = t
        self.writer.write(t.name, encode(t.type, message), log_time=stamp, publish_time=stamp)

    def add(self, sample: Sample) -> None:
        """Write the messages of one sample."""
        st = sample.state
        if sample.k == 0:
            # what `softarm compare` needs to re-simulate the run: the plant and the initial static state's inputs
            meta = {
                "initial_pressure": yaml.safe_dump([float(p) for p in sample.pressure], default_flow_style=True),
                "mode": "closed_loop" if self.closed_loop else "open_loop",
            }
            if self._plant:
                meta["parameters"] = self._plant
            self.writer.add_metadata("softarm_plant", meta)
        ns = msgs.seconds_to_ns(sample.t)
        base = self.base
        self._put("clock", msgs.clock(ns), ns)
        self._put("tip_pose", msgs.pose_stamped(ns, base, st.tip_position, st.tip_quaternion), ns)
        self._put("tip_twist", msgs.twist_stamped(ns, base, st.tip_velocity, st.tip_angular_velocity), ns)
        self._put("tip_wrench", msgs.wrench_stamped(ns, base, st.tip_force, st.tip_moment), ns)
        if sample.k % self.backbone_every == 0:
            self._put("backbone", msgs.pose_array(ns, base, st.r, quaternions_xyzw(st.R)), ns)
            sp_position = sample.setpoint.position if sample.setpoint is not None else None
            markers = arm_markers(st.r, st.R, sample.pressure, self._geometry, sp_position, start=sample.k == 0)
            if sample.k == 0 and self._workspace is not None:
                markers.append(self._workspace)
            self.writer.write(
                self._topics["markers"].name, pack_marker_array(ns, base, markers), log_time=ns, publish_time=ns
            )
        self._put("pressure_cmd", msgs.pressure_array(sample.command), ns)
        if sample.disturbance is None:
            self._put("disturbance", msgs.wrench_stamped(ns, base, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), ns)
        else:
            f, m, frame = sample.disturbance
            self._put("disturbance", msgs.wrench_stamped(ns, self.tip if frame == "body" else base, f, m), ns)
        if sample.measured_pressure is not None:
            self._put("pressure_measured", msgs.pressure_array(sample.measured_pressure), ns)
        for seen in sample.mocap:  # logged when delivered, stamped when true (the capture frame)
            pose = msgs.pose_stamped(msgs.seconds_to_ns(seen.stamp), self._mocap_frame, seen.position, seen.quaternion)
            self._put("mocap_pose", pose, ns)
        if self.closed_loop and sample.setpoint is not None and sample.control is not None:
            sp, c = sample.setpoint, sample.control
            self._put("setpoint", msgs.setpoint(ns, base, sp.position, sp.velocity, sp.acceleration), ns)
            values = msgs.controller_state_values(c, sp.position[2])
            self._put("controller_state", msgs.controller_state(values), ns)
        est = sample.estimate
        if est is not None and est.t == sample.t and sample.feedback is not FeedbackState.VENT:
            # feedback measured: the estimate of this step's update, as the controller node publishes it (none
            # while venting, when the node publishes nothing)
            self._put("tip_estimate", msgs.pose_stamped(ns, base, est.position, quaternion_xyzw(est.rotation)), ns)
            self._put("tip_estimate_twist", msgs.twist_stamped(ns, base, est.velocity, est.angular_velocity), ns)

    def close(self) -> None:
        """Finish the file."""
        self.writer.close()


def _describe(exc: OSError, path: Path) -> str:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"{path}: disk full ({exc.strerror}); the table stops here"
    return f"{path}: cannot write ({exc.strerror or exc})"


class CsvSink:
    """A :class:`~softarm_ros.sim.runner.SampleSink` that streams one CSV row per step.

    The header, then one row per sample (floats as the shortest round-trip repr, the format of
    :meth:`~softarm_ros.sim.runner.RunResult.write_csv`); handed to the OS at least every
    ``flush_interval`` s. Any OS error raises :class:`~softarm_ros.errors.OutputWriteError` naming the file.
    """

    def __init__(
        self, path: str | os.PathLike[str], columns: Sequence[str], closed_loop: bool, flush_interval: float = 0.5
    ) -> None:
        self.path = Path(path)
        self.closed_loop = closed_loop
        self.flush_interval = float(flush_interval)
        self.rows = 0
        self._closed = False
        try:
            self._fh = open(self.path, "w", encoding="utf-8", newline="")  # noqa: SIM115 - closed in close()
            self._fh.write(",".join(columns) + "\n")
        except OSError as exc:
            self._closed = True
            raise OutputWriteError(_describe(exc, self.path)) from None
        self._last_flush = time.monotonic()

    def __enter__(self) -> CsvSink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def add(self, sample: Sample) -> None:
        """Write the row of one sample."""
        try:
            self._fh.write(",".join(repr(x) for x in csv_row(sample, self.closed_loop)) + "\n")
            self.rows += 1
            now = time.monotonic()
            if now - self._last_flush >= self.flush_interval:
                self._fh.flush()
                self._last_flush = now
        except OSError as exc:
            raise OutputWriteError(_describe(exc, self.path)) from None

    def close(self) -> None:
        """Flush and close the file."""
        if self._closed:
            return
        self._closed = True
        try:
            self._fh.close()
        except OSError as exc:
            raise OutputWriteError(_describe(exc, self.path)) from None
