"""``softarm plot RUN.mcap|RUN.csv --out FIG.png``: the paper's panels for a run (``--shape``: the arm, cli/shape.py).

Panels (paper Fig. 7-15): tip z against its set-point, the error, the three chamber pressures, and,
when the run has one, the tip disturbance with the tip tilt. CSV files are ``softarm simulate``'s;
MCAP files (one-process runs and ROS recordings alike) are read by :func:`softarm_ros.sim.runfile.load_run`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..errors import SoftarmError
from ..figures import pyplot, save_figure
from ..sim.runfile import load_run
from ..sweep.plot import plot_sweep
from . import shape

__all__ = ["add_arguments", "plot_run", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument(
        "run", nargs="?", metavar="RUN.mcap|RUN.csv", help="a run written by softarm simulate (or a recording)"
    )
    parser.add_argument(
        "--sweep",
        default=None,
        metavar="RESULTS.csv",
        help="instead of a run: the metrics of a softarm sweep against its parameters",
    )
    parser.add_argument("--out", required=True, metavar="FIG.png", help="figure file to write (PNG, PDF, SVG)")
    parser.add_argument("--title", default=None, help="figure title (default: the run's file name)")
    shape.add_arguments(parser)  # --shape, --times (cli/shape.py)
    parser.add_argument(
        "--xy",
        action="store_true",
        help="a 3-D run's tip path in the x-y plane beside the 3-D tracking error (controller.mode: position3d)",
    )


def plot_run(data: dict[str, np.ndarray], out: str | Path, title: str = "") -> Path:
    """Draw the panels of a run and save the figure; return its path."""
    plt = pyplot()

    t = data["t"]
    pressures = [data.get(f"p{i}_cmd", data.get(f"p{i}")) for i in (1, 2, 3)]
    has_sp = "z_des" in data
    dist_keys = ("dist_fx", "dist_fy", "dist_fz", "dist_mx", "dist_my", "dist_mz")
    has_dist = all(k in data for k in dist_keys) and any(np.any(data[k] != 0.0) for k in dist_keys)
    panels = (
        ["z"] + (["e"] if has_sp else []) + (["p"] if pressures[0] is not None else []) + (["d"] if has_dist else [])
    )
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
                if p is None:
                    continue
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


def plot_xy(data: dict[str, np.ndarray], out: str | Path, title: str = "") -> Path:
    """Draw the tip path and the set-point in the x-y plane and the 3-D error |r_L - r_des| over time; save it."""
    if "x_des" not in data:
        raise SoftarmError("--xy needs a closed-loop run (columns x_des, y_des, z_des)")
    plt = pyplot()
    t = data["t"]
    tip = np.stack([data["tip_x"], data["tip_y"], data["tip_z"]], axis=1)
    des = np.stack([data["x_des"], data["y_des"], data["z_des"]], axis=1)
    err = np.linalg.norm(tip - des, axis=1)
    fig, (path, error) = plt.subplots(1, 2, figsize=(12.0, 5.0))
    path.plot(1e3 * des[:, 0], 1e3 * des[:, 1], color="k", lw=1.0, ls="--", label="set-point")
    path.plot(1e3 * tip[:, 0], 1e3 * tip[:, 1], color="C0", lw=1.2, label="tip")
    path.set(xlabel="x (mm)", ylabel="y (mm)", title="tip path, top view (base frame)")
    path.set_aspect("equal")
    path.grid(True, alpha=0.3)
    path.legend(fontsize=8)
    error.semilogy(t, np.maximum(1e3 * err, 1e-6), color="C3", lw=1.0)
    error.set(xlabel="t (s)", ylabel="|r_L - r_des| (mm)", title="3-D tracking error")
    error.grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, out, "--out")


def run(args: argparse.Namespace) -> int:
    """Plot the run (or, with ``--shape``, its arm's shape; with ``--sweep``, a sweep's results)."""
    if args.sweep:
        plot_sweep(args.sweep, args.out, args.title or "")
        return 0
    if not args.run:
        raise SoftarmError("give a run (RUN.mcap or RUN.csv) or --sweep RESULTS.csv")
    if getattr(args, "shape", False):
        return shape.run(args)
    if getattr(args, "times", None) is not None:
        raise SoftarmError("--times goes with --shape")
    data = load_run(args.run)
    title = args.title if args.title is not None else Path(args.run).name
    if getattr(args, "xy", False):
        plot_xy(data, args.out, title)
        return 0
    plot_run(data, args.out, title)
    return 0
