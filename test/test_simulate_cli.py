"""``softarm simulate`` and ``softarm plot`` as a user runs them: exit codes, CSV, MCAP (read by rosbags), PNG."""

from __future__ import annotations

import csv
import os
import pty
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

SOFTARM = str(Path(sys.executable).parent / "softarm")

SHORT_CLOSED = {
    "duration": 0.6,
    "controller": {},
    "trajectory": {"type": "setpoints", "t0": 0.1, "blend": 0.2, "points": [{"z": 0.18, "hold": 0.5}]},
    "disturbance": [{"t": 0.4, "duration": 0.1, "force": [0.0, 0.0, 2.0], "moment": [0.0, -0.1, 0.0], "frame": "body"}],
}


def _softarm(*args, **kw):
    return subprocess.run([SOFTARM, *map(str, args)], capture_output=True, text=True, timeout=300, **kw)


def _write(path: Path, doc) -> Path:
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


BAD = [
    ({"duration": 1.0}, "missing section"),
    ({**SHORT_CLOSED, "pressure": [{"t": 0.0, "value": [0, 0, 0]}]}, "mutually exclusive"),
    ({k: v for k, v in SHORT_CLOSED.items() if k != "trajectory"}, "needs a 'trajectory' section"),
    ({**SHORT_CLOSED, "controller": {"k1": -500.0}}, "controller.k1"),
    ({**SHORT_CLOSED, "trajectory": {"type": "spiral"}}, "unknown trajectory type"),
    ({**SHORT_CLOSED, "trajectory": {"type": "circle"}}, "trajectory.center is required"),
    ({**SHORT_CLOSED, "gain": {}}, "unknown key 'gain'"),
]


@pytest.mark.parametrize(("doc", "message"), BAD)
def test_bad_scenario_input_acceptance_7(tmp_path, doc, message):
    proc = _softarm("simulate", _write(tmp_path / "bad.yaml", doc))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_set_and_missing_file(tmp_path):
    good = _write(tmp_path / "ok.yaml", SHORT_CLOSED)
    for args, message in (
        ((good, "--set", "controller.c2=0"), "controller.c2"),
        ((good, "--set", "controller.saturation=tanh"), "printed, clip"),
        ((tmp_path / "nope.yaml",), "no such scenario file"),
    ):
        proc = _softarm("simulate", *args)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and message in proc.stderr


def test_csv_is_deterministic_acceptance_6(tmp_path):
    scenario = _write(tmp_path / "s.yaml", SHORT_CLOSED)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    for out in (a, b):
        proc = _softarm("simulate", scenario, "--csv", out)
        assert proc.returncode == 0, proc.stderr
        assert "\r" not in proc.stderr  # piped: no progress bar
    assert a.read_bytes() == b.read_bytes()
    header, data = _read_csv(a)
    for col in (
        "t",
        "tip_x",
        "tip_y",
        "tip_z",
        "p1",
        "p2",
        "p3",
        "z_des",
        "e1",
        "sigma",
        "fz_cmd",
        "tilt_deg",
        "dist_fz",
        "dist_my",
    ):
        assert col in header
    assert len(data) == 601
    np.testing.assert_allclose(data[:, header.index("t")], np.arange(601) * 1e-3, atol=1e-12)
    # e1 is tip z minus the set-point
    np.testing.assert_allclose(
        data[:, header.index("e1")], data[:, header.index("tip_z")] - data[:, header.index("z_des")], atol=1e-15
    )


def test_progress_bar_only_on_a_terminal(tmp_path):
    scenario = _write(tmp_path / "s.yaml", {**SHORT_CLOSED, "duration": 0.3})
    leader, follower = pty.openpty()
    try:
        proc = subprocess.run(
            [SOFTARM, "simulate", str(scenario)], stdout=subprocess.PIPE, stderr=follower, timeout=300
        )
        os.close(follower)
        follower = -1
        chunks = []
        while True:
            try:
                chunk = os.read(leader, 65536)
            except OSError:
                break
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        if follower >= 0:
            os.close(follower)
        os.close(leader)
    assert proc.returncode == 0
    assert b"\r[" in b"".join(chunks) and b"100.0%" in b"".join(chunks)


def test_open_loop_csv(repo, tmp_path):
    out = tmp_path / "o.csv"
    scenario = _write(
        tmp_path / "o.yaml",
        {"duration": 0.05, "pressure": [{"t": 0.0, "value": [0, 0, 0]}, {"t": 0.02, "value": [1e4, 2e4, 2e4]}]},
    )
    assert _softarm("simulate", scenario, "--csv", out).returncode == 0
    header, data = _read_csv(out)
    assert "z_des" not in header
    t = data[:, 0]
    p = data[:, [header.index("p1"), header.index("p2"), header.index("p3")]]
    np.testing.assert_array_equal(p[t < 0.0199], 0.0)
    np.testing.assert_array_equal(p[t > 0.0199], np.tile([1e4, 2e4, 2e4], (int(np.sum(t > 0.0199)), 1)))


def test_mcap_has_the_contract_topics_read_by_rosbags(tmp_path):
    from rosbags.highlevel import AnyReader

    from softarm_ros import contract

    scenario = _write(tmp_path / "s.yaml", SHORT_CLOSED)
    mcap, out_csv = tmp_path / "run.mcap", tmp_path / "run.csv"
    proc = _softarm("simulate", scenario, "--csv", out_csv, "--out", mcap)
    assert proc.returncode == 0, proc.stderr
    header, data = _read_csv(out_csv)
    expected = {
        k: contract.topic(k)
        for k in (
            "tip_pose",
            "tip_twist",
            "tip_wrench",
            "backbone",
            "pressure_cmd",
            "setpoint",
            "disturbance",
            "controller_state",
            "clock",
        )
    }
    with AnyReader([mcap]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for t in expected.values():
            assert types[t.name] == t.type
        z, stamps, frames = [], [], set()
        pose_conn = [c for c in reader.connections if c.topic == expected["tip_pose"].name]
        for conn, _, raw in reader.messages(connections=pose_conn):
            msg = reader.deserialize(raw, conn.msgtype)
            z.append(msg.pose.position.z)
            stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
        dist_conn = [c for c in reader.connections if c.topic == expected["disturbance"].name]
        for conn, _, raw in reader.messages(connections=dist_conn):
            msg = reader.deserialize(raw, conn.msgtype)
            if msg.wrench.force.z != 0.0:
                frames.add(msg.header.frame_id)
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts[expected["tip_pose"].name] == 601 and counts[expected["backbone"].name] == 61
    np.testing.assert_allclose(stamps, data[:, 0], atol=1e-9)  # stamped with the sim time of the state
    np.testing.assert_array_equal(z, data[:, header.index("tip_z")])
    assert frames == {contract.frames()["tip"]}  # the body-frame pulse is stamped in the tip frame


def test_plot_csv_and_mcap(tmp_path):
    scenario = _write(tmp_path / "s.yaml", SHORT_CLOSED)
    mcap, out_csv = tmp_path / "run.mcap", tmp_path / "run.csv"
    assert _softarm("simulate", scenario, "--csv", out_csv, "--out", mcap).returncode == 0
    for src in (out_csv, mcap):
        png = tmp_path / f"{src.suffix[1:]}.png"
        proc = _softarm("plot", src, "--out", png)
        assert proc.returncode == 0, proc.stderr
        head = png.read_bytes()[:24]
        assert head[:8] == b"\x89PNG\r\n\x1a\n"
        width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        assert width > 600 and height > 800  # four panels (z, error, pressures, disturbance)
    proc = _softarm("plot", tmp_path / "missing.csv", "--out", tmp_path / "x.png")
    assert proc.returncode == 2 and "no such file" in proc.stderr
    # the same recording with 20 bytes flipped in one chunk (issue 11, acceptance 6): drawn, with the warning
    from test_bag import damaged_copy

    _, offset, lost = damaged_copy(mcap, tmp_path / "flipped.mcap")
    png = tmp_path / "flipped.png"
    proc = _softarm("plot", tmp_path / "flipped.mcap", "--out", png)
    assert proc.returncode == 0, proc.stderr
    (line,) = [w for w in proc.stderr.splitlines() if "warning" in w]
    assert f"at byte {offset}" in line and f"{lost} messages lost" in line
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---- long and odd runs (issue 11, point 7) ----
LONG_OPEN = {
    "duration": 1.0e9,
    "pressure": [{"t": 0.0, "value": [0.0, 0.0, 0.0]}, {"t": 0.01, "value": [3.0e4, 3.0e4, 3.0e4]}],
}


def test_dt_longer_than_the_duration_is_refused(tmp_path):
    scenario = _write(tmp_path / "s.yaml", {**LONG_OPEN, "duration": 0.005})
    proc = _softarm("simulate", scenario, "--set", "solver.dt=0.01")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert "solver.dt = 0.01 s is longer than duration = 0.005 s" in line


def _wait_for(predicate, timeout: float, what: str) -> None:
    import time

    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGINT"])
def test_endless_run_warns_streams_and_stops_complete_on_a_signal(tmp_path, signame):
    import signal
    import time

    from softarm_ros import contract
    from softarm_ros.bag import BagReader

    scenario = _write(tmp_path / "long.yaml", LONG_OPEN)
    mcap, out_csv = tmp_path / "run.mcap", tmp_path / "run.csv"
    proc = subprocess.Popen(
        [SOFTARM, "simulate", str(scenario), "--out", str(mcap), "--csv", str(out_csv)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for(lambda: out_csv.exists() and out_csv.read_text().count("\n") > 2, 120, "the first CSV rows")
        sizes = (out_csv.stat().st_size, mcap.stat().st_size)
        time.sleep(1.2)  # both are handed to the OS at least every second while the run goes on
        assert out_csv.stat().st_size > sizes[0] and mcap.stat().st_size > sizes[1]
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + getattr(signal, signame), err
    assert "Traceback" not in err
    warning = [line for line in err.splitlines() if "warning" in line]
    assert len(warning) == 1 and "of wall time" in warning[0] and "simulate.wall_time_warning = 600 s" in warning[0]
    assert f"stopped by {signame}" in err and "complete up to that step" in err
    header, data = _read_csv(out_csv)  # every row whole
    assert data.shape[1] == len(header) and data.shape[0] > 2
    with BagReader(mcap) as reader:  # finished: summary and index written
        assert reader.complete and not reader.damaged_chunks
        counts = {t.name: t.count for t in reader.topics.values()}
    assert counts[contract.topic("clock").name] == data.shape[0]  # the same steps in both files
    assert counts[contract.topic("tip_pose").name] == data.shape[0]


def test_short_run_does_not_warn(tmp_path):
    scenario = _write(tmp_path / "s.yaml", {**LONG_OPEN, "duration": 0.05})
    proc = _softarm("simulate", scenario)
    assert proc.returncode == 0 and "warning" not in proc.stderr
    assert "50 steps, 0.05 s simulated" in proc.stderr


def test_full_disk_names_every_file(tmp_path):
    scenario = _write(tmp_path / "s.yaml", {**LONG_OPEN, "duration": 0.05})
    (tmp_path / "run.mcap").symlink_to("/dev/full")  # writes fail with ENOSPC, as on a full disk
    (tmp_path / "run.csv").symlink_to("/dev/full")
    proc = _softarm("simulate", scenario, "--out", tmp_path / "run.mcap", "--csv", tmp_path / "run.csv")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert f"--out {tmp_path / 'run.mcap'}: disk full" in line and f"--csv {tmp_path / 'run.csv'}: disk full" in line
    proc = _softarm(
        "simulate", scenario, "--out", tmp_path / "no" / "dir" / "x.mcap", "--csv", tmp_path / "nodir" / "x.csv"
    )
    assert proc.returncode == 2 and "--csv" in proc.stderr and "x.csv" in proc.stderr
