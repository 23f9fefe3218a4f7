"""``softarm simulate SCENARIO.yaml [--set KEY=VALUE ...] [--csv FILE] [--out FILE.mcap]``.

Runs a scenario (open loop: a pressure schedule; closed loop: the controller tracking a trajectory)
in one process, engine + controller + trajectory in lockstep (no DDS). The CSV has one row per step;
the MCAP file carries the ROS graph's topics. A progress bar is drawn on a terminal only.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..errors import SoftarmError

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument("scenario", metavar="SCENARIO.yaml", help="scenario file (see config/scenarios/)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a parameter (applied after the scenario's overrides); repeatable")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="sim time to run, s (default: the scenario's duration)")
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="ROS parameter YAML (e.g. softarm calibrate --out) applied before --set; the "
                             "scenario's plant: section still changes the simulated arm")
    parser.add_argument("--csv", default=None, metavar="FILE", help="write one row per step to FILE")
    parser.add_argument("--out", default=None, metavar="FILE.mcap", help="record the run's topics to an MCAP file")
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no summary")


class _Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal."""

    def __init__(self, enabled: bool, width: int = 40) -> None:
        self.enabled = enabled
        self.width = width
        self._last = -1.0
        self._start = time.monotonic()

    def __call__(self, k: int, n: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if k < n and now - self._last < 0.1:
            return
        self._last = now
        frac = k / n if n else 1.0
        filled = int(frac * self.width)
        rate = (now - self._start) and k / (now - self._start)
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (self.width - filled)}] {100 * frac:5.1f}%  {rate:7.0f} steps/s")
        if k >= n:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run(args: argparse.Namespace) -> int:
    """Run the scenario; write the CSV and MCAP files asked for."""
    from ..sim import load_scenario, run_scenario
    from ..sim.scenario import with_duration

    sets = list(args.set)
    if getattr(args, "config", None):
        import yaml

        from ..config import load_parameters

        # the file's values as leading --set items (YAML text, so that the scenario validates them as usual)
        sets = [f"{k}={yaml.safe_dump(v, default_flow_style=True).splitlines()[0]}"
                for k, v in load_parameters(args.config).items()] + sets
    scenario = with_duration(load_scenario(args.scenario, sets), args.duration)
    sinks = []
    if args.out:
        try:
            from ..sim.recording import McapSink
        except ImportError as exc:  # pragma: no cover - only without the bag package
            raise SoftarmError(f"--out: MCAP recording is not available in this build ({exc})") from None
        sinks.append(McapSink(args.out, scenario.closed_loop, scenario_path=Path(args.scenario),
                              params=scenario.plant_params))
    progress = _Progress(enabled=sys.stderr.isatty() and not args.quiet)
    wall = time.monotonic()
    try:
        result = run_scenario(scenario, sinks=sinks, progress=progress)
    finally:
        for sink in sinks:
            sink.close()
    wall = time.monotonic() - wall
    if args.csv:
        try:
            result.write_csv(args.csv)
        except OSError as exc:
            raise SoftarmError(f"--csv {args.csv}: cannot write ({exc.strerror})") from None
    if not args.quiet:
        mode = "closed loop" if scenario.closed_loop else "open loop"
        rtf = scenario.duration / wall if wall > 0 else float("inf")
        print(f"{args.scenario}: {mode}, {result.n_steps} steps, {scenario.duration:g} s simulated in "
              f"{wall:.2f} s ({rtf:.1f}x real time)" + (f", {result.nonfinite} non-finite commands held"
                                                          if result.nonfinite else ""), file=sys.stderr)
    return 0
