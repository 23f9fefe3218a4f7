"""Bounded work and one-line refusals on hostile inputs of ``softarm sweep``, ``calibrate`` and ``compare`` (issue 27,
items 2, 6 and acceptance 1-3).

- calibration data: positions in mm, 5 MPa and -200 kPa, a 1e308 cell, a UTF-8 byte-order mark (read right),
  checked against the simulator's limits; a 1e6-row CSV refused by its wall-time estimate;
- ``compare`` on a recording whose metadata says ``solver.n_nodes`` 10000 and ``solver.dt`` 1e-6: the estimate,
  refused past ``--max-wall-time`` unless ``--force``; the estimates against measured wall times;
- peak memory (``getrusage`` of a child process) under 300 MB on each hostile input;
- hypothesis properties: any calibration CSV is read or refused in one line (never another exception), any grid
  is planned within ``--max-runs`` or refused, and the rows' spec hash changes exactly when the sweep does.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from softarm_ros.bag import BagReader, BagWriter
from softarm_ros.calibrate import load_data
from softarm_ros.cli import build_parser, main
from softarm_ros.control import controller_defaults
from softarm_ros.errors import SoftarmError

SOFTARM = str(Path(sys.executable).parent / "softarm")
PEAK_MB = 300.0  # acceptance 2
GOOD = [
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.172],
    [30e3, 0.0, 0.0, 0.01, 0.0, 0.18],
    [0.0, 30e3, 0.0, -0.005, 0.009, 0.18],
    [0.0, 0.0, 30e3, -0.005, -0.009, 0.18],
]
SHORT = {
    "duration": 0.05,
    "controller": {},
    "trajectory": {"type": "setpoints", "t0": 0.0, "blend": 0.02, "points": [{"z": 0.18, "hold": 0.05}]},
}


def _csv(path: Path, rows, header: str = "p1,p2,p3,x,y,z", bom: bool = False) -> Path:
    text = header + "\n" + "\n".join(",".join(f"{v:.12g}" for v in r) for r in rows) + "\n"
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode("utf-8"))
    return path


def _one_line(capsys, *args: object) -> str:
    status = main([str(a) for a in args])
    err = capsys.readouterr().err
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _peak(*cmd: object, timeout: float = 300) -> tuple[subprocess.CompletedProcess, float]:
    """Run ``cmd`` in a child of a fresh interpreter; return its result and the child's peak RSS (MB, getrusage)."""
    probe = (
        "import resource, subprocess, sys, json\n"
        "p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
        "print(json.dumps([p.returncode, p.stdout, p.stderr, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss]))"
    )
    out = subprocess.run([sys.executable, "-c", probe, *map(str, cmd)], capture_output=True, text=True, timeout=timeout)
    code, stdout, stderr, kb = json.loads(out.stdout)
    return subprocess.CompletedProcess(cmd, code, stdout, stderr), kb / 1024.0


# ------------------------------------------------------------------ calibration data (item 6)
def test_positions_in_mm_are_refused_with_the_hint(tmp_path, capsys):
    mm = _csv(tmp_path / "mm.csv", [[*r[:3], *(1000 * v for v in r[3:])] for r in GOOD])
    line = _one_line(capsys, "calibrate", mm, "--fit", "arm.youngs_modulus", "--workers", "1")
    assert "row 2, column z: 172 m" in line and "positions look like mm" in line, line


@pytest.mark.parametrize(
    "value, expect",
    [
        (5e6, "row 3, column p1: 5e+06 Pa is outside [-100000, 1e+06] Pa gauge"),
        (-200e3, "row 3, column p1: -200000 Pa is outside [-100000, 1e+06] Pa gauge: below vacuum"),
    ],
)
def test_pressures_outside_the_simulators_limits_are_refused(tmp_path, capsys, value, expect):
    """The limits ``softarm simulate`` can ever take (the ranges of controller.p_min and p_max): 5 MPa and -200 kPa
    refused, a vacuum chamber's -40 kPa and 1 MPa read."""
    from softarm_ros.config import SPECS

    rows = [list(r) for r in GOOD]
    rows[1][0] = value
    line = _one_line(capsys, "calibrate", _csv(tmp_path / "p.csv", rows), "--fit", "arm.youngs_modulus")
    assert expect in line and "controller.p_max" in line, line
    assert (SPECS["controller.p_min"].lo, SPECS["controller.p_max"].hi) == (-1e5, 1e6)
    rows[1][0], rows[2][1] = -40e3, 1e6
    (data,) = load_data([_csv(tmp_path / "ok.csv", rows)], controller_defaults())
    assert data.pressure[1, 0] == -40e3 and data.pressure[2, 1] == 1e6


@pytest.mark.parametrize(
    "column, header, expect",
    [
        (3, "p1,p2,p3,x,y,z", "column x: 1e+308 m is more than 10 arm lengths"),
        (0, "t,p1,p2,p3,x,y,z", "column t: 1e+308 s is outside"),
        (6, "p1,p2,p3,x,y,z,fx,fy,fz", "column fx: 1e+308 N is outside"),
    ],
)
def test_a_1e308_cell_is_refused(tmp_path, capsys, column, header, expect):
    """1e308 is a finite float: its row is refused by the column's range (it used to give -Infinity in the JSON)."""
    width = len(header.split(","))
    rows = []
    for i, r in enumerate(GOOD):
        row = ([0.01 * i] if header.startswith("t,") else []) + list(r) + ([0.0] * 3 if width == 9 else [])
        rows.append(row)
    rows[1][column] = 1e308
    line = _one_line(capsys, "calibrate", _csv(tmp_path / "big.csv", rows, header), "--fit", "arm.youngs_modulus")
    assert "row 3" in line and expect in line, line


def test_regulator_data_with_5_mpa_is_refused_in_one_line(tmp_path, capsys):
    rows = [
        [0.01 * i, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] if i < 5 else [0.01 * i, 3e4, 3e4, 3e4, 2e4, 2e4, 2e4]
        for i in range(12)
    ]
    rows[2][1] = 5e6
    path = _csv(tmp_path / "reg.csv", rows, "t,p1_cmd,p2_cmd,p3_cmd,p1,p2,p3", bom=True)
    line = _one_line(capsys, "calibrate", "--regulator", path)
    assert "row 4, column p1_cmd: 5e+06 Pa is outside [-100000, 1e+06] Pa" in line, line


def test_a_utf8_byte_order_mark_is_read_as_the_same_data(tmp_path):
    plain = load_data([_csv(tmp_path / "plain.csv", GOOD)], controller_defaults())[0]
    bom = load_data([_csv(tmp_path / "bom.csv", GOOD, bom=True)], controller_defaults())[0]
    assert np.array_equal(bom.pressure, plain.pressure) and np.array_equal(bom.position, plain.position)
    assert (tmp_path / "bom.csv").read_bytes()[:3] == b"\xef\xbb\xbf"


class _Terminal:
    """A stderr that says it is a terminal (tqdm draws its bar only there) and keeps what is written."""

    def __init__(self) -> None:
        self.text = ""

    def isatty(self) -> bool:
        return True

    def write(self, text: str) -> int:
        self.text += text
        return len(text)

    def flush(self) -> None:
        pass


def test_reading_a_large_csv_and_the_fit_show_progress_bars_on_a_terminal(tmp_path, monkeypatch):
    """The reader's bar (bytes, from calibrate.data.PROGRESS_BYTES on; lowered here) and the fit's (evaluations)."""
    import importlib

    from softarm_ros.calibrate import fit, parse_keys
    from softarm_ros.config import defaults

    data_module = importlib.import_module("softarm_ros.calibrate.data")
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    monkeypatch.setattr(data_module, "PROGRESS_BYTES", 10)
    path = _csv(tmp_path / "bar.csv", GOOD)
    params = defaults()
    (data,) = load_data([path], params)
    assert "reading bar.csv" in term.text and "100%" in term.text, term.text
    fit([data], parse_keys(["arm.youngs_modulus"], params), params, starts=1, workers=1, progress=True)
    assert "calibrate" in term.text and "eval" in term.text, term.text


def _big_static_csv(path: Path, n: int) -> Path:
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.uniform(0, 50e3, (n, 3)), rng.normal(0, 0.01, (n, 2)), rng.uniform(0.17, 0.2, n)])
    np.savetxt(path, a, fmt="%.6g", delimiter=",", header="p1,p2,p3,x,y,z", comments="")
    return path


def test_a_million_row_csv_is_refused_by_its_wall_time_estimate_in_bounded_memory(tmp_path):
    """1e6 static points: read in bounded memory (the numbers, not the text), the fit estimated (a model evaluation
    timed on 3 points times the evaluations a fit takes) and refused past --max-wall-time, one line, exit 2."""
    data = _big_static_csv(tmp_path / "million.csv", 1_000_000)
    wall = time.monotonic()
    proc, peak = _peak(SOFTARM, "calibrate", data, "--fit", "arm.youngs_modulus", "--workers", "1")
    took = time.monotonic() - wall
    print(f"1e6-row calibration CSV: refused in {took:.1f} s, peak {peak:.0f} MB: {proc.stderr.strip()}")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "1000000 points, about 62 model evaluations" in proc.stderr and "--max-wall-time 3600" in proc.stderr
    assert "--force" in proc.stderr
    assert peak < PEAK_MB, peak


def test_the_fits_wall_time_estimate_is_printed_and_near_the_measured_one(tmp_path):
    """A small fit: the estimate (made before it) against the wall time it took (the faster of two), within a factor
    of 3 either way."""
    import test_calibrate as tc

    from softarm_ros.calibrate import fit, parse_keys
    from softarm_ros.calibrate.evaluate import evaluation_cost
    from softarm_ros.calibrate.fit import expected_evaluations
    from softarm_ros.config import defaults

    params = defaults()
    data = load_data([tc.static_csv(tmp_path, tc.STATIC_TRUTH)], params)
    keys = parse_keys(list(tc.STATIC_TRUTH), params)
    est = evaluation_cost(data, params) * expected_evaluations(len(keys), 1)
    took = math.inf
    for _ in range(2):  # the faster of two (the machine is shared)
        wall = time.perf_counter()
        fit(data, keys, params, starts=1, workers=1)
        took = min(took, time.perf_counter() - wall)
    print(f"fit wall time: estimated {est:.2f} s, took {took:.2f} s")
    assert took / 3 < est < 3 * took


# ------------------------------------------------------------------ compare on a huge model (item 2)
OPEN = {
    "duration": 2.0,
    "pressure": [{"t": 0.0, "value": [0.0, 0.0, 0.0]}, {"t": 0.05, "value": [30000.0, 10000.0, 10000.0]}],
}


def _recording(tmp_path: Path) -> Path:
    sc = tmp_path / "open.yaml"
    sc.write_text(yaml.safe_dump(OPEN), encoding="utf-8")
    out = tmp_path / "open.mcap"
    proc = subprocess.run([SOFTARM, "simulate", sc, "--out", out, "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return out


def _with_plant(src: Path, dst: Path, **values: object) -> Path:
    """A copy of the recording whose softarm_plant metadata holds ``values`` (e.g. solver.n_nodes) as well."""
    with BagReader(src) as reader, BagWriter(dst) as writer:
        for t in reader.topics.values():
            writer.add_topic(t.name, t.type, t.offered_qos)
        for name, meta in reader.metadata:
            if name == "rosbag2":
                continue
            if name == "softarm_plant":
                plant = yaml.safe_load(meta["parameters"])
                plant.update({k.replace("__", "."): v for k, v in values.items()})
                meta = {**meta, "parameters": yaml.safe_dump(plant)}
            writer.add_metadata(name, meta)
        for m in reader.messages():
            writer.write(m.topic, m.data, m.log_time, m.publish_time)
    return dst


def test_compare_estimates_a_10000_node_1us_recording_and_refuses_it_unless_forced(tmp_path):
    huge = _with_plant(_recording(tmp_path), tmp_path / "huge.mcap", solver__n_nodes=10000, solver__dt=1e-6)
    wall = time.monotonic()
    proc, peak = _peak(SOFTARM, "compare", huge)
    took = time.monotonic() - wall
    print(f"compare, n_nodes 10000, dt 1e-6: {took:.1f} s, peak {peak:.0f} MB: {proc.stderr.strip()}")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "2000000 steps of 10000 nodes, at least" in proc.stderr and "--max-wall-time 3600" in proc.stderr
    assert "--force" in proc.stderr and peak < PEAK_MB
    bad = subprocess.run([SOFTARM, "compare", huge, "--max-wall-time", "-1"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--max-wall-time -1: must be" in bad.stderr


def test_compares_estimate_is_near_the_measured_wall_time(tmp_path):
    """The recording as it is (20 nodes, 1 ms, 2000 steps): the estimate against the re-simulation's wall time, the
    best of three each (the machine is shared), within a factor of 3."""
    from softarm_ros.sim.compare import estimate, load_inputs, resimulate

    inputs = load_inputs(_recording(tmp_path))
    est = min((estimate(inputs) for _ in range(3)), key=lambda e: e.wall_s)
    took = min(resimulate(inputs).wall_time for _ in range(3))
    print(f"compare wall time: estimated {est.wall_s:.3f} s ({est.text()}), took {took:.3f} s")
    assert est.steps == 2000 and not est.lower_bound
    assert took / 3 < est.wall_s < 3 * took


def test_force_lets_a_long_estimate_run_and_calibrate_bounds_its_workers(tmp_path, capsys):
    from softarm_ros.sim.compare import WallEstimate, check_wall

    est = WallEstimate(steps=10, n_nodes=20, step_s=1.0, wall_s=10.0)
    check_wall(est, 10.0, False, "x")  # at the bound: runs
    check_wall(est, 5.0, True, "x")  # forced: runs
    with pytest.raises(SoftarmError, match="10 steps of 20 nodes, about 10 s"):
        check_wall(est, 5.0, False, "x")
    good = _csv(tmp_path / "good.csv", GOOD)
    line = _one_line(capsys, "calibrate", good, "--fit", "arm.youngs_modulus", "--workers", "1000")
    assert "--workers 1000: more than the" in line and "--force-workers" in line
    line = _one_line(capsys, "calibrate", good, "--fit", "arm.youngs_modulus", "--scheduler", "notaurl")
    assert "--scheduler 'notaurl': not a scheduler address" in line
    line = _one_line(capsys, "calibrate", good, "--fit", "arm.youngs_modulus", "--max-wall-time", "1e-9")
    assert "about 62 model evaluations" in line and "more than --max-wall-time 1e-09 s" in line


# ------------------------------------------------------------------ sweep bounds in memory (acceptance 2)
@pytest.mark.parametrize(
    "args",
    [
        [
            "--grid",
            "controller.k1=" + ",".join(f"{100 + i}.0" for i in range(1000)),
            "--grid",
            "controller.k2=" + ",".join(f"{1 + i}.0" for i in range(1000)),
        ],
        ["--random", "arm.viscosity=relative(10)", "--samples", "100000000"],
        ["--grid", "controller.k1=1.0", "--workers", "1000"],
    ],
    ids=["grid-1e6", "samples-1e8", "workers-1000"],
)
def test_sweep_refuses_huge_inputs_in_bounded_memory(tmp_path, args):
    sc = tmp_path / "short.yaml"
    sc.write_text(yaml.safe_dump(SHORT), encoding="utf-8")
    out = tmp_path / "results.csv"
    proc, peak = _peak(SOFTARM, "sweep", sc, *args, "--out", out)
    print(f"sweep {args[0]} {args[-1][:30]}: peak {peak:.0f} MB: {proc.stderr.strip()}")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert peak < PEAK_MB and not out.exists()


# ------------------------------------------------------------------ hypothesis properties (acceptance 3)
CELL = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(-2e5, 2e5),
    st.sampled_from(["", "nan", "1e308", "-1e308", "abc", " 0.17 ", "1e-300"]),
    st.integers(-(10**6), 10**6),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    rows=st.lists(st.lists(CELL, min_size=5, max_size=7), min_size=0, max_size=6),
    header=st.sampled_from(["p1,p2,p3,x,y,z", "t,p1,p2,p3,x,y,z", "P1,p2,p3,X,Y,Z", "p1,p2,x,y,z"]),
    bom=st.booleans(),
    junk=st.sampled_from(["", "# a comment\n", "\n\n", ",,,\n"]),
)
def test_any_calibration_csv_is_read_within_limits_or_refused_in_one_line(tmp_path, rows, header, bom, junk):
    path = tmp_path / "h.csv"
    text = junk + header + "\n" + "\n".join(",".join(str(c) for c in r) for r in rows) + "\n"
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode("utf-8"))
    params = controller_defaults()
    try:
        (data,) = load_data([path], params)
    except SoftarmError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
        return
    position = np.asarray(data.position)
    assert np.all(np.isfinite(position)) and np.all(np.abs(position) <= 10 * params["arm.length"])
    pressure = data.inputs.input_p if data.kind != "static" else data.pressure
    assert np.all(pressure >= -1e5) and np.all(pressure <= 1e6)
    assert data.n_points == sum(1 for r in rows if any(str(c).strip() for c in r))  # blank rows are skipped


def _plan(sc: Path, grid: list[str], max_runs: int, duration: float | None = None):
    from softarm_ros.cli.sweep import plan

    argv = ["sweep", str(sc), "--out", "x.csv", "--max-runs", str(max_runs), "--workers", "0"]
    for g in grid:
        argv += ["--grid", g]
    if duration is not None:
        argv += ["--duration", str(duration)]
    return plan(build_parser("sweep").parse_args(argv))


GRID_KEYS = ["controller.k1", "controller.k2", "arm.tip_mass"]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    sizes=st.lists(st.integers(1, 40), min_size=1, max_size=3),
    max_runs=st.integers(1, 30),
)
def test_any_grid_is_planned_within_max_runs_or_refused(tmp_path, sizes, max_runs):
    sc = tmp_path / "short.yaml"
    sc.write_text(yaml.safe_dump(SHORT), encoding="utf-8")
    grid = [f"{k}=" + ",".join(f"{0.1 + 0.01 * i:.2f}" for i in range(n)) for k, n in zip(GRID_KEYS, sizes)]
    total = int(np.prod(sizes))
    try:
        planned = _plan(sc, grid, max_runs)
    except SoftarmError as exc:
        assert total > max_runs and f"{total} runs, more than --max-runs {max_runs}" in str(exc)
        return
    assert total <= max_runs and len(planned.tasks) == total


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    a=st.lists(st.sampled_from([0.1, 0.2, 0.3, 0.4]), min_size=1, max_size=3, unique=True),
    b=st.lists(st.sampled_from([0.1, 0.2, 0.3, 0.4]), min_size=1, max_size=3, unique=True),
    da=st.sampled_from([None, 0.02, 0.03]),
    db=st.sampled_from([None, 0.02, 0.03]),
)
def test_the_rows_spec_hash_changes_exactly_when_the_sweep_does(tmp_path, a, b, da, db):
    """The same grid and duration give the same spec at every index; any change of the grid's values, their
    number or the duration gives another spec at every index (so --resume keeps no row of another sweep)."""
    sc = tmp_path / "short.yaml"
    sc.write_text(yaml.safe_dump(SHORT), encoding="utf-8")
    pa = _plan(sc, ["arm.tip_mass=" + ",".join(map(str, a))], 10, da)
    pb = _plan(sc, ["arm.tip_mass=" + ",".join(map(str, b))], 10, db)
    same = a == b and da == db
    for ta, tb in zip(pa.tasks, pb.tasks):
        assert (ta.spec == tb.spec) == same, (a, b, da, db)


# ------------------------------------------------------------------ the local cluster's HTTP ports (item 7)
def test_the_local_cluster_serves_no_dashboard_only_health_on_loopback():
    """Dask opens the scheduler's HTTP port (8787, or a free one) even with the dashboard off: here it is bound to
    127.0.0.1 and serves /health alone (no dashboard pages, no metrics); the workers' ports are on 127.0.0.1."""
    import urllib.error
    import urllib.request

    from softarm_ros.sweep.engine import _client

    client, cluster, _, address = _client(1, None)
    try:
        assert address.startswith("tcp://127.0.0.1:")
        (host, port, *_) = next(iter(cluster.scheduler.http_server._sockets.values())).getsockname()
        assert host == "127.0.0.1"
        codes = {}
        for path in ("/health", "/status", "/info/main/workers.html", "/metrics"):
            try:
                codes[path] = urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=5).status
            except urllib.error.HTTPError as exc:
                codes[path] = exc.code
        assert codes == {"/health": 200, "/status": 404, "/info/main/workers.html": 404, "/metrics": 404}, codes
        assert all(w["host"] == "127.0.0.1" for w in client.scheduler_info()["workers"].values())
    finally:
        client.close()
        cluster.close()
