"""The benchmarks of ``softarm bench``: each case a function returning JSON-ready figures, run by :func:`run`.

- :mod:`~softarm_ros.bench.solver`: ``arm``, ``cantilever``, ``scaling`` (the engine alone);
- :mod:`~softarm_ros.bench.closed_loop`: ``closed_loop`` (engine, controller and trajectory in one process);
- :mod:`~softarm_ros.bench.real_arm`: ``real_arm`` (the loop on an emulated mocap stream and lagging regulators);
- :mod:`~softarm_ros.bench.sweep`: ``sweep`` (a local Dask cluster against serial runs);
- :mod:`~softarm_ros.bench.recorder`: ``recorder`` (the recorder node's throughput);
- :mod:`~softarm_ros.bench.graph`: ``graph``, ``graph_record`` (the real-time graph), ``graph_real_arm`` (the real-arm
  chain through bringup).

Each case reports medians and is compared with a baseline measured in the same command (a fixed numpy workload),
because these machines are shared and noisy. What the cases measure, the targets and the figures:
docs/benchmarks.md.
"""

from __future__ import annotations

import importlib
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

__all__ = ["CASES", "baseline_seconds", "run"]

# case -> (module of this package, function), loaded when the case runs (the command line's parser imports none).
# They run in this order whatever order they are asked in: the sweep before the ROS cases, which load rclpy into
# this process, after which the sweep's local cluster spawns its workers instead of forking them (sweep/engine.py
# worker_config), as no `softarm sweep` does (docs/benchmarks.md).
_FUNCTIONS = {
    "arm": ("solver", "bench_arm"),
    "cantilever": ("solver", "bench_cantilever"),
    "scaling": ("solver", "bench_scaling"),
    "closed_loop": ("closed_loop", "bench_closed_loop"),
    "real_arm": ("real_arm", "bench_real_arm"),
    "sweep": ("sweep", "sweep_speedup"),
    "recorder": ("recorder", "recorder_throughput"),
    "graph": ("graph", "graph_realtime"),
    "graph_record": ("graph", "graph_record"),
    "graph_real_arm": ("graph", "graph_real_arm"),
}
CASES = tuple(_FUNCTIONS)
# the cases whose modules need an optional dependency: rclpy (the ROS cases) or dask (the sweep)
_OPTIONAL = frozenset(("sweep", "recorder", "graph", "graph_record", "graph_real_arm"))


def baseline_seconds(repeat: int = 5) -> float:
    """Median wall time of a fixed workload (small numpy solves in a Python loop), for comparing machines."""
    rng = np.random.default_rng(0)
    A = rng.standard_normal((6, 6)) + 6 * np.eye(6)
    b = rng.standard_normal(6)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(20000):
            np.linalg.solve(A, b)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _case(case: str, **kwargs: Any) -> dict[str, Any]:
    """Run one case; an optional one whose module cannot be imported is reported as skipped."""
    module, func = _FUNCTIONS[case]
    name = f"{__name__}.{module}"
    try:
        mod = importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if case not in _OPTIONAL:
            raise
        return {"skipped": f"{name} is not available ({exc.name})"}
    result: dict[str, Any] = getattr(mod, func)(**kwargs)
    return result


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def run(
    cases: Iterable[str],
    repeat: int = 3,
    closed_loop_duration: float | None = None,
    graph_duration: float = 60.0,
    graph_priority: int = 20,
    done: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the chosen cases, in the order of :data:`CASES`.

    Parameters
    ----------
    cases:
        Names from :data:`CASES`; ``"all"`` among them runs every case.
    repeat:
        Runs per solver and closed-loop case (the median run is reported).
    closed_loop_duration:
        Cap on the simulated seconds of each closed-loop scenario (None: the scenario's own).
    graph_duration:
        Simulated seconds of the ``graph`` case.
    graph_priority:
        SCHED_FIFO priority of the graph's simulator and controller where permitted (0: normal scheduling).
    done:
        Called with each case's name when it has finished (progress).

    Returns
    -------
    ``machine`` (python, platform, cpus), ``baseline_s`` (:func:`baseline_seconds`) and one entry per case run.
    """
    chosen = set(cases)
    result: dict[str, Any] = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": _cpus()},
        "baseline_s": baseline_seconds(),
    }
    kwargs: dict[str, dict[str, Any]] = {
        "arm": {"repeat": repeat},
        "cantilever": {"repeat": repeat},
        "closed_loop": {"repeat": repeat, "duration": closed_loop_duration},
        "real_arm": {"repeat": repeat},
        "graph": {"duration": graph_duration, "priority": graph_priority},
        "graph_record": {"runs": 3},  # three default bringups with --record
        "graph_real_arm": {"runs": 3},
    }
    for case in (c for c in CASES if c in chosen or "all" in chosen):
        result[case] = _case(case, **kwargs.get(case, {}))
        if done is not None:
            done(case)
    return result
