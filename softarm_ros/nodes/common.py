"""What every softarm_ros node shares: contract endpoints, taps, the subscriber gate, priority, clean shutdown.

- :func:`qos_profile` turns a contract :class:`~softarm_ros.contract.QosSpec` (or a bag profile) into an rclpy
  ``QoSProfile``.
- :func:`create_publisher` / :func:`create_subscription` open an endpoint by contract key (``tip_pose``...):
  name, type and QoS come from ``msg_defs/topics.yaml``; ``--ros-args -r`` remapping works as usual
  because the contract name is handed to rclpy like any topic name.
- :class:`Taps` holds subscriptions no executor dispatches, taken when the node needs them; :class:`SubscriberGate`
  holds a node's first publications until an awaited subscriber is matched; :func:`raise_priority` asks for
  SCHED_FIFO.
- :func:`run` is ``main()``: init, spin, shut down cleanly on SIGINT/SIGTERM (exit 0), log the ROS way.

A node's parameters are :mod:`softarm_ros.nodes.parameters`; rclpy beyond its public API is
:mod:`softarm_ros.nodes.rclpy_private`.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import rclpy
import rclpy.executors
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from .. import contract
from ..errors import SoftarmError
from ..messages.packers import decode_topic
from ..messages.qos import QosProfile
from ..realtime import process_threads, set_realtime_priority
from .rclpy_private import RCLError, events_executor, take_waiting

__all__ = [
    "SubscriberGate",
    "Taps",
    "create_publisher",
    "create_subscription",
    "message_class",
    "owner",
    "qos_profile",
    "raise_priority",
    "run",
    "stop_on_signals",
    "taps_node_name",
]

_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


def qos_profile(spec: contract.QosSpec | QosProfile) -> QoSProfile:
    """Return the rclpy QoS profile of a contract QoS spec or of a bag profile (``messages.qos.QosProfile``).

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
    """Create the publisher of contract topic ``key`` with the contract's name, type and QoS.

    Parameters
    ----------
    node : rclpy.node.Node
        The node it belongs to.
    key : str
        A contract key of ``msg_defs/topics.yaml`` (``tip_pose``, ``pressure_cmd``...).

    Returns
    -------
    rclpy.publisher.Publisher
        It publishes messages of the contract's type, or their CDR bytes.
    """
    t = contract.topic(key)
    return node.create_publisher(message_class(t.type), t.name, qos_profile(t.qos))


def create_subscription(node: Node, key: str, callback: Callable[[Any], None], raw: bool = False) -> Any:
    """Create a subscription to contract topic ``key`` with the contract's name, type and QoS.

    Parameters
    ----------
    node : rclpy.node.Node
        The node it belongs to.
    key : str
        A contract key of ``msg_defs/topics.yaml``.
    callback : callable
        Called with each message (no message info: the EventsExecutor nodes cannot take it).
    raw : bool
        Hand the callback the message's CDR bytes instead of a message object.

    Returns
    -------
    rclpy.subscription.Subscription
    """
    t = contract.topic(key)
    return node.create_subscription(message_class(t.type), t.name, callback, qos_profile(t.qos), raw=raw)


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

    rclpy's executors wake the node for each message, as its own event (docs/graph.md, "Realtime pacing"), and a
    1 kHz loop has a dozen messages a period. Inputs read at a moment the node chooses (the newest set-point when
    markers are drawn, the controller state when a command arrives) are taken in bulk here instead, with no wake-up
    of their own (:func:`~.rclpy_private.take_waiting`). The subscriptions belong to a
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


def raise_priority(node: Node, priority: int) -> bool:
    """Put every thread of this process (the DDS threads too) at ``SCHED_FIFO`` ``priority`` (1-99); 0 does nothing.

    Threads started later inherit it. A refusal (no CAP_SYS_NICE nor RLIMIT_RTPRIO) is logged and the node runs with
    normal scheduling. Why: at normal scheduling a shared machine's wake-up delays cost the 1 kHz loop periods, and a
    thread that mostly sleeps is harmless at real-time priority (docs/graph.md, "Priorities").

    Parameters
    ----------
    node : rclpy.node.Node
        Logs the outcome.
    priority : int
        The SCHED_FIFO priority; 0 or less: leave the scheduling as it is.

    Returns
    -------
    bool
        Whether it was granted.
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
    """Return the executor: ``"events"`` is rclpy's EventsExecutor (:func:`~.rclpy_private.events_executor`: cheaper
    a callback, but only for nodes whose callbacks take no message info), ``"single"`` the SingleThreadedExecutor.
    The environment variable ``SOFTARM_EXECUTOR`` (``events`` | ``single``) overrides the node's choice."""
    kind = os.environ.get("SOFTARM_EXECUTOR") or kind
    if kind == "events":
        return events_executor()
    return rclpy.executors.SingleThreadedExecutor()


def run(factory: Callable[[], Node], args: list[str] | None = None, executor: str = "single") -> int:
    """Init rclpy, build the node, spin until SIGINT/SIGTERM, shutdown or the node's ``done``; return the exit status.

    A :class:`SoftarmError` while building or running the node (a bad parameter, say) is logged as one
    line and gives status 2. A node may define ``close()``; it is called once before the node is
    destroyed (final diagnostics, files).

    SIGINT and SIGTERM (in the main thread) stop the spinning instead of shutting rclpy down at once, as
    rclpy's own handlers do: ``close()`` then still logs with a valid context (no "Failed to publish log
    message to rosout: publisher's context is invalid"), and the context is shut down after the node.

    Parameters
    ----------
    factory : callable
        Builds the node (after ``rclpy.init``).
    args : list of str, optional
        The command line (default ``sys.argv``), ROS arguments included.
    executor : str
        ``"single"`` or ``"events"`` (see :func:`_executor`).

    Returns
    -------
    int
        0, or 2 after a :class:`SoftarmError`.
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


def learn_runs(sub: Any, run_id: str, ours: set[bytes], others: dict[bytes, str]) -> None:
    """Read which processes said which run id in their /diagnostics (value ``run_id``), by participant prefix (the
    first 12 bytes of a publisher's gid): those saying ``run_id`` into ``ours``, the others into ``others``. ``sub``
    is a taken (never dispatched) diagnostics subscription (docs/graph.md, "Run identity")."""
    for data, info in take_waiting(sub, info=True):
        try:
            statuses = decode_topic("diagnostics", data)["status"]
        except Exception:  # noqa: BLE001 - a malformed diagnostics message says nothing about a run
            continue
        for status in statuses:
            run = next((kv["value"] for kv in status.get("values", ()) if kv.get("key") == "run_id"), None)
            if run is None:
                continue
            prefix = bytes(info["publisher_gid"]["data"])[:12]
            if run == run_id:
                ours.add(prefix)
                others.pop(prefix, None)
            elif prefix not in ours:
                others[prefix] = str(run)
