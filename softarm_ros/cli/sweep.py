"""``softarm sweep SCENARIO.yaml|SWEEP.yaml --grid KEY=v1,v2 | --random KEY=DIST --samples N --out RESULTS.csv``.

Many independent runs of one scenario, one row each in RESULTS.csv (the run's values, status, error, wall time and
metrics), on a Dask ``LocalCluster`` (one single-threaded worker process per core, on 127.0.0.1) or on an existing
scheduler (``--scheduler tcp://HOST:PORT``). A run that fails is a row; Ctrl-C leaves the completed rows, and
``--resume`` skips them (only those made by the same specification). A sweep file (``config/sweeps/``) holds the
same options as YAML. Bounds (docs/sweep.md, "Bounds"): at most ``--max-runs`` runs, at most one worker per
core unless ``--force-workers``; both are refused before anything is built.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..config import read_text
from ..errors import SoftarmError
from ..sweep import (
    SweepError,
    grid_runs,
    load_run_scenario,
    parse_distribution,
    parse_grid,
    random_runs,
    run_tasks,
    tasks_for,
)
from ..sweep.engine import check_address
from ..sweep.metrics import metric_names
from ..sweep.space import format_value, spec_key

__all__ = ["MAX_RUNS", "Plan", "add_arguments", "plan", "run"]

MAX_RUNS = 10000  # runs a sweep may hold unless --max-runs says more (a run takes about a second or more)
SWEEP_KEYS = ("scenario", "description", "duration", "set", "grid", "random", "samples", "seed")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument(
        "scenario",
        metavar="SCENARIO.yaml|SWEEP.yaml",
        help="a scenario (config/scenarios/) or a sweep file (config/sweeps/)",
    )
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="sim time of each run, s")
    parser.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=v1,v2,...",
        help="values of one key; several --grid give their Cartesian product",
    )
    parser.add_argument(
        "--random",
        action="append",
        default=[],
        metavar="KEY=DIST",
        help="draw KEY from uniform(a,b), normal(mu,sigma), lognormal(mu,sigma) or relative(pct) "
        "(uniform within ±pct %% of the scenario's value)",
    )
    parser.add_argument("--samples", type=int, default=None, metavar="N", help="number of random runs")
    parser.add_argument("--seed", type=int, default=None, metavar="S", help="seed of the random runs (default 0)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a value for every run (as softarm simulate --set); plant.arm.KEY=VALUE changes the simulated arm alone",
    )
    parser.add_argument("--out", required=True, metavar="RESULTS.csv", help="one row per run")
    parser.add_argument("--csv-dir", default=None, metavar="DIR", help="each run's CSV (as softarm simulate --csv)")
    parser.add_argument("--mcap-dir", default=None, metavar="DIR", help="each run's MCAP recording")
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="local worker processes (default: one per core; 0: one after another in this process)",
    )
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler")
    parser.add_argument(
        "--force-workers",
        action="store_true",
        help="allow --workers above the number of cores this process may run on",
    )
    parser.add_argument(
        "--max-runs",
        type=int,
        default=MAX_RUNS,
        metavar="N",
        help=f"refuse a sweep of more runs (grid points or --samples; default {MAX_RUNS})",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep RESULTS.csv's completed rows and run the rest (refused if they were made by another sweep)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing RESULTS.csv")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")


def _sweep_file(path: Path) -> dict[str, Any] | None:
    """The sweep file's options, or None when ``path`` is a scenario."""
    try:
        doc = yaml.safe_load(read_text(path, "sweep file"))
    except yaml.YAMLError as exc:
        raise SoftarmError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None
    if not isinstance(doc, dict) or "scenario" not in doc:
        return None
    for key in doc:
        if key not in SWEEP_KEYS:
            raise SoftarmError(f"{path}: unknown key {key!r} (allowed: {', '.join(SWEEP_KEYS)})")
    return doc


def _as_items(section: Any, path: Path, what: str) -> list[str]:
    if section is None:
        return []
    if not isinstance(section, dict):
        raise SoftarmError(f"{path}: {what}: expected a mapping of KEY: values")
    items = []
    for key, value in section.items():
        if what == "grid":
            values = value if isinstance(value, list) else [value]
            items.append(f"{key}=" + ",".join(format_value(v) for v in values))
        else:
            items.append(f"{key}={value}")
    return items


def cores() -> int:
    """The cores this process may run on (its affinity), the default and the bound of ``--workers``."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _bound_runs(n: int, max_runs: int, what: str) -> None:
    """Refuse ``n`` runs above ``max_runs`` before any of them is built."""
    if n > max_runs:
        raise SweepError(f"{what}: {n} runs, more than --max-runs {max_runs} (give a larger --max-runs if intended)")


def _bound_workers(workers: int, force: bool) -> None:
    n = cores()
    if workers < 0:
        raise SweepError(f"--workers {workers}: must be 0 (this process) or more")
    if workers > n and not force:
        raise SweepError(
            f"--workers {workers}: more than the {n} core(s) this process may use (each worker is a busy "
            "process; --force-workers if intended)"
        )


@dataclass
class Plan:
    """A checked sweep: its tasks, the results header and where the runs go (nothing started yet)."""

    tasks: list[Any]
    header: list[str]
    workers: int


def plan(args: argparse.Namespace) -> Plan:
    """Build and check every run of the sweep ``args`` describes; raise :class:`SoftarmError` (one line) if any
    bound, key or value is refused.

    Parameters
    ----------
    args: the parsed options (:func:`add_arguments`).

    Returns
    -------
    The tasks, the results header and the worker count.
    """
    path = Path(args.scenario)
    spec = _sweep_file(path)
    grid_items, random_items, sets = list(args.grid), list(args.random), list(args.set)
    samples, seed, duration = args.samples, args.seed, args.duration
    if spec is not None:
        scenario_path = (path.parent / str(spec["scenario"])).resolve()
        grid_items = _as_items(spec.get("grid"), path, "grid") + grid_items
        random_items = _as_items(spec.get("random"), path, "random") + random_items
        sets = [f"{k}={v}" for k, v in (spec.get("set") or {}).items()] + sets
        samples = samples if samples is not None else spec.get("samples")
        seed = seed if seed is not None else spec.get("seed")
        duration = duration if duration is not None else spec.get("duration")
    else:
        scenario_path = path.resolve()
    if args.max_runs < 1:
        raise SweepError(f"--max-runs {args.max_runs}: must be at least 1")
    workers = args.workers if args.workers is not None else cores()
    if args.scheduler:
        check_address(args.scheduler)
    else:
        _bound_workers(workers, args.force_workers)
    if grid_items and random_items:
        raise SweepError("give either --grid (a Cartesian product) or --random with --samples, not both")
    if samples is not None:
        if isinstance(samples, bool) or not isinstance(samples, int | float) or samples != int(samples):
            raise SweepError(f"samples {samples!r}: must be a whole number")
        samples = int(samples)
    text = read_text(scenario_path, "scenario file")
    nominal = load_run_scenario(text, str(scenario_path), sets, duration)
    if grid_items:  # counted from the text first: a huge grid is refused before its values are parsed
        raw = [len([t for t in i.partition("=")[2].split(",") if t.strip()]) for i in grid_items]
        _bound_runs(math.prod(raw), args.max_runs, "--grid")
        grid = [parse_grid(i) for i in grid_items]
        _bound_runs(math.prod(len(values) for _, values in grid), args.max_runs, "--grid")
        runs = grid_runs(grid)
        space: Any = {"grid": [[k, [format_value(v) for v in values]] for k, values in grid]}
    elif random_items:
        if samples is None:
            raise SweepError("--random needs --samples N")
        _bound_runs(samples, args.max_runs, f"--samples {samples}")
        dists = [parse_distribution(i) for i in random_items]
        runs = random_runs(
            dists,
            samples,
            int(seed or 0),
            {
                spec_key(d.key): (nominal.plant_params if d.key.startswith("plant.") else nominal.params)[
                    spec_key(d.key)
                ]
                for d in dists
            },
        )
        space = {"random": [[d.key, d.kind, d.a, d.b] for d in dists], "samples": samples, "seed": int(seed or 0)}
    else:
        raise SweepError("empty sweep: give --grid KEY=v1,v2,... or --random KEY=DIST --samples N")
    csv_dir = Path(args.csv_dir) if args.csv_dir else None
    mcap_dir = Path(args.mcap_dir) if args.mcap_dir else None
    for d in (csv_dir, mcap_dir):
        if d is not None:
            try:
                d.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise SweepError(f"{d}: cannot create the directory ({exc.strerror})") from None
    tasks = tasks_for(
        runs, sets, text, str(scenario_path), duration, csv_dir, mcap_dir, json.dumps(space, separators=(",", ":"))
    )
    for task in tasks:  # every run's parameters are checked before anything starts
        try:
            load_run_scenario(text, str(scenario_path), task.sets, duration)
        except SoftarmError as exc:
            raise SweepError(f"run {task.index} ({', '.join(task.sets[len(sets) :])}): {exc}") from None
    keys = [k for k, _ in runs[0].values]
    header = ["index", *keys, "status", "error", "spec", "wall_s", *metric_names(nominal)]
    return Plan(tasks, header, workers)


def run(args: argparse.Namespace) -> int:
    """Build the runs, check them all, run them, print the summary."""
    sweep = plan(args)
    summary = run_tasks(
        sweep.tasks,
        sweep.header,
        Path(args.out),
        workers=sweep.workers,
        scheduler=args.scheduler,
        resume=args.resume,
        overwrite=args.overwrite,
    )
    for line in summary.failures[:10]:
        print(f"softarm sweep: {line}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary.as_dict()))
    else:
        print(
            f"{args.out}: {summary.runs} runs ({summary.skipped} already done), {summary.ok} ok, "
            f"{summary.failed} failed, {summary.wall_s:.1f} s on {summary.workers} {summary.engine} worker(s)",
            file=sys.stderr,
        )
    return 0
