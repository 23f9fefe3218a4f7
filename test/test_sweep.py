"""``softarm sweep`` as a user runs it: grid rows, byte-identical per-run CSVs, a failing run as a row, a real Dask
scheduler and workers started as separate processes on loopback, interrupt and resume, and bad input."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

BIN = Path(sys.executable).parent
SOFTARM = str(BIN / "softarm")

# A short set-point run: one step at 0.1 s, held to 0.4 s (about 0.1 s of CPU a run).
SHORT = {
    "duration": 0.4,
    "controller": {},
    "trajectory": {"type": "setpoints", "t0": 0.1, "blend": 0.1, "points": [{"z": 0.18, "hold": 0.3}]},
}


def _softarm(*args, timeout=300, **kw):
    return subprocess.run([SOFTARM, *map(str, args)], capture_output=True, text=True, timeout=timeout, **kw)


def _in_process(*args) -> int:
    """``softarm ARGS`` in this process (the same entry point, without an interpreter's start-up)."""
    from softarm_ros.cli import main

    return main([str(a) for a in args])


def _scenario(tmp_path: Path, doc=SHORT) -> Path:
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def _without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_grid_rows_and_each_runs_csv_equal_softarm_simulate(tmp_path):
    """A 2 x 2 grid (E x k1) gives 4 rows, and each run's CSV is byte-identical to ``softarm simulate``'s."""
    sc = _scenario(tmp_path)
    out, csv_dir = tmp_path / "results.csv", tmp_path / "runs"
    r = _softarm(
        "sweep",
        sc,
        "--grid",
        "arm.youngs_modulus=300000.0,400000.0",
        "--grid",
        "controller.k1=250,500",
        "--out",
        out,
        "--csv-dir",
        csv_dir,
        "--workers",
        "2",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["runs"] == 4 and summary["ok"] == 4 and summary["failed"] == 0
    assert summary["engine"] == "dask" and summary["workers"] == 2
    assert summary["scheduler"].startswith("tcp://127.0.0.1:")
    rows = _rows(out)
    assert [r["index"] for r in rows] == ["0", "1", "2", "3"]
    assert [(r["arm.youngs_modulus"], r["controller.k1"]) for r in rows] == [
        ("300000.0", "250.0"),
        ("300000.0", "500.0"),
        ("400000.0", "250.0"),
        ("400000.0", "500.0"),
    ]
    for row in rows:
        assert row["status"] == "ok" and row["error"] == ""
        assert 0.0 < float(row["tracking_peak_m"]) < 0.01  # the 8 mm step, tracked
        assert float(row["wall_s"]) > 0
    files = sorted(csv_dir.glob("*.csv"))
    assert len(files) == 4
    for row, f in zip(rows, files):
        assert f.name.startswith(f"run{int(row['index']):04d}_")
        single = tmp_path / f"single{row['index']}.csv"
        assert (
            _in_process(
                "simulate",
                sc,
                "--set",
                f"arm.youngs_modulus={row['arm.youngs_modulus']}",
                "--set",
                f"controller.k1={row['controller.k1']}",
                "--csv",
                single,
                "--quiet",
            )
            == 0
        )
        assert f.read_bytes() == single.read_bytes(), f.name
    # stiffer arm, same controller: the metrics differ (the runs really had their values)
    assert rows[0]["p_peak_pa"] != rows[2]["p_peak_pa"]


def test_a_run_that_fails_is_a_row_and_the_others_complete(tmp_path):
    """One value that the engine cannot solve (an undamped arm at dt = 1 ms: lambda*ds beyond what N = 20 resolves)."""
    sc = _scenario(tmp_path)
    out = tmp_path / "results.csv"
    r = _softarm(
        "sweep",
        sc,
        "--grid",
        "plant.arm.viscosity=1500.0,0.0",
        "--set",
        "solver.alpha=-0.5",
        "--out",
        out,
        "--workers",
        "0",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    rows = _rows(out)
    assert len(rows) == 2
    assert rows[0]["status"] == "ok"
    assert rows[1]["status"] not in ("", "ok") and rows[1]["error"], rows[1]
    assert rows[1]["tracking_rms_m"] == ""
    assert json.loads(r.stdout)["failed"] == 1
    assert "run 1:" in r.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.mark.long  # a whole graph run of 10-20 s: make long (make test's 10 minutes)
def test_an_existing_scheduler_with_two_worker_processes_gives_the_local_rows(tmp_path):
    """``dask scheduler`` and two ``dask worker`` processes on loopback, reached by --scheduler."""
    sc = _scenario(tmp_path)
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    log = (tmp_path / "dask.log").open("w")
    procs = [
        subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            stdout=log,
            stderr=log,
            env=env,
            cwd=tmp_path,
        )
    ]
    try:
        time.sleep(0.5)
        for i in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        str(BIN / "dask"),
                        "worker",
                        address,
                        "--nthreads",
                        "1",
                        "--nworkers",
                        "1",
                        "--host",
                        "127.0.0.1",
                        "--no-dashboard",
                        "--name",
                        f"w{i}",
                    ],
                    stdout=log,
                    stderr=log,
                    env=env,
                    cwd=tmp_path,
                )
            )
        grid = ["--grid", "arm.youngs_modulus=300000.0,400000.0", "--grid", "controller.k1=250,500"]
        deadline = time.monotonic() + 60
        while True:  # the workers take a few seconds to register
            remote = _softarm(
                "sweep", sc, *grid, "--out", tmp_path / "remote.csv", "--scheduler", address, "--json", "--overwrite"
            )
            if remote.returncode == 0 and json.loads(remote.stdout)["workers"] == 2:
                break
            assert time.monotonic() < deadline, remote.stderr
            time.sleep(1.0)
        assert json.loads(remote.stdout)["scheduler"] == address
        assert _in_process("sweep", sc, *grid, "--out", tmp_path / "local.csv", "--workers", "0") == 0
        assert _without_wall(_rows(tmp_path / "remote.csv")) == _without_wall(_rows(tmp_path / "local.csv"))
    finally:
        _stop(procs[1:])
        _stop(procs[:1])
        log.close()


def test_a_killed_sweep_resumes_with_every_row_exactly_once(tmp_path):
    """SIGKILL after some rows (a row may be cut short), then the same command with --resume."""
    sc = _scenario(tmp_path)
    out = tmp_path / "results.csv"
    args = [
        "sweep",
        sc,
        "--random",
        "plant.arm.youngs_modulus=relative(20)",
        "--samples",
        "8",
        "--seed",
        "3",
        "--out",
        out,
        "--workers",
        "0",
    ]
    p = subprocess.Popen([SOFTARM, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not (out.exists() and len(out.read_text().splitlines()) >= 3):  # header + 2 rows
        assert p.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    p.kill()
    p.wait()
    before = _rows(out)
    assert 2 <= len(before) < 8
    r = _softarm(*args, "--resume", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["runs"] == 8 and summary["ok"] == 8
    assert summary["skipped"] >= 2
    rows = _rows(out)
    assert [int(r["index"]) for r in rows] == list(range(8))
    fresh = tmp_path / "fresh.csv"
    assert _in_process(*args[:-4], "--out", fresh, "--workers", "0") == 0
    assert _without_wall(rows) == _without_wall(_rows(fresh))  # seeded: the same values, the same results


def test_ctrl_c_stops_cleanly_and_keeps_the_completed_rows(tmp_path):
    sc = _scenario(tmp_path)
    out = tmp_path / "results.csv"
    p = subprocess.Popen(
        [
            SOFTARM,
            "sweep",
            str(sc),
            "--grid",
            "controller.k1=100,200,300,400,500,600,700,800",
            "--out",
            str(out),
            "--workers",
            "1",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not (out.exists() and len(out.read_text().splitlines()) >= 2):
        assert p.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    rows = _rows(out)
    assert 1 <= len(rows) <= 8 and all(r["status"] == "ok" for r in rows)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--grid", "arm.youngs_modulu=1.0,2.0"], "unknown parameter 'arm.youngs_modulu'"),
        (["--grid", "arm.youngs_modulus=-5.0,300000.0"], "arm.youngs_modulus = -5.0"),
        (["--grid", "arm.youngs_modulus="], "empty grid"),
        ([], "empty sweep"),
        (["--random", "arm.viscosity=relative(150)", "--samples", "4"], "relative(pct) needs 0 < pct < 100"),
        (["--random", "arm.viscosity=uniform(1,2)"], "needs --samples"),
        (["--grid", "controller.k1=1.0", "--scheduler", "tcp://127.0.0.1:9"], "cannot reach the scheduler"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_nothing_started(tmp_path, args, message):
    sc = _scenario(tmp_path)
    out = tmp_path / "results.csv"
    r = _softarm("sweep", sc, *args, "--out", out, timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert message in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()


def test_the_worked_example_file_and_the_sweep_figure(tmp_path, repo):
    """config/sweeps/robustness.yaml runs (here 3 samples of 0.4 s) and `softarm plot --sweep` draws it."""
    out, fig = tmp_path / "robustness.csv", tmp_path / "robustness.png"
    r = _softarm(
        "sweep",
        repo / "config/sweeps/robustness.yaml",
        "--samples",
        "3",
        "--duration",
        "0.4",
        "--out",
        out,
        "--workers",
        "0",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    rows = _rows(out)
    assert len(rows) == 3 and all(r["status"] == "ok" for r in rows)
    nominal = {"plant.arm.youngs_modulus": 350e3, "plant.arm.viscosity": 1500.0, "plant.arm.tip_mass": 0.2}
    pct = {"plant.arm.youngs_modulus": 20, "plant.arm.viscosity": 30, "plant.arm.tip_mass": 25}
    for row in rows:
        for key, value in nominal.items():
            assert abs(float(row[key]) / value - 1) <= pct[key] / 100
    assert _in_process("plot", "--sweep", out, "--out", fig) == 0
    from PIL import Image

    with Image.open(fig) as im:
        assert im.size[0] > 300 and im.size[1] > 300


def test_simulate_duration_overrides_the_scenario_and_plant_sets_change_the_plant_alone(tmp_path):
    sc = _scenario(tmp_path)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    r = _softarm("simulate", sc, "--duration", "0.05", "--csv", a, "--quiet")
    assert r.returncode == 0, r.stderr
    assert len(a.read_text().splitlines()) == 1 + 51  # header, t = 0 .. 0.05 s at dt = 1 ms
    r = _softarm("simulate", sc, "--duration", "0.05", "--csv", b, "--quiet", "--set", "plant.arm.tip_mass=0.3")
    assert r.returncode == 0, r.stderr
    assert a.read_text() != b.read_text()
    bad = _softarm("simulate", sc, "--duration", "-1", "--quiet")
    assert bad.returncode == 2 and "--duration" in bad.stderr
    bad = _softarm("simulate", sc, "--set", "plant.solver.dt=0.002", "--quiet")
    assert bad.returncode == 2 and "plant" in bad.stderr


# ------------------------------------------------------------------ bounds, resume by specification, full disk
GRID_100 = ",".join(str(100.0 + i) for i in range(100))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--grid", "controller.k1=1.0", "--scheduler", "notaurl"], "not a scheduler address"),
        (
            [
                "--grid",
                f"controller.k1={GRID_100}",
                "--grid",
                f"controller.k2={GRID_100}",
                "--grid",
                f"arm.density={GRID_100}",
            ],
            "--grid: 1000000 runs, more than --max-runs",
        ),
        (["--grid", "controller.k1=1.0,2.0,3.0", "--max-runs", "2"], "3 runs, more than --max-runs 2"),
        (["--random", "arm.viscosity=relative(10)", "--samples", "100000000"], "100000000 runs, more than"),
        (["--grid", "controller.k1=1.0", "--workers", "1000"], "--force-workers"),
        (["--grid", "controller.k1=1.0", "--max-runs", "0"], "--max-runs 0: must be at least 1"),
    ],
)
def test_bounds_are_one_line_exit_2_before_anything_is_built(tmp_path, capsys, args, message):
    """A 1e6-point product (three keys of 100 values), 1e8 samples or 1000 workers on this machine's cores: refused
    at once (in this process: no cluster, no run, no results file), in seconds (the imports and the scenario's
    parse; building 1e6 runs alone takes minutes and gigabytes)."""
    sc = _scenario(tmp_path)
    out = tmp_path / "results.csv"
    wall = time.monotonic()
    assert _in_process("sweep", sc, *args, "--out", out) == 2
    assert time.monotonic() - wall < 10.0
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_force_workers_allows_more_workers_than_cores(tmp_path):
    from softarm_ros.cli import build_parser
    from softarm_ros.cli.sweep import cores, plan

    sc = _scenario(tmp_path)
    n = cores() + 1
    args = build_parser("sweep").parse_args(["sweep", str(sc), "--grid", "controller.k1=1.0", "--out", "x.csv"])
    args.workers, args.force_workers = n, True
    assert plan(args).workers == n


def _listener(http: bool):
    """A server on loopback that accepts connections and is not a Dask scheduler: an HTTP server, or a socket
    that never answers."""
    import threading
    from http.server import BaseHTTPRequestHandler, HTTPServer

    class Quiet(BaseHTTPRequestHandler):
        def log_message(self, format, *args):  # noqa: A002 - the base class's signature
            pass  # the server's own log is not the sweep's stderr

    if http:
        server = HTTPServer(("127.0.0.1", 0), Quiet)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        return server.server_address[1], server.shutdown
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(8)
    return sock.getsockname()[1], sock.close


@pytest.mark.parametrize("http", [True, False], ids=["http-server", "silent-listener"])
def test_a_scheduler_address_that_never_answers_is_refused_in_the_documented_5_s(tmp_path, capsys, http):
    sc = _scenario(tmp_path)
    out = tmp_path / "results.csv"
    port, stop = _listener(http)
    try:
        wall = time.monotonic()
        status = _in_process(
            "sweep", sc, "--grid", "controller.k1=1.0", "--scheduler", f"tcp://127.0.0.1:{port}", "--out", out
        )
        took = time.monotonic() - wall
    finally:
        stop()
    err = capsys.readouterr().err
    assert status == 2, err
    assert "cannot reach the scheduler" in err and len(err.strip().splitlines()) == 1, err
    assert took < 5.0 + 4.0, took  # the 5 s of docs/sweep.md, and the start-up (imports, the scenario parsed)
    assert not out.exists()


def _grid_args(sc, out, values="250,500", *extra):
    return ["sweep", sc, "--grid", f"controller.k1={values}", "--out", out, "--workers", "0", *extra]


def test_resume_refuses_the_rows_of_a_changed_grid_or_duration(tmp_path, capsys):
    """The rows are keyed by the run's specification: after the grid's values or --duration changed, --resume
    refuses the old file (one line, exit 2, the file untouched) instead of keeping its rows as this sweep's."""
    sc = _scenario(tmp_path)
    out = tmp_path / "results.csv"
    assert _in_process(*_grid_args(sc, out, "250,500", "--duration", "0.2")) == 0
    before = out.read_bytes()
    rows = _rows(out)
    assert len(rows) == 2 and all(len(r["spec"]) == 16 for r in rows) and rows[0]["spec"] != rows[1]["spec"]
    capsys.readouterr()
    # the same sweep resumes: every row kept, nothing run again
    assert _in_process(*_grid_args(sc, out, "250,500", "--duration", "0.2", "--resume", "--json")) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 2
    for changed in (
        ["300,500", "--duration", "0.2"],
        ["250,500,750", "--duration", "0.2"],
        ["250,500", "--duration", "0.25"],
    ):
        assert _in_process(*_grid_args(sc, out, *changed, "--resume")) == 2, changed
        err = capsys.readouterr().err
        assert "made by another sweep" in err and "--overwrite" in err and len(err.strip().splitlines()) == 1, err
        assert out.read_bytes() == before
    # a file made before rows carried their spec (no spec column): refused, with the way on
    old = tmp_path / "old.csv"
    header = out.read_text().splitlines()[0].split(",")
    old.write_text(",".join(c for c in header if c != "spec") + "\n", encoding="utf-8")
    assert _in_process(*_grid_args(sc, old, "250,500", "--duration", "0.2", "--resume")) == 2
    err = capsys.readouterr().err
    assert "columns differ" in err and "--overwrite" in err and len(err.strip().splitlines()) == 1, err
    # a changed scenario text (the same file name) is another sweep too
    doc = dict(SHORT, duration=0.3)
    sc.write_text(yaml.safe_dump(doc), encoding="utf-8")
    assert _in_process(*_grid_args(sc, out, "250,500", "--resume")) == 2
    assert "made by another sweep" in capsys.readouterr().err


def test_a_full_disk_is_one_line_and_keeps_the_rows_written(tmp_path, capsys, monkeypatch):
    """/dev/full: the kernel's ENOSPC on every write. As --out, the sweep stops at its header (one line, exit 2);
    at the sweep's close (the sorted copy), the streamed file keeps every finished row."""
    sc = _scenario(tmp_path)
    assert _in_process(*_grid_args(sc, "/dev/full", "250", "--overwrite")) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and len(err.strip().splitlines()) == 1, err

    from softarm_ros.sweep import engine

    def full(path):
        return open("/dev/full", "w", encoding="utf-8", newline=""), tmp_path / "never.tmp"

    monkeypatch.setattr(engine, "_sorted_file", full)
    out = tmp_path / "results.csv"
    assert _in_process(*_grid_args(sc, out, "250,500", "--duration", "0.2")) == 2
    err = capsys.readouterr().err
    assert "cannot rewrite it in index order (No space left on device)" in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    rows = _rows(out)
    assert sorted(int(r["index"]) for r in rows) == [0, 1] and all(r["status"] == "ok" for r in rows)
