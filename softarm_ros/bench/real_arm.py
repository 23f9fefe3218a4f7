"""The ``real_arm`` case of ``softarm bench``: the loop as on a real arm, in one process (docs/validation.md, "Control
from a measured pose").

The controller sees only the emulated motion capture (120 Hz, 0.1 mm and 0.05 deg of noise, 5 ms late) through the
tip estimator and drives regulators with a 30 ms lag and 5 ms of dead time (config/scenarios/real_arm_*.yaml, the
hardware gain set config/controller_hardware.yaml). :func:`figures` gives the acceptance figures of a run; the case
reports them for the set-point and double-sine scenarios, for dropouts, for a slower and noisier capture, for a 10 %
stiffer plant, and for the paper's law with n_L from the estimate (the realtime gains) for contrast; the linearised
margins (control/margins.py); and the one-process loop's real-time factor against the same scenario on the ideal
feed (the state loop), timed in the same command.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import config
from ..arm import ArmParameters
from ..arm.hardware import RegulatorSettings, SensorSettings
from ..control.margins import measured_loop_margins
from ..control.smc import ControllerSettings
from ..paths import config_path
from ..sim.metrics import end_of_hold_errors, high_frequency_rms, step_metrics, tracking_metrics
from ..sim.runfile import load_run
from ..sim.runner import FEEDBACK_CODES, RunResult, run_scenario
from ..sim.scenario import Scenario, load_scenario, scenario_from_text

__all__ = ["REAL_ARM_SCENARIOS", "bench_real_arm", "column_figures", "figures", "recording_figures", "run_figures"]

REAL_ARM_SCENARIOS = ("real_arm_setpoint", "real_arm_double_sine")
_CHAMBERS = ("1", "2", "3")


def figures(scenario: Scenario, result: RunResult) -> dict[str, Any]:
    """The acceptance figures of a closed-loop run (docs/validation.md, "Control from a measured pose").

    Parameters
    ----------
    scenario : the scenario run (its trajectory gives the steps and holds).
    result : the run's table (``keep_rows``).

    Returns
    -------
    From the first move on: the tip error's RMS and peak (mm, true tip height against the set-point); per set-point
    step the overshoot (%), and per hold its end mean error (mean over the hold's last 0.3 s, mm); the commanded and
    the applied pressures' content above 10 Hz (kPa RMS, the largest chamber); with measured feedback the updates
    per policy state.
    """
    return column_figures(scenario, result.column, result.columns, result.extra, result.nonfinite)


def recording_figures(scenario: Scenario, path: str | Path) -> dict[str, Any]:
    """:func:`figures` of a recording (a ``softarm bringup --record`` MCAP, or a CSV), read by :func:`load_run`."""
    data = load_run(path)
    # a graph's recording is on the messages' stamps (a step republished, a message lost): onto the solver's grid
    t, first = np.unique(data["t"], return_index=True)
    grid = np.arange(t[0], t[-1] + 0.5 * scenario.dt, scenario.dt)
    columns = {
        k: np.interp(grid, t, np.asarray(v, dtype=float)[first]) for k, v in data.items() if len(v) == len(data["t"])
    }
    columns["t"] = grid
    return column_figures(scenario, columns.__getitem__, tuple(columns), {}, 0)


def column_figures(
    scenario: Scenario,
    column: Callable[[str], np.ndarray],
    columns: Sequence[str],
    extra: Mapping[str, Any],
    nonfinite: int,
) -> dict[str, Any]:
    """:func:`figures` of a run's named columns (``t``, ``tip_z``, ``z_des``, ``p1_cmd``, ``p1``...)."""
    t, z, z_des = (column(c) for c in ("t", "tip_z", "z_des"))
    home = np.array([0.0, 0.0, float(z[0])])
    trajectory = scenario.make_trajectory(home)
    events = trajectory.events()
    t_from = events[0][0] if events else 0.0
    err = z - z_des
    rms, peak = tracking_metrics(t, err, t_from)
    out: dict[str, Any] = {"rms_mm": 1e3 * rms, "peak_mm": 1e3 * peak}
    blend = float(getattr(trajectory, "blend", math.nan))
    if math.isfinite(blend):  # a set-point trajectory: steps and holds
        targets = [float(trajectory.sample(t1 - 1e-6).position[2]) for _, t1 in events]
        steps = step_metrics(t, z, events, float(z_des[0]), targets)
        holds = [(ts + blend, t1) for ts, t1 in events]
        out["overshoot_percent"] = [s.overshoot_percent for s in steps]
        out["end_of_hold_mean_error_mm"] = [1e3 * e for e in end_of_hold_errors(t, err, holds)]
    out["command_above_10hz_kpa"] = 1e-3 * max(
        high_frequency_rms(t, column(f"p{i}_cmd"), 10.0, t_from) for i in _CHAMBERS
    )
    out["applied_above_10hz_kpa"] = 1e-3 * max(high_frequency_rms(t, column(f"p{i}"), 10.0, t_from) for i in _CHAMBERS)
    if "feedback_state" in columns:
        states = column("feedback_state")
        out["steps_by_feedback_state"] = {s.value: int(np.sum(states == code)) for s, code in FEEDBACK_CODES.items()}
        out["feedback"] = extra.get("feedback", {})
    out["nonfinite"] = nonfinite
    return out


def run_figures(name: str, sets: Sequence[str] = ()) -> tuple[dict[str, Any], float]:
    """Run a shipped scenario (``config/scenarios/NAME.yaml``) with ``--set`` items; return its figures and the run's
    wall time, s."""
    scenario = load_scenario(config_path(f"scenarios/{name}.yaml"), list(sets))
    t0 = time.perf_counter()
    result = run_scenario(scenario)
    wall = time.perf_counter() - t0
    return figures(scenario, result), wall


def margins(scenario: Scenario) -> dict[str, Any]:
    """The linearised loop's margins of a scenario's controller (control/margins.py)."""
    p = scenario.params
    m = measured_loop_margins(
        ControllerSettings.from_config(p),
        config.settings(ArmParameters, p),
        config.settings(RegulatorSettings, p),
        config.settings(SensorSettings, p),
    )
    return {
        "stable": m.stable,
        "phase_margin_deg": m.phase_margin_deg,
        "gain_margin_db": m.gain_margin_db,
        "crossover_rad_s": m.crossover,
        "delay_margin_s": m.delay_margin,
        "delay_budget_s": m.delay_budget,
    }


# (label, scenario, --set items): the variations of the acceptance (docs/validation.md)
VARIATIONS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("setpoint", "real_arm_setpoint", ()),
    ("double_sine", "real_arm_double_sine", ()),
    ("setpoint_latency_20ms_noise_0.3mm", "real_arm_setpoint", ("sensor.latency=0.02", "sensor.position_noise=3e-4")),
    ("setpoint_plant_10pct_stiffer", "real_arm_setpoint", ("plant.arm.youngs_modulus=385000",)),
    (
        "setpoint_paper_law_estimate_realtime_gains",
        "real_arm_setpoint",
        (
            "controller.force_source=estimate",
            "controller.k1=20",
            "controller.k2=20",
            "controller.c1=5",
            "controller.c2=0.1",
            "controller.c3=0.5",
            "controller.rate=1000",
        ),
    ),
)


def bench_real_arm(repeat: int = 3) -> dict[str, Any]:
    """The figures of every variation, the margins, and the real-time factor (median of ``repeat`` runs) of the
    measured loop against the state loop of config/scenarios/setpoint.yaml, timed in this command.

    Returns
    -------
    JSON-ready: ``figures`` per variation, ``margins`` of the hardware set and of the paper's law on the estimate,
    ``real_time_factor`` (median) of the measured and of the state loop.
    """
    out: dict[str, Any] = {
        "case": "config/scenarios/real_arm_{setpoint,double_sine}.yaml in one process: emulated mocap 120 Hz, "
        "0.1 mm / 0.05 deg, 5 ms; regulators 30 ms + 5 ms dead time; config/controller_hardware.yaml",
        "targets": {
            "setpoint_rms_mm": 0.3,
            "end_of_hold_mean_error_mm": 0.05,
            "overshoot_percent": 3.0,
            "command_above_10hz_kpa": 0.5,
            "double_sine_rms_mm": 0.5,
        },
        "figures": {},
    }
    for label, name, sets in VARIATIONS:
        out["figures"][label] = run_figures(name, sets)[0]
    for label, window in (("setpoint_dropout_0.1s", (4.4, 4.5)), ("setpoint_dropout_1s", (4.0, 5.0))):  # in a hold
        out["figures"][label] = dropout_figures(window)
    out["margins"] = {
        "hardware": margins(load_scenario(config_path("scenarios/real_arm_setpoint.yaml"))),
        "paper_law_estimate_realtime_gains": margins(
            load_scenario(config_path("scenarios/real_arm_setpoint.yaml"), list(VARIATIONS[-1][2]))
        ),
    }
    walls: dict[str, list[float]] = {"measured": [], "state": []}
    for _ in range(max(1, repeat)):
        walls["measured"].append(run_figures("real_arm_setpoint")[1])
        walls["state"].append(run_figures("setpoint")[1])
    duration = load_scenario(config_path("scenarios/setpoint.yaml")).duration
    out["real_time_factor"] = {k: duration / statistics.median(v) for k, v in walls.items()}
    return out


def dropout_figures(window: tuple[float, float], sets: Sequence[str] = ()) -> dict[str, Any]:
    """The set-point run with the capture silent over ``window`` (s, inside a hold): how far the error rises above its
    value just before the dropout during it and the 0.5 s after it, the error over the hold's last 0.2 s (recovered),
    the largest change of the command between two steps then (a kick), and the policy's counts."""
    path = config_path("scenarios/real_arm_setpoint.yaml")
    text = path.read_text(encoding="utf-8") + f"sensor: {{dropouts: [[{window[0]}, {window[1]}]]}}\n"
    scenario = scenario_from_text(text, path, list(sets))
    result = run_scenario(scenario)
    out = figures(scenario, result)
    t, err = result.column("t"), result.column("tip_z") - result.column("z_des")
    t0, t1 = window
    command = result.column("p1_cmd")
    events = scenario.make_trajectory(np.array([0.0, 0.0, float(result.column("tip_z")[0])])).events()
    hold_end = next(te for ts, te in events if ts <= t0 < te)  # the end of the hold the dropout falls in
    before = float(np.abs(err[(t >= t0 - 0.05) & (t < t0)]).max())
    during = (t >= t0) & (t < t1 + 0.5)
    out["dropout"] = {
        "window_s": [t0, t1],
        "error_before_mm": 1e3 * before,
        "rise_mm": 1e3 * max(0.0, float(np.abs(err[during]).max()) - before),
        "error_at_hold_end_mm": 1e3 * float(np.abs(err[(t >= hold_end - 0.2) & (t < hold_end)]).max()),
        "largest_command_step_kpa": 1e-3 * float(np.abs(np.diff(command[during])).max()),
    }
    return out
