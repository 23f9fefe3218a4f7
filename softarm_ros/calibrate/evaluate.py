"""Model evaluations for a fit: one function maps a list of parameter sets to results.

:func:`evaluate_many` is the seam for parallel runs. By default it uses plain processes
(``concurrent.futures.ProcessPoolExecutor`` with the ``spawn`` start method: no rclpy, no forked DDS or
ctypes state); ``workers=1`` evaluates in this process. Any object with the ``concurrent.futures.Executor``
``map(fn, iterable)`` method can be passed as ``executor`` instead, e.g. a Dask cluster's
``distributed.Client(...).get_executor()`` (the ``softarm sweep`` engineer's ``--workers/--scheduler``).
Each task is a picklable module-level function and a plain ``dict`` of parameters (floats, lists): every
worker builds its own engine, so no ctypes object ever crosses a process boundary.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..errors import CompareError, SolverError
from ..model import CosseratArm, Wrench
from ..sim.compare import estimate, resimulate

__all__ = ["Evaluation", "default_workers", "evaluate_many", "evaluation_cost", "make_executor", "predict"]

PROBE_POINTS = 3  # static points timed by evaluation_cost
PROBE_REPEATS = 3  # times they are timed (the fastest counts)


@dataclass
class Evaluation:
    """The model's tip positions for every data point (rows of all datasets in order), or the failure."""

    positions: np.ndarray | None  # (n, 3) m
    error: str = ""


def default_workers() -> int:
    """All cores (``os.cpu_count()``)."""
    return max(1, os.cpu_count() or 1)


def make_executor(workers: int | None = None) -> Executor | None:
    """A process pool (spawn) of ``workers`` processes (None: all cores); None for ``workers == 1``."""
    n = default_workers() if workers is None else int(workers)
    if n <= 1:
        return None
    return ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"))


def evaluate_many(
    fn: Callable[[dict[str, Any]], Any],
    param_sets: Sequence[dict[str, Any]],
    workers: int | None = None,
    executor: Any = None,
) -> list[Any]:
    """Return ``[fn(p) for p in param_sets]``, evaluated in parallel.

    ``executor``: an open executor (anything with ``map``) to reuse; else a spawn process pool of
    ``workers`` processes is opened for this call (None: all cores; 1: in this process).
    """
    sets = [dict(p) for p in param_sets]
    if executor is not None:
        return list(executor.map(fn, sets))
    if len(sets) <= 1 or (workers is not None and int(workers) <= 1):
        return [fn(p) for p in sets]
    pool = make_executor(min(len(sets), workers or default_workers()))
    if pool is None:
        return [fn(p) for p in sets]
    with pool:
        return list(pool.map(fn, sets))


def _static_positions(data: Any, params: dict[str, Any]) -> np.ndarray:

    arm = CosseratArm.from_config(params)
    out = np.empty((data.n_points, 3))
    for i in range(data.n_points):
        f = data.force[i]
        wrench = Wrench((float(f[0]), float(f[1]), float(f[2]))) if np.any(f) else None
        out[i] = arm.statics([float(v) for v in data.pressure[i]], wrench).state.tip_position
    return out


def _series_positions(data: Any, params: dict[str, Any]) -> np.ndarray:

    return resimulate(replace(data.inputs, params=params)).simulated


def predict(datasets: Iterable[Any], params: dict[str, Any]) -> Evaluation:
    """The model's tip positions for every dataset under ``params`` (static solves or a re-simulation).

    A solver failure is returned (not raised), so that a fit can step back from parameters the model
    cannot solve.
    """
    parts = []
    try:
        for data in datasets:
            if data.kind == "static":
                parts.append(_static_positions(data, params))
            else:
                parts.append(_series_positions(data, params))
    except (SolverError, CompareError, ValueError) as exc:
        return Evaluation(None, " ".join(str(exc).split()))
    pos = np.concatenate(parts) if parts else np.zeros((0, 3))
    if not np.all(np.isfinite(pos)):
        return Evaluation(None, "the model returned non-finite positions")
    return Evaluation(pos)


def evaluation_cost(datasets: Iterable[Any], params: dict[str, Any]) -> float:
    """The estimated wall time of one :func:`predict` on ``datasets``, s (in one process): the static solves timed
    on the first :data:`PROBE_POINTS` points (the fastest of :data:`PROBE_REPEATS`) and scaled by the point count,
    a time series by its steps (:func:`softarm_ros.sim.compare.estimate`). Nothing of the data's size is run."""
    import time

    CosseratArm.from_config(params)  # untimed: the kernel's first load in a process is no evaluation's cost
    total = 0.0
    for data in datasets:
        if data.kind == "static":
            n = min(PROBE_POINTS, data.n_points)
            probe = replace(data, pressure=data.pressure[:n], force=data.force[:n], position=data.position[:n])
            walls = []
            for _ in range(PROBE_REPEATS):  # the fastest: a shared machine's pauses are no cost of the model
                wall = time.perf_counter()
                try:
                    _static_positions(probe, params)
                except (SolverError, ValueError):
                    pass  # the fit reports it; the time spent is still the estimate's
                walls.append(time.perf_counter() - wall)
            total += min(walls) / n * data.n_points
        else:
            total += estimate(replace(data.inputs, params=params)).wall_s
    return total
