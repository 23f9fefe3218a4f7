"""softarm register and softarm calibrate --regulator on arbitrary CSV content: exit 0 or 2, an error is one line, never
a traceback (hypothesis: cells that are numbers, extremes, NaN, blanks or text, rows of any length)."""

from __future__ import annotations

import contextlib
import io
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from softarm_ros.cli import main

QUICK = settings(max_examples=40, deadline=None, database=None, suppress_health_check=list(HealthCheck))
FEW = settings(max_examples=15, deadline=None, database=None, suppress_health_check=list(HealthCheck))  # a fit each
SCRATCH = Path(tempfile.mkdtemp(prefix="softarm-real-arm-"))

cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-2, 200_000).map(str),
    st.sampled_from(["", "nan", "inf", "-1e400", "1e5", "0", "x", " 1", "0.5"]),
)


def _run(argv: list[str]) -> None:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    text = err.getvalue()
    assert code in (0, 2), (argv, code, text)
    if code == 2:
        lines = [line for line in text.splitlines() if line.strip()]
        assert len(lines) == 1 and "error:" in lines[0], (argv, text)
    assert "Traceback" not in text


def _csv(header: list[str], rows: list[list[str]]) -> str:
    path = SCRATCH / "in.csv"
    path.write_text("\n".join(",".join(r) for r in [header, *rows]) + "\n", encoding="utf-8")
    return str(path)


REGISTER_HEADER = ["t", "p1", "p2", "p3", "x", "y", "z", "qx", "qy", "qz", "qw"]
REGULATOR_HEADER = ["t", "p1_cmd", "p2_cmd", "p3_cmd", "p1", "p2", "p3"]


@QUICK
@given(st.lists(st.lists(cell, min_size=9, max_size=12), max_size=12), st.integers(0, 3))
def test_register_any_csv(rows, drop):
    header = REGISTER_HEADER[: len(REGISTER_HEADER) - drop]
    _run(["register", _csv(header, rows), "--settle", "0"])


@QUICK
@given(st.lists(st.lists(cell, min_size=6, max_size=8), max_size=30))
def test_regulator_any_csv(rows):
    _run(["calibrate", "--regulator", _csv(REGULATOR_HEADER, rows), "--max-dead-time", "0.01"])


@QUICK
@given(st.binary(max_size=300))
def test_any_bytes(data):
    for suffix, argv in ((".csv", ["register"]), (".mcap", ["register"]), (".mcap", ["calibrate", "--regulator"])):
        path = SCRATCH / f"in{suffix}"
        path.write_bytes(data)
        _run([*argv, str(path)])


number = st.one_of(st.floats(-2e5, 2e5), st.sampled_from([0.0, 1e5, -1e5, 1e9, 1e-300]))


@FEW
@given(st.lists(st.tuples(st.integers(0, 4), st.lists(number, min_size=7, max_size=7)), min_size=3, max_size=40))
def test_register_numeric_rows(holds):
    """Rows that parse: pressures from a few levels (several holds), positions and quaternions anything."""
    rows = []
    for i, (level, v) in enumerate(holds):
        p = [str(25e3 * level), str(25e3 * ((level * 3) % 5)), str(v[0])]
        rows.append([repr(0.05 * i), *p, *(repr(1e-6 * x) for x in v[1:4]), *(repr(x) for x in v[3:7])])
    _run(["register", _csv(REGISTER_HEADER, rows), "--settle", "0"])


@QUICK
@given(st.lists(st.lists(number, min_size=6, max_size=6), min_size=10, max_size=60))
def test_regulator_numeric_rows(values):
    rows = [[repr(1e-3 * i), *(repr(x) for x in v)] for i, v in enumerate(values)]
    _run(["calibrate", "--regulator", _csv(REGULATOR_HEADER, rows), "--max-dead-time", "0.01"])
