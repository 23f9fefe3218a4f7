"""``softarm plot RUN.mcap|RUN.csv --out FIG.png``: the paper's panels for a run (``--shape``: the arm, cli/shape.py).

Panels (paper Fig. 7-15): tip z against its set-point, the error, the three chamber pressures, and,
when the run has one, the tip disturbance with the tip tilt. CSV files are ``softarm simulate``'s;
MCAP files are read through :class:`softarm_ros.bag.BagReader` (one-process runs and ROS recordings
alike, by the contract's topic names).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from ..errors import SoftarmError
from ..rotations import quaternion_tilt
from . import shape

__all__ = ["add_arguments", "load_run", "plot_run", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument("run", nargs="?", metavar="RUN.mcap|RUN.csv",
                        help="a run written by softarm simulate (or a recording)")
    parser.add_argument("--sweep", default=None, metavar="RESULTS.csv",
                        help="instead of a run: the metrics of a softarm sweep against its parameters")
    parser.add_argument("--out", required=True, metavar="FIG.png", help="figure file to write (PNG, PDF, SVG)")
    parser.add_argument("--title", default=None, help="figure title (default: the run's file name)")
    shape.add_arguments(parser)  # --shape, --times (cli/shape.py)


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
    from .. import contract
    from ..bag import BagReader
    from ..bag import messages as msgs

    names = {k: contract.topic(k).name for k in ("tip_pose", "setpoint", "pressure_cmd", "disturbance",
                                                  "controller_state", "clock")}
    series: dict[str, list[list[float]]] = {k: [] for k in names}
    headerless: set[str] = set()  # series timed by log time (Float64MultiArray has no header)
    with BagReader(path) as reader:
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
            elif key == "pressure_cmd":
                series[key].append([t, *msgs.pressures(data)])
            elif key == "disturbance":
                w = data["wrench"]
                series[key].append([t, w["force"]["x"], w["force"]["y"], w["force"]["z"],
                                    w["torque"]["x"], w["torque"]["y"], w["torque"]["z"]])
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
    out = {"t": pose[:, 0], "tip_x": pose[:, 1], "tip_y": pose[:, 2], "tip_z": pose[:, 3],
           "tilt_deg": _tilt_deg(pose[:, 4], pose[:, 5])}
    t = out["t"]

    def on_pose_times(rows: list[list[float]], col: int) -> np.ndarray:
        arr = np.asarray(rows)
        return np.interp(t, arr[:, 0], arr[:, col])  # recordings may stamp topics at other instants

    if series["setpoint"]:
        out["z_des"] = on_pose_times(series["setpoint"], 3)
        out["e1"] = out["tip_z"] - out["z_des"]
    if series["pressure_cmd"]:
        for i in range(3):
            out[f"p{i + 1}_cmd"] = on_pose_times(series["pressure_cmd"], i + 1)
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


def plot_run(data: dict[str, np.ndarray], out: str | Path, title: str = "") -> Path:
    """Draw the panels of a run and save the figure; return its path."""
    from ..figures import pyplot, save_figure

    plt = pyplot()

    t = data["t"]
    pressures = [data.get(f"p{i}_cmd", data.get(f"p{i}")) for i in (1, 2, 3)]
    has_sp = "z_des" in data
    dist_keys = ("dist_fx", "dist_fy", "dist_fz", "dist_mx", "dist_my", "dist_mz")
    has_dist = all(k in data for k in dist_keys) and any(np.any(data[k] != 0.0) for k in dist_keys)
    panels = ["z"] + (["e"] if has_sp else []) + (["p"] if pressures[0] is not None else []) \
        + (["d"] if has_dist else [])
    fig, axes = plt.subplots(len(panels), 1, figsize=(8.0, 2.3 * len(panels) + 0.6), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for ax, panel in zip(axes, panels):
        if panel == "z":
            ax.plot(t, 1e3 * data["tip_z"], color="C0", lw=1.4, label="tip z")
            if has_sp:
                ax.plot(t, 1e3 * data["z_des"], color="k", lw=1.0, ls="--", label="set-point z_des")
            ax.set_ylabel("z (mm)")
        elif panel == "e":
            ax.plot(t, 1e3 * data["e1"], color="C3", lw=1.0, label="e1 = z - z_des")
            ax.set_ylabel("error (mm)")
        elif panel == "p":
            for i, p in enumerate(pressures):
                ax.plot(t, 1e-3 * p, lw=1.2, ls=("-", "--", ":")[i], label=f"P{i + 1}")
            ax.set_ylabel("pressure (kPa)")
        else:
            ax.plot(t, data["dist_fz"], color="C4", lw=1.2, label="force z (N)")
            for key, lab, st in (("dist_fx", "force x (N)", "--"), ("dist_my", "moment y (N m)", ":")):
                if np.any(data[key] != 0.0):
                    ax.plot(t, data[key], color="C4", lw=1.0, ls=st, label=lab)
            ax.set_ylabel("disturbance")
            if "tilt_deg" in data:
                tw = ax.twinx()
                tw.plot(t, data["tilt_deg"], color="C2", lw=1.0, label="tip tilt (deg)")
                tw.set_ylabel("tilt (deg)", color="C2")
                tw.legend(loc="upper right", fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left" if panel != "d" else "lower left", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, out, "--out")


def run(args: argparse.Namespace) -> int:
    """Plot the run (or, with ``--shape``, its arm's shape; with ``--sweep``, a sweep's results)."""
    if args.sweep:
        from ..sweep.plot import plot_sweep

        plot_sweep(args.sweep, args.out, args.title or "")
        return 0
    if not args.run:
        raise SoftarmError("give a run (RUN.mcap or RUN.csv) or --sweep RESULTS.csv")
    if getattr(args, "shape", False):
        return shape.run(args)
    if getattr(args, "times", None) is not None:
        raise SoftarmError("--times goes with --shape")
    data = load_run(args.run)
    plot_run(data, args.out, args.title if args.title is not None else Path(args.run).name)
    return 0
