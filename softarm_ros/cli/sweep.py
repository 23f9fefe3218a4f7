"""``softarm sweep SCENARIO.yaml|SWEEP.yaml --grid KEY=v1,v2 | --random KEY=DIST --samples N --out RESULTS.csv``.

Many independent runs of one scenario, one row each in RESULTS.csv (the run's values, status, error, wall time and
metrics), on a Dask ``LocalCluster`` (one single-threaded worker process per core, on 127.0.0.1) or on an existing
scheduler (``--scheduler tcp://HOST:PORT``). A run that fails is a row; Ctrl-C leaves the completed rows, and
``--resume`` skips them. A sweep file (``config/sweeps/``) holds the same options as YAML.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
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
from ..sweep.metrics import metric_names
from ..sweep.space import format_value, spec_key

__all__ = ["add_arguments", "run"]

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
    parser.add_argument("--resume", action="store_true", help="keep RESULTS.csv's completed rows and run the rest")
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


def run(args: argparse.Namespace) -> int:
    """Build the runs, check them all, run them, print the summary."""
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
    if grid_items and random_items:
        raise SweepError("give either --grid (a Cartesian product) or --random with --samples, not both")
    text = read_text(scenario_path, "scenario file")
    nominal = load_run_scenario(text, str(scenario_path), sets, duration)
    if grid_items:
        runs = grid_runs([parse_grid(i) for i in grid_items])
    elif random_items:
        if samples is None:
            raise SweepError("--random needs --samples N")
        dists = [parse_distribution(i) for i in random_items]
        runs = random_runs(
            dists,
            int(samples),
            int(seed or 0),
            {
                spec_key(d.key): (nominal.plant_params if d.key.startswith("plant.") else nominal.params)[
                    spec_key(d.key)
                ]
                for d in dists
            },
        )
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
    tasks = tasks_for(runs, sets, text, str(scenario_path), duration, csv_dir, mcap_dir)
    for task in tasks:  # every run's parameters are checked before anything starts
        try:
            load_run_scenario(text, str(scenario_path), task.sets, duration)
        except SoftarmError as exc:
            raise SweepError(f"run {task.index} ({', '.join(task.sets[len(sets) :])}): {exc}") from None
    keys = [k for k, _ in runs[0].values]
    header = ["index", *keys, "status", "error", "wall_s", *metric_names(nominal)]
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 0:
        raise SweepError(f"--workers {workers}: must be 0 (this process) or more")
    summary = run_tasks(
        tasks,
        header,
        Path(args.out),
        workers=workers,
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
