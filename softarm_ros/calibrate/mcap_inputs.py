"""MCAP recordings as the rows of the registration and regulator CSVs (docs/real-arm.md "The file").

- registration: each ``geometry_msgs/PoseStamped`` on the pose topic (default ``/softarm/mocap/pose``) is a
  row at its header stamp, with the chamber pressures of the latest message on the pressure topic (default:
  ``pressure_measured`` where recorded, else ``pressure_cmd``) logged at or before it;
- regulators: each measured-pressure message is a row at its log time, with the latest command logged at or
  before it (so the recorder's and the transport's delay count into the dead time: both topics go through one
  recorder, on one clock).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .. import contract
from ..bag import BagReader
from ..errors import CalibrationError, SoftarmError
from ..messages.builders import pressures, stamp_ns

__all__ = ["MOCAP_TOPIC", "pose_rows", "pressure_rows"]

MOCAP_TOPIC = contract.topic("mocap_pose").name  # the sensor emulator's topic; a capture driver's is remapped or named


def _names() -> tuple[str, str]:
    return contract.topic("pressure_cmd").name, contract.topic("pressure_measured").name


def _require(path: Path, reader: BagReader, name: str, what: str, option: str) -> None:
    info = reader.topics.get(name)
    if info is None or info.count == 0:
        known = ", ".join(sorted(reader.topics)) or "none"
        raise CalibrationError(f"{path}: no {what} on {name} (topics: {known}; {option} names another)")


def _open(path: Path) -> BagReader:
    if not path.is_file():
        raise CalibrationError(f"{path}: no such file")
    try:
        return BagReader(path)
    except SoftarmError as exc:
        raise CalibrationError(str(exc)) from None


def pose_rows(path: str | Path, pose_topic: str = MOCAP_TOPIC, pressure_topic: str = "auto") -> np.ndarray:
    """Rows ``t,p1,p2,p3,x,y,z,qx,qy,qz,qw`` (n, 11) from a recording (see the module docstring)."""
    path = Path(path)
    cmd, measured = _names()
    with _open(path) as reader:
        _require(path, reader, pose_topic, "marker poses", "--pose-topic")
        if pressure_topic == "auto":
            info = reader.topics.get(measured)
            pressure_topic = measured if info is not None and info.count else cmd
        _require(path, reader, pressure_topic, "pressures", "--pressure-topic")
        latest: list[float] | None = None
        rows: dict[int, list[float]] = {}
        try:
            for m, data in reader.decoded(topics=[pose_topic, pressure_topic]):
                if m.topic == pressure_topic:
                    latest = pressures(data)
                elif latest is not None:
                    p, q = data["pose"]["position"], data["pose"]["orientation"]
                    pose = [float(p[k]) for k in "xyz"] + [float(q[k]) for k in ("x", "y", "z", "w")]
                    rows.setdefault(stamp_ns(data), [*latest, *pose])  # a repeated stamp: the first pose
        except (KeyError, ValueError, TypeError) as exc:
            raise CalibrationError(f"{path}: a recorded message is not a pose or a pressure ({exc})") from None
    if not rows:
        raise CalibrationError(f"{path}: no marker pose on {pose_topic} after the first pressure on {pressure_topic}")
    return np.array([[1e-9 * t, *rows[t]] for t in sorted(rows)])


def pressure_rows(path: str | Path) -> np.ndarray:
    """Rows ``t,p1_cmd,p2_cmd,p3_cmd,p1,p2,p3`` (n, 7) from a recording (see the module docstring)."""
    path = Path(path)
    cmd, measured = _names()
    out: list[list[float]] = []
    with _open(path) as reader:
        _require(path, reader, cmd, "commanded pressures", "the CSV form")
        _require(path, reader, measured, "measured pressures", "the CSV form")
        latest: list[float] | None = None
        last_t: int | None = None
        try:
            for m, data in reader.decoded(topics=[cmd, measured]):
                values: Any = pressures(data)
                if m.topic == cmd:
                    latest = values
                elif latest is not None and m.log_time != last_t:
                    out.append([1e-9 * m.log_time, *latest, *values])
                    last_t = m.log_time
        except (KeyError, ValueError, TypeError) as exc:
            raise CalibrationError(f"{path}: a recorded pressure message is not three pressures ({exc})") from None
    if not out:
        raise CalibrationError(f"{path}: no measured pressure on {measured} after the first command on {cmd}")
    return np.array(out)
