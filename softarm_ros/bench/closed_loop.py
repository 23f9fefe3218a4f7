"""The ``closed_loop`` case of ``softarm bench``: the set-point and double-sine scenarios in one process (engine +
controller + trajectory at 1 kHz), each step split into the engine's part and the rest (docs/closed-loop-speed.md);
and the 3-D circle under ``controller.mode: position3d`` with the computed workspace (docs/model.md, "3-D position
control"), the controller's model work (inverse statics, Jacobian) counted in the rest."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .. import config
from ..control.workspace import Workspace
from ..paths import config_path
from ..sim.controllers import controller_for
from ..sim.runner import Lockstep, make_arm
from ..sim.scenario import load_scenario
from ..sim.workspace import workspace_for
from .solver import median_run

__all__ = ["CLOSED_LOOP_SCENARIOS", "bench_closed_loop"]

CLOSED_LOOP_SCENARIOS = ("setpoint", "double_sine", "circle")


def _run_closed_loop(name: str, duration: float | None) -> dict[str, Any]:
    """One run of a closed-loop scenario through the one-process runner, no table and no files.

    Each step is timed whole (``Lockstep.advance``: trajectory, measurement, controller, plant) and
    its engine part (``CosseratArm.step``, through a timing wrapper whose own cost is counted as the
    engine's), so controller + runner = step - engine.
    """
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
        arm,
        scenario.disturbance,
        controller=controller_for(scenario.params),
        trajectory=scenario.make_trajectory,
    )
    if config.settings(Workspace, scenario.params).source == "computed":  # (the box alone: not clamped here, as before)
        loop.workspace = workspace_for(scenario.params)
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
    """Run each closed-loop scenario ``repeat`` times and report the median run of each.

    Parameters
    ----------
    repeat:
        Runs per scenario; the median one (by real-time factor) is reported.
    duration:
        Cap on the simulated seconds of each run (default: the scenario's own).

    Returns
    -------
    The case's description and target, and per scenario the median run: real-time factors, the median step, its
    engine and controller + runner parts, and the controller's non-finite count.
    """
    out: dict[str, Any] = {
        "case": "config/scenarios/{setpoint,double_sine,circle}.yaml, one process, controller and trajectory at 1 kHz, "
        "no output files (circle: position3d, the computed workspace)",
        "target_real_time_factor": 50.0,
    }
    for name in CLOSED_LOOP_SCENARIOS:
        out[name] = median_run([_run_closed_loop(name, duration) for _ in range(repeat)])
    return out
