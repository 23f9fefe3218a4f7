"""``softarm calibrate DATA... --fit KEY... [--config FILE] [--set KEY=VALUE] [--out FITTED.yaml] [--report FIG.png]``
and ``softarm calibrate --regulator DATA.csv [--out FITTED.yaml]``.

Fits ``arm.*`` parameters to measured tip positions (static CSV ``p1,p2,p3,x,y,z[,fx,fy,fz]``, time-series
CSV ``t,p1,p2,p3,x,y,z``, MCAP recordings) by nonlinear least squares through the model, starting from the
package defaults < ``--config`` < ``--set`` (:mod:`softarm_ros.calibrate`; docs/calibration.md). With
``--regulator``: ``regulator.time_constant`` and ``regulator.dead_time`` from commanded against measured
pressures (CSV ``t,p1_cmd,p2_cmd,p3_cmd,p1,p2,p3``; :mod:`softarm_ros.calibrate.regulator`, docs/real-arm.md
"The regulators' identification"). Before the fit its wall time is estimated (one model evaluation timed on a few
points, times the evaluations a fit typically takes); above ``--max-wall-time`` it is refused unless ``--force``
(docs/calibration.md, "Bounds"); a progress bar counts the evaluations on a terminal.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from ..calibrate import fit, load_data, parse_keys, plot_fit, write_parameter_file
from ..calibrate.evaluate import evaluation_cost
from ..calibrate.fit import check_counts, expected_evaluations
from ..calibrate.regulator import fit_regulator, load_pressures, write_regulator_file
from ..errors import CalibrationError
from ..sim.compare import duration_text
from ..sweep.engine import dask_executor  # the sweep's engine (docs/sweep.md)
from .common import add_config_arguments, parameters_from
from .sweep import cores

__all__ = ["MAX_WALL_S", "add_arguments", "run"]

MAX_WALL_S = 3600.0  # s: a fit estimated longer (in one process) is refused unless --force (--max-wall-time)
SAY_WALL_S = 10.0  # s: an estimate from this on is printed before the fit


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument(
        "data",
        nargs="+",
        metavar="DATA",
        help="static CSV (p1,p2,p3,x,y,z[,fx,fy,fz]), time-series CSV (t,p1,p2,p3,x,y,z) or .mcap; "
        "with --regulator: CSV t,p1_cmd,p2_cmd,p3_cmd,p1,p2,p3",
    )
    parser.add_argument(
        "--fit",
        nargs="+",
        default=None,
        metavar="KEY",
        help="arm.* parameters to fit: a scalar, a vector as a whole (one factor) or KEY[i] (required unless "
        "--regulator)",
    )
    parser.add_argument(
        "--regulator",
        action="store_true",
        help="fit regulator.time_constant and regulator.dead_time to commanded against measured pressures",
    )
    parser.add_argument(
        "--max-dead-time",
        type=float,
        default=0.2,
        metavar="S",
        help="with --regulator: the largest dead time considered, s (default 0.2)",
    )
    add_config_arguments(parser)
    parser.add_argument(
        "--out",
        metavar="FITTED.yaml",
        default=None,
        help="write the fitted arm as a ROS parameter file (for --config of compare, nodes...)",
    )
    parser.add_argument("--report", metavar="FIG.png", default=None, help="draw measured against fitted")
    parser.add_argument(
        "--starts",
        type=int,
        default=3,
        metavar="N",
        help="starting points: the initial values, then scaled by 0.6, 1.6, 0.8, 1.3 (default 3)",
    )
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="the model evaluations on a local Dask cluster of N worker processes, as softarm sweep "
        "(1: in this process; default: a process pool over all cores)",
    )
    where.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="the model evaluations on an existing Dask scheduler's workers",
    )
    parser.add_argument(
        "--max-wall-time",
        type=float,
        default=MAX_WALL_S,
        metavar="S",
        help=f"refuse a fit estimated to take longer in one process (default {MAX_WALL_S:g} s)",
    )
    parser.add_argument("--force", action="store_true", help="run a fit longer than --max-wall-time")
    parser.add_argument(
        "--force-workers", action="store_true", help="allow --workers above the number of cores this process may use"
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    """Load the data, fit, report."""
    if args.regulator:
        return _run_regulator(args)
    if not args.fit:
        raise CalibrationError("--fit KEY... is required (or --regulator for the regulators' lag and dead time)")
    if args.starts < 1 or args.starts > 5:
        raise CalibrationError(f"--starts {args.starts}: must be an integer in [1, 5]")
    if args.workers is not None and args.workers < 1:
        raise CalibrationError(f"--workers {args.workers}: must be an integer >= 1")
    if args.workers is not None and args.workers > cores() and not args.force_workers:
        raise CalibrationError(
            f"--workers {args.workers}: more than the {cores()} core(s) this process may use (each worker is a "
            "busy process; --force-workers if intended)"
        )
    if not (args.max_wall_time > 0 and math.isfinite(args.max_wall_time)):
        raise CalibrationError(f"--max-wall-time {args.max_wall_time:g}: must be a finite number > 0 (s)")
    params = parameters_from(args)
    keys = parse_keys(args.fit, params)
    datasets = load_data(args.data, params)
    check_counts(datasets, keys)
    n_eval = expected_evaluations(len(keys), args.starts)
    wall = evaluation_cost(datasets, params) * n_eval
    what = f"{sum(d.n_points for d in datasets)} points, about {n_eval} model evaluations, about {duration_text(wall)}"
    if wall > args.max_wall_time and not args.force:
        raise CalibrationError(
            f"{what} in one process (estimated), more than --max-wall-time {args.max_wall_time:g} s: fewer points "
            "(every n-th row), a larger --max-wall-time, or --force to run it anyway"
        )
    if wall >= SAY_WALL_S:
        print(f"softarm calibrate: {what} in one process (estimated)", file=sys.stderr)
    if args.scheduler or (args.workers is not None and args.workers > 1):
        with dask_executor(args.workers, args.scheduler) as (executor, n_workers, _address):
            result = fit(
                datasets, keys, params, starts=args.starts, workers=n_workers, executor=executor, progress=True
            )
    else:
        result = fit(datasets, keys, params, starts=args.starts, workers=args.workers, progress=True)
    if args.out:
        write_parameter_file(args.out, result, args.data)
    if args.report:
        plot_fit(result, args.report)
    notes = [n for d in datasets for n in getattr(d, "notes", [])]
    if args.json:
        out = result.summary()
        out["notes"] = out.get("notes", []) + notes
        print(json.dumps(out, indent=2))
    else:
        print(result.format())
        for n in notes:
            print(f"  note: {n}")
        if args.out:
            print(f"  fitted parameters written to {args.out}")
    return 0


def _run_regulator(args: argparse.Namespace) -> int:
    """``--regulator``: one recording, tau and Td, the report and the parameter file."""
    if args.fit:
        raise CalibrationError("--regulator fits regulator.time_constant and regulator.dead_time: drop --fit")
    if len(args.data) != 1:
        raise CalibrationError(f"--regulator takes one recording, {len(args.data)} given")
    if not (args.max_dead_time > 0.0 and args.max_dead_time < float("inf")):
        raise CalibrationError(f"--max-dead-time {args.max_dead_time:g}: must be a finite number > 0 (s)")
    result = fit_regulator(load_pressures(args.data[0]), max_dead_time=args.max_dead_time)
    if args.out:
        write_regulator_file(args.out, result, args.data)
    if args.json:
        print(json.dumps(result.summary(), indent=2))
    else:
        print(result.format())
        if args.out:
            print(f"  regulator parameters written to {args.out}")
    return 0
