"""The one-process loop with the graph's timing injected: a loop delay and unanswered periods (docs/graph.md).

:func:`run_delayed` steps the same plant, controller and trajectory as :func:`softarm_ros.sim.runner.run_scenario`,
but the command computed from S_k reaches the plant only ``delay`` later (it is first applied on the step from
S_{k + delay/dt}), and each state goes unanswered with probability ``drop`` (the controller never sees it: no update,
as the controller node that skips a state in a stall). Each step applies the newest command that has arrived, and
its age feeds a :class:`softarm_ros.control.loopcheck.LoopMonitor` with the delay the gains tolerate, exactly as the
simulator node does. With ``delay = 0`` and ``drop = 0`` it is the lockstep loop.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control import SlidingModeController
from ..control.loopcheck import LoopMonitor, LoopReport, tolerated_delay
from .runner import Lockstep, make_arm, measurement
from .scenario import Scenario

__all__ = ["DelayedRun", "HoldCheck", "hold_checks", "holds", "run_delayed"]


@dataclass
class DelayedRun:
    """A run with injected timing: the tip path, the set-point, and the loop check."""

    t: np.ndarray
    z: np.ndarray
    z_des: np.ndarray
    loop: LoopReport


def run_delayed(
    scenario: Scenario, delay: float, drop: float, seed: int = 0, params: dict[str, Any] | None = None
) -> DelayedRun:
    """Run a closed-loop scenario with ``delay`` (s) and a share ``drop`` of unanswered periods.

    ``params``: the controller's parameters (default ``scenario.params``), e.g. another gain set.
    """
    params = dict(scenario.params if params is None else params)
    arm = make_arm(scenario.plant_params)
    controller = SlidingModeController.from_config(params)
    loop = Lockstep(arm, scenario.disturbance, controller=controller, trajectory=scenario.make_trajectory)
    dt = loop.dt
    lag = int(round(delay / dt))
    rng = np.random.default_rng(seed)
    monitor = LoopMonitor(tolerated_delay(controller.settings, dt=dt), window=10**9)
    sample = loop.start()
    traj = loop.trajectory
    # a closed-loop scenario: the loop has its trajectory from start() on, and every sample its set-point
    assert traj is not None and sample.setpoint is not None, "run_delayed needs a closed-loop scenario"
    pending: deque[tuple[int, int, np.ndarray]] = deque()  # (step first applied, state index, command)
    applied_k, applied_u = 0, np.array(sample.command, dtype=float)  # S_0's answer, as in lockstep
    t, z, z_des = [sample.t], [sample.state.tip_position[2]], [sample.setpoint.position[2]]
    for k in range(scenario.n_steps):
        while pending and pending[0][0] <= k:
            _, applied_k, applied_u = pending.popleft()
        monitor.period((k - applied_k) * dt)
        res, _ = loop.plant_step(applied_u)
        tk = loop.time(loop.k)
        sp = traj.sample(tk)
        t.append(tk)
        z.append(res.state.tip_position[2])
        z_des.append(sp.position[2])
        if rng.random() >= drop:  # the controller answers S_{k+1}; the plant gets it lag steps later
            meas = measurement(res.state, applied_u)
            meas.t = tk
            out = controller.update(meas, sp.position, sp.velocity, sp.acceleration)
            pending.append((loop.k + lag, loop.k, np.array(out.pressure, dtype=float)))
    return DelayedRun(np.array(t), np.array(z), np.array(z_des), monitor.report(window=False))


def holds(trajectory: Any, end: float) -> list[tuple[float, float]]:
    """Return the (start, end) of every hold of a set-point trajectory: from the end of a step's blend (the set-point
    at rest) to the next step (or ``end``)."""
    blend = float(getattr(trajectory, "blend", 0.0))
    return [(float(ts) + blend, min(float(t1), float(end))) for ts, t1 in trajectory.events()]


@dataclass
class HoldCheck:
    """The kick check of one hold: whether the tip, settled on its set-point, is kicked off it (docs/graph.md)."""

    start: float
    end: float
    rise: float  # m: how far |z - z_set| rose above its value 0.5 s into the hold
    end_error: float  # m: the largest |z - z_set| over the hold's last 0.3 s

    def ok(self, tol: float = 1e-4) -> bool:
        """Whether neither exceeds ``tol`` (0.1 mm)."""
        return self.rise <= tol and self.end_error <= tol


def hold_checks(
    t: np.ndarray,
    z: np.ndarray,
    z_des: np.ndarray,
    spans: list[tuple[float, float]],
    settle: float = 0.5,
    last: float = 0.3,
) -> list[HoldCheck]:
    """For each hold at least ``settle + last`` long: from ``settle`` after its start, how far |z - z_set| rises
    above its value at that moment, and its largest value over the hold's last ``last`` seconds."""
    err = np.abs(np.asarray(z) - np.asarray(z_des))
    t = np.asarray(t)
    out = []
    for t0, t1 in spans:
        if t1 - t0 < settle + last:
            continue
        after = (t >= t0 + settle - 1e-9) & (t <= t1 + 1e-9)
        if not after.any():
            out.append(HoldCheck(t0, t1, math.inf, math.inf))  # no sample of the hold (a recording lost it): failed
            continue
        e = err[after]
        tail = err[(t >= t1 - last - 1e-9) & (t <= t1 + 1e-9)]
        out.append(HoldCheck(t0, t1, float(max(0.0, e.max() - e[0])), float(tail.max()) if tail.size else math.inf))
    return out
