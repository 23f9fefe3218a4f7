"""``softarm simulate SCENARIO.yaml [--set KEY=VALUE ...] [--csv FILE] [--out FILE.mcap]``.

Runs a scenario (open loop: a pressure schedule; closed loop: the controller tracking a trajectory)
in one process, engine + controller + trajectory in lockstep (no DDS). The CSV has one row per step;
the MCAP file carries the ROS graph's topics. Both are streamed (constant memory, handed to the OS
at least twice a second); SIGINT and SIGTERM stop the run after the step it is taking, with both
files complete up to that step. A run whose measured pace means more wall time than
``simulate.wall_time_warning`` is announced with the estimate. A progress bar is drawn on a terminal only.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from .. import config
from ..errors import BagWriteError, OutputWriteError, SoftarmError
from ..sim import load_scenario, run_scenario
from ..sim.recording import CsvSink, McapSink
from ..sim.runner import csv_columns
from ..sim.scenario import with_duration
from .common import check_distinct_files

__all__ = ["SimulateSettings", "add_arguments", "run"]


@dataclass(frozen=True)
class SimulateSettings:
    """What ``softarm simulate`` itself is told (``simulate.*``): when to warn about a long run."""

    GROUP: ClassVar[str] = "simulate"
    wall_time_warning: float


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument("scenario", metavar="SCENARIO.yaml", help="scenario file (see config/scenarios/)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a parameter (applied after the scenario's overrides); repeatable",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="sim time to run, s (default: the scenario's duration)",
    )
    parser.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="ROS parameter YAML (e.g. softarm calibrate --out) applied before --set; the "
        "scenario's plant: section still changes the simulated arm",
    )
    parser.add_argument("--csv", default=None, metavar="FILE", help="write one row per step to FILE")
    parser.add_argument("--out", default=None, metavar="FILE.mcap", help="record the run's topics to an MCAP file")
    parser.add_argument(
        "--summary",
        default=None,
        metavar="F.json",
        help="write the run's summary as JSON (steps, wall time, clamps, measured feedback, the twin's parameters "
        "with their 95 %% intervals and the faults it named)",
    )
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


class _Stop(Exception):
    """SIGTERM (or SIGINT) asked the run to stop after the step it is taking."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class _Outputs:
    """The run's output files: each write failure is kept with its file's name, and every one is reported."""

    def __init__(self) -> None:
        self.sinks: list[tuple[str, Any]] = []  # (option, sink)
        self.failed: list[str] = []  # "--out run.mcap: disk full (...)"

    def open(self, option: str, make: Any) -> None:
        try:
            self.sinks.append((option, make()))
        except (BagWriteError, OutputWriteError) as exc:
            self.failed.append(f"{option} {exc}")

    def add(self, sample: Any) -> None:
        for item in list(self.sinks):
            option, sink = item
            try:
                sink.add(sample)
            except (BagWriteError, OutputWriteError) as exc:
                self.failed.append(f"{option} {exc}")
                self.sinks.remove(item)
                _close_quietly(sink)
        if self.failed and not self.sinks:
            raise SoftarmError(self.message())

    def close(self) -> None:
        for option, sink in self.sinks:
            try:
                sink.close()
            except (BagWriteError, OutputWriteError) as exc:
                self.failed.append(f"{option} {exc}")
        self.sinks = []

    def bytes_written(self) -> int:
        total = 0
        for _, sink in self.sinks:
            try:
                total += os.stat(sink.path).st_size
            except OSError:
                pass
        return total

    def message(self) -> str:
        return "output failed: " + "; ".join(self.failed)


def _close_quietly(sink: Any) -> None:
    try:
        sink.close()
    except (BagWriteError, OutputWriteError, OSError):
        pass


def _duration_text(seconds: float) -> str:
    for unit, size in (("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= 2 * size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} s"


class _WallTimeCheck:
    """Warn once, after about half a second, if the run's measured pace means more than ``limit`` s of wall time."""

    def __init__(self, limit: float, duration: float, outputs: _Outputs, after: float = 0.5) -> None:
        self.limit = limit
        self.duration = duration
        self.outputs = outputs
        self.after = after
        self.start = time.monotonic()
        self.done = limit <= 0

    def __call__(self, k: int, n: int) -> None:
        if k == 0:  # S_0 is in: the pace is timed from here, without the start-up (imports, the initial statics)
            self.start = time.monotonic()
            return
        if self.done:
            return
        elapsed = time.monotonic() - self.start
        if elapsed < self.after:
            return
        self.done = True
        estimate = elapsed * n / k
        if estimate <= self.limit:
            return
        rate = self.outputs.bytes_written() / elapsed
        growth = f"; the output files grow about {rate / 1e6:.3g} MB/s" if rate > 0 else ""
        print(
            f"softarm simulate: warning: this run will take about {_duration_text(estimate)} of wall time "
            f"({self.duration:g} s simulated, {n} steps at {k / elapsed:.0f} steps/s), more than "
            f"simulate.wall_time_warning = {self.limit:g} s{growth}; Ctrl-C stops it with the files complete",
            file=sys.stderr,
            flush=True,
        )


def run(args: argparse.Namespace) -> int:
    """Run the scenario; stream the CSV and MCAP files asked for (complete up to the last step if stopped)."""
    sets = list(args.set)
    if getattr(args, "config", None):
        import yaml

        # the file's values as leading --set items (YAML text, so that the scenario validates them as usual)
        sets = [
            f"{k}={yaml.safe_dump(v, default_flow_style=True).splitlines()[0]}"
            for k, v in config.load_parameters(args.config).items()
        ] + sets
    check_distinct_files(
        {"--out": args.out, "--csv": args.csv},
        {"the scenario": args.scenario, "--config": getattr(args, "config", None)},
    )
    scenario = with_duration(load_scenario(args.scenario, sets), args.duration)
    closed = scenario.closed_loop
    outputs = _Outputs()
    if args.out:
        outputs.open(
            "--out", lambda: McapSink(args.out, closed, scenario_path=Path(args.scenario), params=scenario.plant_params)
        )
    if args.csv:
        outputs.open("--csv", lambda: CsvSink(args.csv, csv_columns(scenario), closed))
    if outputs.failed:
        outputs.close()
        raise SoftarmError(outputs.message())
    progress = _Progress(enabled=sys.stderr.isatty() and not args.quiet)
    own = config.settings(SimulateSettings, scenario.params)
    check = _WallTimeCheck(own.wall_time_warning, scenario.duration, outputs)
    stop: list[int] = []
    last_k = [0]

    def on_signal(signum: int, frame: Any) -> None:
        if stop and signum == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C: now
        stop.append(signum)

    def step_done(k: int, n: int) -> None:
        last_k[0] = k
        progress(k, n)
        check(k, n)
        if stop:
            raise _Stop(stop[0])

    class _Tee:
        def add(self, sample: Any) -> None:
            outputs.add(sample)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    wall = time.monotonic()
    stopped: _Stop | None = None
    try:
        result = run_scenario(scenario, sinks=[_Tee()], progress=step_done, keep_rows=False)
    except _Stop as exc:
        stopped, result = exc, None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        outputs.close()
    wall = time.monotonic() - wall
    if outputs.failed:
        raise SoftarmError(outputs.message())
    dt = scenario.dt
    if stopped is not None:
        files = ", ".join(outputs_paths(args)) or "no files"
        print(
            f"softarm simulate: stopped by {stopped} after step {last_k[0]} (t = {last_k[0] * dt:g} s); "
            f"{files} complete up to that step",
            file=sys.stderr,
        )
        return 128 + stopped.signum
    assert result is not None
    clamped = int(result.extra.get("clamped_setpoints", 0))
    if clamped:  # degraded input: said even with --quiet (docs/graph.md, Workspace)
        print(
            f"softarm simulate: warning: {clamped} set-point(s) outside the workspace (workspace.z_min, z_max, "
            "radius) were clamped to it",
            file=sys.stderr,
        )
    feedback = result.extra.get("feedback")
    if feedback is not None:  # controller.feedback: measured: what the law ran on (docs/model.md)
        degraded = feedback["updates_degraded"] + feedback["updates_vent"]
        refused = feedback["outliers"] + feedback["frozen"] + feedback["out_of_order"] + feedback["bad_poses"]
        if degraded or refused or not args.quiet:
            print(
                f"softarm simulate: {'warning: ' if degraded or refused else ''}measured feedback: "
                f"{feedback['fused']} of {feedback['poses_received']} poses fused ({feedback['outliers']} outliers, "
                f"{feedback['frozen']} frozen, {feedback['out_of_order']} out of order, {feedback['bad_poses']} "
                f"malformed); updates tracking {feedback['updates_tracking']} (beyond hold_after "
                f"{feedback['updates_hold']}), degraded {feedback['updates_degraded']}, vent {feedback['updates_vent']}"
                f"; longest gap {1e3 * feedback['longest_gap_s']:.1f} ms",
                file=sys.stderr,
            )
    twin = result.extra.get("twin")
    if twin is not None:  # twin.enabled: what it fitted and named (docs/model.md, "The twin")
        for f in twin["faults"]:  # a fault named is said even with --quiet
            where = f" in chamber {f['chamber']}" if f.get("chamber") else ""
            print(
                f"softarm simulate: twin: WARN: {f['kind']}{where} at t = {f['t_detected']:g} s ({f['evidence']})",
                file=sys.stderr,
            )
        if not args.quiet:
            fitted = ", ".join(
                f"{k.split('.', 1)[1]} {v['value']:.4g} [{v['ci95'][0]:.4g}, {v['ci95'][1]:.4g}]"
                for k, v in twin["parameters"].items()
                if v.get("identified", True)
            )
            print(f"softarm simulate: twin: {fitted} (95 %); {len(twin['faults'])} faults named", file=sys.stderr)
    simulated = result.n_steps * dt
    rtf = simulated / wall if wall > 0 else float("inf")
    if args.summary:
        summary = {
            "scenario": str(args.scenario),
            "steps": result.n_steps,
            "simulated_s": simulated,
            "wall_s": wall,
            "real_time_factor": rtf,
            "nonfinite_commands": result.nonfinite,
            **{k: v for k, v in result.extra.items()},
        }
        _write_summary(args.summary, summary)
    if not args.quiet:
        mode = "closed loop" if closed else "open loop"
        print(
            f"{args.scenario}: {mode}, {result.n_steps} steps, {simulated:g} s simulated in "
            f"{wall:.2f} s ({rtf:.1f}x real time)"
            + (f", {result.nonfinite} non-finite commands held" if result.nonfinite else ""),
            file=sys.stderr,
        )
    return 0


def outputs_paths(args: argparse.Namespace) -> list[str]:
    """The files the run writes."""
    return [p for p in (args.out, args.csv) if p]


def _write_summary(path: str, summary: dict) -> None:
    """Write the run's summary (``--summary``) as JSON; a file that cannot be written is a one-line error."""
    try:
        text = json.dumps(summary, indent=1, allow_nan=False, default=float) + "\n"
    except ValueError as exc:
        raise SoftarmError(f"--summary {path}: the summary holds a non-finite number ({exc})") from None
    try:
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)
    except OSError as exc:
        raise SoftarmError(f"--summary {path}: cannot write ({exc.strerror})") from None
