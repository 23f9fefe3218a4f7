"""Parameter sweeps: many independent runs of a scenario, on every core (Dask) or on a cluster.

``space`` builds the runs (grid or seeded random), ``task`` runs one in a worker, ``metrics`` turns a run into a
row, ``engine`` schedules them and streams the results CSV. Nothing here imports ROS.
"""

from __future__ import annotations

from .engine import SweepSummary, read_results, run_tasks, tasks_for
from .errors import SweepError
from .space import RunSpec, grid_runs, parse_distribution, parse_grid, random_runs
from .task import RunTask, load_run_scenario, run_one

__all__ = [
    "RunSpec",
    "RunTask",
    "SweepError",
    "SweepSummary",
    "grid_runs",
    "load_run_scenario",
    "parse_distribution",
    "parse_grid",
    "random_runs",
    "read_results",
    "run_one",
    "run_tasks",
    "tasks_for",
]
