"""``softarm demo`` (what ``make demo`` runs): the set-point scenario through the real ROS 2 graph.

Runs ``config/scenarios/setpoint.yaml`` with ``softarm bringup`` (simulator, controller and trajectory
as separate processes over loopback DDS, recorded by the recorder), writes
``runs/<scenario>-<time>.mcap`` and the PNG figure (``softarm plot``), and prints a summary: RMS error
after the first step, overshoot and settling time of each step, the real-time factor, the files.
The default pacing is lockstep (deterministic, equal to ``softarm simulate``); ``--mode realtime``
runs it against the wall clock.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from ..errors import SoftarmError
from ..graph import run_graph
from ..paths import config_path
from ..rosenv import user_ros_env
from ..sim.metrics import step_metrics, tracking_metrics
from ..sim.runfile import load_run
from ..sim.scenario import load_scenario
from .plot import plot_run

__all__ = ["add_arguments", "run"]


def _real_time_factor(status: dict) -> str:
    """The simulator's real-time factor from its final status (data, not its log), '?' when it wrote none."""
    try:
        rtf = float(status["real_time_factor"])
    except (KeyError, TypeError, ValueError):
        return "?"
    return f"{rtf:.3g}" if math.isfinite(rtf) else "?"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the demo options."""
    parser.add_argument("--scenario", default=str(config_path("scenarios/setpoint.yaml")), help="scenario file")
    parser.add_argument(
        "--mode",
        choices=("lockstep", "realtime", "fast"),
        default="lockstep",
        help="simulator pacing (default lockstep)",
    )
    parser.add_argument("--out-dir", default="runs", help="where the recording and figure go (default runs/)")
    parser.add_argument("--duration", type=float, default=None, help="sim seconds (default: the scenario's)")


def run(args: argparse.Namespace) -> int:
    """Run the demo; return 0 when the graph ran to its end."""
    domain, how = user_ros_env()  # the user's ROS_DOMAIN_ID when set, else a private one (docs/graph.md, Domains)
    print(
        f"demo: ROS domain {domain} ({how}); watch it with: ROS_DOMAIN_ID={domain} "
        "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ros2 topic list",
        flush=True,
    )
    scenario = Path(args.scenario)
    sc = load_scenario(scenario)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"{scenario.stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    bag, fig = out_dir / f"{stem}.mcap", out_dir / f"{stem}.png"
    print(f"demo: {scenario} through the ROS 2 graph ({args.mode}), recording to {bag}")
    result = run_graph(scenario, record=bag, duration=args.duration, mode=args.mode)
    for line in result.summary():
        print(f"demo: {line}")
    if result.status != 0:
        raise SoftarmError(f"the graph did not finish: {result.reason}")
    data = load_run(bag)
    plot_run(data, fig, title=f"{scenario.stem} (ROS graph, {args.mode})")
    t, z = data["t"], data["tip_z"]
    home = float(z[0])
    traj = sc.make_trajectory(np.array([0.0, 0.0, home]))
    events = traj.events()
    targets = [float(traj.sample(t1 - 1e-6).position[2]) for _, t1 in events]
    steps = step_metrics(t, z, events, home, targets)
    z_des = np.array([traj.sample(float(ti)).position[2] for ti in t])
    rms, peak = tracking_metrics(t, z - z_des, events[0][0] if events else 0.0)
    rtf = _real_time_factor(result.statuses.get("simulator", {}))
    print(
        f"demo: {len(t)} tip poses recorded over {t[-1] - t[0]:.2f} s of sim time, real-time factor {rtf} "
        f"({result.wall_time:.1f} s wall)"
    )
    print(f"demo: tracking error RMS {rms * 1e3:.4f} mm, peak {peak * 1e3:.3f} mm (from the first step on)")
    for i, s in enumerate(steps, 1):
        print(
            f"demo: step {i} {s.z_from:.4f} -> {s.z_to:.4f} m: overshoot {s.overshoot_percent:.2f} %, "
            f"settling (2 %) {s.settling_time:.3f} s, end-of-hold error {s.end_error * 1e3:.4f} mm"
        )
    print(f"demo: recording {bag.resolve()}")
    print(f"demo: figure    {fig.resolve()}")
    return 0
