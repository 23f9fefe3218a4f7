"""The fast half of the one message encoding path: contract messages packed with :mod:`struct`, and read back.

The builders of :mod:`softarm_ros.messages.builders` and :func:`softarm_ros.messages.encode` are the encoding
path; the messages of every control period (clock, tip pose/twist/wrench, backbone, disturbance echo, pressure
command, controller state, set-point, markers, diagnostics) have fixed layouts, so the hot path packs them here
(``pack_*``) and reads them back (``unpack_*``), much faster than the generic encoder (docs/graph.md, "CPU per
message"). The bytes are the generic encoder's, byte for byte (``test/test_node_messages.py`` checks it against
``mcap_ros2``'s CDR serializer), so the ROS nodes (``Publisher.publish(bytes)``, subscriptions with ``raw=True``),
the one-process runner and the recorder share the same bytes. :func:`encode_topic` / :func:`decode_topic` are the
generic path by contract topic key.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from .. import contract
from ..arm.rotations import quaternions_xyzw
from . import builders as M
from .cdr import decode, encode

__all__ = [
    "decode_topic",
    "header_frame",
    "encode_topic",
    "pack_clock",
    "pack_diagnostic_array",
    "pack_labelled",
    "pack_marker_array",
    "pack_pose_array",
    "pack_setpoint",
    "pack_stamped",
    "state_messages",
    "unpack_float64_data",
    "unpack_setpoint",
    "unpack_clock",
    "unpack_stamped",
]

_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation header: CDR, little endian
_TIME = struct.Struct("<iI")
_U32 = struct.Struct("<I")


def _pad(n: int, align: int) -> bytes:
    return b"\0" * (-n % align)


def _string(body: bytes, text: str) -> bytes:
    """Append a CDR string (uint32 length with the NUL, the bytes, NUL) to ``body`` (offsets from the body start)."""
    raw = text.encode("utf-8")
    body += _pad(len(body), 4)
    return body + _U32.pack(len(raw) + 1) + raw + b"\0"


@lru_cache(maxsize=64)
def _header_tail(frame: str) -> bytes:
    """The frame_id of a std_msgs/Header and the padding that aligns the float64 fields after it."""
    body = _string(b"\0" * 8, frame)  # after the 8 bytes of the stamp
    return (body + _pad(len(body), 8))[8:]


def pack_stamped(stamp_ns: int, frame: str, values: Sequence[float]) -> bytes:
    """Return the CDR bytes of a message that is a Header followed by float64 fields only.

    That is ``PoseStamped`` (position x y z, orientation x y z w), ``TwistStamped`` (linear, angular) and
    ``WrenchStamped`` (force, torque): the same bytes as ``messages.encode`` of the ``builders`` builder.
    """
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    if sec < 0:
        raise ValueError(f"a ROS time cannot be negative ({stamp_ns} ns)")
    n = len(values)
    return _CDR_LE + _TIME.pack(sec, nsec) + _header_tail(frame) + struct.pack(f"<{n}d", *values)


def pack_clock(stamp_ns: int) -> bytes:
    """Return the CDR bytes of ``rosgraph_msgs/Clock``."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    if sec < 0:
        raise ValueError(f"a ROS time cannot be negative ({stamp_ns} ns)")
    return _CDR_LE + _TIME.pack(sec, nsec)


def unpack_clock(data: bytes) -> int:
    """Return the time (ns) of a ``rosgraph_msgs/Clock`` message's CDR bytes (see pack_clock)."""
    if bytes(data[:4]) != _CDR_LE:
        raise ValueError("not a little-endian CDR message")
    sec, nsec = _TIME.unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


@lru_cache(maxsize=64)
def _layout(labels: tuple[str, ...], size: int, stride: int) -> bytes:
    """The MultiArrayLayout of a Float64MultiArray (dims with these labels, data_offset 0) and the data count."""
    body = _U32.pack(len(labels))
    for label in labels:
        body = _string(body, label)
        body += _pad(len(body), 4) + _U32.pack(size) + _U32.pack(stride)
    body += _pad(len(body), 4) + _U32.pack(0)  # data_offset
    return body


def pack_labelled(labels: Sequence[str], values: Sequence[float], size: int = 1, stride: int = 1) -> bytes:
    """Return the CDR bytes of a ``std_msgs/Float64MultiArray`` with one layout dimension per label.

    ``pack_labelled(["chamber"], p, 3, 3)`` is the pressure message of ``builders.pressure_array``;
    ``pack_labelled(names, values)`` the controller state of ``builders.controller_state``.
    """
    body = _layout(tuple(labels), int(size), int(stride))
    n = len(values)
    body += _U32.pack(n)
    if n:
        body += _pad(len(body), 8) + struct.pack(f"<{n}d", *values)
    return _CDR_LE + body


def unpack_float64_data(data: bytes) -> tuple[float, ...]:
    """Return the ``data`` of a ``std_msgs/Float64MultiArray`` (any layout): ``decode``'s values, without its dicts."""
    view = memoryview(data)
    if bytes(view[:4]) != _CDR_LE:
        raise ValueError("not a little-endian CDR message")
    off = 0  # from the body start (CDR alignment is relative to it)
    body = view[4:]
    (dims,) = _U32.unpack_from(body, off)
    off += 4
    for _ in range(dims):
        off += -off % 4
        (length,) = _U32.unpack_from(body, off)
        off += 4 + length
        off += -off % 4
        off += 8  # size, stride
    off += -off % 4
    off += 4  # data_offset
    (n,) = _U32.unpack_from(body, off)
    off += 4
    if n:
        off += -off % 8
    if off + 8 * n > len(body):
        raise ValueError("truncated Float64MultiArray")
    return struct.unpack_from(f"<{n}d", body, off)


def unpack_stamped(data: bytes, n: int) -> tuple[int, str, tuple[float, ...]]:
    """Return ``(stamp ns, frame_id, the n float64 fields)`` of a Header + float64s message (see pack_stamped)."""
    view = memoryview(data)
    if bytes(view[:4]) != _CDR_LE:
        raise ValueError("not a little-endian CDR message")
    sec, nsec = _TIME.unpack_from(view, 4)
    (length,) = _U32.unpack_from(view, 12)
    frame = bytes(view[16 : 16 + length - 1]).decode("utf-8")
    off = 12 + length  # body offset after the string
    off += -off % 8
    values = struct.unpack_from(f"<{n}d", view, 4 + off)
    return sec * 1_000_000_000 + nsec, frame, values


def encode_topic(key: str, message: Mapping[str, Any]) -> bytes:
    """Return the CDR bytes of a message dict for contract topic ``key``."""
    return encode(contract.topic(key).type, message)


def decode_topic(key: str, data: bytes) -> dict[str, Any]:
    """Return the dict of CDR bytes received on contract topic ``key``."""
    return decode(contract.topic(key).type, data)


@lru_cache(maxsize=16)
def _setpoint_head(frame: str) -> bytes:
    """Header frame_id, joint_names [tip], one point, one transform (up to the aligned translation), as body bytes."""
    body = _string(b"\0" * 8, frame)
    body += _pad(len(body), 4) + _U32.pack(1)
    body = _string(body, M.SETPOINT_JOINT)
    body += _pad(len(body), 4) + _U32.pack(1)  # points
    body += _pad(len(body), 4) + _U32.pack(1)  # transforms
    return (body + _pad(len(body), 8))[8:]


def pack_setpoint(stamp_ns: int, frame: str, position: M.Vector, velocity: M.Vector, acceleration: M.Vector) -> bytes:
    """Return the CDR bytes of the set-point (``builders.setpoint``: MultiDOFJointTrajectory, one point)."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    if sec < 0:
        raise ValueError(f"a ROS time cannot be negative ({stamp_ns} ns)")
    px, py, pz = (float(v) for v in position)
    vx, vy, vz = (float(v) for v in velocity)
    ax, ay, az = (float(v) for v in acceleration)
    head = _TIME.pack(sec, nsec) + _setpoint_head(frame)
    # translation, rotation (identity); velocities: 1 twist; accelerations: 1 twist (the counts are uint32 at
    # offsets = 0 mod 8, so each twist needs 4 bytes of padding); time_from_start 0
    tail = struct.pack(
        "<7dI4x6dI4x6d2I",
        px,
        py,
        pz,
        0.0,
        0.0,
        0.0,
        1.0,
        1,
        vx,
        vy,
        vz,
        0.0,
        0.0,
        0.0,
        1,
        ax,
        ay,
        az,
        0.0,
        0.0,
        0.0,
        0,
        0,
    )
    return _CDR_LE + head + tail


def header_frame(data: bytes) -> str:
    """Return the ``header.frame_id`` of a CDR message that begins with a ``std_msgs/Header`` (stamped types)."""
    view = memoryview(data)
    if bytes(view[:4]) != _CDR_LE:
        raise ValueError("not a little-endian CDR message")
    (length,) = _U32.unpack_from(view, 12)  # after the encapsulation (4) and the stamp (8)
    if length == 0 or 16 + length > len(view):
        raise ValueError("truncated header frame_id")
    return bytes(view[16 : 16 + length - 1]).decode("utf-8")  # (the CDR string's NUL dropped)


def unpack_setpoint(data: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(stamp ns, position, velocity, acceleration)`` of a set-point message (first point).

    Reads any MultiDOFJointTrajectory (any frame, joint names, numbers of transforms, velocities and
    accelerations), as ``builders.setpoint_values`` does; raises ValueError when it has no point or
    no transform.
    """
    view = memoryview(data)
    if bytes(view[:4]) != _CDR_LE:
        raise ValueError("not a little-endian CDR message")
    sec, nsec = _TIME.unpack_from(view, 4)
    off = 8  # body offsets (after the encapsulation header)

    def u32() -> int:
        nonlocal off
        off += -off % 4
        (v,) = _U32.unpack_from(view, 4 + off)
        off += 4
        return v

    def skip_string() -> None:
        nonlocal off
        length = u32()  # (read first: u32 moves off)
        off += length

    def doubles(n: int) -> tuple[float, ...]:
        nonlocal off
        off += -off % 8
        v = struct.unpack_from(f"<{n}d", view, 4 + off)
        off += 8 * n
        return v

    skip_string()  # frame_id
    for _ in range(u32()):  # joint_names
        skip_string()
    if u32() < 1:
        raise ValueError("a set-point without a point")
    n_t = u32()
    if n_t < 1:
        raise ValueError("a set-point without a transform")
    position = doubles(7 * n_t)[:3]
    n_v = u32()
    velocity = doubles(6 * n_v)[:3] if n_v else (0.0, 0.0, 0.0)
    n_a = u32()
    acceleration = doubles(6 * n_a)[:3] if n_a else (0.0, 0.0, 0.0)
    return sec * 1_000_000_000 + nsec, np.array(position), np.array(velocity), np.array(acceleration)


class _Body:
    """A CDR message body being written: primitives aligned to their size from the body's start."""

    def __init__(self) -> None:
        self.b = bytearray()

    def align(self, n: int) -> None:
        self.b += b"\0" * (-len(self.b) % n)

    def u32(self, v: int) -> None:
        self.align(4)
        self.b += _U32.pack(v)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8")
        self.u32(len(raw) + 1)
        self.b += raw + b"\0"

    def array(self, values: np.ndarray, dtype: str) -> None:
        """Append the elements of a sequence of fixed-size float structs (count, then the values)."""
        a = np.ascontiguousarray(values, dtype=dtype)
        self.u32(a.shape[0] if a.ndim else 0)
        if a.size:
            self.align(a.itemsize)
            self.b += a.tobytes()


@lru_cache(maxsize=1)
def _marker_tail() -> bytes:
    """The fields of a Marker after ``colors``, all empty (starting 4-aligned)."""
    body = _Body()
    body.string("")  # texture_resource
    body.u32(0)  # texture.header.stamp
    body.u32(0)
    body.string("")  # texture.header.frame_id
    body.string("")  # texture.format
    body.u32(0)  # texture.data
    body.u32(0)  # uv_coordinates
    body.string("")  # text
    body.string("")  # mesh_resource
    body.string("")  # mesh_file.filename
    body.u32(0)  # mesh_file.data
    body.b += b"\0"  # mesh_use_embedded_materials
    return bytes(body.b)


_MARKER_HEAD = struct.Struct("<3i")  # id, type, action
_MARKER_POSE = struct.Struct("<10d4fiIB")  # pose (7), scale (3), color (4), lifetime, frame_locked


def pack_marker_array(stamp_ns: int, frame: str, markers: Sequence[Any]) -> bytes:
    """Return the CDR bytes of ``builders.marker_array`` (``visualization_msgs/MarkerArray``).

    The points and colours of a marker go in as one numpy block each (a TRIANGLE_LIST of the discs has
    hundreds of vertices); the bytes are ``messages.encode``'s of the ``marker_array`` dict (test/test_viz.py).
    """
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    if sec < 0:
        raise ValueError(f"a ROS time cannot be negative ({stamp_ns} ns)")
    body = _Body()
    body.u32(len(markers))
    for mk in markers:
        body.align(4)
        body.b += _TIME.pack(sec, nsec)
        body.string(frame)
        body.string(mk.ns)
        body.align(4)
        body.b += _MARKER_HEAD.pack(int(mk.id), int(mk.type), int(mk.action))
        body.align(8)
        body.b += _MARKER_POSE.pack(*(float(v) for v in (*mk.position, *mk.orientation, *mk.scale, *mk.color)), 0, 0, 0)
        body.array(mk.points, "<f8")
        body.array(mk.colors, "<f4")
        body.b += _marker_tail()  # colors end 4-aligned: the empty fields after them are always these bytes
    return _CDR_LE + bytes(body.b)


def pack_diagnostic_array(message: Mapping[str, Any]) -> bytes:
    """Return the CDR bytes of ``builders.diagnostic_array``'s dict (``diagnostic_msgs/DiagnosticArray``).

    The diagnostics carry some 40 key/value strings, too many for the generic encoder in the loop (docs/graph.md,
    "Realtime pacing").
    """
    stamp = message["header"]["stamp"]
    body = _Body()
    body.b += _TIME.pack(int(stamp["sec"]), int(stamp["nanosec"]))
    body.string(message["header"]["frame_id"])
    body.u32(len(message["status"]))
    for st in message["status"]:
        body.b.append(int(st["level"]))  # octet
        body.string(st["name"])
        body.string(st["message"])
        body.string(st["hardware_id"])
        body.u32(len(st["values"]))
        for kv in st["values"]:
            body.string(kv["key"])
            body.string(kv["value"])
    return _CDR_LE + bytes(body.b)


def pack_pose_array(stamp_ns: int, frame: str, positions: np.ndarray, quats_xyzw: Sequence[Sequence[float]]) -> bytes:
    """Return the CDR bytes of ``geometry_msgs/PoseArray`` (the bytes of ``builders.pose_array`` encoded)."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    if sec < 0:
        raise ValueError(f"a ROS time cannot be negative ({stamp_ns} ns)")
    rows = np.asarray(positions, dtype=float).reshape(-1, 3).tolist()
    if len(rows) != len(quats_xyzw):
        raise ValueError(f"{len(rows)} positions but {len(quats_xyzw)} orientations")
    body = _string(b"\0" * 8, frame)  # offsets from the body start: the stamp's 8 bytes, then frame_id
    body += _pad(len(body), 4) + _U32.pack(len(rows))  # the pose count, then the poses' float64s
    flat = [v for r, q in zip(rows, quats_xyzw) for v in (*r, *q)]
    if flat:
        body += _pad(len(body), 8)
    return _CDR_LE + _TIME.pack(sec, nsec) + body[8:] + struct.pack(f"<{len(flat)}d", *flat)


def state_messages(state: Any, t: float, backbone: bool) -> dict[str, bytes]:
    """Return the encoded state topics of a RodState at sim time ``t`` (clock, tip pose/twist/wrench[, backbone]).

    Each message is packed directly (``pack_stamped``, ``pack_pose_array``): this runs every period of the
    realtime loop, where the generic encoder's dicts cost more than the engine's step (docs/graph.md, "CPU per
    message").
    """
    ns = M.seconds_to_ns(t)
    base = contract.frames()["base"]
    out = {
        "clock": pack_clock(ns),
        "tip_pose": pack_stamped(ns, base, [*state.tip_position.tolist(), *state.tip_quaternion.tolist()]),
        "tip_twist": pack_stamped(ns, base, [*state.tip_velocity.tolist(), *state.tip_angular_velocity.tolist()]),
        "tip_wrench": pack_stamped(ns, base, [*state.tip_force.tolist(), *state.tip_moment.tolist()]),
    }
    if backbone:
        out["backbone"] = pack_pose_array(ns, base, state.r, quaternions_xyzw(state.R))
    return out
