"""The metrics of one run, as one flat row: tracking, steps, disturbance, pressures, saturation, solver retries.

The functions of :mod:`softarm_ros.sim.metrics` (the ones the closed-loop acceptance tests use) applied to a run's
CSV table; the names depend only on the scenario (its steps and pulses), so every row of a sweep has the same
columns.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..sim.metrics import disturbance_metrics, step_metrics
from ..sim.runner import RunResult
from ..sim.scenario import Scenario

__all__ = ["metric_names", "run_metrics"]

# s after a pulse ends from which the recovery error is measured (docs/model.md, "The control law")
RECOVERY = 0.5


def _trajectory(scenario: Scenario, z0: float) -> Any:
    return scenario.make_trajectory(np.array([0.0, 0.0, z0]))


def _n_steps(scenario: Scenario) -> int:
    section = scenario.trajectory_section  # None: an open-loop scenario (Scenario.closed_loop)
    if section is None or section.get("type") != "setpoints":
        return 0
    return len(section.get("points") or [])


def metric_names(scenario: Scenario) -> list[str]:
    """The metric columns of a sweep over ``scenario``, in order."""
    names = []
    if scenario.closed_loop:
        names += ["tracking_rms_m", "tracking_peak_m"]
        for i in range(1, _n_steps(scenario) + 1):
            names += [f"step{i}_overshoot_pct", f"step{i}_settling_s", f"step{i}_end_error_m"]
    for i in range(1, len(scenario.disturbance.pulses) + 1):
        names += [f"pulse{i}_deviation_m", f"pulse{i}_recovery_m"]
    names += ["p_peak_pa", "p_min_pa"]
    if scenario.closed_loop:
        names += ["saturated_share"]
    names += ["solver_retries", "iterations_max"]
    return names


def run_metrics(scenario: Scenario, result: RunResult, retries: int) -> dict[str, float]:
    """Every metric of :func:`metric_names` for a finished run."""
    t = result.column("t")
    tip = np.stack([result.column(c) for c in ("tip_x", "tip_y", "tip_z")], axis=1)
    out: dict[str, float] = {}
    p = np.stack([result.column(c) for c in ("p1", "p2", "p3")], axis=1)
    if scenario.closed_loop:
        des = np.stack([result.column(c) for c in ("x_des", "y_des", "z_des")], axis=1)
        e = np.linalg.norm(tip - des, axis=1)
        out["tracking_rms_m"] = float(np.sqrt(np.mean(e * e)))
        out["tracking_peak_m"] = float(np.max(e))
        if _n_steps(scenario):
            traj = _trajectory(scenario, float(tip[0, 2]))
            events = traj.events()
            # steps the run reaches (a --duration shorter than the scenario's cuts the last holds short)
            inside = [(t0, min(t1, t[-1] + 1e-9)) for t0, t1 in events if t0 < t[-1]]
            steps = step_metrics(t, tip[:, 2], inside, traj.start[2], [q[2] for q in traj.points][: len(inside)])
            for i in range(1, len(events) + 1):
                sm = steps[i - 1] if i <= len(steps) else None
                out[f"step{i}_overshoot_pct"] = sm.overshoot_percent if sm else float("nan")
                out[f"step{i}_settling_s"] = sm.settling_time if sm else float("nan")
                out[f"step{i}_end_error_m"] = sm.end_error if sm else float("nan")
        z_des = des[:, 2]
    else:
        z_des = np.full_like(t, tip[0, 2])
    for i, pulse in enumerate(scenario.disturbance.pulses, 1):
        t_off = pulse.t + pulse.duration
        if t[-1] < t_off + RECOVERY or t[0] > pulse.t:
            out[f"pulse{i}_deviation_m"] = float("nan")  # the run ends before the pulse is over
            out[f"pulse{i}_recovery_m"] = float("nan")
            continue
        dm = disturbance_metrics(t, tip[:, 2], z_des, result.column("tilt_deg"), p, pulse.t, t_off, RECOVERY)
        out[f"pulse{i}_deviation_m"] = dm.deviation
        out[f"pulse{i}_recovery_m"] = dm.after
    out["p_peak_pa"] = float(p.max())
    out["p_min_pa"] = float(p.min())
    if scenario.closed_loop:
        out["saturated_share"] = float(np.mean(result.column("saturated")))
    out["solver_retries"] = float(retries)
    out["iterations_max"] = float(np.max(result.column("iterations")))
    return out
