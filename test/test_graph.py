"""The ROS graph over real DDS: simulator, controller and trajectory as separate processes (issue 4).

Acceptance 1 (tip reaches and holds a set-point within 0.2 mm), 2 (lockstep over DDS equals the
one-process run within 1e-9 m), 3 (every topic has the contract's type and QoS, checked through the
graph API), 4 (no NaN ever published; an out-of-range gain is refused over the parameter service).
Loopback DDS, a domain id of the test's own (``local_ros_env``), nodes started as ``ros2 run`` does.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosgraph_helpers import NodeProc, Probe, all_finite, write_scenario

from softarm_ros import contract
from softarm_ros.cli.bringup import run_graph
from softarm_ros.rosenv import local_ros_env
from softarm_ros.sim.runner import run_scenario
from softarm_ros.sim.scenario import load_scenario

Z_SET = 0.18  # m; home is about 0.1720 m at zero pressure
# Lockstep pacing: on the shared 2-core test machine a real-time graph is starved of CPU and answers late
# (the controller's n_L feed-forward does not tolerate 100 ms stalls); the benchmark measures real time.
MODE = "lockstep"
SCENARIO = f"""
duration: 30.0
controller: {{}}
trajectory: {{type: setpoints, start: home, t0: 0.3, blend: 0.3, points: [{{z: {Z_SET}, hold: 60.0}}]}}
"""
_REL = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DUR = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    """Simulator (real time), controller and trajectory, each its own process, and a probe node."""
    tmp = tmp_path_factory.mktemp("graph")
    env = local_ros_env(dict(os.environ), new_domain=True)
    scenario = write_scenario(tmp / "hold.yaml", SCENARIO)
    probe = Probe(env)
    procs = [
        NodeProc("trajectory", env, tmp, ["-p", "use_sim_time:=true", "-p", f"trajectory_node.scenario:={scenario}"]),
        NodeProc("controller", env, tmp, ["-p", "use_sim_time:=true", "-p", "controller_node.sync:=exact"]),
        NodeProc("simulator", env, tmp, ["-p", f"simulator.scenario:={scenario}", "-p", "simulator.backbone_every:=5",
                                         "-p", f"simulator.mode:={MODE}",
                                         "-p", "simulator.wait_for_subscriber:=probe"]),
    ]
    try:
        assert procs[2].wait_log("clock started", 60.0), procs[2].text()
        probe.wait(lambda: probe.sim_time() >= 2.5, 60.0, "2.5 s of sim time")
        yield probe, procs
    finally:
        probe.close()
        for p in procs:
            p.stop()


def test_tip_reaches_and_holds_the_setpoint(graph):
    probe, _ = graph
    poses = probe.get("tip_pose")
    t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in poses])
    z = np.array([m.pose.position.z for m in poses])
    assert z[0] < Z_SET - 0.007, "the run did not start below the set-point"
    hold = (t >= 1.5) & (t <= 2.5)
    assert hold.sum() > 100, f"only {hold.sum()} tip poses in [1.5, 2.5] s"
    worst = np.max(np.abs(z[hold] - Z_SET))
    print(f"acceptance 1: max |z - z_des| over t in [1.5, 2.5] s = {worst * 1e3:.4f} mm")
    assert worst <= 0.2e-3


def test_every_topic_has_the_contract_type_and_qos(graph):
    probe, _ = graph
    node = probe.node
    expected_publishers = {"tip_pose", "tip_twist", "tip_wrench", "backbone", "clock", "diagnostics", "disturbance",
                           "pressure_cmd", "setpoint", "controller_state"}
    seen = set()
    for key, t in contract.topics().items():
        infos = [i for i in node.get_publishers_info_by_topic(t.name) if i.node_name != "probe"]
        infos += [i for i in node.get_subscriptions_info_by_topic(t.name) if i.node_name != "probe"]
        for info in infos:
            where = f"{t.name} ({info.node_name}, {info.endpoint_type.name})"
            assert info.topic_type == t.type, where
            assert info.qos_profile.reliability == _REL[t.qos.reliability], where
            assert info.qos_profile.durability == _DUR[t.qos.durability], where
            if info.qos_profile.history != HistoryPolicy.UNKNOWN:  # DDS discovery may not carry history/depth
                assert info.qos_profile.history == HistoryPolicy.KEEP_LAST and info.qos_profile.depth == t.qos.depth
        if any(i.endpoint_type.name == "PUBLISHER" for i in infos):
            seen.add(key)
    assert expected_publishers <= seen, f"no publisher found for {expected_publishers - seen}"
    # the one contract topic this graph only subscribes to (the bridge publishes it)
    assert any(i.node_name == "controller" for i in node.get_subscriptions_info_by_topic(
        contract.topic("pressure_measured").name))


def test_nothing_non_finite_is_ever_published(graph):
    probe, _ = graph
    for key in ("tip_pose", "tip_twist", "tip_wrench", "backbone", "pressure_cmd", "setpoint", "controller_state",
                "disturbance"):
        msgs = probe.get(key)
        assert msgs, f"nothing received on {key}"
        assert all(all_finite(m) for m in msgs), key
    backbone = probe.get("backbone")[-1]
    assert len(backbone.poses) == 21  # N + 1 with N = 20


def _set(client: AsyncParameterClient, probe: Probe, name: str, value: float):
    future = client.set_parameters([Parameter(name, value=value)])
    probe.wait(future.done, 20.0, f"set {name}")
    return future.result().results[0]


def _get(client: AsyncParameterClient, probe: Probe, name: str) -> float:
    future = client.get_parameters([name])
    probe.wait(future.done, 20.0, f"get {name}")
    return future.result().values[0].double_value


def test_gain_out_of_range_is_refused_and_a_good_one_applies(graph):
    probe, _ = graph
    client = AsyncParameterClient(probe.node, "controller")
    assert client.wait_for_services(20.0)
    desc = client.describe_parameters(["controller.k1"])
    probe.wait(desc.done, 20.0, "describe")
    d = desc.result().descriptors[0]
    assert d.floating_point_range and d.floating_point_range[0].from_value == 0.0
    assert "reaching law" in d.description
    bad = _set(client, probe, "controller.k1", -5.0)
    assert not bad.successful and "k1" in bad.reason
    assert _get(client, probe, "controller.k1") == 500.0
    bad = _set(client, probe, "controller.p_min", 150000.0)  # above p_max: the cross check refuses it
    assert not bad.successful and "p_max" in bad.reason
    good = _set(client, probe, "controller.k1", 400)  # an integer for a float parameter is taken as 400.0
    assert good.successful, good.reason
    assert _get(client, probe, "controller.k1") == 400.0
    n = len(probe.get("pressure_cmd"))
    probe.wait(lambda: len(probe.get("pressure_cmd")) > n + 100, 20.0, "commands after the change")


SHORT = """
duration: 1.2
controller: {}
trajectory: {type: setpoints, start: home, t0: 0.1, blend: 0.3, points: [{z: 0.18, hold: 5.0}]}
disturbance:
  - {t: 0.7, duration: 0.2, force: [0.0, 0.0, 2.0], moment: [0.0, -0.1, 0.0], frame: body}
"""


def test_lockstep_over_dds_equals_the_one_process_run(tmp_path, ros_domain):
    scenario = write_scenario(tmp_path / "short.yaml", SHORT)
    bag = tmp_path / "lockstep.mcap"
    # Lockstep has no timing dependence: a step waits for its own command however loaded the machine is
    # (a generous lockstep_timeout, so no step ever goes ahead without it), and the simulator starts only once
    # the recorder is subscribed and matched on its topics (bringup's wait_for_subscriber).
    result = run_graph(scenario, record=bag, mode="lockstep", echo=None, env=ros_domain,
                       sets=["simulator.lockstep_timeout=300.0"])
    assert result.status == 0, result.reason + "\n" + "\n".join(
        f"{n}: {line}" for n, p in result.processes.items() for line in p.tail(10))
    ref = run_scenario(load_scenario(scenario))
    ref_xyz = np.column_stack([ref.column("tip_x"), ref.column("tip_y"), ref.column("tip_z")])
    graph_xyz = {}
    missed = []
    with AnyReader([Path(bag)]) as reader:
        topics = {contract.topic("tip_pose").name, contract.topic("diagnostics").name}
        conns = [c for c in reader.connections if c.topic in topics]
        for c, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, c.msgtype)
            if c.topic == contract.topic("diagnostics").name:
                missed += [int(kv.value) for s in m.status if s.name == "softarm/simulator"
                           for kv in s.values if kv.key == "missed_commands"]
                continue
            k = round((m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec) / 1e6)
            graph_xyz[k] = (m.pose.position.x, m.pose.position.y, m.pose.position.z)
    assert missed and missed[-1] == 0, f"lockstep steps went ahead without their command: {missed[-1:]}"
    steps = sorted(graph_xyz)
    # The recorder (reliable, keep_last 10) may lose a message when the machine stalls it; the comparison is
    # over the steps it has, which must be nearly all of them, the last one included.
    assert len(steps) >= 0.95 * len(ref_xyz) and steps[-1] == len(ref_xyz) - 1, "steps missing from the recording"
    ours = np.array([graph_xyz[k] for k in steps])
    ref_xyz = ref_xyz[steps]
    err = np.max(np.abs(ours - ref_xyz))
    print(f"acceptance 2: {len(ours)} steps, max |r_graph - r_one_process| = {err:.3e} m "
          f"(bit-identical: {np.array_equal(ours, ref_xyz)}), wall {result.wall_time:.1f} s")
    assert err <= 1e-9
    assert ref_xyz[-1, 2] > 0.179  # the run did something: the tip moved to the set-point


def test_stamps_are_sim_time_on_the_step_grid(graph):
    probe, _ = graph
    stamps = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in probe.get("tip_pose")[-200:]]
    assert stamps and all(s % 1_000_000 == 0 for s in stamps)  # k * 1 ms exactly
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
