"""Replay: a bag written by ``rosbags`` (rosbag2's MCAP layout) replayed over DDS into a subscriber process,
with its content, order, timing (rate 1 and 4), remapping and ``--clock``; the pacing logic without ROS."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from softarm_ros.bag import BagReader
from softarm_ros.bag.timing import Pacer, ReplayOptions, replay

SUBSCRIBER = r'''
"""Subscribe (raw) to TOPIC until N messages or TIMEOUT s; print JSON [[recv_ns, src_ns, hex], ...]."""
import json, sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from softarm_ros.nodes.common import message_class
topic, type_, n, timeout = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
clock = len(sys.argv) > 5
rclpy.init()
node = rclpy.create_node("replay_test_sub")
got, ticks = [], []
node.create_subscription(message_class(type_), topic, lambda d, i: got.append(
    (i["received_timestamp"], i["source_timestamp"], d.hex())),
    QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE), raw=True)
if clock:
    from rosgraph_msgs.msg import Clock
    node.create_subscription(Clock, "/clock", lambda m: ticks.append(m.clock.sec * 10**9 + m.clock.nanosec),
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
print("ready", flush=True)
deadline = time.monotonic() + timeout
while len(got) < n and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
end = time.monotonic() + 0.3
while clock and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
print(json.dumps({"got": got, "clock": ticks}), flush=True)
'''


def _rosbags_fixture(tmp_path: Path, intervals_s: list[float], topic: str = "/softarm/tip_pose") -> tuple[Path, list]:
    """Write a PoseStamped bag with rosbags (rosbag2 MCAP layout, version 9); return it and the messages."""
    store = get_typestore(Stores.ROS2_KILTED)
    T = store.types
    bag = tmp_path / "fixture"
    sent = []
    t = 1_700_000_000 * 10**9
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(topic, "geometry_msgs/msg/PoseStamped", typestore=store)
        for i, dt in enumerate([0.0, *intervals_s]):
            t += int(dt * 1e9)
            msg = T["geometry_msgs/msg/PoseStamped"](
                T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](i, 0), "softarm_base"),
                T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](float(i), 0.5, -0.25),
                                            T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0)))
            raw = store.serialize_cdr(msg, conn.msgtype)
            w.write(conn, t, raw)
            sent.append((t, bytes(raw)))
    (file,) = bag.glob("*.mcap")
    return file, sent


def _run_replay(tmp_path: Path, env: dict[str, str], file: Path, listen: str, n: int, *args: str,
                clock: bool = False) -> tuple[dict, float]:
    script = tmp_path / "subscriber.py"
    script.write_text(SUBSCRIBER)
    sub = subprocess.Popen([sys.executable, str(script), listen, "geometry_msgs/msg/PoseStamped", str(n), "60"]
                           + (["clock"] if clock else []), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    try:
        assert sub.stdout.readline().strip() == "ready"
        t0 = time.monotonic()
        rep = subprocess.run([sys.executable, "-m", "softarm_ros.nodes.replay", str(file), "--wait-subscribers", "1",
                              "--delay", "0.3", *args], env=env, capture_output=True, text=True, timeout=120)
        elapsed = time.monotonic() - t0
        assert rep.returncode == 0, rep.stderr
        out, err = sub.communicate(timeout=90)
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.wait(timeout=10)
    return json.loads(out.strip().splitlines()[-1]), elapsed


def test_rosbags_bag_replays_every_message_in_order_with_remap_and_clock(tmp_path, ros_domain):
    file, sent = _rosbags_fixture(tmp_path, [0.01] * 99)
    result, _ = _run_replay(tmp_path, ros_domain, file, "/elsewhere/pose", len(sent),
                            "--remap", "/softarm/tip_pose:=/elsewhere/pose", "--clock", "50", clock=True)
    got = result["got"]
    assert [bytes.fromhex(h) for _, _, h in got] == [raw for _, raw in sent]  # all, in order, same bytes
    ticks = result["clock"]
    assert len(ticks) >= 20  # ~1 s at 50 Hz (best effort: a few may be lost)
    assert sent[0][0] <= min(ticks) and max(ticks) <= sent[-1][0]
    assert np.all(np.diff(ticks) > 0)


def test_replay_timing_matches_the_recording(tmp_path, ros_domain):
    rng = np.random.default_rng(5)
    intervals = list(rng.uniform(0.005, 0.025, 150))  # irregular, ~2.2 s in all
    file, sent = _rosbags_fixture(tmp_path, intervals)
    result, _ = _run_replay(tmp_path, ros_domain, file, "/softarm/tip_pose", len(sent), "--rate", "1")
    got = result["got"]
    assert len(got) == len(sent)
    want = np.diff([t for t, _ in sent]) / 1e6
    # the replay's timing (DDS source stamps, set as it publishes) within 2 ms at p99; what the subscriber
    # process sees adds its own delivery jitter on a shared, loaded machine: allowed 5 ms
    for column, what, bound in ((1, "publish (source) time", 2.0), (0, "receive time", 5.0)):
        have = np.diff([g[column] for g in got]) / 1e6
        err = np.abs(have - want)
        p99 = float(np.percentile(err, 99))
        print(f"rate 1: interval error by {what}: median {np.median(err):.3f} ms, p99 {p99:.3f} ms")
        assert p99 <= bound
    # rate 4: the same recording takes a quarter of the time
    result4, _ = _run_replay(tmp_path, ros_domain, file, "/softarm/tip_pose", len(sent), "--rate", "4")
    got4 = result4["got"]
    span = (sent[-1][0] - sent[0][0]) / 1e9
    span4 = (got4[-1][1] - got4[0][1]) / 1e9
    print(f"rate 4: recording {span:.3f} s replayed in {span4:.3f} s")
    assert len(got4) == len(sent)
    assert span4 == pytest.approx(span / 4, abs=0.02)


def test_pacer_holds_intervals_without_ros():
    pacer = Pacer(rate=1.0)
    pacer.start(0)
    targets = np.cumsum(np.full(100, 3_000_000))  # every 3 ms
    out = []
    for t in targets:
        pacer.wait(int(t))
        out.append(time.monotonic_ns())
    err = np.abs(np.diff(out) - 3_000_000) / 1e6
    assert np.percentile(err, 99) < 2.0
    with pytest.raises(Exception, match="rate"):
        Pacer(rate=0.0)


def test_replay_selects_topics_and_time_window(tmp_path):
    file, sent = _rosbags_fixture(tmp_path, [0.001] * 49)
    with BagReader(file) as reader:
        out: list[int] = []
        stats = replay(reader, lambda m: out.append(m.log_time), ReplayOptions(rate=100.0, start_s=0.010, end_s=0.019))
        assert out == [t for t, _ in sent[10:20]] and stats.published == 10
        looped: list[int] = []
        stats = replay(reader, lambda m: looped.append(m.log_time), ReplayOptions(rate=1000.0, end_s=0.004, loop=False))
        assert len(looped) == 5
        with pytest.raises(Exception, match="no such topic"):
            replay(reader, print, ReplayOptions(topics=("/nope",)))
