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

# In this order whatever order --case gives: the sweep before the ROS cases, which load rclpy into this process, after
# which the sweep's local cluster spawns its workers instead of forking them (sweep/engine.py worker_config), as no
# `softarm sweep` does (measured: 1.47x after them, 1.66x before, on 2026-12-18).
CASES = ("arm", "cantilever", "scaling", "closed_loop", "sweep", "recorder", "graph", "graph_record")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command's arguments."""
    parser.add_argument(
        "--case",
        choices=CASES + ("all",),
        action="append",
        help="which benchmark (repeatable; default: all: " + ", ".join(CASES) + ")",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object (the default output)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per solver case; the median run is reported")
    parser.add_argument(
        "--closed-loop-duration",
        type=float,
        default=None,
        metavar="S",
        help="cap on the sim seconds of each closed_loop scenario (default: the scenario's own)",
    )
    parser.add_argument(
        "--graph-duration", type=float, default=60.0, metavar="S", help="sim seconds of the graph case (default 60)"
    )
    parser.add_argument(
        "--graph-priority",
        type=int,
        default=20,
        metavar="P",
        help="SCHED_FIFO priority of the graph's simulator and controller where permitted "
        "(1-99; 0: normal scheduling; default 20)",
    )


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
    out.update(case="paper arm, N=20, dt=1 ms, alpha=-0.2, 30 kPa step, 10 s", target_real_time_factor=100.0)
    return out


# docs/model.md, "A second benchmark": the peer's C++ build of the same method, measured side by side on
# this machine (g++ -O3 -march=native): real-time factors at N = 40, dt = 2 ms, and its first-order static
# tip error at N = 40 (-63.917 mm against the converged -63.3025 mm).
PEER_RTF = {"plain": 32.0, "over_optimised": 63.5}
PEER_STATIC_ERROR_N40 = 0.6145e-3  # m
# The peer's Levenberg-Marquardt stops at a squared residual of 1e-12 (N^2, its default sos_tol), i.e. a
# residual norm of 1e-6; config/bench/cantilever.yaml solves 1e-4 times tighter (1e-10).
PEER_TOLERANCE = 1e-6  # N, N m
CONVERGED_STATIC_TIP = -63.3025e-3  # m, x of the tip


def _cantilever_setup(over: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    raw = load_parameters(config_path("bench/cantilever.yaml"))
    bench = {k: v for k, v in raw.items() if k.startswith("bench.")}
    params = validate({**{k: v for k, v in raw.items() if not k.startswith("bench.")}, **(over or {})})
    return params, bench


def _cantilever_runs(repeat: int, duration: float | None, over: dict[str, Any] | None = None) -> dict[str, Any]:
    params, bench = _cantilever_setup(over)
    runs = []
    for _ in range(repeat):
        arm = CosseratArm.from_config(params)
        weight = float(bench["bench.tip_weight"]) * np.asarray(params["arm.gravity"], dtype=float)
        arm.reset([0.0, 0.0, 0.0], Wrench(force=tuple(weight)))
        T = float(bench["bench.duration"]) if duration is None else duration
        runs.append(_run_solver(arm, int(round(T / arm.solver.dt)), [0.0, 0.0, 0.0]))
    return _median_run(runs)


def _static_tip_x(n_nodes: int) -> float:
    params, bench = _cantilever_setup({"solver.n_nodes": n_nodes})
    arm = CosseratArm.from_config(params)
    weight = float(bench["bench.tip_weight"]) * np.asarray(params["arm.gravity"], dtype=float)
    return float(arm.statics([0.0, 0.0, 0.0], Wrench(force=tuple(weight))).state.tip_position[0])


def equal_accuracy(step_median_s: float, dt: float) -> dict[str, Any]:
    """Speed at equal accuracy: the N the peer's first-order scheme needs to be as close to the converged
    static tip as this engine at N = 40, and the peer's real-time factor there (its step time grows as N)."""
    err = abs(_static_tip_x(40) - CONVERGED_STATIC_TIP)
    n_peer = int(np.ceil(40 * PEER_STATIC_ERROR_N40 / max(err, 1e-12)))  # first order: error ~ 1/N
    peer_rtf = PEER_RTF["over_optimised"] * 40 / n_peer
    return {
        "engine_static_tip_error_m": err,
        "peer_static_tip_error_m": PEER_STATIC_ERROR_N40,
        "peer_n_nodes_needed": n_peer,
        "peer_real_time_factor_at_that_n": peer_rtf,
        "engine_real_time_factor": dt / step_median_s,
    }


def bench_cantilever(repeat: int = 3, duration: float | None = None) -> dict[str, Any]:
    """docs/model.md "A second benchmark": steel rod released from under a 20 g tip weight, 25 s at dt = 2 ms;
    the same at the peer's solver tolerance and at dt = 1 ms (bending-dominated conditioning); speed at equal
    accuracy."""
    out = _cantilever_runs(repeat, duration)
    out.update(
        case="steel cantilever, N=40, dt=2 ms, alpha=-0.2, 20 g released, 25 s",
        target_real_time_factor=65.0,
        peer_real_time_factor=PEER_RTF,
    )
    out["equal_accuracy"] = equal_accuracy(out["step_median_s"], 2e-3)
    peer = _cantilever_runs(1, duration, {"solver.tolerance": PEER_TOLERANCE})
    peer.update(case=f"the same at the peer's stopping rule, solver.tolerance {PEER_TOLERANCE:g}")
    out["at_peer_tolerance"] = peer
    fine = _cantilever_runs(1, duration, {"solver.dt": 1e-3})
    fine.update(case="the same at dt=1 ms (lambda*L = 12.7, bending)", target_real_time_factor=10.0)
    out["dt_1ms"] = fine
    return out


def bench_scaling(duration: float = 1.0, n_nodes: tuple[int, ...] = (10, 20, 40, 80, 160)) -> dict[str, Any]:
    """The paper arm's step time against N (30 kPa step, dt = 1 ms, ``duration`` s each) and the peak RSS."""
    import resource

    medians = []
    for N in n_nodes:
        arm = CosseratArm.from_config(validate({**defaults(), "solver.n_nodes": N}))
        arm.reset([0.0, 0.0, 0.0])
        medians.append(_run_solver(arm, int(round(duration / arm.solver.dt)), [30e3, 30e3, 30e3])["step_median_s"])
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux
    per_node = [m / N for m, N in zip(medians, n_nodes)]
    return {
        "n_nodes": list(n_nodes),
        "step_median_s": medians,
        "step_median_per_node_s": per_node,
        "rss_mb": rss_mb,
        "target_rss_mb": 300.0,
        "case": f"paper arm, dt=1 ms, 30 kPa step, {duration:g} s per N",
    }


CLOSED_LOOP_SCENARIOS = ("setpoint", "double_sine")


def _run_closed_loop(name: str, duration: float | None) -> dict[str, Any]:
    """One run of a closed-loop scenario through the one-process runner, no table and no files.

    Each step is timed whole (``Lockstep.advance``: trajectory, measurement, controller, plant) and
    its engine part (``CosseratArm.step``, through a timing wrapper whose own cost is counted as the
    engine's), so controller + runner = step - engine.
    """
    from ..control import build_controller
    from ..sim import Lockstep, load_scenario, make_arm

    scenario = load_scenario(config_path(f"scenarios/{name}.yaml"))
    arm = make_arm(scenario.plant_params)
    engine_step = arm.step
    engine: list[float] = []

    def timed_step(*args: Any, **kwargs: Any) -> Any:
        s0 = time.perf_counter()
        res = engine_step(*args, **kwargs)
        engine.append(time.perf_counter() - s0)
        return res

    arm.step = timed_step
    loop = Lockstep(
        arm, scenario.disturbance, controller=build_controller(scenario.params), trajectory=scenario.make_trajectory
    )
    n_steps = int(round((scenario.duration if duration is None else min(duration, scenario.duration)) / loop.dt))
    loop.start()
    steps = np.empty(n_steps)
    t0 = time.perf_counter()
    for k in range(n_steps):
        s0 = time.perf_counter()
        loop.advance()
        steps[k] = time.perf_counter() - s0
    wall = time.perf_counter() - t0
    eng = np.asarray(engine[-n_steps:])
    simulated = n_steps * loop.dt
    ctl = steps - eng
    return {
        "simulated_s": simulated,
        "wall_s": wall,
        "real_time_factor": simulated / wall,
        "step_median_s": float(np.median(steps)),
        "engine_step_median_s": float(np.median(eng)),
        "control_runner_step_median_s": float(np.median(ctl)),
        "control_runner_share": float(np.median(ctl) / np.median(steps)),
        "real_time_factor_median_step": loop.dt / float(np.median(steps)),
        "real_time_factor_engine_only": loop.dt / float(np.median(eng)),
        "nonfinite": loop.controller.nonfinite if loop.controller is not None else 0,
    }


def bench_closed_loop(repeat: int = 3, duration: float | None = None) -> dict[str, Any]:
    """The set-point and double-sine scenarios in one process: engine + controller + trajectory at 1 kHz."""
    out: dict[str, Any] = {
        "case": "config/scenarios/{setpoint,double_sine}.yaml, one process, controller and trajectory at 1 kHz, "
        "no output files",
        "target_real_time_factor": 50.0,
    }
    for name in CLOSED_LOOP_SCENARIOS:
        out[name] = _median_run([_run_closed_loop(name, duration) for _ in range(repeat)])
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
    if args.closed_loop_duration is not None and not args.closed_loop_duration > 0:
        raise ConfigError(f"--closed-loop-duration must be > 0 s, got {args.closed_loop_duration}")
    if not args.graph_duration > 0:
        raise ConfigError(f"--graph-duration must be > 0 s, got {args.graph_duration}")
    chosen = args.case or list(CASES)  # the graph case runs 60 s of the real-time graph (issue 4, acceptance 7)
    cases = [c for c in CASES if c in chosen or "all" in chosen]
    result: dict[str, Any] = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": _cpus()},
        "baseline_s": baseline_seconds(),
    }
    for case in cases:
        if case == "arm":
            result["arm"] = bench_arm(args.repeat)
        elif case == "cantilever":
            result["cantilever"] = bench_cantilever(args.repeat)
        elif case == "scaling":
            result["scaling"] = bench_scaling()
        elif case == "closed_loop":
            result["closed_loop"] = bench_closed_loop(args.repeat, args.closed_loop_duration)
        elif case == "recorder":
            result["recorder"] = _optional("softarm_ros.bag.bench", "recorder_throughput")
        elif case == "graph":
            result["graph"] = _optional(
                "softarm_ros.nodes.bench", "graph_realtime", duration=args.graph_duration, priority=args.graph_priority
            )
        elif case == "graph_record":  # issue 11 acceptance 1: three default bringups with --record
            result["graph_record"] = _optional("softarm_ros.nodes.bench", "graph_record", runs=3)
        elif case == "sweep":
            result["sweep"] = _optional("softarm_ros.sweep.bench", "sweep_speedup")
        print(f"bench: {case} done", file=sys.stderr)
    print(json.dumps(result, indent=2))
    return 0


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
