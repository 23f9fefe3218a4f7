"""The regulators' identification (no ROS): ``regulator.time_constant`` and ``regulator.dead_time`` from a
recording of commanded against measured chamber pressures.

The model is first order plus dead time, dp/dt = (p_cmd(t - Td) - p) / tau (docs/real-arm.md "The regulators'
identification"). A row's command holds from its time until the next row's (a zero-order hold, as a controller
or the bridge sends it); over one row step dt the delayed command is then at most two constants, so the exact
solution is the linear recursion

    p[k+1] = a p[k] + (1 - b) c[k-m] + (b - a) c[k-m-1],   a = exp(-dt/tau), b = exp(-(1 - f) dt/tau),

with Td = (m + f) dt (m whole steps, 0 <= f < 1): continuous in Td, and for f = 0 the per-step discretisation
of docs/model.md (p[k+1] = p[k] + (1 - exp(-dt/tau)) (u[k] - p[k]), u the command m steps late). It runs as
scipy.signal.lfilter. The fit: a grid over (tau, whole-step Td), then scipy.optimize.least_squares over tau,
Td and the three initial pressures; 95 % intervals s^2 (J^T J)^-1 with Student's t, as :mod:`.fit`. Each
commanded chamber is then fitted alone from there, and a chamber whose interval misses the joint one is a warning.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import CalibrationError
from .data import PRESSURE_RANGE, check_range, read_table  # the calibration CSV's reader and checks (naming the row)
from .mcap_inputs import pressure_rows
from .report import write_parameters

__all__ = [
    "COMMAND_COLUMNS",
    "MEASURED_COLUMNS",
    "PressureRecording",
    "RegulatorFit",
    "fit_regulator",
    "load_pressures",
    "respond",
    "write_regulator_file",
]

COMMAND_COLUMNS = ("p1_cmd", "p2_cmd", "p3_cmd")
MEASURED_COLUMNS = ("p1", "p2", "p3")
UNEVEN = 0.01  # rows whose steps differ from the median by more than this fraction are resampled
TAU_GRID = np.geomspace(1e-4, 2.0, 40)  # s, the coarse grid's time constants
GRID_DEAD_TIMES = 81  # at most this many whole-step dead times on the coarse grid (the refinement is continuous)
GRID_ROWS = 10000  # the coarse grid looks at the first rows only (the refinement at all of them)
TAU_BOUNDS = (1e-6, 20.0)  # s
MIN_STEP_PA = 1.0  # a command that never changes by more than this excites nothing


@dataclass
class PressureRecording:
    """Evenly spaced rows: step dt (s), commands (n, 3) and measured pressures (n, 3), Pa."""

    path: str
    dt: float
    command: np.ndarray
    measured: np.ndarray
    notes: list[str] = field(default_factory=list)


def load_pressures(path: str | Path) -> PressureRecording:
    """Read ``t,p1_cmd,p2_cmd,p3_cmd,p1,p2,p3`` (s, Pa gauge), or an MCAP recording's command and measured
    pressures (:func:`.mcap_inputs.pressure_rows`); resample unevenly spaced rows onto their median step (the
    command held, the measurement interpolated linearly), and say so in the notes."""
    path = Path(path)
    names = ("t", *COMMAND_COLUMNS, *MEASURED_COLUMNS)
    if path.suffix.lower() == ".mcap":
        a = pressure_rows(path)
        bad = np.nonzero(~np.all(np.isfinite(a), axis=1))[0]
        if len(bad):
            raise CalibrationError(f"{path}: the pressures at t = {a[bad[0], 0]:.9f} s are not finite")
    else:

        def choose(header: list[str]) -> list[str]:
            missing = [c for c in names if c not in header]
            if missing:
                raise CalibrationError(
                    f"{path}: regulator CSV without column(s) {', '.join(missing)} (header {','.join(names)})"
                )
            return list(names)

        _, _, a = read_table(path, ",".join(names), choose)  # row by row into numbers: bounded memory
        lo, hi = PRESSURE_RANGE
        check_range(path, a[:, 1:], names[1:], lo, hi, "Pa", " gauge (the most a run may command; the columns are Pa)")
    if len(a) < 10:
        raise CalibrationError(f"{path}: a regulator recording needs at least 10 rows, it has {len(a)}")
    t, cmd, meas = a[:, 0], a[:, 1:4], a[:, 4:7]
    steps = np.diff(t)
    bad = np.nonzero(steps <= 0.0)[0]
    if len(bad):
        i = int(bad[0])
        raise CalibrationError(f"{path}: times must increase: row {i + 3} has t = {t[i + 1]:g} s after t = {t[i]:g} s")
    dt = float(np.median(steps))
    notes: list[str] = []
    if np.max(np.abs(steps - dt)) > UNEVEN * dt:
        grid = t[0] + dt * np.arange(int(math.floor((t[-1] - t[0]) / dt)) + 1)
        held = np.searchsorted(t, grid, side="right") - 1  # the command row in force at each grid time
        cmd = cmd[held]
        meas = np.column_stack([np.interp(grid, t, meas[:, j]) for j in range(3)])
        notes.append(
            f"{path}: rows unevenly spaced (steps {1e3 * steps.min():.3g}..{1e3 * steps.max():.3g} ms): "
            f"resampled onto {len(grid)} rows every {1e3 * dt:.4g} ms"
        )
    if np.max(np.abs(np.diff(cmd, axis=0))) < MIN_STEP_PA:
        raise CalibrationError(f"{path}: the commanded pressures never change: nothing to identify (record steps)")
    return PressureRecording(str(path), dt, cmd, meas, notes)


def respond(command: np.ndarray, initial: np.ndarray, dt: float, tau: float, dead_time: float) -> np.ndarray:
    """The measured pressures (n, 3) the model gives for ``command`` (n, 3) from ``initial`` (3,) at row 0.

    Before row 0 the command is taken as row 0's (the recursion of the module docstring).
    """
    from scipy.signal import lfilter

    n = len(command)
    m = int(math.floor(dead_time / dt + 1e-9))
    f = min(max(dead_time / dt - m, 0.0), 1.0)
    a = math.exp(-dt / tau)
    b = math.exp(-(1.0 - f) * dt / tau)
    c0 = command[0]
    late = np.vstack([np.repeat(c0[None, :], min(m, n), axis=0), command[: max(n - m, 0)]]) - c0
    y = lfilter([0.0, 1.0 - b, b - a], [1.0, -a], late, axis=0)
    decay = a ** np.arange(n)
    return c0 + np.outer(decay, np.asarray(initial, float) - c0) + y


@dataclass
class RegulatorFit:
    """The fitted time constant and dead time with their 95 % intervals, and the residual."""

    time_constant: float  # s
    dead_time: float  # s
    time_constant_ci95: tuple[float, float]
    dead_time_ci95: tuple[float, float]
    correlation: float
    residual_rms: float  # Pa
    residual_rms_ideal: float  # Pa: of the ideal regulator (tau = Td = 0) for comparison
    n_rows: int
    dt: float
    chambers: list[dict[str, Any]] = field(default_factory=list)  # each commanded chamber fitted alone
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The JSON report."""
        return {
            "parameters": {
                "regulator.time_constant": {"value": self.time_constant, "ci95": list(self.time_constant_ci95)},
                "regulator.dead_time": {"value": self.dead_time, "ci95": list(self.dead_time_ci95)},
            },
            "correlation": self.correlation,
            "residual_rms_pa": self.residual_rms,
            "residual_rms_ideal_pa": self.residual_rms_ideal,
            "n_rows": self.n_rows,
            "dt_s": self.dt,
            "chambers": self.chambers,
            "notes": list(self.notes),
            "warnings": list(self.warnings),
        }

    def format(self) -> str:
        """The report as text."""
        lo, hi = self.time_constant_ci95
        dlo, dhi = self.dead_time_ci95
        lines = [
            f"{self.n_rows} rows every {1e3 * self.dt:.4g} ms, three chambers, first order plus dead time",
            f"  {'parameter':<26}{'fitted':>14}   95 % interval",
            f"  {'regulator.time_constant':<26}{1e3 * self.time_constant:11.4f} ms"
            f"   [{1e3 * lo:.4f}, {1e3 * hi:.4f}] ms",
            f"  {'regulator.dead_time':<26}{1e3 * self.dead_time:11.4f} ms   [{1e3 * dlo:.4f}, {1e3 * dhi:.4f}] ms",
            f"  correlation {self.correlation:+.3f}",
            f"  residual RMS {self.residual_rms:.4g} Pa (an ideal regulator: {self.residual_rms_ideal:.4g} Pa)",
        ]
        for c in self.chambers:
            if c["commanded"]:
                lines.append(
                    f"  chamber {c['chamber']} alone: time constant {1e3 * c['time_constant']:.4f} ms, "
                    f"dead time {1e3 * c['dead_time']:.4f} ms"
                )
            else:
                lines.append(f"  chamber {c['chamber']}: its command never changes (not fitted alone)")
        lines += [f"  warning: {w}" for w in self.warnings]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def _refine(
    cmd: np.ndarray, meas: np.ndarray, dt: float, tau0: float, td0: float, td_max: float
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Least squares over tau, Td and the initial pressures of these chambers from (tau0, td0): the estimate, the
    95 % half-widths, the tau-Td correlation and the residuals (Pa)."""
    from scipy.optimize import least_squares
    from scipy.stats import t as student_t

    k = cmd.shape[1]

    def residual(x: np.ndarray) -> np.ndarray:
        return (respond(cmd, x[2:], dt, x[0], x[1]) - meas).ravel()

    lo = np.array([TAU_BOUNDS[0], 0.0, *[-np.inf] * k])
    hi = np.array([TAU_BOUNDS[1], td_max, *[np.inf] * k])
    x0 = np.clip(np.array([tau0, td0, *meas[0]]), lo + 1e-12, hi - 1e-12)
    scale = np.array([max(dt, tau0), dt, *[1e3] * k])
    res = least_squares(residual, x0, bounds=(lo, hi), x_scale=scale, jac="3-point", xtol=1e-12, ftol=1e-12)
    J = np.asarray(res.jac)
    r = res.fun
    dof = max(1, len(r) - len(res.x))
    cov = float(r @ r) / dof * np.linalg.pinv(J.T @ J)
    half = float(student_t.ppf(0.975, dof)) * np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = float(cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1])) if cov[0, 0] > 0 and cov[1, 1] > 0 else float("nan")
    return res.x, half, corr, r


def fit_regulator(rec: PressureRecording, max_dead_time: float = 0.2) -> RegulatorFit:
    """Fit tau and Td (shared by the three regulators) to the recording, then each commanded chamber alone (to
    show a regulator that differs); see the module docstring."""
    dt, cmd, meas = rec.dt, rec.command, rec.measured
    n = len(cmd)
    td_max = min(max_dead_time, 0.5 * n * dt)
    p0 = meas[0].copy()

    # coarse grid: whole-step dead times times log-spaced time constants, the initial pressures as measured
    best = (math.inf, TAU_GRID[0], 0.0)
    n_steps = int(td_max / dt)
    head_cmd, head_meas = cmd[:GRID_ROWS], meas[:GRID_ROWS]
    for m in np.unique(np.round(np.linspace(0, n_steps, min(n_steps + 1, GRID_DEAD_TIMES)))):
        for tau in TAU_GRID:
            e = respond(head_cmd, p0, dt, tau, m * dt) - head_meas
            cost = float(np.sum(e * e))
            if cost < best[0]:
                best = (cost, tau, m * dt)
    x, half, corr, r = _refine(cmd, meas, dt, best[1], best[2], td_max)
    ideal = respond(cmd, meas[0], dt, 1e-9, 0.0) - meas
    warnings: list[str] = []
    if x[1] >= td_max - 1e-9:
        warnings.append(
            f"the dead time sits at its bound {1e3 * td_max:.4g} ms (--max-dead-time): the regulators may be slower, "
            "or the command and the measurement are not on one clock"
        )
    if x[0] >= TAU_BOUNDS[1] * 0.999:
        warnings.append("the time constant sits at its bound: the measurement does not follow the command")
    chambers: list[dict[str, Any]] = []
    for j in range(3):
        if np.max(np.abs(np.diff(cmd[:, j]))) < MIN_STEP_PA:
            chambers.append({"chamber": j + 1, "commanded": False})
            continue
        xj, hj, _, _ = _refine(cmd[:, [j]], meas[:, [j]], dt, float(x[0]), float(x[1]), td_max)
        chambers.append(
            {
                "chamber": j + 1,
                "commanded": True,
                "time_constant": float(xj[0]),
                "time_constant_ci95": [float(xj[0] - hj[0]), float(xj[0] + hj[0])],
                "dead_time": float(xj[1]),
                "dead_time_ci95": [float(max(0.0, xj[1] - hj[1])), float(xj[1] + hj[1])],
            }
        )
        for name, i in (("time constant", 0), ("dead time", 1)):
            if abs(xj[i] - x[i]) > hj[i] + half[i]:  # the intervals do not overlap
                warnings.append(
                    f"chamber {j + 1}'s regulator differs: {name} {1e3 * xj[i]:.4g} ms +- {1e3 * hj[i]:.2g} "
                    f"against {1e3 * x[i]:.4g} ms +- {1e3 * half[i]:.2g} for all three (the model has one of each)"
                )
    return RegulatorFit(
        time_constant=float(x[0]),
        dead_time=float(x[1]),
        time_constant_ci95=(float(x[0] - half[0]), float(x[0] + half[0])),
        dead_time_ci95=(float(max(0.0, x[1] - half[1])), float(x[1] + half[1])),
        correlation=corr,
        residual_rms=float(math.sqrt(np.mean(r * r))),
        residual_rms_ideal=float(math.sqrt(np.mean(ideal * ideal))),
        n_rows=n,
        dt=dt,
        chambers=chambers,
        notes=list(rec.notes),
        warnings=warnings,
    )


def write_regulator_file(path: str | Path, result: RegulatorFit, data: Sequence[str]) -> Path:
    """Write ``regulator.time_constant`` and ``regulator.dead_time`` as a ROS parameter file."""
    path = Path(path)
    head = [
        "# Regulator model fitted by `softarm calibrate --regulator` (docs/real-arm.md \"The regulators' "
        'identification")',
        "# data: " + " ".join(map(str, data)),
        f"# time_constant 95 % interval {list(result.time_constant_ci95)} s, dead_time {list(result.dead_time_ci95)} s",
        f"# residual RMS {result.residual_rms:.4g} Pa",
    ]
    head += [f"# warning: {w}" for w in result.warnings]
    values = {"regulator.time_constant": result.time_constant, "regulator.dead_time": result.dead_time}
    return write_parameters(path, head, values)
