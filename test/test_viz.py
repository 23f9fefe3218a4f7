"""Seeing the arm (issue 16): markers, the Foxglove layout, ``softarm plot --shape``, ``softarm animate``, a clean stop.

Two recordings are made once for the module: a one-process run (``softarm simulate --out``, with its CSV) and a
graph run (``softarm bringup --record`` in lockstep, stopped with SIGINT once it runs, so that every node, the
simulator included, is stopped by SIGINT). Both are read back by ``rosbags`` (independent of this package).
"""

from __future__ import annotations

import functools
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from softarm_ros import config, contract
from softarm_ros.messages import builders as M
from softarm_ros.messages import encode
from softarm_ros.messages.packers import pack_marker_array
from softarm_ros.model import CosseratArm
from softarm_ros.rosenv import local_ros_env
from softarm_ros.viz import ArmGeometry, arm_markers, pressure_color
from softarm_ros.viz.markers import HIGH, LOW, SECTOR_TRIANGLES
from softarm_ros.viz.shape import frame_times, load_shapes

SOFTARM = str(Path(sys.executable).parent / "softarm")
MARKERS = contract.topic("markers")
BASE = contract.frames()["base"]
SCENARIO = {
    "duration": 0.4,
    "controller": {},
    # the set-point moves over 0.05-0.15 s, holds, moves over 0.25-0.35 s (a point's hold counts from its blend)
    "trajectory": {
        "type": "setpoints",
        "start": "home",
        "t0": 0.05,
        "blend": 0.1,
        "points": [{"z": 0.176, "hold": 0.2}, {"z": 0.174, "hold": 1.0}],
    },
}
STABLE = {("backbone", 0), ("sections", 0), ("setpoint", 0), ("tip_frame", 0), ("tip_frame", 1), ("tip_frame", 2)}


def _softarm(*args, **kw):
    return subprocess.run([SOFTARM, *map(str, args)], capture_output=True, text=True, timeout=300, **kw)


class _Done:
    def __init__(self, returncode: int, stderr: str) -> None:
        self.returncode, self.stderr = returncode, stderr


def _cli(capsys, *args) -> _Done:
    """``softarm ARGS`` in this process (the same main() as the console script, without a process start)."""
    from softarm_ros.cli import main

    capsys.readouterr()
    status = main([str(a) for a in args])
    return _Done(status, capsys.readouterr().err)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Both recordings: ``{"simulate": mcap, "csv": csv, "bringup": mcap, "log": bringup's output, "rc": ...}``."""
    tmp = tmp_path_factory.mktemp("viz")
    scenario = tmp / "short.yaml"
    scenario.write_text(yaml.safe_dump(SCENARIO), encoding="utf-8")
    done = _softarm("simulate", scenario, "--out", tmp / "sim.mcap", "--csv", tmp / "sim.csv", "--quiet")
    assert done.returncode == 0, done.stderr
    env = local_ros_env(dict(os.environ), new_domain=True)
    bag = tmp / "graph.mcap"
    proc = subprocess.Popen(
        [SOFTARM, "bringup", str(scenario), "--record", str(bag), "--mode", "lockstep", "--duration", "30"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    started = threading.Event()

    def pump() -> None:
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))
            if "clock started" in line:
                started.set()

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    try:
        assert started.wait(180), "\n".join(lines[-30:])
        time.sleep(3.0)  # some steps (lockstep: as fast as the loaded machine answers)
        proc.send_signal(signal.SIGINT)  # bringup stops every node with SIGINT, the recorder last
        rc = proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(10)
    return {"simulate": tmp / "sim.mcap", "csv": tmp / "sim.csv", "bringup": bag, "log": lines, "rc": rc, "tmp": tmp}


@functools.lru_cache(maxsize=4)
def _read(path: Path) -> dict[str, list[tuple[int, int, object]]]:
    """Every message of a recording by topic: (log time, stamp ns or -1, message), read by rosbags."""
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_KILTED)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types[MARKERS.name] == "visualization_msgs/msg/MarkerArray" == MARKERS.type
        for conn, ts, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            h = getattr(msg, "header", None)
            if h is None and getattr(msg, "markers", None):
                h = msg.markers[0].header  # a MarkerArray: every marker has the stamp of the state drawn
            stamp = h.stamp.sec * 1_000_000_000 + h.stamp.nanosec if h is not None else -1
            out.setdefault(conn.topic, []).append((ts, stamp, msg))
    return out


def _arm_state(pressure=(3e4, 0.0, 1e4)):
    arm = CosseratArm.from_config(config.defaults())
    res = arm.reset(pressure=list(pressure))
    return arm, res.state


# ---------------------------------------------------------------- markers without ROS


def test_marker_bytes_are_the_encoders_and_rclpy_reads_them():
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    arm, st = _arm_state()
    geometry = ArmGeometry.from_params(arm.params, 1e5)
    markers = arm_markers(st.r, st.R, (3e4, 0.0, 1e4), geometry, setpoint=(0.01, -0.02, 0.17), start=True)
    fast = pack_marker_array(1_234_000_000, BASE, markers)
    assert fast == encode(MARKERS.type, M.marker_array(1_234_000_000, BASE, markers))  # the one encoding path
    msg = deserialize_message(fast, MarkerArray)
    assert [m.action for m in msg.markers][:2] == [Marker.DELETEALL, Marker.ADD]
    kinds = {(m.ns, m.id): m.type for m in msg.markers[1:]}
    assert kinds == {
        ("backbone", 0): Marker.LINE_STRIP,
        ("sections", 0): Marker.TRIANGLE_LIST,
        ("setpoint", 0): Marker.SPHERE,
        ("tip_frame", 0): Marker.ARROW,
        ("tip_frame", 1): Marker.ARROW,
        ("tip_frame", 2): Marker.ARROW,
    }
    assert all(
        m.header.frame_id == BASE and m.header.stamp.sec == 1 and m.header.stamp.nanosec == 234_000_000
        for m in msg.markers
    )
    line = msg.markers[1]
    assert [(p.x, p.y, p.z) for p in line.points] == [tuple(map(float, r)) for r in st.r]
    sphere = next(m for m in msg.markers if m.ns == "setpoint")
    assert (sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z) == (0.01, -0.02, 0.17)


def test_discs_lie_in_the_section_planes_with_each_chamber_sector_coloured_by_its_pressure():
    pressure = (3e4, 0.0, 1e4)
    arm, st = _arm_state(pressure)
    geometry = ArmGeometry.from_params(arm.params, 1e5)
    sections = next(m for m in arm_markers(st.r, st.R, pressure, geometry) if m.ns == "sections")
    n = st.r.shape[0]
    v = sections.points.reshape(n, 3, SECTOR_TRIANGLES * 3, 3)  # section, chamber, vertices
    c = sections.colors.reshape(n, 3, SECTOR_TRIANGLES * 3, 4)
    rho = math.sqrt(arm.params.area / math.pi)
    p = arm.params.chamber_positions  # eq. 10, body frame
    for i in range(n):
        d = v[i] - st.r[i]  # (3, T*3, 3)
        assert np.max(np.abs(d @ st.R[i][:, 2])) < 1e-12  # in the plane of d1, d2
        radii = np.linalg.norm(d, axis=-1)
        assert np.all((np.abs(radii) < 1e-12) | (np.abs(radii - rho) < 1e-12))
        for j in range(3):
            body = d[j] @ st.R[i][:, :2]  # (d1, d2) coordinates
            mean = body.mean(axis=0)
            assert abs(math.atan2(mean[1], mean[0]) - math.atan2(p[j, 1], p[j, 0])) % (2 * math.pi) < 1e-9
            f = pressure[j] / 1e5
            np.testing.assert_allclose(c[i, j, :, :3], np.tile(LOW + f * (HIGH - LOW), (SECTOR_TRIANGLES * 3, 1)))


def test_pressure_colours_and_tip_arrows():
    np.testing.assert_allclose(
        pressure_color([0.0, 1e5, 5e4, 3e5, math.nan], 1e5)[:, :3], [LOW, HIGH, (LOW + HIGH) / 2, HIGH, LOW]
    )
    arm, st = _arm_state()
    geometry = ArmGeometry.from_params(arm.params, 1e5)
    arrows = [m for m in arm_markers(st.r, st.R, (0, 0, 0), geometry) if m.ns == "tip_frame"]
    for j, a in enumerate(arrows):
        np.testing.assert_array_equal(a.points[0], st.r[-1])
        np.testing.assert_allclose(a.points[1] - a.points[0], 4 * geometry.radius * st.R[-1][:, j], atol=1e-15)


# ---------------------------------------------------------------- recordings (acceptance 1)


@pytest.mark.parametrize("kind", ["simulate", "bringup"])
def test_recorded_markers_match_the_backbone_of_the_same_stamp(runs, kind):
    topics = _read(runs[kind])
    markers, backbone = topics[MARKERS.name], topics[contract.topic("backbone").name]
    poses = {stamp: [(p.position.x, p.position.y, p.position.z) for p in msg.poses] for _, stamp, msg in backbone}
    assert len(markers) >= 5 and {s for _, s, _ in markers} == set(poses)  # published with the backbone
    worst = 0.0
    for _, stamp, msg in sorted(markers, key=lambda m: m[0]):
        assert all(m.header.frame_id == BASE for m in msg.markers)
        deleteall = [m for m in msg.markers if m.action == 3]
        # S_0 (sent until the run starts) clears the display first; nothing else does
        assert len(deleteall) == (stamp == 0) and (stamp or msg.markers[0].action == 3)
        ids = {(m.ns, m.id) for m in msg.markers if m.action == 0}
        assert ids <= STABLE and STABLE - ids <= {("setpoint", 0)}
        line = next(m for m in msg.markers if m.ns == "backbone")
        assert line.type == 4 and len(line.points) == len(poses[stamp]) == 21
        worst = max(
            worst, float(np.max(np.abs(np.array([(p.x, p.y, p.z) for p in line.points]) - np.array(poses[stamp]))))
        )
    assert ids == STABLE  # the set-point is drawn once there is one
    print(f"acceptance 1 ({kind}): {len(markers)} MarkerArrays, frame {BASE}, LINE_STRIP - backbone max {worst:.1e} m")
    assert worst <= 1e-9
    if kind == "simulate":  # the one-process sphere is the set-point of the same stamp
        sp = {
            s: tuple(msg.points[0].transforms[0].translation.__getattribute__(a) for a in "xyz")
            for _, s, msg in topics[contract.topic("setpoint").name]
        }
        for _, stamp, msg in markers:
            sphere = next(m for m in msg.markers if m.ns == "setpoint")
            assert (sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z) == sp[stamp]


def test_foxglove_layout_names_the_topics(runs, repo):
    layout = json.loads((repo / "config" / "foxglove" / "softarm.json").read_text(encoding="utf-8"))
    panels = layout["configById"]

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    three_d = [cfg for pid, cfg in panels.items() if pid.startswith("3D!")]
    assert three_d and three_d[0]["topics"][MARKERS.name]["visible"] is True and three_d[0]["followTf"] == BASE
    paths = [p["value"] for pid, cfg in panels.items() if pid.startswith("Plot!") for p in cfg["paths"]]
    for key in ("tip_pose", "setpoint", "pressure_cmd", "controller_state"):
        assert any(p.startswith(contract.topic(key).name + ".") for p in paths), key
    # the sliding variable's index in the layout is where both recordings put sigma_z
    sigma = next(p for p in paths if p.startswith(contract.topic("controller_state").name))
    index = int(sigma.split("data[")[1].rstrip("]"))
    for kind in ("simulate", "bringup"):
        _, _, state = _read(runs[kind])[contract.topic("controller_state").name][-1]
        assert [d.label for d in state.layout.dim][index] == "sigma_z"


# ---------------------------------------------------------------- figures (acceptance 2)


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


@pytest.mark.parametrize("kind", ["simulate", "bringup", "csv"])
def test_plot_shape_writes_the_figure(runs, kind, capsys):
    png = runs["tmp"] / f"shape_{kind}.png"
    done = _cli(capsys, "plot", "--shape", runs[kind], "--out", png)
    assert done.returncode == 0, done.stderr
    assert _png_size(png) == (1100, 572)  # 10 x 5.2 in at 110 dpi


def test_plot_shape_times_and_bad_ones(runs, capsys):
    shapes = load_shapes(runs["simulate"])
    png = runs["tmp"] / "times.png"
    assert _cli(capsys, "plot", "--shape", runs["simulate"], "--out", png, "--times", "0,0.1,0.3").returncode == 0
    for bad, words in (("0,9", "outside the run"), ("a,b", "comma-separated")):
        done = _cli(capsys, "plot", "--shape", runs["simulate"], "--out", png, "--times", bad)
        assert done.returncode == 2 and words in done.stderr and len(done.stderr.strip().splitlines()) == 1
    # the defaults: start, end, and the last held instants before the set-point moves (0.05 s, 0.25 s)
    from softarm_ros.viz.shape import default_times

    times = default_times(shapes)
    assert times[0] == 0.0 and times[-1] == pytest.approx(0.4) and len(times) == 4
    assert times[1] == pytest.approx(0.05, abs=1.5e-3) and times[2] == pytest.approx(0.25, abs=1.5e-3)


@pytest.mark.parametrize(
    "kind",
    ["simulate", pytest.param("bringup", marks=pytest.mark.long)],  # bringup's: make long (10 minutes)
)
def test_animate_renders_a_gif(runs, kind, capsys):
    from PIL import Image

    gif = runs["tmp"] / f"{kind}.gif"
    fps, speed = 10.0, 0.5
    done = (_softarm if kind == "bringup" else functools.partial(_cli, capsys))(  # the console script once
        "animate", runs[kind], "--out", gif, "--fps", fps, "--speed", speed
    )
    assert done.returncode == 0, done.stderr
    stamps = sorted({s for _, s, _ in _read(runs[kind])[contract.topic("backbone").name]})
    expected = math.floor((stamps[-1] - stamps[0]) * 1e-9 * fps / speed + 1e-9) + 1  # one frame per speed/fps s
    with Image.open(gif) as im:
        assert im.size == (800, 384) and im.n_frames == expected
    assert len(frame_times(load_shapes(runs[kind]), fps, speed)) == expected


def test_animate_refuses_what_it_cannot_write(runs, capsys):
    import shutil

    done = _cli(capsys, "animate", runs["csv"], "--out", runs["tmp"] / "x.gif")
    assert done.returncode == 2 and "no backbone" in done.stderr and len(done.stderr.strip().splitlines()) == 1
    done = _cli(capsys, "animate", runs["simulate"], "--out", runs["tmp"] / "x.gif", "--fps", "0")
    assert done.returncode == 2 and "--fps" in done.stderr
    if shutil.which("ffmpeg") is None:
        done = _cli(capsys, "animate", runs["simulate"], "--out", runs["tmp"] / "x.mp4", "--quiet")
        assert done.returncode == 2 and "ffmpeg" in done.stderr and len(done.stderr.strip().splitlines()) == 1


# ---------------------------------------------------------------- clean shutdown (acceptance 5)


def test_every_node_stops_cleanly_on_sigint(runs):
    log = runs["log"]
    assert runs["rc"] == 130, "\n".join(log[-30:])  # interrupted: every node got SIGINT
    for name in ("recorder", "trajectory", "controller", "simulator"):
        assert any(line.startswith(f"[{name}]") for line in log), name
    bad = [line for line in log if "Failed to publish log message" in line or "Traceback" in line]
    assert not bad, "\n".join(bad)
    # the nodes' final lines were logged after SIGINT (with a valid context: they reached rosout too)
    assert any(line.startswith("[controller]") and "answered" in line for line in log)
    assert any(line.startswith("[simulator]") and "stopped at t =" in line for line in log)
    assert any(line.startswith("[recorder]") and "wrote" in line for line in log)


def test_replay_stops_cleanly_on_sigint(runs, ros_domain):
    """The replay node (its own main) too: SIGINT mid-replay ends it with status 0, its summary logged."""
    from ament_index_python.packages import get_package_prefix

    exe = Path(get_package_prefix("softarm_ros")) / "lib" / "softarm_ros" / "replay"
    proc = subprocess.Popen(
        [str(exe), str(runs["simulate"]), "--rate", "0.05"],
        env=ros_domain,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        first = proc.stdout.readline()
        assert "replaying" in first, first
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, first + out
    assert "published" in out and "Traceback" not in out and "Failed to publish" not in out, out
