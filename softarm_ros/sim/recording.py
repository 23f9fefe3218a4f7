"""Write a one-process run as an MCAP recording with the ROS graph's topics and message types.

Messages are built by :mod:`softarm_ros.bag.messages` (the one place that does so), topic names,
types and QoS come from the contract, and every message is stamped (and logged) with the sim time
of the state it describes, so the file is the same whatever the wall clock did.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from types import TracebackType
from typing import Any

import yaml

from .. import config, contract
from ..bag import BagWriter, QosProfile, encode, run_metadata
from ..bag import messages as msgs
from ..model.params import RodParameters
from ..model.rotations import quaternion_xyzw
from ..nodes.messages import pack_marker_array  # ROS-free: the encoding path the simulator node publishes with
from ..viz import DEFAULT_PRESSURE_SCALE, ArmGeometry, arm_markers
from .runner import Sample

__all__ = ["BACKBONE_EVERY", "McapSink"]

BACKBONE_EVERY = 10  # steps between backbone messages (100 Hz at dt = 1 ms): 21 poses per message


class McapSink:
    """A :class:`~softarm_ros.sim.runner.SampleSink` that records samples to MCAP."""

    KEYS = ("clock", "tip_pose", "tip_twist", "tip_wrench", "backbone", "markers", "pressure_cmd", "disturbance",
            "setpoint", "controller_state")

    def __init__(self, path: str | os.PathLike[str], closed_loop: bool, scenario_path: Any = None,
                 overwrite: bool = True, backbone_every: int = BACKBONE_EVERY,
                 params: Mapping[str, Any] | None = None) -> None:
        """``params``: the plant's parameters; their ``arm.*``/``solver.*`` values go into the metadata."""
        self.writer = BagWriter(path, overwrite=overwrite, fsync=False)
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
        self.writer.add_metadata("softarm_run", run_metadata(scenario_path, mode="closed_loop" if closed_loop
                                                             else "open_loop", source="softarm simulate"))
        plant = {k: v for k, v in (params or {}).items() if k.startswith(("arm.", "solver."))}
        self._plant = yaml.safe_dump(plant, sort_keys=True) if plant else ""
        # the markers' colour scale as bringup gives the graph's simulator (simulator.max_pressure = p_max)
        full = {**config.defaults(), **(params or {})}
        scale = float(full.get("controller.p_max", DEFAULT_PRESSURE_SCALE))
        self._geometry = ArmGeometry.from_params(RodParameters.from_config(full), scale)

    def __enter__(self) -> McapSink:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _put(self, key: str, message: dict[str, Any], stamp: int) -> None:
        t = self._topics[key]
        self.writer.write(t.name, encode(t.type, message), log_time=stamp, publish_time=stamp)

    def add(self, sample: Sample) -> None:
        """Write the messages of one sample."""
        st = sample.state
        if sample.k == 0:
            # what `softarm compare` needs to re-simulate the run: the plant and the initial static state's inputs
            meta = {"initial_pressure": yaml.safe_dump([float(p) for p in sample.pressure], default_flow_style=True),
                    "mode": "closed_loop" if self.closed_loop else "open_loop"}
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
            quats = [quaternion_xyzw(R) for R in st.R]
            self._put("backbone", msgs.pose_array(ns, base, st.r, quats), ns)
            sp = sample.setpoint.position if sample.setpoint is not None else None
            markers = arm_markers(st.r, st.R, sample.pressure, self._geometry, sp, start=sample.k == 0)
            self.writer.write(self._topics["markers"].name, pack_marker_array(ns, base, markers), log_time=ns,
                              publish_time=ns)
        self._put("pressure_cmd", msgs.pressure_array(sample.command), ns)
        if sample.disturbance is None:
            self._put("disturbance", msgs.wrench_stamped(ns, base, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), ns)
        else:
            f, m, frame = sample.disturbance
            self._put("disturbance", msgs.wrench_stamped(ns, self.tip if frame == "body" else base, f, m), ns)
        if self.closed_loop and sample.setpoint is not None and sample.control is not None:
            sp, c = sample.setpoint, sample.control
            self._put("setpoint", msgs.setpoint(ns, base, sp.position, sp.velocity, sp.acceleration), ns)
            values = {
                "e1_x": c.e1[0], "e1_y": c.e1[1], "e1_z": c.e1[2], "e2_z": c.e2[2],
                "sigma_x": c.sigma[0], "sigma_y": c.sigma[1], "sigma_z": c.sigma[2], "integral_z": c.integral[2],
                "z_des": sp.position[2], "fz_cmd": c.fz_cmd, "fz": c.fz, "mx_cmd": c.moment_cmd[0],
                "my_cmd": c.moment_cmd[1], "moment_fraction": c.moment_fraction,
                "saturated": float(c.saturated), "nonfinite": float(c.nonfinite),
            }
            self._put("controller_state", msgs.controller_state(values), ns)

    def close(self) -> None:
        """Finish the file."""
        self.writer.close()
