"""The controller node on a pose stream (``controller.feedback: measured``), over real DDS between processes: started
bare, its pose topic remapped onto a capture driver's name, fed ``PoseStamped`` messages with the sensor-data QoS
such a driver publishes with and a set-point, it commands pressures without any tip state ever published, publishes
the estimate it used, and when the poses stop it degrades, then vents by publishing nothing (docs/graph.md
"Measured feedback", docs/real-arm.md "Connecting a real capture driver")."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.qos import ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_helpers import NodeProc, Probe

from softarm_ros import contract
from softarm_ros.bag import BagReader
from softarm_ros.control.node_core import ControllerCore, Sync
from softarm_ros.messages import builders as M
from softarm_ros.messages.packers import pack_setpoint
from softarm_ros.nodes.controller import estimate_messages
from softarm_ros.sim.recording import McapSink
from softarm_ros.sim.runner import run_scenario
from softarm_ros.sim.scenario import load_scenario, with_duration

REPO = Path(__file__).resolve().parent.parent

DRIVER_TOPIC = "/vrpn_mocap/arm/pose"  # vrpn_mocap's name for a rigid body "arm"
Z_POSE = 0.1725  # m: the marker where the capture frame is the base frame (sensor.world_to_base: identity)
Z_SET = 0.1725  # m: half a millimetre above home (0.1720 m)


class Driver:
    """A capture driver in the test process: PoseStamped at 120 Hz on DRIVER_TOPIC, best effort (vrpn_mocap's
    sensor-data QoS), stamped 5 ms before it is published (the pose was true then), with 0.1 mm of noise."""

    def __init__(self, probe: Probe) -> None:
        self.node = probe.node
        self.pub = self.node.create_publisher(PoseStamped, DRIVER_TOPIC, qos_profile_sensor_data)
        self.running = threading.Event()
        self.sent = 0
        self._stop = threading.Event()
        self._rng = np.random.default_rng(5)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(1.0 / 120.0):
            if not self.running.is_set():
                continue
            msg = PoseStamped()
            ns = self.node.get_clock().now().nanoseconds - 5_000_000
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            msg.header.frame_id = "world"
            x, y, z = np.array([0.0, 0.0, Z_POSE]) + self._rng.normal(0.0, 1e-4, 3)
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = float(x), float(y), float(z)
            msg.pose.orientation.w = 1.0
            self.pub.publish(msg)
            self.sent += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def _level(status) -> int:
    """A DiagnosticStatus level as a number (rclpy gives the byte field as bytes)."""
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


def _controller_status(probe: Probe) -> dict:
    for msg in reversed(probe.get("diagnostics")):
        for status in msg.status:
            if status.name == "softarm/controller":
                values = {kv.key: kv.value for kv in status.values}
                return {"level": _level(status), "message": status.message, **values}
    return {}


def test_the_controller_runs_on_a_remapped_pose_stream_without_tip_states(tmp_path, ros_domain):
    status_file = tmp_path / "controller.json"
    probe = Probe(ros_domain)
    ctl = NodeProc(
        "controller",
        ros_domain,
        tmp_path,
        [
            "-p",
            "controller.feedback:=measured",
            "-p",
            "controller.force_source:=setpoint",
            "-p",
            "controller.rate:=250.0",
            "-p",
            "sensor.position_noise:=1.0e-4",
            "-p",
            "sensor.orientation_noise:=8.7e-4",
            "-p",
            "sensor.frame_id:=world",
            "-p",
            "estimator.vent_after:=0.5",
            "-p",
            f"controller_node.status_file:={status_file}",
            "-r",
            f"{contract.topic('mocap_pose').name}:={DRIVER_TOPIC}",
        ],
    )
    driver = Driver(probe)
    try:
        sp = probe.publisher("setpoint")
        node = probe.node
        probe.wait(
            lambda: [i.node_name for i in node.get_subscriptions_info_by_topic(DRIVER_TOPIC)] == ["controller"],
            60.0,
            "the controller's pose subscription",
        )
        (sub,) = node.get_subscriptions_info_by_topic(DRIVER_TOPIC)
        assert sub.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        assert driver.pub.get_subscription_count() == 1  # matched with the driver's best-effort QoS
        for key in ("tip_pose", "tip_twist", "tip_wrench"):  # no tip state is subscribed to, let alone awaited
            subs = node.get_subscriptions_info_by_topic(contract.topic(key).name)
            assert [i.node_name for i in subs] == ["probe"], key
        probe.wait(lambda: sp.get_subscription_count() > 0, 30.0, "the set-point subscription")
        setpoint = pack_setpoint(0, contract.frames()["base"], [0.0, 0.0, 0.18], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        driver.running.set()
        probe.wait(lambda: (sp.publish(setpoint), len(probe.get("pressure_cmd")) >= 100)[1], 60.0, "100 commands")
        assert not probe.get("tip_pose") and not probe.get("tip_twist") and not probe.get("tip_wrench")
        probe.wait(lambda: _controller_status(probe).get("feedback") == "tracking", 10.0, "tracking")
        status = _controller_status(probe)
        assert status["level"] == 0 and int(status["fused"]) > 20, status
        commands = [list(m.data) for m in probe.get("pressure_cmd")]
        assert all(len(c) == 3 and all(np.isfinite(c)) for c in commands)
        # below the set-point (z 0.1725 < 0.18): the law raises the pressure from zero
        assert max(c[0] for c in commands) > 0.0
        estimates = probe.get("tip_estimate")
        twists = probe.get("tip_estimate_twist")
        assert len(estimates) >= 50 and len(twists) >= 50
        assert all(e.header.frame_id == contract.frames()["base"] for e in estimates)
        assert abs(estimates[-1].pose.position.z - Z_POSE) < 1e-3, estimates[-1].pose.position
        # the poses stop: degraded (WARN) after estimator.max_horizon, then vent: no command at all, ERROR
        driver.running.clear()
        probe.wait(lambda: "vent:" in ctl.text(), 10.0, "the vent")
        time.sleep(0.3)
        n = len(probe.get("pressure_cmd"))
        time.sleep(0.5)
        assert len(probe.get("pressure_cmd")) == n, "commands after the vent"
        levels = [_level(s) for m in probe.get("diagnostics") for s in m.status if s.name == "softarm/controller"]
        assert 1 in levels and levels[-1] == 2, levels
        assert _controller_status(probe)["feedback"] == "vent"
        log = ctl.text()
        assert "degraded: no pose fused" in log and log.count("vent: no pose fused") == 1, log
    finally:
        driver.close()
        probe.close()
        assert ctl.stop() == 0, ctl.text()
    written = json.loads(status_file.read_text())
    assert written["level"] == "error" and written["feedback"]["updates_vent"] > 0
    assert written["feedback"]["poses_received"] >= 20 and written["feedback"]["bad_poses"] == 0


def test_a_one_process_recording_holds_the_estimates_the_node_publishes(tmp_path):
    """``softarm simulate --out`` on feedback measured writes tip_estimate and tip_estimate_twist: the bytes the
    controller node publishes for the same poses and set-points (its core fed what the one-process loop saw)."""
    path = REPO / "config" / "scenarios" / "real_arm_setpoint.yaml"
    scenario = with_duration(load_scenario(path), 0.4)
    samples = []

    class Keep:
        def add(self, s):
            samples.append((s.t, s.mocap, s.setpoint))

    out = tmp_path / "run.mcap"
    with McapSink(out, True, params=scenario.plant_params) as sink:
        run_scenario(scenario, [sink, Keep()], keep_rows=False)

    class Node:
        def __init__(self) -> None:
            self.sent: list[tuple[int, bytes, bytes]] = []

        def publish_answer(self, *_):
            pass

        def publish_diagnostics(self, *_):
            pass

        def publish_estimate(self, ns, estimate):
            self.sent.append((ns, *estimate_messages(ns, contract.frames()["base"], estimate)))

    node = Node()
    core = ControllerCore.from_config(scenario.params, Sync.LATEST, scenario.dt, node, _Quiet())
    for t, mocap, sp in samples:
        for m in mocap:
            core.take_pose(M.seconds_to_ns(m.stamp), m.position, m.quaternion)
        core.take_setpoint(M.seconds_to_ns(t), sp.position, sp.velocity, sp.acceleration)
        core.tick(M.seconds_to_ns(t))
    names = [contract.topic(k).name for k in ("tip_estimate", "tip_estimate_twist")]
    with BagReader(out) as r:
        assert {n: r.topics[n].type for n in names} == {n: contract.topic(k).type for n, k in zip(names, KEYS)}
        recorded = {n: [(m.log_time, m.data) for m in r.messages([n])] for n in names}
    assert len(node.sent) > 50
    assert recorded[names[0]] == [(ns, pose) for ns, pose, _ in node.sent]
    assert recorded[names[1]] == [(ns, twist) for ns, _, twist in node.sent]


KEYS = ("tip_estimate", "tip_estimate_twist")


class _Quiet:
    def info(self, *_, **__):
        pass

    warning = error = info


@pytest.mark.long  # 8-10 s of runs: make long (make test's 10 minutes)
def test_on_sim_time_the_controller_starts_the_simulators_clock_and_holds_a_setpoint(tmp_path, ros_domain):
    """The simulator holds its clock until a first command; the controller on sim time ticks once on the steady
    clock to give it, then on the sim clock at controller.rate, fed the emulated mocap (120 Hz, 0.1 mm, 5 ms late)
    and nothing else of the arm: the tip goes to a set-point half a millimetre above home and holds it (a raw step
    of several millimetres, with no blend, is beyond what the hardware gains are tuned for, in one process too)."""
    sensor = [
        "-p",
        "sensor.rate:=120.0",
        "-p",
        "sensor.position_noise:=1.0e-4",
        "-p",
        "sensor.orientation_noise:=8.7e-4",
        "-p",
        "sensor.latency:=0.005",
    ]
    probe = Probe(ros_domain)
    sim = NodeProc("simulator", ros_domain, tmp_path, ["-p", "simulator.command_timeout:=600.0", *sensor])
    ctl = NodeProc(
        "controller",
        ros_domain,
        tmp_path,
        ["--params-file", str(REPO / "config" / "controller_hardware.yaml"), "-p", "use_sim_time:=true", *sensor],
    )
    try:
        sp = probe.publisher("setpoint")
        setpoint = pack_setpoint(0, contract.frames()["base"], [0.0, 0.0, Z_SET], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        probe.wait(lambda: sp.get_subscription_count() > 0, 60.0, "the controller's set-point subscription")
        probe.wait(lambda: (sp.publish(setpoint), sim.wait_log("clock started", 0.2))[1], 60.0, "the clock's start")
        probe.wait(lambda: (sp.publish(setpoint), probe.sim_time() > 3.0)[1], 60.0, "3 s of sim time")
        poses = probe.get("tip_pose")
        late = [p.pose.position.z for p in poses if 1.5 < p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec]
        assert late and max(abs(z - Z_SET) for z in late) < 3e-4, (min(late), max(late))
        estimates = probe.get("tip_estimate")
        assert estimates and abs(estimates[-1].pose.position.z - Z_SET) < 3e-4
        # stamped with the control instants on the sim clock at 250 Hz: 4 ms apart where the controller took every
        # /clock tick (a loaded machine drops some: that update comes at the next tick, the schedule stays)
        t = np.array([e.header.stamp.sec + 1e-9 * e.header.stamp.nanosec for e in estimates[-50:]])
        gaps = np.diff(t)
        assert abs(float(np.median(gaps)) - 0.004) < 1e-6, gaps  # the schedule's period (its late ticks aside)
        assert _controller_status(probe).get("feedback") == "tracking"
    finally:
        probe.close()
        assert ctl.stop() == 0, ctl.text()
        assert sim.stop() == 0, sim.text()
