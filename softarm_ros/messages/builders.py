"""The one place that turns library values into contract messages (plain dicts, no ROS).

Every builder returns a dict shaped like its ROS message; :func:`softarm_ros.messages.encode` turns it into
the CDR bytes that the ROS nodes publish (``Publisher.publish`` accepts ``bytes``) and that the
one-process runner writes, so both produce the same recording. Stamps are integer nanoseconds of the
clock in use (sim time); :func:`seconds_to_ns` converts. Vectors are any length-3 sequences (numpy
arrays welcome), quaternions ``[x, y, z, w]``. Readers (``stamp_ns``, ``pressures``...) go the other way.
The per-period messages are also packed directly, to the same bytes, by :mod:`softarm_ros.messages.packers`.

Conventions fixed here (and nowhere else):
- pressures (command and measured): ``std_msgs/Float64MultiArray``, 3 values in Pa gauge, layout
  ``dim = [{label: "chamber", size: 3, stride: 3}]``, ``data_offset = 0``.
- controller state: ``std_msgs/Float64MultiArray`` with one layout dimension per value,
  ``{label: <name>, size: 1, stride: 1}``, in the order of ``data`` (read back with :func:`labelled_values`).
- set-point: ``trajectory_msgs/MultiDOFJointTrajectory`` with ``joint_names = ["tip"]`` and one point:
  ``transforms[0].translation`` = position, ``velocities[0].linear``, ``accelerations[0].linear``.
- markers: ``visualization_msgs/MarkerArray`` of :class:`softarm_ros.viz.Marker` values, every marker in
  the one frame and stamp of the message, lifetime 0 (until replaced), no texture, mesh or text.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

Vector = Sequence[float] | np.ndarray  # a 3-vector (or quaternion, or pressures): a sequence or an array

__all__ = [
    "CHAMBER_LABEL",
    "SETPOINT_JOINT",
    "TYPES",
    "clock",
    "controller_state",
    "diagnostic_array",
    "estop",
    "labelled_values",
    "marker_array",
    "pose_array",
    "pose_stamped",
    "pressure_array",
    "pressures",
    "seconds_to_ns",
    "setpoint",
    "setpoint_values",
    "stamp_ns",
    "time_msg",
    "twist_stamped",
    "wrench_stamped",
]

CHAMBER_LABEL = "chamber"
SETPOINT_JOINT = "tip"

# builder -> message type (the contract's types)
TYPES = {
    "pose_stamped": "geometry_msgs/msg/PoseStamped",
    "twist_stamped": "geometry_msgs/msg/TwistStamped",
    "wrench_stamped": "geometry_msgs/msg/WrenchStamped",
    "pose_array": "geometry_msgs/msg/PoseArray",
    "pressure_array": "std_msgs/msg/Float64MultiArray",
    "controller_state": "std_msgs/msg/Float64MultiArray",
    "setpoint": "trajectory_msgs/msg/MultiDOFJointTrajectory",
    "clock": "rosgraph_msgs/msg/Clock",
    "diagnostic_array": "diagnostic_msgs/msg/DiagnosticArray",
    "estop": "std_msgs/msg/Bool",
    "marker_array": "visualization_msgs/msg/MarkerArray",
}

# diagnostic_msgs/DiagnosticStatus levels
LEVELS = {"ok": 0, "warn": 1, "error": 2, "stale": 3}


def seconds_to_ns(t: float) -> int:
    """Return a time in seconds as integer nanoseconds (rounded)."""
    return int(round(float(t) * 1e9))


def time_msg(t_ns: int) -> dict[str, int]:
    """Return ``builtin_interfaces/Time`` for a stamp in ns (negative times are refused)."""
    t_ns = int(t_ns)
    if t_ns < 0:
        raise ValueError(f"a ROS time cannot be negative ({t_ns} ns)")
    return {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}


def _header(t_ns: int, frame: str) -> dict[str, Any]:
    return {"stamp": time_msg(t_ns), "frame_id": str(frame)}


def _vec(v: Vector, name: str = "vector") -> dict[str, float]:
    x, y, z = (float(c) for c in v)
    return {"x": x, "y": y, "z": z}


def _quat(q: Vector) -> dict[str, float]:
    x, y, z, w = (float(c) for c in q)
    return {"x": x, "y": y, "z": z, "w": w}


def _pose(position: Vector, quat_xyzw: Vector) -> dict[str, Any]:
    return {"position": _vec(position), "orientation": _quat(quat_xyzw)}


def pose_stamped(stamp: int, frame: str, position: Vector, quat_xyzw: Vector) -> dict[str, Any]:
    """Return ``geometry_msgs/PoseStamped``."""
    return {"header": _header(stamp, frame), "pose": _pose(position, quat_xyzw)}


def twist_stamped(stamp: int, frame: str, linear: Vector, angular: Vector) -> dict[str, Any]:
    """Return ``geometry_msgs/TwistStamped`` (m/s, rad/s)."""
    return {"header": _header(stamp, frame), "twist": {"linear": _vec(linear), "angular": _vec(angular)}}


def wrench_stamped(stamp: int, frame: str, force: Vector, torque: Vector) -> dict[str, Any]:
    """Return ``geometry_msgs/WrenchStamped`` (N, N m)."""
    return {"header": _header(stamp, frame), "wrench": {"force": _vec(force), "torque": _vec(torque)}}


def pose_array(
    stamp: int, frame: str, positions: Iterable[Sequence[float]], quats_xyzw: Iterable[Sequence[float]]
) -> dict[str, Any]:
    """Return ``geometry_msgs/PoseArray`` (e.g. the N + 1 backbone sections, base to tip)."""
    poses = [_pose(p, q) for p, q in zip(positions, quats_xyzw, strict=True)]
    return {"header": _header(stamp, frame), "poses": poses}


def pressure_array(values: Vector) -> dict[str, Any]:
    """Return the pressure message (command or measured): ``Float64MultiArray``, 3 values, Pa gauge."""
    data = [float(v) for v in values]
    if len(data) != 3:
        raise ValueError(f"a pressure message holds 3 chamber pressures, got {len(data)}")
    return {"layout": {"dim": [{"label": CHAMBER_LABEL, "size": 3, "stride": 3}], "data_offset": 0}, "data": data}


def controller_state_values(out: Any, z_des: float) -> dict[str, float]:
    """The values of the controller state message, in its label order, from a controller output (ControlOutput)."""
    return {
        "e1_x": out.e1[0],
        "e1_y": out.e1[1],
        "e1_z": out.e1[2],
        "e2_z": out.e2[2],
        "sigma_x": out.sigma[0],
        "sigma_y": out.sigma[1],
        "sigma_z": out.sigma[2],
        "integral_z": out.integral[2],
        "z_des": z_des,
        "fz_cmd": out.fz_cmd,
        "fz": out.fz,
        "mx_cmd": out.moment_cmd[0],
        "my_cmd": out.moment_cmd[1],
        "moment_fraction": out.moment_fraction,
        "saturated": float(out.saturated),
        "nonfinite": float(out.nonfinite),
    }


def controller_state(values: Mapping[str, float]) -> dict[str, Any]:
    """Return the controller state (``Float64MultiArray``): one labelled layout dimension per value."""
    names = [str(k) for k in values]
    return {
        "layout": {"dim": [{"label": n, "size": 1, "stride": 1} for n in names], "data_offset": 0},
        "data": [float(values[n]) for n in values],
    }


def setpoint(
    stamp: int, frame: str, position: Vector, velocity: Vector = (0.0, 0.0, 0.0), acceleration: Vector = (0.0, 0.0, 0.0)
) -> dict[str, Any]:
    """Return the set-point (``trajectory_msgs/MultiDOFJointTrajectory``, one point): m, m/s, m/s^2."""
    zero = {"x": 0.0, "y": 0.0, "z": 0.0}
    point = {
        "transforms": [{"translation": _vec(position), "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}],
        "velocities": [{"linear": _vec(velocity), "angular": dict(zero)}],
        "accelerations": [{"linear": _vec(acceleration), "angular": dict(zero)}],
        "time_from_start": {"sec": 0, "nanosec": 0},
    }
    return {"header": _header(stamp, frame), "joint_names": [SETPOINT_JOINT], "points": [point]}


def clock(stamp: int) -> dict[str, Any]:
    """Return ``rosgraph_msgs/Clock``."""
    return {"clock": time_msg(stamp)}


def estop(asserted: bool) -> dict[str, bool]:
    """Return the emergency-stop message (``std_msgs/Bool``, true = asserted)."""
    return {"data": bool(asserted)}


def diagnostic_array(stamp: int, statuses: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Return ``diagnostic_msgs/DiagnosticArray``.

    Each status: ``{"name", "level": "ok"|"warn"|"error"|"stale" (or 0..3), "message", "hardware_id",
    "values": {key: value}}`` (values are turned into strings; floats with ``repr`` precision).
    """
    out = []
    for s in statuses:
        level = s.get("level", 0)
        level = LEVELS[level.lower()] if isinstance(level, str) else int(level)
        values = s.get("values", {}) or {}
        kvs = [{"key": str(k), "value": repr(float(v)) if isinstance(v, float) else str(v)} for k, v in values.items()]
        out.append(
            {
                "level": level,
                "name": str(s.get("name", "")),
                "message": str(s.get("message", "")),
                "hardware_id": str(s.get("hardware_id", "")),
                "values": kvs,
            }
        )
    return {"header": _header(stamp, ""), "status": out}


def marker_array(stamp: int, frame: str, markers: Iterable[Any]) -> dict[str, Any]:
    """Return ``visualization_msgs/MarkerArray`` of :class:`softarm_ros.viz.Marker` values (m, RGBA in [0, 1])."""
    header = _header(stamp, frame)
    out = []
    for mk in markers:
        out.append(
            {
                "header": dict(header),
                "ns": str(mk.ns),
                "id": int(mk.id),
                "type": int(mk.type),
                "action": int(mk.action),
                "pose": _pose(mk.position, mk.orientation),
                "scale": _vec(mk.scale),
                "color": _rgba(mk.color),
                "lifetime": {"sec": 0, "nanosec": 0},
                "frame_locked": False,
                "points": [_vec(p) for p in mk.points],
                "colors": [_rgba(c) for c in mk.colors],
                "texture_resource": "",
                "texture": {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}, "format": "", "data": b""},
                "uv_coordinates": [],
                "text": "",
                "mesh_resource": "",
                "mesh_file": {"filename": "", "data": b""},
                "mesh_use_embedded_materials": False,
            }
        )
    return {"markers": out}


def _rgba(c: Sequence[float]) -> dict[str, float]:
    r, g, b, a = (float(np.float32(v)) for v in c)  # float32 fields: the values a reader gets back
    return {"r": r, "g": g, "b": b, "a": a}


# ---- readers (decoded dicts back to values) ----


def stamp_ns(message: Mapping[str, Any]) -> int:
    """Return the stamp of a message with a ``header`` (or a ``Clock``) in ns."""
    t = message["header"]["stamp"] if "header" in message else message["clock"]
    return int(t["sec"]) * 1_000_000_000 + int(t["nanosec"])


def pressures(message: Mapping[str, Any]) -> list[float]:
    """Return the 3 chamber pressures of a pressure message (checks the ``chamber`` layout)."""
    dims = message.get("layout", {}).get("dim", [])
    if dims and dims[0].get("label") != CHAMBER_LABEL:
        raise ValueError(f"not a pressure message: layout label {dims[0].get('label')!r}")
    data = [float(v) for v in message["data"]]
    if len(data) != 3:
        raise ValueError(f"a pressure message holds 3 values, got {len(data)}")
    return data


def labelled_values(message: Mapping[str, Any]) -> dict[str, float]:
    """Return the values of a labelled ``Float64MultiArray`` (controller state) by label."""
    dims = message.get("layout", {}).get("dim", [])
    data = [float(v) for v in message["data"]]
    return {d["label"]: v for d, v in zip(dims, data, strict=False)}


def setpoint_values(message: Mapping[str, Any]) -> tuple[list[float], list[float], list[float]]:
    """Return (position, velocity, acceleration) of a set-point message."""
    point = message["points"][0]

    def xyz(v: Mapping[str, float]) -> list[float]:
        return [float(v["x"]), float(v["y"]), float(v["z"])]

    vel = point["velocities"][0]["linear"] if point.get("velocities") else {"x": 0, "y": 0, "z": 0}
    acc = point["accelerations"][0]["linear"] if point.get("accelerations") else {"x": 0, "y": 0, "z": 0}
    return xyz(point["transforms"][0]["translation"]), xyz(vel), xyz(acc)
