"""The solver cases of ``softarm bench``: the paper arm (``arm``), the peer's steel cantilever (``cantilever``) and
the step time against N (``scaling``). What they measure and their targets: docs/benchmarks.md; the cantilever:
docs/model.md, "A second benchmark"."""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import config
from ..arm import ArmParameters
from ..config import defaults, load_parameters, validate
from ..model import CosseratArm, Wrench
from ..paths import config_path

__all__ = ["bench_arm", "bench_cantilever", "bench_scaling", "equal_accuracy", "median_run", "run_solver"]

# The peer's Levenberg-Marquardt stops at a squared residual of 1e-12 (N^2, its default sos_tol), i.e. a
# residual norm of 1e-6; config/bench/cantilever.yaml solves 1e-4 times tighter (1e-10).
PEER_TOLERANCE = 1e-6  # N, N m
CONVERGED_STATIC_TIP = -63.3025e-3  # m, x of the tip


@dataclass(frozen=True)
class _CantileverLoad:
    """The ``bench:`` section of config/bench/cantilever.yaml: the tip weight (kg) released at t = 0+, the
    simulated time (s), and the peer's measured figures (docs/benchmarks.md, "The peer's cantilever figures")."""

    tip_weight: float
    duration: float
    peer_rtf_plain: float
    peer_rtf_over_optimised: float
    peer_static_error_n40: float  # m


def run_solver(arm: CosseratArm, n_steps: int, pressure: list[float]) -> dict[str, Any]:
    """Step ``arm`` ``n_steps`` times at constant ``pressure`` and time each step.

    Parameters
    ----------
    arm:
        The engine, already reset.
    n_steps:
        How many steps.
    pressure:
        The chamber pressures (Pa gauge) of every step.

    Returns
    -------
    Simulated and wall time, the real-time factor, the median and p99 step time, the mean Newton iterations and
    the last step's lambda L (JSON-ready).
    """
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


def median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Return the run of median real-time factor, with every run's factor (``real_time_factor_runs``)."""
    runs = sorted(runs, key=lambda r: r["real_time_factor"])
    out = dict(runs[len(runs) // 2])
    out["real_time_factor_runs"] = [round(r["real_time_factor"], 2) for r in runs]
    return out


def bench_arm(repeat: int = 3, duration: float = 10.0) -> dict[str, Any]:
    """The paper arm, N = 20, dt = 1 ms, a 30 kPa step in all chambers at t = 0+.

    Parameters
    ----------
    repeat:
        Runs; the median one is reported.
    duration:
        Simulated seconds per run.

    Returns
    -------
    The median run (:func:`run_solver`) with the case's description and target real-time factor.
    """
    runs = []
    for _ in range(repeat):
        arm = CosseratArm.from_config(defaults())
        arm.reset([0.0, 0.0, 0.0])
        runs.append(run_solver(arm, int(round(duration / arm.solver.dt)), [30e3, 30e3, 30e3]))
    out = median_run(runs)
    out.update(case="paper arm, N=20, dt=1 ms, alpha=-0.2, 30 kPa step, 10 s", target_real_time_factor=100.0)
    return out


def _cantilever_setup(over: dict[str, Any] | None = None) -> tuple[dict[str, Any], _CantileverLoad]:
    raw = load_parameters(config_path("bench/cantilever.yaml"))
    load = {k.partition(".")[2]: float(v) for k, v in raw.items() if k.startswith("bench.")}
    params = validate({**{k: v for k, v in raw.items() if not k.startswith("bench.")}, **(over or {})})
    return params, _CantileverLoad(**load)


def _tip_weight(params: dict[str, Any], load: _CantileverLoad) -> Wrench:
    return Wrench(force=tuple(load.tip_weight * config.settings(ArmParameters, params).gravity))


def _cantilever_runs(repeat: int, duration: float | None, over: dict[str, Any] | None = None) -> dict[str, Any]:
    params, load = _cantilever_setup(over)
    runs = []
    for _ in range(repeat):
        arm = CosseratArm.from_config(params)
        arm.reset([0.0, 0.0, 0.0], _tip_weight(params, load))
        T = load.duration if duration is None else duration
        runs.append(run_solver(arm, int(round(T / arm.solver.dt)), [0.0, 0.0, 0.0]))
    return median_run(runs)


def _static_tip_x(n_nodes: int) -> float:
    params, load = _cantilever_setup({"solver.n_nodes": n_nodes})
    arm = CosseratArm.from_config(params)
    return float(arm.statics([0.0, 0.0, 0.0], _tip_weight(params, load)).state.tip_position[0])


def equal_accuracy(step_median_s: float, dt: float) -> dict[str, Any]:
    """Speed at equal accuracy against the peer's first-order scheme (its step time grows as N).

    Parameters
    ----------
    step_median_s:
        This engine's median step time at N = 40.
    dt:
        The time step of that measurement (s).

    Returns
    -------
    The static tip errors at N = 40, the N the peer needs to be as close to the converged static tip as this
    engine, the peer's real-time factor there and this engine's.
    """
    peer = _cantilever_setup()[1]
    err = abs(_static_tip_x(40) - CONVERGED_STATIC_TIP)
    n_peer = int(np.ceil(40 * peer.peer_static_error_n40 / max(err, 1e-12)))  # first order: error ~ 1/N
    peer_rtf = peer.peer_rtf_over_optimised * 40 / n_peer
    return {
        "engine_static_tip_error_m": err,
        "peer_static_tip_error_m": peer.peer_static_error_n40,
        "peer_n_nodes_needed": n_peer,
        "peer_real_time_factor_at_that_n": peer_rtf,
        "engine_real_time_factor": dt / step_median_s,
    }


def bench_cantilever(repeat: int = 3, duration: float | None = None) -> dict[str, Any]:
    """The steel rod released from under a 20 g tip weight, 25 s at dt = 2 ms (docs/model.md "A second benchmark").

    Also the same at the peer's solver tolerance (``at_peer_tolerance``), at dt = 1 ms (``dt_1ms``: the
    bending-dominated conditioning) and the speed at equal accuracy (``equal_accuracy``).

    Parameters
    ----------
    repeat:
        Runs of the main case; the median one is reported (the variants run once).
    duration:
        Simulated seconds per run (default: the file's ``bench.duration``).

    Returns
    -------
    The median run (:func:`run_solver`) with its targets and the three variants.
    """
    out = _cantilever_runs(repeat, duration)
    load = _cantilever_setup()[1]
    out.update(
        case="steel cantilever, N=40, dt=2 ms, alpha=-0.2, 20 g released, 25 s",
        target_real_time_factor=65.0,
        peer_real_time_factor={"plain": load.peer_rtf_plain, "over_optimised": load.peer_rtf_over_optimised},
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
    """The paper arm's step time against N (30 kPa step, dt = 1 ms) and the peak RSS.

    Parameters
    ----------
    duration:
        Simulated seconds at each N.
    n_nodes:
        The numbers of nodes.

    Returns
    -------
    The median step time at each N, per node, and the process's peak RSS (MB) with its target.
    """
    medians = []
    for N in n_nodes:
        arm = CosseratArm.from_config(validate({**defaults(), "solver.n_nodes": N}))
        arm.reset([0.0, 0.0, 0.0])
        medians.append(run_solver(arm, int(round(duration / arm.solver.dt)), [30e3, 30e3, 30e3])["step_median_s"])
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
