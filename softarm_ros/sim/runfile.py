"""A run's file read into named columns (no ROS): a ``softarm simulate`` CSV or an MCAP recording.

MCAP files (one-process runs and ROS recordings alike) are read through :class:`softarm_ros.bag.BagReader` by
the contract's topic names; a graph recording's headerless topics are mapped onto sim time through its recorded
``/clock``. Used by ``softarm plot``, ``softarm demo`` and the shape figures (:mod:`softarm_ros.viz.shape`).
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np

from .. import contract
from ..arm.rotations import quaternion_tilt
from ..bag import BagReader
from ..errors import SoftarmError
from ..messages import builders as msgs

__all__ = ["load_run"]


def _load_csv(path: Path) -> dict[str, np.ndarray]:
    try:
        with path.open(encoding="utf-8", newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if not header or "t" not in header:
                raise SoftarmError(f"{path}: not a softarm simulate CSV (no header with a 't' column)")
            rows = [[float(x) for x in row] for row in reader if row]
    except OSError as exc:
        raise SoftarmError(f"{path}: cannot read ({exc.strerror})") from None
    except ValueError as exc:
        raise SoftarmError(f"{path}: malformed CSV row ({exc})") from None
    if not rows:
        raise SoftarmError(f"{path}: no rows")
    arr = np.asarray(rows, dtype=float)
    return {name: arr[:, j] for j, name in enumerate(header)}


def _tilt_deg(qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
    return np.degrees(quaternion_tilt(qx, qy))


def _load_mcap(path: Path) -> dict[str, np.ndarray]:
    names = {
        k: contract.topic(k).name
        for k in (
            "tip_pose",
            "setpoint",
            "pressure_cmd",
            "pressure_measured",
            "disturbance",
            "controller_state",
            "clock",
        )
    }
    series: dict[str, list[list[float]]] = {k: [] for k in names}
    headerless: set[str] = set()  # series timed by log time (Float64MultiArray has no header)
    with BagReader(path) as reader:
        reader.check_types({name: contract.topic(k).type for k, name in names.items()})  # else a KeyError below
        damage = reader.damage_report()
        if damage:
            print(f"softarm plot: warning: {damage}", file=sys.stderr)
        by_name = {v: k for k, v in names.items()}
        for message, data in reader.decoded(topics=list(names.values())):
            key = by_name[message.topic]
            if "header" in data:
                t = msgs.stamp_ns(data) * 1e-9
            else:
                t = message.log_time * 1e-9
                headerless.add(key)
            if key == "clock":
                c = data["clock"]
                series[key].append([t, c["sec"] + c["nanosec"] * 1e-9])
            elif key == "tip_pose":
                p, q = data["pose"]["position"], data["pose"]["orientation"]
                series[key].append([t, p["x"], p["y"], p["z"], q["x"], q["y"]])
            elif key == "setpoint":
                pos, _, _ = msgs.setpoint_values(data)
                series[key].append([t, *pos])
            elif key in ("pressure_cmd", "pressure_measured"):
                series[key].append([t, *msgs.pressures(data)])
            elif key == "disturbance":
                w = data["wrench"]
                series[key].append(
                    [
                        t,
                        w["force"]["x"],
                        w["force"]["y"],
                        w["force"]["z"],
                        w["torque"]["x"],
                        w["torque"]["y"],
                        w["torque"]["z"],
                    ]
                )
            else:  # controller_state: time from the log (Float64MultiArray has no header)
                values = msgs.labelled_values(data)
                series[key].append([t, values.get("e1_z", math.nan)])
    if not series["tip_pose"]:
        raise SoftarmError(f"{path}: no {names['tip_pose']} messages to plot")
    clock = np.asarray(series.pop("clock"))
    if len(clock):
        # A graph recording logs at wall time while the stamps are sim time: the recorded /clock maps one onto the
        # other (a one-process run logs at sim time, where this is the identity).
        clock = clock[np.argsort(clock[:, 0], kind="stable")]
        for key in headerless - {"clock"}:
            for row in series[key]:
                row[0] = float(np.interp(row[0], clock[:, 0], clock[:, 1]))
    pose = np.asarray(series["tip_pose"])
    out = {
        "t": pose[:, 0],
        "tip_x": pose[:, 1],
        "tip_y": pose[:, 2],
        "tip_z": pose[:, 3],
        "tilt_deg": _tilt_deg(pose[:, 4], pose[:, 5]),
    }
    t_pose = out["t"]

    def on_pose_times(rows: list[list[float]], col: int) -> np.ndarray:
        arr = np.asarray(rows)
        return np.interp(t_pose, arr[:, 0], arr[:, col])  # recordings may stamp topics at other instants

    if series["setpoint"]:
        out["z_des"] = on_pose_times(series["setpoint"], 3)
        out["e1"] = out["tip_z"] - out["z_des"]
    if series["pressure_cmd"]:
        for i in range(3):
            out[f"p{i + 1}_cmd"] = on_pose_times(series["pressure_cmd"], i + 1)
    if series["pressure_measured"]:  # the regulators' measured pressures: what the chambers held (p1..p3)
        for i in range(3):
            out[f"p{i + 1}"] = on_pose_times(series["pressure_measured"], i + 1)
    if series["disturbance"]:
        for j, name in enumerate(("dist_fx", "dist_fy", "dist_fz", "dist_mx", "dist_my", "dist_mz")):
            out[name] = on_pose_times(series["disturbance"], j + 1)
    return out


def load_run(path: str | Path) -> dict[str, np.ndarray]:
    """Read a run (CSV or MCAP) into named columns (``t``, ``tip_z``, ``z_des``, ``p1_cmd``...)."""
    path = Path(path)
    if not path.is_file():
        raise SoftarmError(f"{path}: no such file")
    if path.suffix.lower() == ".csv":
        return _load_csv(path)
    if path.suffix.lower() == ".mcap":
        return _load_mcap(path)
    raise SoftarmError(f"{path}: expected a .csv or .mcap file")
