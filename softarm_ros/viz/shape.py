"""The arm's shape from a run: backbone frames read from a recording, side/top view figures, animations (no ROS).

A recording (``softarm simulate --out``, ``softarm bringup --record``) holds the backbone as
``geometry_msgs/PoseArray`` messages stamped with sim time; :func:`load_shapes` reads them, with the
set-point, the tip and the pressures (through :func:`softarm_ros.sim.runfile.load_run`, which maps a graph
recording's headerless topics onto sim time). A ``softarm simulate`` CSV holds the tip only, one row per
step, no backbone: :func:`load_shapes` then returns no frames, and :func:`plot_shapes` draws the tip's
path and the tip at the chosen times instead of the arm (the figure says so).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import contract
from ..bag import BagReader
from ..errors import SoftarmError
from ..figures import pyplot, save_figure
from ..messages import builders as msgs
from ..sim.runfile import load_run

__all__ = ["Shapes", "animate", "default_times", "frame_times", "load_shapes", "plot_shapes"]

HOLD = 0.05  # s: a set-point constant for this long before it moves counts as a held one (a "change" follows)
MOVE = 1e-7  # m: a set-point move smaller than this per sample is no change
MAX_DEFAULT_TIMES = 10
TOP_SPAN = 20.0  # mm: the top view shows at least +-20 mm around the base


@dataclass
class Shapes:
    """A run's backbone frames and time series (SI units; times in s of sim time)."""

    source: Path
    t: np.ndarray  # (K,) stamps of the backbone frames
    r: np.ndarray  # (K, N+1, 3) section positions, base frame
    series: dict[str, np.ndarray]  # t, tip_x/y/z, z_des, p1_cmd..p3_cmd (as softarm plot reads them)
    setpoint_t: np.ndarray  # (M,) stamps of the set-point messages
    setpoint: np.ndarray  # (M, 3) set-point positions

    @property
    def has_backbone(self) -> bool:
        """Whether the run holds the backbone (an MCAP recording) or only the tip (a CSV)."""
        return len(self.t) > 0

    def frame_at(self, t: float) -> int:
        """Return the index of the backbone frame nearest ``t``."""
        return int(np.argmin(np.abs(self.t - t)))

    def setpoint_at(self, t: float) -> np.ndarray | None:
        """Return the newest set-point at ``t`` (None in an open-loop run)."""
        if not len(self.setpoint_t):
            return None
        i = int(np.searchsorted(self.setpoint_t, t + 1e-12, side="right")) - 1
        return self.setpoint[max(i, 0)]

    def tip_at(self, t: float) -> np.ndarray:
        """Return the tip position at ``t`` (nearest sample)."""
        s = self.series
        i = int(np.argmin(np.abs(s["t"] - t)))
        return np.array([s["tip_x"][i], s["tip_y"][i], s["tip_z"][i]])

    @property
    def span(self) -> tuple[float, float]:
        """Return the first and last time of the run."""
        ts = self.t if self.has_backbone else self.series["t"]
        return float(ts[0]), float(ts[-1])


def load_shapes(path: str | Path) -> Shapes:
    """Read a run (MCAP recording or ``softarm simulate`` CSV) for the shape figures."""
    path = Path(path)
    series = load_run(path)  # checks the file and its kind; one-line errors
    if path.suffix.lower() == ".csv":
        des = np.column_stack([series[k] for k in ("x_des", "y_des", "z_des")]) if "x_des" in series else None
        return Shapes(
            path,
            np.zeros(0),
            np.zeros((0, 0, 3)),
            series,
            series["t"] if des is not None else np.zeros(0),
            des if des is not None else np.zeros((0, 3)),
        )

    names = {contract.topic(k).name: k for k in ("backbone", "setpoint")}
    t_bb: list[float] = []
    r_bb: list[list[list[float]]] = []
    t_sp: list[float] = []
    sp: list[list[float]] = []
    with BagReader(path) as reader:
        reader.check_types({name: contract.topic(k).type for name, k in names.items()})  # else a KeyError below
        for message, data in reader.decoded(topics=list(names)):
            t = msgs.stamp_ns(data) * 1e-9
            if names[message.topic] == "backbone":
                t_bb.append(t)
                r_bb.append([[p["position"]["x"], p["position"]["y"], p["position"]["z"]] for p in data["poses"]])
            else:
                t_sp.append(t)
                sp.append(msgs.setpoint_values(data)[0])
    if not t_bb:
        raise SoftarmError(f"{path}: no {contract.topic('backbone').name} messages: the recording holds no shape")
    order = np.argsort(t_bb, kind="stable")
    t_arr, keep = np.unique(np.asarray(t_bb)[order], return_index=True)  # S_0 may be sent more than once
    r_arr = np.asarray(r_bb, dtype=float)[order][keep]
    sp_order = np.argsort(t_sp, kind="stable")
    return Shapes(
        path,
        t_arr,
        r_arr,
        series,
        np.asarray(t_sp, dtype=float)[sp_order],
        np.asarray(sp, dtype=float).reshape(-1, 3)[sp_order],
    )


def default_times(shapes: Shapes) -> list[float]:
    """Return the start, the end and each set-point change (the last held instant before the set-point moves)."""
    t0, t1 = shapes.span
    times = [t0]
    ts, sp = shapes.setpoint_t, shapes.setpoint
    if len(ts) > 1:
        moving = np.linalg.norm(np.diff(sp, axis=0), axis=1) > MOVE
        held_since = ts[0]
        for i, m in enumerate(moving):
            if not m:
                continue
            if ts[i] - held_since >= HOLD and t0 < ts[i] < t1:
                times.append(float(ts[i]))
            held_since = ts[i + 1]
    times.append(t1)
    times = sorted(set(times))
    if len(times) > MAX_DEFAULT_TIMES:  # a continuously moving set-point: evenly spread instead
        times = list(np.linspace(t0, t1, MAX_DEFAULT_TIMES))
    return times


def _check_times(shapes: Shapes, times: Sequence[float], option: str) -> list[float]:
    t0, t1 = shapes.span
    out = []
    for t in times:
        if not t0 - 1e-9 <= t <= t1 + 1e-9:
            raise SoftarmError(f"{option} {t:g}: outside the run ({t0:g} .. {t1:g} s)")
        out.append(float(t))
    return out


def plot_shapes(
    shapes: Shapes, out: str | Path, times: Sequence[float] | None = None, title: str = "", option: str = "--times"
) -> Path:
    """Draw the backbone in side (x-z) and top (x-y) views at ``times`` (default :func:`default_times`); save."""
    plt = pyplot()
    times = default_times(shapes) if times is None else _check_times(shapes, times, option)
    fig, (side, top) = plt.subplots(1, 2, figsize=(10.0, 5.2), gridspec_kw={"width_ratios": [1.0, 1.0]})
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(times)))
    for t, c in zip(times, colors):
        sp = shapes.setpoint_at(t)
        if shapes.has_backbone:
            r = 1e3 * shapes.r[shapes.frame_at(t)]
            label = f"t = {shapes.t[shapes.frame_at(t)]:.3f} s"
            side.plot(r[:, 0], r[:, 2], "-", color=c, lw=2.0, label=label)
            top.plot(r[:, 0], r[:, 1], "-", color=c, lw=2.0)
            side.plot(r[-1, 0], r[-1, 2], "o", color=c, ms=4)
            top.plot(r[-1, 0], r[-1, 1], "o", color=c, ms=4)
        else:
            tip = 1e3 * shapes.tip_at(t)
            side.plot(tip[0], tip[2], "o", color=c, ms=5, label=f"tip, t = {t:.3f} s")
            top.plot(tip[0], tip[1], "o", color=c, ms=5)
        if sp is not None:
            side.plot(1e3 * sp[0], 1e3 * sp[2], "x", color=c, ms=9, mew=2)
            top.plot(1e3 * sp[0], 1e3 * sp[1], "x", color=c, ms=9, mew=2)
    if not shapes.has_backbone:
        s = shapes.series
        side.plot(1e3 * s["tip_x"], 1e3 * s["tip_z"], "-", color="0.6", lw=0.8, label="tip path")
        top.plot(1e3 * s["tip_x"], 1e3 * s["tip_y"], "-", color="0.6", lw=0.8)
    if len(shapes.setpoint_t):
        side.plot([], [], "x", color="k", ms=8, mew=2, label="set-point")
    side.plot([0.0], [0.0], "ks", ms=6)
    top.plot([0.0], [0.0], "ks", ms=6)
    side.set(xlabel="x (mm)", ylabel="z (mm)", title="side view (x-z)")
    top.set(xlabel="x (mm)", ylabel="y (mm)", title="top view (x-y)")
    for ax in (side, top):
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    top.update_datalim([[-TOP_SPAN, -TOP_SPAN], [TOP_SPAN, TOP_SPAN]])  # an upright arm is a dot from above
    top.autoscale_view()
    side.legend(loc="best", fontsize=8)
    note = "" if shapes.has_backbone else " (CSV: tip only, no backbone; record with --out RUN.mcap for the arm)"
    fig.suptitle((title or shapes.source.name) + note, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out, "--out")


def frame_times(shapes: Shapes, fps: float, speed: float) -> np.ndarray:
    """Return the sim times of an animation's frames: every ``speed / fps`` s from the start to the end."""
    t0, t1 = shapes.span
    n = int(np.floor((t1 - t0) * fps / speed + 1e-9)) + 1
    return t0 + np.arange(n) * (speed / fps)


def animate(
    shapes: Shapes, out: str | Path, fps: float = 20.0, speed: float = 1.0, progress: Callable[[int], Any] | None = None
) -> tuple[Path, int]:
    """Render the moving arm (side view) beside tip z and the pressures; GIF or MP4. Return (path, frames).

    ``progress(n)`` is called after each frame (a progress bar's update).
    """
    from matplotlib import animation  # matplotlib: an optional dependency (softarm animate)

    out = Path(out)
    kind = out.suffix.lower()
    if kind not in (".gif", ".mp4"):
        raise SoftarmError(f"--out {out}: expected a .gif or .mp4 file")
    if not shapes.has_backbone:
        raise SoftarmError(
            f"{shapes.source}: no backbone in this run (a CSV holds the tip only): animate a recording "
            "(softarm simulate --out RUN.mcap, or softarm bringup --record)"
        )
    if kind == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise SoftarmError(f"--out {out}: an MP4 needs ffmpeg on PATH, which is not there; write a .gif instead")
    plt = pyplot()
    times = frame_times(shapes, fps, speed)
    s = shapes.series
    fig = plt.figure(figsize=(10.0, 4.8), dpi=80)
    grid = fig.add_gridspec(2, 2, width_ratios=[1.0, 1.4])
    arm = fig.add_subplot(grid[:, 0])
    axz = fig.add_subplot(grid[0, 1])
    axp = fig.add_subplot(grid[1, 1], sharex=axz)
    r_all = 1e3 * shapes.r
    pad = 10.0
    top_z = r_all[..., 2].max() + 2 * pad
    half = max(np.abs(r_all[..., 0]).max() + pad, 0.3 * top_z)  # a panel not much narrower than the arm is tall
    arm.set_xlim(-half, half)
    arm.set_ylim(-pad, top_z)
    arm.set_aspect("equal", adjustable="box")
    arm.set(xlabel="x (mm)", ylabel="z (mm)", title="arm, side view (x-z)")
    arm.grid(True, alpha=0.3)
    arm.plot([0.0], [0.0], "ks", ms=6)
    (line,) = arm.plot([], [], "-", color="C0", lw=3.0)
    (tip,) = arm.plot([], [], "o", color="C0", ms=5)
    (sp_mark,) = arm.plot([], [], "x", color="k", ms=9, mew=2, label="set-point")
    stamp = arm.text(0.02, 0.97, "", transform=arm.transAxes, va="top", fontsize=9)
    axz.plot(s["t"], 1e3 * s["tip_z"], color="C0", lw=1.2, label="tip z")
    if "z_des" in s:
        axz.plot(s["t"], 1e3 * s["z_des"], "k--", lw=1.0, label="set-point z")
    axz.set_ylabel("z (mm)")
    for ax in (axz, axp):
        ax.ticklabel_format(axis="y", useOffset=False)
    axz.legend(loc="lower right", fontsize=8)
    axz.grid(True, alpha=0.3)
    pressures = [s.get(f"p{i}_cmd", s.get(f"p{i}")) for i in (1, 2, 3)]
    for i, p in enumerate(pressures):
        if p is not None:
            axp.plot(s["t"], 1e-3 * p, lw=1.1, ls=("-", "--", ":")[i], label=f"P{i + 1}")
    axp.set(xlabel="t (s)", ylabel="pressure (kPa)")
    axp.legend(loc="upper right", fontsize=8)
    axp.grid(True, alpha=0.3)
    cursors = [ax.axvline(times[0], color="C3", lw=1.0) for ax in (axz, axp)]
    fig.tight_layout()

    def draw(k: int) -> None:
        t = float(times[k])
        r = r_all[shapes.frame_at(t)]
        line.set_data(r[:, 0], r[:, 2])
        tip.set_data([r[-1, 0]], [r[-1, 2]])
        sp = shapes.setpoint_at(t)
        sp_mark.set_data(([1e3 * sp[0]], [1e3 * sp[2]]) if sp is not None else ([], []))
        stamp.set_text(f"t = {t:.3f} s")
        for c in cursors:
            c.set_xdata([t, t])

    rate = max(1, round(fps))  # the writers take whole frames per second (the frame times use fps as given)
    writer = animation.PillowWriter(fps=rate) if kind == ".gif" else animation.FFMpegWriter(fps=rate)
    try:
        with writer.saving(fig, str(out), dpi=80):
            for k in range(len(times)):
                draw(k)
                writer.grab_frame()
                if progress is not None:
                    progress(1)
    except OSError as exc:
        raise SoftarmError(f"--out {out}: cannot write ({exc.strerror or exc})") from None
    finally:
        plt.close(fig)
    return out, len(times)
