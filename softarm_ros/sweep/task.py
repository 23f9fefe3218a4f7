"""One run of a sweep, as a worker runs it: plain data in, one plain row out (no ROS, no ctypes objects sent).

The scenario goes to the worker as its text and path (so a worker on another machine needs no copy of the file),
is parsed with the run's ``--set`` items exactly as ``softarm simulate`` parses them, and runs through the same
:func:`~softarm_ros.sim.runner.run_scenario`; its CSV is therefore byte-identical to ``softarm simulate``'s.
The worker loads the compiled kernel itself on first use. Any failure is the row's status, never the sweep's end.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..sim.recording import CsvSink, McapSink
from ..sim.runner import csv_columns, run_scenario
from ..sim.scenario import scenario_from_text, with_duration
from .metrics import run_metrics

__all__ = ["RunTask", "load_run_scenario", "run_one"]


@dataclass(frozen=True)
class RunTask:
    """What a worker needs for one run."""

    index: int
    values: tuple[tuple[str, Any], ...]
    sets: tuple[str, ...]  # the --set items of the sweep's base plus this run's values
    scenario_text: str
    scenario_path: str
    duration: float | None = None
    csv_path: str | None = None
    mcap_path: str | None = None
    sweep: str = ""  # the whole sweep's space (its grid, or its distributions, samples and seed), as text

    @property
    def spec(self) -> str:
        """A hash of the run's full specification: the scenario's text, every ``--set`` item (the sweep's base and
        this run's values), the duration and the sweep's space (:attr:`sweep`), so that ``--resume`` keeps a row
        only for the same run of the same sweep (docs/sweep.md, "Resume")."""
        text = json.dumps(
            [self.scenario_text, list(self.sets), None if self.duration is None else float(self.duration), self.sweep],
            separators=(",", ":"),
        )
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def load_run_scenario(text: str, path: str, sets: tuple[str, ...] | list[str], duration: float | None) -> Any:
    """Parse a scenario from its text as ``softarm simulate PATH --set ... [--duration S]`` would."""
    scenario = scenario_from_text(text, Path(path), list(sets))
    return with_duration(scenario, duration)


class _Retries:
    """A sample sink counting the steps the engine solved by a fallback (its diagnostics name one: multiple
    shooting, retry sub-steps); the planned start-up sub-steps after an input jump are not retries."""

    def __init__(self) -> None:
        self.count = 0

    def add(self, sample: Any) -> None:
        message = str(getattr(sample.diagnostics, "message", "") or "")
        if message and not message.startswith("start-up"):
            self.count += 1


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def run_one(task: RunTask) -> dict[str, Any]:
    """Run one task; return its row (values, status, error, wall_s and the metrics)."""
    row: dict[str, Any] = {"index": task.index, **dict(task.values), "spec": task.spec}
    wall = time.perf_counter()
    try:
        scenario = load_run_scenario(task.scenario_text, task.scenario_path, task.sets, task.duration)
        sinks: list[Any] = []
        retries = _Retries()
        sinks.append(retries)
        if task.mcap_path:  # the sinks of softarm simulate --out / --csv
            sinks.append(
                McapSink(
                    task.mcap_path,
                    scenario.closed_loop,
                    scenario_path=Path(task.scenario_path),
                    params=scenario.plant_params,
                )
            )
        if task.csv_path:
            sinks.append(CsvSink(task.csv_path, csv_columns(scenario), scenario.closed_loop))
        try:
            result = run_scenario(scenario, sinks=sinks)
        finally:
            for sink in sinks[1:]:
                sink.close()
        row.update(run_metrics(scenario, result, retries.count))
        row["status"], row["error"] = "ok", ""
    except Exception as exc:  # noqa: BLE001 - a failed run is a row, never the end of the sweep
        row["status"], row["error"] = type(exc).__name__, _one_line(exc)
    row["wall_s"] = time.perf_counter() - wall
    return row
