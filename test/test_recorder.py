"""The recorder node over real DDS: publisher processes -> recorder process -> MCAP -> rosbags.

Publishers are small rclpy processes (below) that count what they publish; the files are read back by
the ``rosbags`` library (an independent MCAP/CDR implementation) and by this package's reader.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from softarm_ros import contract
from softarm_ros.bag import BagReader
from softarm_ros.nodes import recorder

SOFTARM = str(Path(sys.executable).with_name("softarm"))

PUBLISHER = r'''
"""Publish contract topics at RATE Hz for DURATION s once every publisher is matched; print JSON counts."""
import json, os, sys, threading, time
if int(os.environ.get("BAG_TEST_PRIORITY", "0")):  # the load must really be offered at RATE: SCHED_FIFO where permitted
    from softarm_ros.realtime import set_realtime_priority
    set_realtime_priority(int(os.environ["BAG_TEST_PRIORITY"]))
import rclpy
from rclpy.executors import SingleThreadedExecutor
from softarm_ros import contract
from softarm_ros.messages import builders as M
from softarm_ros.nodes.common import message_class, qos_profile

keys, rate, duration = sys.argv[1].split(","), float(sys.argv[2]), float(sys.argv[3])
linger = float(sys.argv[4]) if len(sys.argv) > 4 else 0.5
# BAG_TEST_QOS: {"key": {"reliability": ..., "durability": ..., "depth": ...}} offered instead of the contract's
import dataclasses
overrides = json.loads(os.environ.get("BAG_TEST_QOS", "{}"))
qos = {k: qos_profile(dataclasses.replace(contract.topic(k).qos, **overrides.get(k, {}))) for k in keys}
rclpy.init()
node = rclpy.create_node("bag_test_pub")
node.declare_parameter("answer", 42)
ex = SingleThreadedExecutor(); ex.add_node(node)
threading.Thread(target=ex.spin, daemon=True).start()   # parameter services answer the recorder
pubs = [(k, contract.topic(k), node.create_publisher(message_class(contract.topic(k).type), contract.topic(k).name,
                                                       qos[k])) for k in keys]
print("created", flush=True)
deadline = time.monotonic() + 30
while any(p.get_subscription_count() < 1 for _, _, p in pubs) and time.monotonic() < deadline:
    time.sleep(0.01)
time.sleep(0.3)

# rclpy message objects (serialized by the C type support): the package's pure-Python CDR encoder costs ~4 ms
# for a 21-pose PoseArray on the loaded machine, too slow to offer six topics at 1 kHz from one process
from geometry_msgs.msg import Pose

def header(msg, ns):
    msg.header.stamp.sec, msg.header.stamp.nanosec = ns // 10**9, ns % 10**9
    msg.header.frame_id = "softarm_base"
    return msg

def build(k, t, i):
    ns, cls = i * 1_000_000, message_class(t.type)
    msg = cls()
    if t.type.endswith("PoseStamped"):
        msg.pose.position.x, msg.pose.orientation.w = float(i), 1.0
        return header(msg, ns)
    if t.type.endswith("TwistStamped"):
        msg.twist.linear.x = float(i)
        return header(msg, ns)
    if t.type.endswith("WrenchStamped"):
        msg.wrench.force.x = float(i)
        return header(msg, ns)
    if t.type.endswith("PoseArray"):
        poses = [Pose() for _ in range(21)]
        for pose in poses:
            pose.position.x, pose.orientation.w = float(i), 1.0
        msg.poses = poses
        return header(msg, ns)
    if k == "controller_state":
        return node_msg(cls, M.controller_state({"index": i, "sigma": 0.5}))
    if t.type.endswith("Float64MultiArray"):
        return node_msg(cls, M.pressure_array([i, 0, 0]))
    raise KeyError(k)

def node_msg(cls, d):
    from std_msgs.msg import MultiArrayDimension
    msg = cls()
    msg.layout.dim = [MultiArrayDimension(label=x["label"], size=x["size"], stride=x["stride"])
                      for x in d["layout"]["dim"]]
    msg.data = [float(v) for v in d["data"]]
    return msg

counts = {t.name: 0 for _, t, _ in pubs}
stamps = []
period = 1.0 / rate
t0 = time.monotonic()
n = 0
print("publishing", flush=True)
while time.monotonic() - t0 < duration:
    target = t0 + n * period
    while (left := target - time.monotonic()) > 0:
        if left > 0.0003:
            time.sleep(left - 0.0002)  # sleep, spin only the last 0.2 ms (a real-time spinner would hog a core)
    stamps.append(time.time_ns())
    for k, t, p in pubs:
        p.publish(build(k, t, n))
        counts[t.name] += 1
    n += 1
time.sleep(linger)
print(json.dumps({"counts": counts, "stamps": stamps}), flush=True)
os._exit(0)  # the executor thread is still spinning: leave without tearing it down
'''


_STARTED: list[subprocess.Popen] = []


@pytest.fixture(autouse=True)
def _no_leftover_processes():
    """Kill (by pid) any recorder or publisher a failed test left running."""
    yield
    while _STARTED:
        proc = _STARTED.pop()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def _start_recorder(out: Path, env: dict[str, str], *args: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        recorder.command(out) + list(args), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    _STARTED.append(proc)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # wait for "recording N topics to FILE"
        line = proc.stdout.readline()
        if "recording" in line:
            return proc
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"recorder did not start: {proc.stdout.read()}")


def _publish(
    tmp_path: Path,
    env: dict[str, str],
    keys: list[str],
    rate: float,
    duration: float,
    linger: float = 0.5,
    qos: dict[str, dict] | None = None,
) -> subprocess.Popen:
    script = tmp_path / "publisher.py"
    script.write_text(PUBLISHER)
    proc = subprocess.Popen(
        [sys.executable, str(script), ",".join(keys), str(rate), str(duration), str(linger)],
        env=dict(env, BAG_TEST_PRIORITY="20", BAG_TEST_QOS=json.dumps(qos or {})),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _STARTED.append(proc)
    return proc


def _result(pub: subprocess.Popen, timeout: float) -> dict:
    out, err = pub.communicate(timeout=timeout)
    assert pub.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def _stop(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 30) -> str:
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=timeout)
    return out


def _rosbags_counts(path: Path) -> tuple[dict[str, int], dict[str, str], dict[str, list]]:
    counts: dict[str, int] = {}
    values: dict[str, list] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_KILTED)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, _ts, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.msgtype == "geometry_msgs/msg/PoseStamped":
                values.setdefault(conn.topic, []).append(int(msg.pose.position.x))
            elif conn.msgtype == "std_msgs/msg/Float64MultiArray":
                values.setdefault(conn.topic, []).append(int(msg.data[0]))
    return counts, types, values


def test_recording_of_publishers_is_read_by_rosbags(tmp_path, ros_domain):
    out = tmp_path / "run.mcap"
    keys = ["tip_pose", "backbone", "pressure_cmd", "controller_state"]
    rec = _start_recorder(out, ros_domain)
    pub = _publish(tmp_path, ros_domain, keys, 200.0, 2.0, linger=2.0)
    published = _result(pub, 60)["counts"]
    log = _stop(rec)
    assert rec.returncode == 0, log
    counts, types, values = _rosbags_counts(out)
    assert counts == published
    assert types == {contract.topic(k).name: contract.topic(k).type for k in keys}
    n = published[contract.topic("tip_pose").name]
    assert values[contract.topic("tip_pose").name] == list(range(n))  # every message, in order
    assert values[contract.topic("pressure_cmd").name] == list(range(n))
    with BagReader(out) as r:
        assert r.complete
        params = r.metadata_dict("parameters:/bag_test_pub")
        assert yaml.safe_load(params["parameters"])["/bag_test_pub"]["ros__parameters"]["answer"] == 42
        run_meta = r.metadata_dict("softarm")
        assert run_meta["package"] == "softarm_ros" and int(run_meta["start_time_ns"]) > 0
        # what the publisher offered, through the graph (history/depth are not in DDS discovery; see
        # test_offered_qos_is_the_publishers_not_the_contracts for an offer that differs from the contract)
        qos = r.topics[contract.topic("backbone").name].offered_qos[0]
        assert (qos.reliability, qos.durability) == ("reliable", "volatile")
        for m in r.messages([contract.topic("tip_pose").name]):
            assert 0 <= m.log_time - m.publish_time < 5e9  # receive after send, both in ns


def _offered(path: Path) -> dict[str, list]:
    """The ``offered_qos_profiles`` of each topic of a file, as the ``rosbags`` library reads them."""
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_KILTED)) as reader:
        return {c.topic: list(c.ext.offered_qos_profiles) for c in reader.connections}


def test_offered_qos_is_the_publishers_not_the_contracts(tmp_path, ros_domain):
    """A publisher that offers another QoS than the contract's, up before the recorders: the files say what it offers.

    Two recorders: one takes the contract topic tip_pose by name (subscribed at start with the contract's
    QoS, the publisher offering reliable + transient_local, which that subscription matches), the other
    takes tip_twist by --regex (the publisher offering best_effort + volatile). The graph API gives no
    history or depth (rosbag2 has the same limit), so only reliability and durability are compared.
    """
    pose, twist = contract.topic("tip_pose"), contract.topic("tip_twist")
    assert (pose.qos.durability, twist.qos.reliability) == ("volatile", "reliable")  # so both offers differ
    pub = _publish(
        tmp_path,
        ros_domain,
        ["tip_pose", "tip_twist"],
        100.0,
        1.0,
        linger=1.0,
        qos={"tip_pose": {"durability": "transient_local"}, "tip_twist": {"reliability": "best_effort"}},
    )
    assert pub.stdout.readline().strip() == "created"  # the publishers exist before either recorder starts
    named, by_regex = tmp_path / "named.mcap", tmp_path / "regex.mcap"
    recs = [
        _start_recorder(named, ros_domain, "tip_pose"),
        _start_recorder(by_regex, ros_domain, "--regex", f"^{twist.name}$"),
    ]
    published = _result(pub, 60)["counts"]
    for rec in recs:
        log = _stop(rec)
        assert rec.returncode == 0, log
    for path, t, want in (
        (named, pose, ("RELIABLE", "TRANSIENT_LOCAL")),
        (by_regex, twist, ("BEST_EFFORT", "VOLATILE")),
    ):
        offered = _offered(path)
        assert list(offered) == [t.name], offered
        (q,) = offered[t.name]  # one publisher, one profile
        print(
            f"{path.name}: {t.name} offered {q.reliability.name}, {q.durability.name}, {q.history.name}, "
            f"depth {q.depth}"
        )
        assert (q.reliability.name, q.durability.name) == want
        counts, _, _ = _rosbags_counts(path)
        assert 0 < counts[t.name] <= published[t.name]  # and the messages were recorded with it


def test_six_topics_at_1khz_for_10s_drop_nothing(tmp_path, ros_domain):
    out = tmp_path / "load.mcap"
    keys = ["tip_pose", "tip_twist", "tip_wrench", "backbone", "pressure_cmd", "controller_state"]
    # the recorder at SCHED_FIFO where permitted: on the shared 2-core machine at load average 10-15 a recorder
    # at normal priority gets too little CPU for 6000 callbacks/s (its queues then overflow, whatever the depth)
    rec = _start_recorder(out, ros_domain, "--priority", "20")
    pub = _publish(tmp_path, ros_domain, keys, 1000.0, 10.0, linger=1.0)
    published = _result(pub, 120)["counts"]
    log = _stop(rec)
    assert rec.returncode == 0, log
    counts, _, values = _rosbags_counts(out)
    print(f"published {sum(published.values())}, recorded {sum(counts.values())}; recorder: {log.strip()[-200:]}")
    assert sum(published.values()) >= 6 * 9000  # the publisher kept (roughly) its rate
    assert counts == published
    n = published[contract.topic("tip_pose").name]
    assert values[contract.topic("tip_pose").name] == list(range(n))


def test_sigkill_loses_at_most_one_second_and_repair_completes_the_file(tmp_path, ros_domain):
    out = tmp_path / "killed.mcap"
    tip = contract.topic("tip_pose").name
    rec = _start_recorder(out, ros_domain, "tip_pose")
    pub = _publish(tmp_path, ros_domain, ["tip_pose"], 500.0, 5.0, linger=0.5)
    while "publishing" not in pub.stdout.readline():
        pass
    time.sleep(3.0)
    killed_at = time.time_ns()
    rec.send_signal(signal.SIGKILL)
    rec.wait(timeout=10)
    stamps = _result(pub, 60)["stamps"]
    with BagReader(out) as r:
        assert not r.complete
        xs = [int(d["pose"]["position"]["x"]) for _, d in r.decoded([tip])]
    assert xs == list(range(len(xs)))  # nothing missing before the loss
    older = sum(1 for s in stamps if s < killed_at - 1_000_000_000)
    window = (killed_at - stamps[xs[-1]]) / 1e9
    print(f"SIGKILL: {len(xs)} messages readable, {older} were older than 1 s; loss window {window:.3f} s")
    assert len(xs) >= older
    fixed = tmp_path / "fixed.mcap"
    done = subprocess.run([SOFTARM, "bag", "repair", str(out), str(fixed)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    counts, _, values = _rosbags_counts(fixed)
    assert counts == {tip: len(xs)} and values[tip] == xs

    # SIGINT: a complete file with every message that was published
    out2 = tmp_path / "stopped.mcap"
    rec = _start_recorder(out2, ros_domain, "tip_pose")
    published = _result(_publish(tmp_path, ros_domain, ["tip_pose"], 500.0, 1.0), 60)["counts"]
    log = _stop(rec, signal.SIGINT)
    assert rec.returncode == 0, log
    with BagReader(out2) as r:
        assert r.complete and r.message_count == published[tip]
    assert _rosbags_counts(out2)[0] == published


def test_full_disk_stops_the_recorder_with_an_error(ros_domain):
    done = subprocess.run(recorder.command("/dev/full"), env=ros_domain, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "disk full" in done.stdout + done.stderr


def _stamp_ns(msg) -> int | None:
    """The sim time a recorded message carries (header stamp, /clock), None for an unstamped one."""
    stamp = msg.header.stamp if hasattr(msg, "header") else msg.clock if hasattr(msg, "clock") else None
    return None if stamp is None else stamp.sec * 10**9 + stamp.nanosec


def test_bringup_recording_is_read_by_rosbags(tmp_path, ros_domain, repo):
    """Issue 5 acceptance 1: every topic's type, every message decoded, counts equal to what was published.

    What was published is known in a lockstep run of T = 1 s at dt = 1 ms (N = 1000 steps): the simulator
    publishes each state S_k, k = 1..N, exactly once (tip pose/twist/wrench, disturbance; the backbone when
    k is a multiple of 10; /diagnostics when k is a multiple of 100, and a final one at N); S_0 is sent
    until the controller answers it (how often is not known, so stamp 0 is only required to be there).
    The trajectory publishes one set-point per /clock tick; the controller one command and one state per
    state it answers, and says how many at the end ("answered N states", in bringup's forwarded log).
    """
    out = tmp_path / "bringup.mcap"
    scenario = repo / "config" / "scenarios" / "setpoint.yaml"
    duration, dt = 1.0, 1e-3
    n_steps = round(duration / dt)
    done = subprocess.run(
        [SOFTARM, "bringup", str(scenario), "--record", str(out), "--duration", str(duration), "--mode", "lockstep"],
        env=ros_domain,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    answered = [int(m) for m in re.findall(r"\[controller\].*answered (\d+) states", done.stdout)]
    assert answered, done.stdout[-2000:]
    with BagReader(out) as r:
        assert r.complete
        ours = {t.name: (t.type, t.count) for t in r.topics.values()}
        stats = r.metadata_dict("softarm_recorder")
        run_meta = r.metadata_dict("softarm")
    assert run_meta["scenario"] == scenario.read_text()  # the run's context is in the file
    assert "--priority 10" in run_meta["command_line"]  # the recorder at SCHED_FIFO 10, below the loop (docs/graph.md)
    assert int(stats["written"]) == int(stats["received"]) and int(stats["lost_by_sequence"]) == 0
    # read everything back with rosbags (independent): types, every message decoded, stamps per topic
    stamps: dict[str, Counter] = {}
    counts: dict[str, int] = {}
    answered_t: Counter = Counter()
    with AnyReader([out], default_typestore=get_typestore(Stores.ROS2_KILTED)) as reader:
        rb_types = {c.topic: c.msgtype for c in reader.connections}
        for conn, _ts, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)  # every message decodes
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            ns = _stamp_ns(msg)
            if conn.topic == contract.topic("diagnostics").name and not any(
                s.name == "softarm/simulator" for s in msg.status
            ):
                ns = None  # the controller's own diagnostics (softarm/controller) are not the simulator's steps
            if ns is not None:
                stamps.setdefault(conn.topic, Counter())[round(ns / 1e6)] += 1  # in steps of 1 ms
            if conn.topic == contract.topic("controller_state").name:
                labels = [d.label for d in msg.layout.dim]
                answered_t[round(msg.data[labels.index("t")] / dt)] += 1
    assert {n: (rb_types[n], counts[n]) for n in counts} == {n: v for n, v in ours.items() if v[1]}
    name = {k: contract.topic(k).name for k in contract.topics()}

    def after_start(topic: str) -> list[int]:
        return sorted(k for k, c in stamps[topic].items() if k > 0 for _ in range(c))

    every = list(range(1, n_steps + 1))
    for key in ("tip_pose", "tip_twist", "tip_wrench", "disturbance"):
        assert stamps[name[key]][0] >= 1, key  # S_0, sent one or more times
        assert after_start(name[key]) == every, key  # S_1..S_N, each exactly once
    assert stamps[name["backbone"]][0] >= 1
    assert after_start(name["backbone"]) == list(range(10, n_steps + 1, 10))
    assert after_start(name["diagnostics"]) == [*range(100, n_steps + 1, 100), n_steps]  # + the final one
    # /clock ticks again when a step waits > 0.2 s for its command: one set-point per tick, each step ticked
    # (at t = 0 the trajectory also publishes on its own timer, before the first tick: count unknown)
    assert set(stamps[name["clock"]]) == {0, *every}
    assert stamps[name["setpoint"]][0] >= 1
    assert after_start(name["setpoint"]) == after_start(name["clock"])
    # the controller answered S_0..S_N once each, and every command it says it published is in the file
    assert answered[-1] == n_steps + 1
    assert counts[name["pressure_cmd"]] == counts[name["controller_state"]] == answered[-1]
    assert answered_t == Counter(range(n_steps + 1))
    print(
        "acceptance 1: "
        + ", ".join(f"{t} {c}" for t, c in sorted(counts.items()))
        + f"; controller answered {answered[-1]}"
    )


def test_bringup_summary_says_when_a_recording_lost_messages(tmp_path):
    """bringup --record ends with the recording's own count (the recorder's metadata): ok when it is whole, WARN
    naming what was lost otherwise, and WARN when the recorder never finished the file."""
    from softarm_ros.bag.writer import BagWriter
    from softarm_ros.graph import recording_summary

    def bag(name: str, meta: dict[str, str] | None) -> Path:
        path = tmp_path / name
        w = BagWriter(path, overwrite=True)
        if meta is not None:
            w.add_metadata("softarm_recorder", meta)
        w.close()
        return path

    line, ok = recording_summary(bag("whole.mcap", {"received": "10", "written": "10", "lost_by_sequence": "0"}))
    assert ok and line.startswith("recording ok: 10 of 10")
    line, ok = recording_summary(bag("lost.mcap", {"received": "10", "written": "10", "lost_by_sequence": "7"}))
    assert not ok and "7 lost" in line and line.startswith("recording WARN")
    line, ok = recording_summary(bag("unfinished.mcap", None))
    assert not ok and "no recorder summary" in line
    line, ok = recording_summary(tmp_path / "missing.mcap")
    assert not ok and "cannot read it back" in line
