"""rclpy beyond its public API (``softarm_ros.nodes.rclpy_private``): each call the package makes there still works
the way the package uses it. A failure names the call; docs/benchmarks.md ("rclpy beyond its public API") says
what each one is for, so whoever upgrades rclpy knows what to replace."""

from __future__ import annotations

import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from softarm_ros.messages.packers import pack_labelled, unpack_float64_data
from softarm_ros.nodes import common, parameters, rclpy_private


@pytest.fixture
def context(ros_domain):
    """An rclpy context of the test's own, on a fresh loopback domain."""
    ctx = rclpy.Context()
    rclpy.init(args=["test_rclpy_private"], context=ctx, domain_id=int(ros_domain["ROS_DOMAIN_ID"]))
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def _matched(pub, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert pub.get_subscription_count() >= 1, "the test's publisher never matched its subscription"


def _taken(sub, n: int, timeout: float = 10.0) -> list:
    deadline, got = time.monotonic() + timeout, []
    while len(got) < n and time.monotonic() < deadline:
        with sub.handle:
            one = sub.handle.take_message(sub.msg_type, True)
        if one is None:
            time.sleep(0.01)
        else:
            got.append(one)
    return got


def test_subscription_handle_take_message_takes_raw_bytes_and_info(context):
    call = "rclpy Subscription.handle.take_message(msg_type, raw=True) (rclpy_private.take_waiting)"
    pub_node, sub_node = Node("private_pub", context=context), Node("private_sub", context=context)
    pub = common.create_publisher(pub_node, "pressure_cmd")
    sub = common.create_subscription(sub_node, "pressure_cmd", lambda _d: None, raw=True)
    assert hasattr(sub, "handle") and hasattr(sub.handle, "take_message"), f"{call}: gone"
    assert hasattr(sub.handle, "__enter__") and hasattr(sub.msg_type, "__name__"), f"{call}: handle or msg_type changed"
    with sub.handle:
        assert sub.handle.take_message(sub.msg_type, True) is None, f"{call}: nothing waits, but it returned something"
    _matched(pub)
    sent = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
    for values in sent:
        pub.publish(pack_labelled(["chamber"], values, 3, 3))
    got = _taken(sub, len(sent))
    assert len(got) == len(sent), f"{call}: took {len(got)} of {len(sent)} messages"
    for (data, info), values in zip(got, sent, strict=True):
        assert isinstance(data, bytes), f"{call}: the message is {type(data).__name__}, not CDR bytes"
        assert list(unpack_float64_data(data)) == values, f"{call}: not the bytes published"
        assert isinstance(info, dict), f"{call}: the message info is {type(info).__name__}, not a dict"
        # the recorder reads these (timestamps into the bag, sequence numbers for the gaps it reports)
        for key in ("source_timestamp", "received_timestamp", "publication_sequence_number", "publisher_gid"):
            assert key in info, f"{call}: the message info has no {key!r} ({sorted(info)})"
    assert rclpy_private.take_waiting(sub) == [], f"{call}: a message left over"
    pub_node.destroy_node()
    sub_node.destroy_node()


def test_node_parameter_overrides_holds_the_command_line_values(context):
    call = "rclpy Node._parameter_overrides (rclpy_private.parameter_overrides)"
    args = ["--ros-args", "-p", "controller.k1:=500", "-p", "controller.c1:=2.5"]
    node = Node("private_params", context=context, cli_args=args)
    try:
        assert hasattr(node, "_parameter_overrides"), f"{call}: gone"
        got = rclpy_private.parameter_overrides(node)
        assert set(got) >= {"controller.k1", "controller.c1"}, f"{call}: {sorted(got)}"
        assert all(isinstance(p, Parameter) for p in got.values()), f"{call}: not rclpy Parameters"
        assert got["controller.k1"].value == 500 and isinstance(got["controller.k1"].value, int), call
        assert got["controller.c1"].value == 2.5, call
        # what the call is for: rclpy refuses the integer for the float parameter, the package's declaration takes it
        with pytest.raises(Exception, match="INTEGER"):
            node.declare_parameter("controller.k1", 1.0)
        p = parameters.Parameters(node, ["controller.k2"])
        assert isinstance(p.values["controller.k2"], float)
    finally:
        node.destroy_node()
    fresh = Node("private_params_declared", context=context, cli_args=args)
    try:
        p = parameters.Parameters(fresh, ["controller.k1", "controller.c1"])
        assert p.values["controller.k1"] == 500.0 and isinstance(p.values["controller.k1"], float), call
        assert fresh.get_parameter("controller.k1").value == 500.0, call
    finally:
        fresh.destroy_node()


def test_parameter_overrides_says_so_when_rclpy_drops_the_attribute():
    with pytest.raises(RuntimeError, match="_parameter_overrides"):
        rclpy_private.parameter_overrides(object())  # type: ignore[arg-type]


def test_spin_once_on_a_shut_down_context_raises_rclerror(ros_domain):
    call = "rclpy._rclpy_pybind11.RCLError from spin_once on a shut-down context (common.run)"
    ctx = rclpy.Context()
    rclpy.init(args=["test_rclerror"], context=ctx, domain_id=int(ros_domain["ROS_DOMAIN_ID"]))
    node = Node("private_rclerror", context=ctx)
    node.create_timer(0.01, lambda: None)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.spin_once(timeout_sec=0.05)
    ctx.shutdown()
    try:
        executor.spin_once(timeout_sec=0.05)
    except rclpy_private.RCLError:
        pass
    except Exception as exc:  # noqa: BLE001 - the point: which exception it is
        pytest.fail(f"{call}: it raised {type(exc).__module__}.{type(exc).__name__} instead ({exc})")
    else:
        pytest.fail(f"{call}: it raised nothing")


def test_events_executor_dispatches_timers_and_raw_subscriptions(context):
    call = "rclpy.experimental.EventsExecutor (rclpy_private.events_executor)"
    try:
        executor = rclpy_private.events_executor(context)
    except ImportError as exc:
        pytest.fail(f"{call}: cannot be imported ({exc})")
    for method in ("add_node", "spin_once", "shutdown"):
        assert callable(getattr(executor, method, None)), f"{call}: no {method}()"
    node = Node("private_events", context=context)
    fired, got = [], []
    node.create_timer(0.01, lambda: fired.append(1))
    sub = common.create_subscription(node, "pressure_cmd", got.append, raw=True)
    pub = common.create_publisher(node, "pressure_cmd")
    executor.add_node(node)
    _matched(pub)
    pub.publish(pack_labelled(["chamber"], [1.0, 2.0, 3.0], 3, 3))
    deadline = time.monotonic() + 10.0
    while (not fired or not got) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    assert fired, f"{call}: a timer never fired"
    assert got and isinstance(got[0], bytes), f"{call}: a raw subscription's callback got {got[:1]}"
    assert list(unpack_float64_data(got[0])) == [1.0, 2.0, 3.0], call
    node.destroy_subscription(sub)
    executor.shutdown()
    node.destroy_node()
