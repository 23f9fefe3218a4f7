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

import array
import csv
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..arm import ArmParameters
from ..config import SPECS, settings
from ..control import controller_defaults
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


# Plausibility of a calibration CSV's values (docs/calibration.md, "Data checks"): the pressures are held to the
# widest command limits a run may have (the ranges of controller.p_min and controller.p_max, which bound what
# `softarm simulate` takes: a vacuum chamber's -40 kPa is measured data, 5 MPa or -200 kPa are not); a tip further
# than POSITION_LENGTHS arm lengths from the base is not a tip position of this arm (most often mm for m).
_P_MIN, _P_MAX = (SPECS[f"controller.{bound}"] for bound in ("p_min", "p_max"))  # the specs, not parameter values
PRESSURE_RANGE = (float(_P_MIN.lo or 0.0), float(_P_MAX.hi or 0.0))
POSITION_LENGTHS = 10.0
VACUUM_PA = 101325.0  # a gauge pressure below -1 atm is none
FORCE_LIMIT_N = 1.0e3  # a known tip force above 1 kN on a soft arm of a few hundred grams is a unit error
TIME_LIMIT_S = 1.0e6  # |t| in s: beyond, the stamps (int64 ns) lose their meaning long before they overflow
PROGRESS_BYTES = 8 << 20  # files from this size on show a progress bar while they are read (on a terminal)
ENCODING = "utf-8-sig"  # UTF-8; a byte-order mark (spreadsheet exports) is not part of the first column's name


def read_rows(path: Path, expected: str) -> tuple[list[str], list[list[str]]]:
    """The lower-cased header and the data rows of a calibration CSV (blank and ``#`` lines skipped); ``expected``
    names the header in the message of an empty file."""
    try:
        with path.open(newline="", encoding=ENCODING) as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r) and not r[0].startswith("#")]
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise CalibrationError(f"{path}: cannot read ({exc})") from None
    if not rows:
        raise CalibrationError(f"{path}: empty (expected a header {expected})")
    return [c.strip().lower() for c in rows[0]], rows[1:]


def _columns(path: Path, header: list[str], body: list[list[str]], names: Sequence[str]) -> np.ndarray:
    """The named columns as floats; a missing, non-numeric or non-finite value is an error naming its row."""
    idx = [header.index(n) for n in names]
    out = np.empty((len(body), len(names)))
    for i, row in enumerate(body):
        out[i] = _row_values(path, i + 2, row, len(header), idx, names)
    return out


def _row_values(path: Path, line: int, row: list[str], width: int, idx: list[int], names: Sequence[str]) -> list[float]:
    """One data row's named values (``line``: its 1-based number among the rows, the header's 1)."""
    if len(row) != width:
        raise CalibrationError(f"{path}: row {line} has {len(row)} fields, the header {width}")
    values = []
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
        values.append(value)
    return values


def _lines(fh: Any, size: int, what: str) -> Any:
    """The file's lines, with a progress bar (tqdm, on stderr, on a terminal) for a file of ``PROGRESS_BYTES`` or
    more."""
    if size < PROGRESS_BYTES or not sys.stderr.isatty():
        yield from fh
        return
    from tqdm import tqdm

    with tqdm(total=size, unit="B", unit_scale=True, desc=what, file=sys.stderr, dynamic_ncols=True) as bar:
        for line in fh:
            bar.update(len(line))
            yield line


def read_table(
    path: Path, expected: str, choose: Callable[[list[str]], Sequence[str]]
) -> tuple[list[str], list[str], np.ndarray]:
    """Read a calibration CSV row by row into floats: the lower-cased header, the columns ``choose(header)`` names
    (it raises when the header lacks one) and their values (n, k). Blank and ``#`` lines are skipped; a UTF-8
    byte-order mark is dropped; memory is the numbers' (8 bytes each), not the text's."""
    try:
        size = path.stat().st_size
        with path.open(newline="", encoding=ENCODING) as fh:
            rows = csv.reader(_lines(fh, size, f"reading {path.name}"))
            header: list[str] | None = None
            names: Sequence[str] = ()
            idx: list[int] = []
            values: array.array[float] = array.array("d")
            n = 0
            for row in rows:
                if not row or not any(c.strip() for c in row) or row[0].startswith("#"):
                    continue
                if header is None:
                    header = [c.strip().lower() for c in row]
                    names = list(choose(header))
                    idx = [header.index(c) for c in names]
                    continue
                values.extend(_row_values(path, n + 2, row, len(header), idx, names))
                n += 1
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise CalibrationError(f"{path}: cannot read ({exc})") from None
    if header is None:
        raise CalibrationError(f"{path}: empty (expected a header {expected})")
    return header, list(names), np.frombuffer(values, dtype=float).reshape(n, len(names)).copy()


def check_range(path: Path, a: np.ndarray, names: Sequence[str], lo: float, hi: float, unit: str, why: str) -> None:
    """Refuse the first value of ``a`` (rows, the ``names`` columns) outside [lo, hi], naming its row and column."""
    bad = np.argwhere((a < lo) | (a > hi))
    if len(bad):
        i, j = (int(v) for v in bad[0])
        raise CalibrationError(
            f"{path}: row {i + 2}, column {names[j]}: {a[i, j]:g} {unit} is outside [{lo:g}, {hi:g}] {unit}{why}"
        )


def _check_plausible(path: Path, params: dict[str, Any], pressure: np.ndarray, position: np.ndarray) -> None:
    """The pressures within the simulator's limits, the positions within reach of this arm (or a unit hint)."""
    limits = {**controller_defaults(), **params}
    p_lo, p_hi = PRESSURE_RANGE
    vacuum = bool(np.any(pressure < -VACUUM_PA))
    check_range(
        path,
        pressure,
        ("p1", "p2", "p3"),
        p_lo,
        p_hi,
        "Pa",
        (" gauge: below vacuum (-101325 Pa gauge), not a pressure" if vacuum else " gauge")
        + " (the most a run may command: the range of controller.p_min and controller.p_max, as softarm simulate "
        "holds them; the columns are Pa, not kPa or bar)",
    )
    length = float(settings(ArmParameters, limits).length)
    reach = POSITION_LENGTHS * length
    far = np.abs(position) > reach
    if np.any(far):
        i, j = (int(v) for v in np.argwhere(far)[0])
        mm = bool(np.all(np.abs(position) / 1000.0 <= reach))
        raise CalibrationError(
            f"{path}: row {i + 2}, column {'xyz'[j]}: {position[i, j]:g} m is more than {POSITION_LENGTHS:g} arm "
            f"lengths ({reach:g} m) from the base"
            + (": positions look like mm (the columns are m: divide by 1000)" if mm else ": not a tip position")
        )


def _load_csv(path: Path, params: dict[str, Any]) -> Dataset:
    def choose(header: list[str]) -> list[str]:
        if "t" in header:
            missing = [c for c in SERIES_COLUMNS if c not in header]
            if missing:
                raise CalibrationError(
                    f"{path}: time-series CSV without column(s) {', '.join(missing)} "
                    f"(header {','.join(SERIES_COLUMNS)})"
                )
            return list(SERIES_COLUMNS)
        missing = [c for c in STATIC_COLUMNS if c not in header]
        if missing:
            raise CalibrationError(
                f"{path}: static CSV without column(s) {', '.join(missing)} (header "
                f"{','.join(STATIC_COLUMNS)}[,{','.join(FORCE_COLUMNS)}]; a time series adds t)"
            )
        have_force = [c in header for c in FORCE_COLUMNS]
        if any(have_force) and not all(have_force):
            raise CalibrationError(
                f"{path}: a tip force needs all of fx,fy,fz (found "
                f"{', '.join(c for c, h in zip(FORCE_COLUMNS, have_force) if h)})"
            )
        return [*STATIC_COLUMNS, *(FORCE_COLUMNS if all(have_force) else ())]

    header, names, a = read_table(path, "p1,p2,p3,x,y,z or t,p1,p2,p3,x,y,z", choose)
    if "t" in header:
        if len(a) < 2:
            raise CalibrationError(f"{path}: a time series needs at least 2 rows, it has {len(a)}")
        check_range(path, a[:, :1], ("t",), -TIME_LIMIT_S, TIME_LIMIT_S, "s", " (the times a calibration takes)")
        _check_plausible(path, params, a[:, 1:4], a[:, 4:7])
        t = a[:, 0]
        stamps = np.round(t * 1e9).astype(np.int64)
        bad = np.nonzero(np.diff(stamps) <= 0)[0]
        if len(bad):
            i = int(bad[0])
            raise CalibrationError(
                f"{path}: times must increase: row {i + 3} has t = {t[i + 1]:.10g} s after t = {t[i]:.10g} s "
                "(by 1 ns at least)"
            )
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
    if not len(a):
        raise CalibrationError(f"{path}: no data rows")
    _check_plausible(path, params, a[:, 0:3], a[:, 3:6])
    if len(names) > len(STATIC_COLUMNS):
        force = a[:, 6:9].copy()
        check_range(path, force, FORCE_COLUMNS, -FORCE_LIMIT_N, FORCE_LIMIT_N, "N", " (not a tip force on this arm)")
    else:
        force = np.zeros((len(a), 3))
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
