"""``softarm bench``: solver speed (and, when present, recorder and graph benchmarks) as JSON.

Each case reports medians over the run and is compared with a baseline measured in the same command
(a fixed numpy workload), because these machines are shared and noisy.
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import statistics
import sys
import time
from typing import Any

import numpy as np

from ..config import defaults, load_parameters, validate
from ..errors import ConfigError
from ..model import CosseratArm, Wrench
from ..paths import config_path

CASES = ("arm", "cantilever", "recorder", "graph", "graph_record")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command's arguments."""
    parser.add_argument("--case", choices=CASES + ("all",), action="append",
                        help="which benchmark (repeatable; default: all: arm, cantilever, recorder, graph)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (the default output)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per solver case; the median run is reported")
    parser.add_argument("--graph-duration", type=float, default=60.0, metavar="S",
                        help="sim seconds of the graph case (default 60)")
    parser.add_argument("--graph-priority", type=int, default=20, metavar="P",
                        help="SCHED_FIFO priority of the graph's simulator and controller where permitted "
                             "(1-99; 0: normal scheduling; default 20)")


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


def _run_solver(arm: CosseratArm, n_steps: int, pressure: list[float]) -> dict[str, Any]:
    step_times = np.empty(n_steps)
    iters = np.empty(n_steps)
    t0 = time.perf_counter()
    for k in range(n_steps):
        s0 = time.perf_counter()
        res = arm.step(pressure)
        step_times[k] = time.perf_counter() - s0
        iters[k] = res.diagnostics.iterations
    wall = time.perf_counter() - t0
    simulated = n_steps * arm.solver.dt
    return {
        "simulated_s": simulated,
        "wall_s": wall,
        "real_time_factor": simulated / wall,
        "step_median_s": float(np.median(step_times)),
        "step_p99_s": float(np.percentile(step_times, 99)),
        "iterations_mean": float(iters.mean()),
        "lambda_L": res.diagnostics.lambda_L,
    }


def _median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    runs = sorted(runs, key=lambda r: r["real_time_factor"])
    out = dict(runs[len(runs) // 2])
    out["real_time_factor_runs"] = [round(r["real_time_factor"], 2) for r in runs]
    return out


def bench_arm(repeat: int = 3, duration: float = 10.0) -> dict[str, Any]:
    """The paper arm, N = 20, dt = 1 ms, a 30 kPa step in all chambers at t = 0+, 10 s simulated."""
    runs = []
    for _ in range(repeat):
        arm = CosseratArm.from_config(defaults())
        arm.reset([0.0, 0.0, 0.0])
        runs.append(_run_solver(arm, int(round(duration / arm.solver.dt)), [30e3, 30e3, 30e3]))
    out = _median_run(runs)
    out.update(case="paper arm, N=20, dt=1 ms, alpha=-0.2, 30 kPa step, 10 s", target_real_time_factor=5.0)
    return out


def bench_cantilever(repeat: int = 3) -> dict[str, Any]:
    """MODEL-NOTES "a peer's cantilever": steel rod released from under a 20 g tip weight, 25 s."""
    raw = load_parameters(config_path("bench/cantilever.yaml"))
    bench = {k: v for k, v in raw.items() if k.startswith("bench.")}
    params = validate({k: v for k, v in raw.items() if not k.startswith("bench.")})
    runs = []
    for _ in range(repeat):
        arm = CosseratArm.from_config(params)
        weight = float(bench["bench.tip_weight"]) * np.asarray(params["arm.gravity"], dtype=float)
        arm.reset([0.0, 0.0, 0.0], Wrench(force=tuple(weight)))
        runs.append(_run_solver(arm, int(round(float(bench["bench.duration"]) / arm.solver.dt)), [0.0, 0.0, 0.0]))
    out = _median_run(runs)
    out.update(case="steel cantilever, N=40, dt=2 ms, alpha=-0.2, 20 g released, 25 s", target_real_time_factor=10.0)
    return out


def _optional(module: str, func: str, **kwargs: Any) -> dict[str, Any]:
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        return {"skipped": f"{module} is not available ({exc.name})"}
    return getattr(mod, func)(**kwargs)


def run(args: argparse.Namespace) -> int:
    """Run the chosen cases and print JSON."""
    if not 0 <= args.graph_priority <= 99:
        raise ConfigError(f"--graph-priority must be in 0..99 (0: normal scheduling), got {args.graph_priority}")
    if not args.graph_duration > 0:
        raise ConfigError(f"--graph-duration must be > 0 s, got {args.graph_duration}")
    cases = args.case or list(CASES)  # the graph case runs 60 s of the real-time graph (issue 4, acceptance 7)
    if "all" in cases:
        cases = list(CASES)
    result: dict[str, Any] = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": _cpus()},
        "baseline_s": baseline_seconds(),
    }
    for case in cases:
        if case == "arm":
            result["arm"] = bench_arm(args.repeat)
        elif case == "cantilever":
            result["cantilever"] = bench_cantilever(args.repeat)
        elif case == "recorder":
            result["recorder"] = _optional("softarm_ros.bag.bench", "recorder_throughput")
        elif case == "graph":
            result["graph"] = _optional("softarm_ros.nodes.bench", "graph_realtime", duration=args.graph_duration,
                                        priority=args.graph_priority)
        elif case == "graph_record":  # issue 11 acceptance 1: three default bringups with --record
            result["graph_record"] = _optional("softarm_ros.nodes.bench", "graph_record", runs=3)
        print(f"bench: {case} done", file=sys.stderr)
    print(json.dumps(result, indent=2))
    return 0


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
