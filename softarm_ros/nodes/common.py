"""What every softarm_ros node shares: contract QoS and endpoints, parameters from SPECS, clean shutdown.

- :func:`qos_profile` turns a contract :class:`~softarm_ros.contract.QosSpec` (or a bag profile) into an rclpy
  ``QoSProfile``.
- :func:`create_publisher` / :func:`create_subscription` open an endpoint by contract key (``tip_pose``...):
  name, type and QoS come from ``msg_defs/topics.yaml``; ``--ros-args -r`` remapping works as usual
  because the contract name is handed to rclpy like any topic name.
- :class:`Parameters` declares a node's parameters from :data:`softarm_ros.config.SPECS` with
  descriptors (type, range, unit), refuses bad values at run time with the config error as the reason
  (the old value stays), and tells the node about accepted changes.
- :func:`run` is ``main()``: init, spin, shut down cleanly on SIGINT/SIGTERM (exit 0), log the ROS way.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

import rclpy
import rclpy.executors
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from .. import config, contract
from ..config import SPECS, Spec, validate_value
from ..errors import SoftarmError
from ..messages.qos import QosProfile
from ..realtime import process_threads, set_realtime_priority

__all__ = [
    "Parameters",
    "SubscriberGate",
    "create_publisher",
    "create_subscription",
    "descriptor_for",
    "message_class",
    "node_defaults",
    "qos_profile",
    "run",
    "stamp_to_seconds",
    "step_time",
    "seconds_to_stamp",
    "stop_on_signals",
]

_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


def qos_profile(spec: contract.QosSpec | QosProfile) -> QoSProfile:
    """Return the rclpy QoS profile of a contract QoS spec or of a bag profile (``bag.qos.QosProfile``).

    The one conversion to rclpy: history keep_all or keep_last (anything else), depth at least 1, reliability
    reliable or best_effort (anything else), durability transient_local or volatile (anything else).
    """
    p = spec if isinstance(spec, QosProfile) else QosProfile.from_spec(spec)
    return QoSProfile(
        reliability=_RELIABILITY.get(p.reliability, ReliabilityPolicy.BEST_EFFORT),
        history=_HISTORY.get(p.history, HistoryPolicy.KEEP_LAST),
        depth=max(1, p.depth),
        durability=_DURABILITY.get(p.durability, DurabilityPolicy.VOLATILE),
    )


def message_class(type_name: str) -> type:
    """Return the message class of ``pkg/msg/Name`` (e.g. ``geometry_msgs/msg/PoseStamped``)."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def create_publisher(node: Node, key: str) -> Any:
    """Create the publisher of contract topic ``key`` with the contract's name, type and QoS."""
    t = contract.topic(key)
    return node.create_publisher(message_class(t.type), t.name, qos_profile(t.qos))


def create_subscription(node: Node, key: str, callback: Callable[[Any], None], raw: bool = False) -> Any:
    """Create a subscription to contract topic ``key`` (``raw=True`` hands the callback CDR bytes)."""
    t = contract.topic(key)
    return node.create_subscription(message_class(t.type), t.name, callback, qos_profile(t.qos), raw=raw)


def take_waiting(sub: Any, limit: int = 100_000, info: bool = False) -> list[Any]:
    """Take every message waiting on raw subscription ``sub`` (up to ``limit``), oldest first, as CDR bytes
    (``info=True``: ``(bytes, message info dict)`` pairs).

    The one place that uses rclpy's private take path (``sub.handle.take_message``, what its executors call):
    rclpy has no public call that takes a message outside a callback, and taking in bulk costs about 45 us of CPU a
    message against 70 us through an executor dispatch (docs/graph.md, "Realtime pacing");
    ``test_nodes.py::test_take_waiting_takes_every_waiting_message_in_order`` fails if rclpy changes it. Inside a
    subscription's own callback this takes a backlog at once (the executor's later events find nothing to take).
    """
    out = []
    for _ in range(limit):
        with sub.handle:
            got = sub.handle.take_message(sub.msg_type, True)
        if got is None:
            break
        out.append(got if info else got[0])  # (message, info)
    return out


def taps_node_name(name: str) -> str:
    """The name of node ``name``'s taps node: hidden (a leading underscore: ``ros2 node list`` does not show it)."""
    return f"_{name}_taps"


def owner(node_name: str) -> str:
    """The node an endpoint belongs to: ``name`` for the taps node ``_name_taps`` (see :class:`Taps`), else itself."""
    if node_name.startswith("_") and node_name.endswith("_taps"):
        return node_name[1 : -len("_taps")]
    return node_name


class Taps:
    """Subscriptions to contract topics that no executor dispatches: the node takes what has arrived when it needs it.

    rclpy's executors dispatch each message as its own event; on a 2-core machine that dispatch costs several
    times the message's delivery (docs/graph.md, "Realtime pacing"), and a 1 kHz loop has a dozen messages a
    period. Inputs read at a moment the node chooses (the newest set-point when markers are drawn, the
    controller state when a command arrives) are taken in bulk here instead. The subscriptions belong to a
    second node, hidden and named after this one (``_NAME_taps``; never spun; no parameter services, no rosout):
    :func:`owner` gives them to this node (``SubscriberGate``, ``simulator.wait_for_subscriber``).
    """

    def __init__(self, node: Node) -> None:
        self._node = Node(
            taps_node_name(node.get_name()),
            namespace=node.get_namespace(),
            context=node.context,
            start_parameter_services=False,
            enable_rosout=False,
        )
        self._subs: dict[str, Any] = {}

    def add(self, key: str) -> Any:
        """Subscribe (raw) to contract topic ``key``; return the subscription."""
        sub = create_subscription(self._node, key, lambda _data: None, raw=True)  # taken, never called back
        self._subs[key] = sub
        return sub

    def take(self, key: str) -> list[bytes]:
        """Return every message waiting on ``key``, oldest first (CDR bytes)."""
        return take_waiting(self._subs[key])

    def newest(self, key: str) -> bytes | None:
        """Return the newest message waiting on ``key`` (the older ones are dropped), None if none."""
        got = self.take(key)
        return got[-1] if got else None

    @property
    def subscriptions(self) -> list[Any]:
        """The subscriptions (for a listing of the node's endpoints)."""
        return list(self._subs.values())

    def destroy(self) -> None:
        """Destroy the subscriptions' node."""
        self._node.destroy_node()


def stamp_to_seconds(stamp: Any) -> float:
    """Return a ``builtin_interfaces/Time`` as seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def seconds_to_stamp(t: float, stamp: Any) -> Any:
    """Write ``t`` seconds into ``stamp`` (a ``builtin_interfaces/Time``) at nanosecond resolution; return it."""
    ns = int(round(t * 1e9))
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)
    return stamp


def step_time(ns: int, dt: float) -> float:
    """Return the sim time of a stamp as k * dt when it is on the step grid (bit-equal to the runner's t_k)."""
    k = round(ns / (dt * 1e9))
    return k * dt if abs(ns - k * dt * 1e9) < 1000.0 else ns * 1e-9


class SubscriberGate:
    """Whether node ``name`` (e.g. the recorder) is subscribed to ``publishers``' topics, all matched.

    ``name`` may list several nodes, comma-separated. ``ready()`` is False until, for each of them, the graph shows
    a subscription of it on one of the topics and every publisher on a topic it takes is matched with every
    subscription the graph knows of there; then True once ``settle`` seconds more have passed (its other
    subscriptions match about as fast), and from then on. With ``name`` empty it is always True. A node that gates
    its first publications on it loses nothing to the recorder's late discovery (``softarm bringup --record``).
    """

    def __init__(self, node: Node, name: str, publishers: Iterable[Any], settle: float = 0.0) -> None:
        self._node = node
        self._names = [n.strip() for n in name.split(",") if n.strip()]
        self._pubs = list(publishers)
        self._settle = float(settle)
        self._since: float | None = None  # monotonic time the subscribers were all in and matched
        self._ready = not self._names

    def ready(self) -> bool:
        """Return whether the awaited subscribers are in and matched (checked until they are, then cached)."""
        if self._ready:
            return True
        if self._since is None:
            log = self._node.get_logger()
            infos = {pub.topic_name: self._node.get_subscriptions_info_by_topic(pub.topic_name) for pub in self._pubs}
            for name in self._names:
                taken = [pub for pub in self._pubs if any(owner(i.node_name) == name for i in infos[pub.topic_name])]
                if not taken:
                    log.info(f"waiting for {name} to subscribe", throttle_duration_sec=2.0)
                    return False
                for pub in taken:
                    if pub.get_subscription_count() < len(infos[pub.topic_name]):
                        log.info(
                            f"waiting for {name} to match on {pub.topic_name} ({pub.get_subscription_count()} "
                            f"of {len(infos[pub.topic_name])} matched)",
                            throttle_duration_sec=2.0,
                        )
                        return False
            self._since = time.monotonic()
        self._ready = time.monotonic() - self._since >= self._settle
        return self._ready


# --- parameters ---------------------------------------------------------------------------------

DEFAULT_FILES = ("controller.yaml", "nodes.yaml")  # over arm.yaml


def node_defaults() -> dict[str, Any]:
    """Return the validated defaults of every parameter a node may declare (arm, controller, nodes)."""
    values = config.defaults()
    for name in DEFAULT_FILES:
        path = config.config_path(name)
        if path.is_file():
            values = config.validate(config.load_parameters(path), base=values, where=str(path))
    return values


_TYPES = {
    "float": Parameter.Type.DOUBLE,
    "int": Parameter.Type.INTEGER,
    "bool": Parameter.Type.BOOL,
    "str": Parameter.Type.STRING,
    "vec": Parameter.Type.DOUBLE_ARRAY,
}


def descriptor_for(key: str, spec: Spec) -> ParameterDescriptor:
    """Return the ROS parameter descriptor of a SPECS entry (type, range, description with unit)."""
    unit = f" [{spec.unit}]" if spec.unit else ""
    text = f"{spec.doc}{unit}; must be {spec.describe_range()}"
    d = ParameterDescriptor(name=key, type=_TYPES[spec.kind].value, description=text)
    if spec.kind == "str" and spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    elif spec.kind in ("float", "vec") and (spec.lo is not None or spec.hi is not None):
        lo = -math.inf if spec.lo is None else float(spec.lo)
        hi = math.inf if spec.hi is None else float(spec.hi)
        if spec.kind == "float":
            # rclpy checks closed ranges; open ends are refused by the validation callback.
            d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
        else:
            d.additional_constraints = f"every element in [{lo:g}, {hi:g}]"
    elif spec.kind == "int" and spec.lo is not None and spec.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=1)]
    if spec.lo_open or spec.hi_open:
        d.additional_constraints = (d.additional_constraints + "; " if d.additional_constraints else "") + (
            "range " + spec.describe_range().split(" in ")[-1]
        )
    return d


def _to_ros(spec: Spec, value: Any) -> Any:
    if spec.kind == "float":
        return float(value)
    if spec.kind == "vec":
        return [float(v) for v in value]
    return value


def _from_ros(spec: Spec, value: Any) -> Any:
    if spec.kind == "vec":
        return [float(v) for v in value]
    return value


class Parameters:
    """A node's parameters, declared from SPECS and validated on every change.

    ``keys`` are SPECS names (``controller.k1``); ``values`` the validated defaults to declare (for
    instance from :func:`softarm_ros.config.defaults` plus the node's own table). Overrides from
    ``--ros-args -p`` / ``--params-file`` win, and are validated too: a bad one stops the node with a
    :class:`ConfigError`. At run time a bad value is refused with the reason; ``check`` (optional)
    sees the would-be complete set and may raise ConfigError for cross-parameter rules; ``on_change``
    gets the accepted ``{key: value}`` changes.
    """

    def __init__(
        self,
        node: Node,
        keys: Iterable[str],
        values: Mapping[str, Any],
        check: Callable[[dict[str, Any]], None] | None = None,
        on_change: Callable[[dict[str, Any]], None] | None = None,
        read_only: Iterable[str] = (),
    ) -> None:
        self._node = node
        self._check = check
        self._on_change = on_change
        self.values: dict[str, Any] = {}
        frozen = set(read_only)
        keys = list(keys)
        overrides = getattr(node, "_parameter_overrides", {})
        for key in keys:
            spec = SPECS[key]
            value = values[key]
            if key in overrides:  # an int given for a float parameter (-p k1:=500) is still a float
                value = self._coerce(spec, overrides[key].value)
            value = validate_value(key, value, where=f"node {node.get_name()}")
            desc = descriptor_for(key, spec)
            desc.read_only = key in frozen
            node.declare_parameter(key, _to_ros(spec, value), desc, ignore_override=True)
            self.values[key] = value
        if check is not None:
            check(dict(self.values))
        node.add_pre_set_parameters_callback(self._pre_set)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._post_set)

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    @staticmethod
    def _coerce(spec: Spec, value: Any) -> Any:
        if spec.kind == "float" and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        if spec.kind == "vec" and (isinstance(value, (list, tuple)) or hasattr(value, "tolist")):
            return [float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v for v in list(value)]
        return value

    def _pre_set(self, params: list[Parameter]) -> list[Parameter]:
        """Turn an integer given for a float parameter into a float before rclpy checks the type."""
        out = []
        for p in params:
            spec = SPECS.get(p.name) if p.name in self.values else None
            if spec is not None and spec.kind == "float" and p.type_ == Parameter.Type.INTEGER:
                p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
            elif spec is not None and spec.kind == "vec" and p.type_ == Parameter.Type.INTEGER_ARRAY:
                p = Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in p.value])
            out.append(p)
        return out

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        ours = {p.name: p for p in params if p.name in self.values}
        if not ours:
            return SetParametersResult(successful=True)
        proposed = dict(self.values)
        try:
            for name, p in ours.items():
                proposed[name] = validate_value(name, _from_ros(SPECS[name], p.value))
            if self._check is not None:
                self._check(proposed)
        except SoftarmError as exc:
            self._node.get_logger().warning(f"parameter change refused: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _post_set(self, params: list[Parameter]) -> None:
        changes = {
            p.name: validate_value(p.name, _from_ros(SPECS[p.name], p.value)) for p in params if p.name in self.values
        }
        changes = {k: v for k, v in changes.items() if v != self.values.get(k)}
        if not changes:
            return
        self.values.update(changes)
        self._node.get_logger().info("parameters changed: " + ", ".join(f"{k}={v}" for k, v in changes.items()))
        if self._on_change is not None:
            self._on_change(dict(changes))


def raise_priority(node: Node, priority: int) -> bool:
    """Put every thread of this process (the DDS threads too) at ``SCHED_FIFO`` ``priority`` (1-99); 0 does nothing.

    Threads started later inherit it. Return whether it was granted; a refusal (no CAP_SYS_NICE nor RLIMIT_RTPRIO)
    is logged and the node runs with normal scheduling. On a shared 2-core machine the 1 kHz loop at normal
    scheduling loses about a third of its periods to wake-up delays (README "Speed"); a thread that mostly sleeps
    is harmless at real-time priority. The scheduling itself is :func:`softarm_ros.bag.timing.set_realtime_priority`.
    """
    if priority <= 0:
        return False
    tids = process_threads()
    refused = set_realtime_priority(priority, tids)
    if refused:
        node.get_logger().warning(f"priority {priority}: SCHED_FIFO refused ({refused}); normal scheduling")
        return False
    node.get_logger().info(f"SCHED_FIFO priority {priority} ({len(tids)} threads)")
    return True


# --- main ---------------------------------------------------------------------------------------


def _executor(kind: str = "single") -> Any:
    """Return the executor: ``"events"`` is rclpy's EventsExecutor (C++; about a third of the
    SingleThreadedExecutor's cost per callback), ``"single"`` the SingleThreadedExecutor. The environment
    variable ``SOFTARM_EXECUTOR`` (``events`` | ``single``) overrides the node's choice. The EventsExecutor
    crashes (rclpy 9.1: ``SystemError: null argument to internal routine``) on subscriptions whose callback
    takes message info, so only nodes without such callbacks choose it."""
    kind = os.environ.get("SOFTARM_EXECUTOR") or kind
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    return rclpy.executors.SingleThreadedExecutor()


def run(factory: Callable[[], Node], args: list[str] | None = None, executor: str = "single") -> int:
    """Init rclpy, build the node, spin until SIGINT/SIGTERM or shutdown; return the exit status.

    A :class:`SoftarmError` while building or running the node (a bad parameter, say) is logged as one
    line and gives status 2. A node may define ``close()``; it is called once before the node is
    destroyed (final diagnostics, files). ``executor``: see :func:`_executor`.

    SIGINT and SIGTERM (in the main thread) stop the spinning instead of shutting rclpy down at once, as
    rclpy's own handlers do: ``close()`` then still logs with a valid context (no "Failed to publish log
    message to rosout: publisher's context is invalid"), and the context is shut down after the node.
    """
    argv = sys.argv if args is None else args
    status = 0
    node: Node | None = None
    stopping = threading.Event()
    try:
        with stop_on_signals(stopping) as options, rclpy.init(args=argv, signal_handler_options=options):
            try:
                node = factory()
                spinner = _executor(executor)
                spinner.add_node(node)
                # A node ends its own run by setting ``done`` (the simulator at its duration).
                while node.context.ok() and not stopping.is_set() and not getattr(node, "done", False):
                    try:
                        spinner.spin_once(timeout_sec=0.2)
                    except RCLError:
                        if node.context.ok():
                            raise
                        break  # the context was shut down while the executor built its wait set
            except SoftarmError as exc:
                name = node.get_name() if node is not None else "softarm"
                rclpy.logging.get_logger(name).error(str(exc))
                status = 2
            finally:
                if node is not None:
                    close = getattr(node, "close", None)
                    if callable(close):
                        try:
                            close()
                        except Exception as exc:  # noqa: BLE001 - shutting down; report, do not mask
                            print(f"{node.get_name()}: error while closing: {exc}", file=sys.stderr)
                    node.destroy_node()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return status


@contextlib.contextmanager
def stop_on_signals(event: threading.Event) -> Iterator[Any]:
    """While open, SIGINT and SIGTERM set ``event`` instead of shutting rclpy down; yield ``rclpy.init``'s option.

    The node then finishes with a valid context (its last log lines reach /rosout, its publishers still work)
    and shuts rclpy down itself. Outside the main thread (where no handler can be set) rclpy's own handlers
    stay (the option is None).
    """
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            handlers[sig] = signal.signal(sig, lambda signum, frame: event.set())
    try:
        yield SignalHandlerOptions.NO if handlers else None
    finally:
        for sig, previous in handlers.items():
            signal.signal(sig, previous)
