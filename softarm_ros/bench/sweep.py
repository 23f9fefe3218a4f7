"""``softarm bench --case sweep``: a 16-run sweep on a local Dask cluster against the same runs one after another.

Both take the same tasks (the set-point scenario over a 4 x 4 grid of plant stiffness and tip mass) and write
their results to a temporary CSV; the Dask time includes starting and stopping the cluster, as a user pays it.
The two are interleaved and repeated, and the median of the pairs' ratios is the speed-up (the machine is shared).
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from ..paths import config_path
from ..sweep.engine import run_tasks, tasks_for
from ..sweep.metrics import metric_names
from ..sweep.space import grid_runs, parse_grid
from ..sweep.task import load_run_scenario

__all__ = ["sweep_speedup"]

GRID = ("plant.arm.youngs_modulus=280000.0,330000.0,380000.0,420000.0", "plant.arm.tip_mass=0.15,0.18,0.22,0.25")
TARGET_SPEEDUP = 1.7  # 16 runs on the 2 cores of these machines (docs/benchmarks.md)


def sweep_speedup(workers: int | None = None, duration: float | None = None, repeat: int = 3) -> dict[str, Any]:
    """Time the 16 runs serially and on Dask workers, interleaved (serial, Dask, serial, ...).

    Parameters
    ----------
    workers:
        Dask workers (default: one per core).
    duration:
        Simulated seconds of each run (None: the scenario's own).
    repeat:
        Serial/Dask pairs.

    Returns
    -------
    Every pair's times, their medians and the median of the pairs' ratios (``speedup``: a noisy machine), with
    the target.
    """
    workers = workers or len(os.sched_getaffinity(0))
    path = config_path("scenarios/setpoint.yaml")
    text = Path(path).read_text(encoding="utf-8")
    nominal = load_run_scenario(text, str(path), [], duration)
    runs = grid_runs([parse_grid(g) for g in GRID])
    tasks = tasks_for(runs, [], text, str(path), duration, None, None)
    header = ["index", *[k for k, _ in runs[0].values], "status", "error", "wall_s", *metric_names(nominal)]
    out: dict[str, Any] = {
        "case": f"{len(tasks)} runs of the set-point scenario ({nominal.duration:g} s each), "
        f"plant E x tip mass grid, {repeat} interleaved repeats",
        "runs": len(tasks),
        "workers": workers,
    }
    serial_s, dask_s, ok = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeat):
            t0 = time.perf_counter()
            serial = run_tasks(
                tasks, header, Path(tmp) / f"serial{i}.csv", workers=0, scheduler=None, resume=False, overwrite=True
            )
            serial_s.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            dask = run_tasks(
                tasks, header, Path(tmp) / f"dask{i}.csv", workers=workers, scheduler=None, resume=False, overwrite=True
            )
            dask_s.append(time.perf_counter() - t0)
            ok.append([serial.ok, dask.ok])
    out["serial_s"] = [round(x, 2) for x in serial_s]
    out["dask_s"] = [round(x, 2) for x in dask_s]  # each includes starting and stopping the cluster
    out["ok"] = ok
    out["serial_s_median"] = statistics.median(serial_s)
    out["dask_s_median"] = statistics.median(dask_s)
    out["speedup"] = statistics.median([a / b for a, b in zip(serial_s, dask_s)])
    out["target_speedup"] = TARGET_SPEEDUP
    return out
