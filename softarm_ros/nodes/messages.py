"""Library values -> CDR bytes for the nodes, through ``softarm_ros.bag.messages`` (THE place for messages).

The nodes publish serialized messages (``Publisher.publish(bytes)``) built by ``bag.messages`` and
encoded by ``bag.encode``, so the ROS graph and the one-process runner write the same bytes; they
subscribe with ``raw=True`` and read the decoded dicts with ``bag.messages``' readers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .. import contract
from ..bag import messages as M
from ..bag.cdr import decode, encode
from ..model import Wrench
from ..model.rotations import quaternion_xyzw

__all__ = ["decode_topic", "encode_topic", "state_messages", "wrench_from_dict"]


def encode_topic(key: str, message: Mapping[str, Any]) -> bytes:
    """Return the CDR bytes of a message dict for contract topic ``key``."""
    return encode(contract.topic(key).type, message)


def decode_topic(key: str, data: bytes) -> dict[str, Any]:
    """Return the dict of CDR bytes received on contract topic ``key``."""
    return decode(contract.topic(key).type, data)


def state_messages(state: Any, t: float, backbone: bool) -> dict[str, bytes]:
    """Return the encoded state topics of a RodState at sim time ``t`` (clock, tip pose/twist/wrench[, backbone])."""
    ns = M.seconds_to_ns(t)
    base = contract.frames()["base"]
    out = {
        "clock": encode_topic("clock", M.clock(ns)),
        "tip_pose": encode_topic("tip_pose", M.pose_stamped(ns, base, state.tip_position, state.tip_quaternion)),
        "tip_twist": encode_topic("tip_twist", M.twist_stamped(ns, base, state.tip_velocity,
                                                               state.tip_angular_velocity)),
        "tip_wrench": encode_topic("tip_wrench", M.wrench_stamped(ns, base, state.tip_force, state.tip_moment)),
    }
    if backbone:
        quats = [quaternion_xyzw(R) for R in state.R]
        out["backbone"] = encode_topic("backbone", M.pose_array(ns, base, state.r, quats))
    return out


def _xyz(v: Mapping[str, float]) -> tuple[float, float, float]:
    return float(v["x"]), float(v["y"]), float(v["z"])


def wrench_from_dict(msg: Mapping[str, Any]) -> Wrench | None:
    """Return the disturbance of a decoded WrenchStamped (frame softarm_tip = body), None if not finite."""
    f = _xyz(msg["wrench"]["force"])
    m = _xyz(msg["wrench"]["torque"])
    if not all(math.isfinite(v) for v in f + m):
        return None
    frame = "body" if msg["header"]["frame_id"] == contract.frames()["tip"] else "base"
    return Wrench(f, m, frame)


def vec(v: Mapping[str, float]) -> np.ndarray:
    """Return a decoded Vector3/Point as an array."""
    return np.array(_xyz(v))


def quat(q: Mapping[str, float]) -> np.ndarray:
    """Return a decoded Quaternion as ``[x, y, z, w]``."""
    return np.array([float(q["x"]), float(q["y"]), float(q["z"]), float(q["w"])])


def stamp_s(msg: Mapping[str, Any]) -> float:
    """Return a decoded message's stamp in seconds."""
    return M.stamp_ns(msg) * 1e-9


def as_list(values: Sequence[float]) -> list[float]:
    """Return floats."""
    return [float(v) for v in values]
