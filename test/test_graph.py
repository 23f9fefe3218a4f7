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
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosgraph_helpers import NodeProc, Probe, all_finite, write_scenario

from softarm_ros import contract
from softarm_ros.graph import run_graph
from softarm_ros.nodes.common import owner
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
_HIST = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}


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
        NodeProc(
            "simulator",
            env,
            tmp,
            [
                "-p",
                f"simulator.scenario:={scenario}",
                "-p",
                "simulator.backbone_every:=5",
                "-p",
                f"simulator.mode:={MODE}",
                "-p",
                "simulator.wait_for_subscriber:=probe",
            ],
        ),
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


def _endpoints_of_node_classes(sim_time: dict[str, bool]) -> list[tuple[tuple[str, str, str], str, QoSProfile]]:
    """The contract endpoints of the simulator, controller and trajectory node classes, built in this process.

    Fast DDS's graph API reports history UNKNOWN and depth 0 for every endpoint (remote or not): history and
    depth are not in DDS discovery. The one place they are observable is the endpoint object in the node's own
    process, so the node classes the processes run are built here (their own context, on a fresh domain of
    their own, never spun) and each publisher's / subscription's QoS profile is read. ``sim_time``: the nodes
    that run with ``use_sim_time`` in the graph (rclpy's time source then subscribes to /clock too).
    Returns ``[((node, topic, PUBLISHER|SUBSCRIPTION), type, profile)]``.
    """
    from softarm_ros.nodes.controller import ControllerNode
    from softarm_ros.nodes.simulator import SimulatorNode
    from softarm_ros.nodes.trajectory import TrajectoryNode

    env = local_ros_env(dict(os.environ), new_domain=True)
    names = {t.name for t in contract.topics().values()}
    out = []
    rclpy.init(args=["test_graph"], domain_id=int(env["ROS_DOMAIN_ID"]))  # the default context: the node classes use it
    try:
        for cls in (SimulatorNode, ControllerNode, TrajectoryNode):
            node = cls()
            try:
                if sim_time.get(node.get_name()):
                    node.set_parameters([Parameter("use_sim_time", value=True)])
                taps = getattr(node, "_taps", None)  # subscriptions taken in bulk (common.Taps) are the node's too
                subscriptions = [*node.subscriptions, *(taps.subscriptions if taps is not None else [])]
                for kind, endpoints in (("PUBLISHER", node.publishers), ("SUBSCRIPTION", subscriptions)):
                    for e in endpoints:
                        if e.topic_name in names:
                            t = e.msg_type
                            type_name = f"{t.__module__.split('.')[0]}/msg/{t.__name__}"
                            out.append(((node.get_name(), e.topic_name, kind), type_name, e.qos_profile))
            finally:
                if taps is not None:
                    taps.destroy()
                node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return out


def test_every_topic_has_the_contract_type_and_qos(graph):
    probe, _ = graph
    node = probe.node
    expected_publishers = {
        "tip_pose",
        "tip_twist",
        "tip_wrench",
        "backbone",
        "clock",
        "diagnostics",
        "disturbance",
        "pressure_cmd",
        "setpoint",
        "controller_state",
    }
    seen = set()
    by_name = {t.name: t for t in contract.topics().values()}
    graph_endpoints = set()
    n_type = n_reliability = n_durability = n_history_graph = 0
    # 1. the real node processes, through the graph API: type, reliability, durability
    for key, t in contract.topics().items():
        infos = [i for i in node.get_publishers_info_by_topic(t.name) if i.node_name != "probe"]
        infos += [i for i in node.get_subscriptions_info_by_topic(t.name) if i.node_name != "probe"]
        for info in infos:
            where = f"{t.name} ({info.node_name}, {info.endpoint_type.name})"
            graph_endpoints.add((owner(info.node_name), t.name, info.endpoint_type.name))  # taps are their node's
            assert info.topic_type == t.type, where
            n_type += 1
            assert info.qos_profile.reliability == _REL[t.qos.reliability], where
            n_reliability += 1
            assert info.qos_profile.durability == _DUR[t.qos.durability], where
            n_durability += 1
            if info.qos_profile.history != HistoryPolicy.UNKNOWN:  # not with Fast DDS: checked in step 2
                assert info.qos_profile.history == _HIST[t.qos.history] and info.qos_profile.depth == t.qos.depth
                n_history_graph += 1
        if any(i.endpoint_type.name == "PUBLISHER" for i in infos):
            seen.add(key)
    assert expected_publishers <= seen, f"no publisher found for {expected_publishers - seen}"
    # the one contract topic this graph only subscribes to (the bridge publishes it)
    assert any(
        owner(i.node_name) == "controller"
        for i in node.get_subscriptions_info_by_topic(contract.topic("pressure_measured").name)
    )
    # 2. history and depth (and the rest again) where they are observable: the node classes' own endpoints
    local = _endpoints_of_node_classes({"simulator": False, "controller": True, "trajectory": True})  # as in graph()
    keys = {k for k, _, _ in local}
    assert keys == graph_endpoints, (
        "the node classes built here do not open the endpoints the graph shows: "
        f"only here {keys - graph_endpoints}, only in the graph {graph_endpoints - keys}"
    )
    n_history = n_depth = 0
    for (name, topic, kind), type_name, q in local:
        t, where = by_name[topic], f"{topic} ({name}, {kind})"
        assert type_name == t.type, where
        assert (q.reliability, q.durability) == (_REL[t.qos.reliability], _DUR[t.qos.durability]), where
        assert q.history == _HIST[t.qos.history], (where, q.history)
        n_history += 1
        assert q.depth == t.qos.depth, (where, q.depth, t.qos.depth)
        n_depth += 1
    print(
        f"acceptance 3: {len(graph_endpoints)} endpoints of the node processes through the graph API (type "
        f"{n_type}, reliability {n_reliability}, durability {n_durability}, history/depth reported by the rmw "
        f"{n_history_graph}); history {n_history} and depth {n_depth} from the node classes' own endpoints"
    )
    assert min(n_type, n_reliability, n_durability, n_history, n_depth) > 0
    assert n_history == n_depth == len(local)  # every endpoint of the graph had its history/depth checked


def test_nothing_non_finite_is_ever_published(graph):
    probe, _ = graph
    for key in (
        "tip_pose",
        "tip_twist",
        "tip_wrench",
        "backbone",
        "pressure_cmd",
        "setpoint",
        "controller_state",
        "disturbance",
    ):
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
    result = run_graph(
        scenario, record=bag, mode="lockstep", echo=None, env=ros_domain, sets=["simulator.lockstep_timeout=300.0"]
    )
    assert result.status == 0, (
        result.reason + "\n" + "\n".join(f"{n}: {line}" for n, p in result.processes.items() for line in p.tail(10))
    )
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
                missed += [
                    int(kv.value)
                    for s in m.status
                    if s.name == "softarm/simulator"
                    for kv in s.values
                    if kv.key == "missed_commands"
                ]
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
    print(
        f"acceptance 2: {len(ours)} steps, max |r_graph - r_one_process| = {err:.3e} m "
        f"(bit-identical: {np.array_equal(ours, ref_xyz)}), wall {result.wall_time:.1f} s"
    )
    assert err <= 1e-9
    assert ref_xyz[-1, 2] > 0.179  # the run did something: the tip moved to the set-point


def test_stamps_are_sim_time_on_the_step_grid(graph):
    probe, _ = graph
    stamps = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in probe.get("tip_pose")[-200:]]
    assert stamps and all(s % 1_000_000 == 0 for s in stamps)  # k * 1 ms exactly
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
