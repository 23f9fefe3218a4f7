"""ROS 2 itself works here: rclpy imports, a node publishes and a second node receives over DDS.

No ``importorskip``: a broken ROS install (missing rmw, bad wheels) must fail this test loudly.
"""

from __future__ import annotations

import os
import time

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor

from softarm_ros import contract
from softarm_ros.nodes.common import create_publisher, create_subscription, qos_profile
from softarm_ros.rosenv import local_ros_env


def test_discovery_is_loopback_only():
    # This process (set up by conftest through local_ros_env) and any environment handed to a child:
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    env = {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
        "ROS_STATIC_PEERS": "192.0.2.1",
        "ROS_DOMAIN_ID": "0",
        "SOFTARM_DOMAIN_LOCKED": "1",
    }
    local_ros_env(env, new_domain=True)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and "ROS_STATIC_PEERS" not in env
    # domains are held by lock files: a second allocation in the same run gets another id
    other = local_ros_env({}, new_domain=True)["ROS_DOMAIN_ID"]
    assert env["ROS_DOMAIN_ID"] != other and env["ROS_DOMAIN_ID"] != os.environ["ROS_DOMAIN_ID"]
    assert all(1 <= int(d) <= 232 for d in (env["ROS_DOMAIN_ID"], other))


def test_rclpy_publishes_and_receives_a_pose():
    received: list[PoseStamped] = []
    with rclpy.init(args=[]) as _ctx:
        pub_node = rclpy.create_node("smoke_pub")
        sub_node = rclpy.create_node("smoke_sub")
        pub = create_publisher(pub_node, "tip_pose")
        create_subscription(sub_node, "tip_pose", received.append)
        ex = SingleThreadedExecutor()
        ex.add_node(pub_node)
        ex.add_node(sub_node)
        msg = PoseStamped()
        msg.header.frame_id = contract.frames()["base"]
        msg.pose.position.z = 0.171
        deadline = time.monotonic() + 20.0
        while not received and time.monotonic() < deadline:
            pub.publish(msg)
            ex.spin_once(timeout_sec=0.05)
        assert pub.topic_name == contract.topic("tip_pose").name
        ex.shutdown()
        pub_node.destroy_node()
        sub_node.destroy_node()
    assert received, "no message came back over DDS within 20 s"
    assert received[0].pose.position.z == 0.171
    assert received[0].header.frame_id == "softarm_base"


def test_contract_qos_maps_to_rclpy_policies():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    clock = qos_profile(contract.topic("clock").qos)
    assert clock.reliability == ReliabilityPolicy.BEST_EFFORT
    assert clock.history == HistoryPolicy.KEEP_LAST and clock.depth == 1
    cmd = qos_profile(contract.topic("pressure_cmd").qos)
    assert cmd.reliability == ReliabilityPolicy.RELIABLE and cmd.durability == DurabilityPolicy.VOLATILE
