"""Calibration data: static CSV, time-series CSV and MCAP recordings, checked on load.

- static CSV, header ``p1,p2,p3,x,y,z`` (Pa gauge, m, the base frame of the topic contract), optional
  ``fx,fy,fz`` (N, a known tip force, base frame): one equilibrium per row;
- time-series CSV, header ``t,p1,p2,p3,x,y,z`` (s, Pa, m): the pressures of a row act from its time until
  the next row's; the first row is at rest (the static equilibrium under its pressures); the rows may be
  unevenly spaced (the model steps on ``solver.dt`` and is read at the rows' times, as ``softarm compare``);
- MCAP recordings of this package, read by :func:`softarm_ros.sim.compare.load_inputs` (its inputs, time
  semantics and initial state); the arm parameters are the calibration's, not the recording's.

A time series becomes the same :class:`~softarm_ros.sim.compare.CompareInputs` an MCAP file gives, so both
are re-simulated by :func:`softarm_ros.sim.compare.resimulate`.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import CalibrationError, SoftarmError
from ..sim.compare import CompareInputs, load_inputs

__all__ = ["SeriesData", "StaticData", "load_data"]

STATIC_COLUMNS = ("p1", "p2", "p3", "x", "y", "z")
FORCE_COLUMNS = ("fx", "fy", "fz")
SERIES_COLUMNS = ("t", *STATIC_COLUMNS)


@dataclass
class StaticData:
    """Equilibria: pressures (n, 3) Pa, known tip forces (n, 3) N, measured tip positions (n, 3) m."""

    path: str
    pressure: np.ndarray
    force: np.ndarray
    position: np.ndarray
    axes: tuple[int, ...] = (0, 1, 2)  # measured coordinates (all three for a CSV)

    @property
    def n_points(self) -> int:
        """Number of measured tip positions."""
        return int(len(self.position))

    @property
    def kind(self) -> str:
        """static"""
        return "static"


@dataclass
class SeriesData:
    """A time series to re-simulate (a time-series CSV or an MCAP recording)."""

    path: str
    inputs: CompareInputs
    source: str  # "csv" or "mcap"
    axes: tuple[int, ...] = (0, 1, 2)
    notes: list[str] = field(default_factory=list)

    @property
    def n_points(self) -> int:
        """Number of measured tip positions."""
        return int(len(self.inputs.pose_t))

    @property
    def position(self) -> np.ndarray:
        """Measured tip positions (n, 3), m."""
        return self.inputs.pose_r

    @property
    def kind(self) -> str:
        """time series"""
        return "time series" if self.source == "csv" else "recording"


Dataset = StaticData | SeriesData


def read_rows(path: Path, expected: str) -> tuple[list[str], list[list[str]]]:
    """The lower-cased header and the data rows of a calibration CSV (blank and ``#`` lines skipped); ``expected``
    names the header in the message of an empty file."""
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r) and not r[0].startswith("#")]
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: cannot read ({exc})") from None
    if not rows:
        raise CalibrationError(f"{path}: empty (expected a header {expected})")
    return [c.strip().lower() for c in rows[0]], rows[1:]


def _columns(path: Path, header: list[str], body: list[list[str]], names: Sequence[str]) -> np.ndarray:
    """The named columns as floats; a missing, non-numeric or non-finite value is an error naming its row."""
    idx = [header.index(n) for n in names]
    out = np.empty((len(body), len(names)))
    for i, row in enumerate(body):
        line = i + 2  # 1-based, after the header
        if len(row) != len(header):
            raise CalibrationError(f"{path}: row {line} has {len(row)} fields, the header {len(header)}")
        for j, k in enumerate(idx):
            text = row[k].strip()
            try:
                value = float(text)
            except ValueError:
                raise CalibrationError(f"{path}: row {line}, column {names[j]}: {text!r} is not a number") from None
            if not math.isfinite(value):
                raise CalibrationError(
                    f"{path}: row {line}, column {names[j]}: {text!r} is not finite (drop or repair the row)"
                )
            out[i, j] = value
    return out


def _load_csv(path: Path, params: dict[str, Any]) -> Dataset:
    header, body = read_rows(path, "p1,p2,p3,x,y,z or t,p1,p2,p3,x,y,z")
    if "t" in header:
        missing = [c for c in SERIES_COLUMNS if c not in header]
        if missing:
            raise CalibrationError(
                f"{path}: time-series CSV without column(s) {', '.join(missing)} (header {','.join(SERIES_COLUMNS)})"
            )
        if len(body) < 2:
            raise CalibrationError(f"{path}: a time series needs at least 2 rows, it has {len(body)}")
        a = _columns(path, header, body, SERIES_COLUMNS)
        t = a[:, 0]
        bad = np.nonzero(np.diff(t) <= 0.0)[0]
        if len(bad):
            i = int(bad[0])
            raise CalibrationError(
                f"{path}: times must increase: row {i + 3} has t = {t[i + 1]:g} s after t = {t[i]:g} s"
            )
        stamps = np.round(t * 1e9).astype(np.int64)
        inputs = CompareInputs(
            path=path,
            pose_t=stamps,
            pose_r=a[:, 4:7].copy(),
            input_topic="csv p1,p2,p3",
            input_t=stamps.copy(),
            input_p=a[:, 1:4].copy(),
            implicit_input=False,
            dist_t=np.zeros(0, dtype=np.int64),
            dist=[],
            params=dict(params),
            param_source="calibration",
            initial_pressure=[float(v) for v in a[0, 1:4]],
            initial_source="the first row (at rest)",
        )
        return SeriesData(str(path), inputs, "csv")
    missing = [c for c in STATIC_COLUMNS if c not in header]
    if missing:
        raise CalibrationError(
            f"{path}: static CSV without column(s) {', '.join(missing)} (header "
            f"{','.join(STATIC_COLUMNS)}[,{','.join(FORCE_COLUMNS)}]; a time series adds t)"
        )
    if not body:
        raise CalibrationError(f"{path}: no data rows")
    a = _columns(path, header, body, STATIC_COLUMNS)
    have_force = [c in header for c in FORCE_COLUMNS]
    if any(have_force) and not all(have_force):
        raise CalibrationError(
            f"{path}: a tip force needs all of fx,fy,fz (found "
            f"{', '.join(c for c, h in zip(FORCE_COLUMNS, have_force) if h)})"
        )
    force = _columns(path, header, body, FORCE_COLUMNS) if all(have_force) else np.zeros((len(body), 3))
    return StaticData(str(path), a[:, 0:3].copy(), force, a[:, 3:6].copy())


def _load_mcap(path: Path, params: dict[str, Any]) -> SeriesData:
    try:
        inputs = load_inputs(path)
    except SoftarmError as exc:  # CompareError, or a BagReadError for a file that is not a recording
        raise CalibrationError(str(exc)) from None
    if not np.all(np.isfinite(inputs.pose_r)):
        raise CalibrationError(f"{path}: recorded tip poses hold non-finite values")
    if len(inputs.pose_t) < 2:
        raise CalibrationError(f"{path}: a recording needs at least 2 tip poses, it has {len(inputs.pose_t)}")
    note = f"{path}: arm parameters of the recording ({inputs.param_source}) ignored: the fit starts from its own"
    inputs.params = dict(params)
    inputs.param_source = "calibration"
    return SeriesData(str(path), inputs, "mcap", notes=[note, *inputs.notes])


def load_data(paths: Sequence[str | Path], params: dict[str, Any]) -> list[Dataset]:
    """Load every data file (the kind from the suffix and the CSV header)."""
    if not paths:
        raise CalibrationError("no data files given")
    out: list[Dataset] = []
    for p in paths:
        path = Path(p)
        if path.suffix.lower() == ".mcap":
            if not path.is_file():
                raise CalibrationError(f"{path}: no such file")
            out.append(_load_mcap(path, params))
        else:
            out.append(_load_csv(path, params))
    return out
