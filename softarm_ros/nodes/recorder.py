"""The recorder node: writes the graph's traffic to a rosbag2-compatible MCAP file.

Command line (also what :func:`command` builds, e.g. for ``softarm bringup --record``)::

    ros2 run softarm_ros recorder [--all | --regex RE | TOPIC ...] -o FILE.mcap
        [--compression zstd|lz4|none] [--scenario SCENARIO.yaml] [--flush-interval S] [--priority P] [--ros-args ...]
    python -m softarm_ros.nodes.recorder ...   (the same)

Without topics it records every topic of the contract (``msg_defs/topics.yaml``); ``--all`` records
everything on the graph, ``--regex`` the topics whose name matches (both rediscovered every 0.5 s).
Subscriptions take serialized CDR (``raw=True``) with the reliability/durability every publisher
offers and a deep keep-last queue. They belong to a second, hidden node (``_softarm_recorder_taps``) that no
executor spins: the writer thread takes what has arrived on every subscription every few milliseconds
(:func:`~softarm_ros.nodes.rclpy_private.take_waiting`, in bulk) and writes the bytes unchanged (no
decode/encode) through :class:`softarm_ros.bag.BagWriter`, which flushes a chunk at least every
``--flush-interval`` (0.5 s).
Taking in bulk costs a fraction of an executor dispatch per message (docs/graph.md, "Realtime pacing"): the
recorder is a sink that may lag and catch up, and at 10 messages a millisecond the dispatches would take
the CPU the 1 kHz loop needs. The context goes into MCAP metadata: ``softarm`` (package
version, start time, scenario file text, command line) and ``parameters:<node>`` (every node's
parameters, asked over its parameter services when the node appears).
SIGINT/SIGTERM finish the file (summary, index); a write error (full disk...) stops the recorder
with the reason and exit status 2. It logs ``recording N topics to FILE`` once subscribed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import struct
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
import yaml
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.utilities import remove_ros_args

from .. import contract
from ..bag.writer import COMPRESSIONS, BagWriter, run_metadata
from ..errors import BagWriteError, MessageDefinitionError, SoftarmError
from ..messages.definitions import normalize_type, type_hash
from ..messages.qos import INFINITE_NS, QosProfile, adapt_request
from ..realtime import set_realtime_priority
from .common import message_class, qos_profile, taps_node_name
from .rclpy_private import take_waiting

__all__ = ["RecorderNode", "command", "main", "start"]

NODE_NAME = "softarm_recorder"
_HIDDEN = ("/_",)


def command(
    output: str | Path,
    topics: Sequence[str] = (),
    all_topics: bool = False,
    regex: str | None = None,
    scenario: str | Path | None = None,
    compression: str = "zstd",
    flush_interval: float = 0.5,
    ros_args: Sequence[str] = (),
    priority: int = 0,
    ready_file: str | Path | None = None,
) -> list[str]:
    """Return the argv that starts the recorder as its own process (``python -m softarm_ros.nodes.recorder``)."""
    argv = [
        sys.executable,
        "-m",
        "softarm_ros.nodes.recorder",
        "-o",
        str(output),
        "--compression",
        compression,
        "--flush-interval",
        str(flush_interval),
    ]
    if all_topics:
        argv.append("--all")
    if regex:
        argv += ["--regex", regex]
    if scenario:
        argv += ["--scenario", str(scenario)]
    argv += [str(t) for t in topics]
    if priority:
        argv += ["--priority", str(int(priority))]
    if ready_file:
        argv += ["--ready-file", str(ready_file)]
    if ros_args:
        argv += ["--ros-args", *ros_args]
    return argv


def start(output: str | Path, env: dict[str, str] | None = None, **kwargs: Any) -> subprocess.Popen:
    """Start the recorder as a child process (``env`` must come from ``local_ros_env``); stop it with SIGINT."""
    popen_keys = ("stdout", "stderr", "cwd")
    popen = {k: kwargs.pop(k) for k in popen_keys if k in kwargs}
    return subprocess.Popen(command(output, **kwargs), env=env, **popen)


def _plain(value: Any) -> Any:
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return [_plain(v) for v in value]
    return value


def _duration_ns(d: Any) -> int:
    try:
        ns = int(d.nanoseconds)
    except AttributeError:
        return INFINITE_NS
    return INFINITE_NS if ns <= 0 or ns >= INFINITE_NS else ns


def _from_rclpy(q: Any) -> QosProfile:
    def name(policy: Any, default: str) -> str:
        text = getattr(policy, "name", str(policy)).lower()
        return text if text else default

    return QosProfile(
        history=name(q.history, "keep_last"),
        depth=int(q.depth),
        reliability=name(q.reliability, "reliable"),
        durability=name(q.durability, "volatile"),
        deadline_ns=_duration_ns(q.deadline),
        lifespan_ns=_duration_ns(q.lifespan),
        liveliness=name(q.liveliness, "automatic"),
        liveliness_lease_duration_ns=_duration_ns(q.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions),
    )


# The state topics: one publisher (the simulator), stamps that never go back (S_0 is republished at 0 until the
# clock starts). Two publishers, or a stamp before the one before, mean foreign data in the recording (another graph
# on the domain): counted into the metadata record ``softarm_trust``, which ``softarm compare`` warns about.
_STATE_TOPICS = frozenset(contract.topic(k).name for k in ("tip_pose", "tip_twist", "tip_wrench"))
_STAMP = struct.Struct("<iI")  # header.stamp after the CDR encapsulation header


class _TopicState:
    __slots__ = ("name", "type", "offered", "announced", "received", "lost", "last_seq", "state", "last_ns", "backward")

    def __init__(self, name: str, type_name: str, offered: list[QosProfile]) -> None:
        self.name = name
        self.type = type_name
        self.offered = offered
        self.announced = False
        self.received = 0
        self.lost = 0
        self.last_seq: dict[bytes, int] = {}  # publisher gid -> its newest sequence number (its key: the publishers)
        self.state = name in _STATE_TOPICS
        self.last_ns = -1  # a state topic: the newest header stamp
        self.backward = 0  # a state topic: messages stamped before the one before them


class RecorderNode(Node):
    """Subscribe (raw), queue, and write on a separate thread."""

    def __init__(
        self,
        output: str,
        topics: Sequence[str] = (),
        all_topics: bool = False,
        regex: str | None = None,
        scenario: str | None = None,
        compression: str = "zstd",
        flush_interval: float = 0.5,
        argv: Sequence[str] = (),
    ) -> None:
        super().__init__(NODE_NAME)
        self._writer = BagWriter(output, compression=compression, flush_interval=flush_interval, overwrite=True)
        self._writer.add_metadata("softarm", run_metadata(scenario, command_line=" ".join(argv), recorder=NODE_NAME))
        self._queue: deque[tuple[Any, ...]] = deque()
        self._states: dict[str, _TopicState] = {}
        self._subs: dict[str, Any] = {}
        # the subscriptions' node: never spun (the writer thread takes from them); hidden, named after the recorder
        # (common.owner gives its subscriptions to it: a simulator waiting for "softarm_recorder" finds them)
        self._taps = Node(
            taps_node_name(NODE_NAME), context=self.context, start_parameter_services=False, enable_rosout=False
        )
        self._tap_list: list[tuple[Any, _TopicState]] = []  # appended by the executor thread, read by the writer
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._all = all_topics
        self._regex = re.compile(regex) if regex else None
        self._wanted = list(topics)
        self._param_pending: dict[str, float] = {}
        self._param_clients: dict[str, tuple[Any, Any]] = {}
        self._param_done: set[str] = set()
        self._thread = threading.Thread(target=self._write_loop, name="bag-writer", daemon=True)
        self._thread.start()
        if not (all_topics or regex):
            self._subscribe_contract_or_named()
        self._discover()
        self.create_timer(0.5, self._tick)
        self.get_logger().info(
            f"recording {len(self._subs)} topics to {output}"
            + (" (discovering more)" if (all_topics or regex or self._unresolved()) else "")
        )

    # ---- subscriptions ----
    def _unresolved(self) -> list[str]:
        return [t for t in self._wanted if t not in self._subs]

    def _subscribe_contract_or_named(self) -> None:
        by_name = {t.name: t for t in contract.topics().values()}
        if not self._wanted:
            for t in contract.topics().values():
                self._subscribe(t.name, t.type, [QosProfile.from_spec(t.qos)])
            return
        for name in self._wanted:
            if name in by_name:
                t = by_name[name]
                self._subscribe(name, t.type, [QosProfile.from_spec(t.qos)])
            elif name in contract.topics():  # a contract key such as tip_pose
                t = contract.topic(name)
                self._subscribe(t.name, t.type, [QosProfile.from_spec(t.qos)])

    def _offers(self, name: str) -> list[QosProfile]:
        try:
            return [_from_rclpy(i.qos_profile) for i in self.get_publishers_info_by_topic(name)]
        except Exception:  # noqa: BLE001 - graph queries can fail while shutting down
            return []

    def _subscribe(self, name: str, type_name: str, offered: list[QosProfile]) -> None:
        if name in self._subs:
            return
        try:
            cls = message_class(normalize_type(type_name))
        except (ImportError, AttributeError, MessageDefinitionError, ValueError):
            self.get_logger().warning(f"skipping {name}: message type {type_name} is not installed")
            self._subs[name] = None
            return
        live = self._offers(name)
        offers = live or offered
        state = _TopicState(name, normalize_type(type_name), offers)
        self._states[name] = state
        request = qos_profile(adapt_request(offers))

        sub = self._taps.create_subscription(cls, name, lambda data: None, request, raw=True)  # taken, never called
        resolved = sub.topic_name
        if resolved != name:  # remapped with --ros-args -r: record under the name actually used
            state.name = resolved
        self._subs[name] = sub
        self._tap_list.append((sub, state))

    def _discover(self) -> None:
        if not (self._all or self._regex or self._unresolved()):
            return
        for name, types in self.get_topic_names_and_types():
            if name in self._subs or not types or any(name.startswith(h) for h in _HIDDEN):
                continue
            if self._all or (self._regex and self._regex.search(name)) or name in self._wanted:
                self._subscribe(name, types[0], [])

    # ---- parameters of every node ----
    def _collect_parameters(self) -> None:
        me = self.get_fully_qualified_name()
        for node_name, ns in self.get_node_names_and_namespaces():
            full = (ns.rstrip("/") + "/" + node_name) if ns != "/" else "/" + node_name
            if full == me or node_name.startswith("_") or full in self._param_done or full in self._param_pending:
                continue
            clients = self._param_clients.get(full)
            if clients is None:  # discovery of the services takes a moment: ask on a later tick
                self._param_clients[full] = (
                    self.create_client(ListParameters, f"{full}/list_parameters"),
                    self.create_client(GetParameters, f"{full}/get_parameters"),
                )
                continue
            if not (clients[0].service_is_ready() and clients[1].service_is_ready()):
                continue
            self._param_pending[full] = time.monotonic()
            future = clients[0].call_async(ListParameters.Request())
            future.add_done_callback(lambda f, n=full: self._got_names(n, f))

    def _got_names(self, full: str, future: Any) -> None:
        result = future.result()
        if result is None:
            self._param_pending.pop(full, None)
            return
        names = list(result.result.names)
        req = GetParameters.Request()
        req.names = names
        future2 = self._param_clients[full][1].call_async(req)
        future2.add_done_callback(lambda f: self._got_values(full, names, f))

    def _got_values(self, full: str, names: list[str], future: Any) -> None:
        self._param_pending.pop(full, None)
        result = future.result()
        if result is None:
            return
        values = {n: _plain(parameter_value_to_python(v)) for n, v in zip(names, result.values, strict=False)}
        text = yaml.safe_dump({full: {"ros__parameters": values}}, sort_keys=True)
        self._queue.append(
            ("meta", f"parameters:{full}", {"node": full, "parameters": text, "time_ns": str(time.time_ns())})
        )
        self._param_done.add(full)
        for client in self._param_clients.pop(full, ()):
            self.destroy_client(client)

    # ---- timers and the writer thread ----
    def _tick(self) -> None:
        if self._error is not None:
            raise BagWriteError(f"recording stopped: {self._error}")
        self._discover()
        self._collect_parameters()

    def _take_all(self) -> int:
        """Take every message waiting on every subscription into the queue; return how many."""
        taken = 0
        queue = self._queue
        for sub, st in list(self._tap_list):
            for data, info in take_waiting(sub, info=True):
                taken += 1
                st.received += 1
                seq = info.get("publication_sequence_number")
                gid = info.get("publisher_gid")
                if seq is not None and gid is not None:
                    key = bytes(gid.get("data", b"")) if isinstance(gid, dict) else bytes(str(gid), "utf-8")
                    last = st.last_seq.get(key)
                    if last is not None and seq > last + 1:
                        st.lost += seq - last - 1
                    st.last_seq[key] = seq
                if st.state and len(data) >= 12:
                    sec, nsec = _STAMP.unpack_from(data, 4)
                    ns = sec * 1_000_000_000 + nsec
                    if ns < st.last_ns:
                        st.backward += 1
                    st.last_ns = ns
                queue.append((st, data, info["received_timestamp"], info["source_timestamp"]))
        return taken

    def _write_loop(self) -> None:
        writer = self._writer
        queue = self._queue
        try:
            while True:
                stopping = self._stop.is_set()  # (read before the last take: what arrived before it is written)
                taken = self._take_all()
                while queue:
                    item = queue.popleft()
                    st = item[0]
                    if st == "meta":
                        writer.add_metadata(item[1], item[2])
                        continue
                    if not st.announced:
                        # What the publishers offer, asked when the first message is in (so at least its publisher
                        # is discovered); what the subscription was made with (the contract's) only if the graph
                        # says nothing.
                        offered = self._offers(st.name) or st.offered
                        writer.add_topic(st.name, st.type, offered, type_hash(st.type))
                        st.announced = True
                    writer.write(st.name, item[1], item[2], item[3])
                if stopping:
                    break
                writer.maybe_flush()
                if not taken:
                    time.sleep(0.005)  # what arrives meanwhile waits in the subscriptions' deep queues
        except SoftarmError as exc:
            self._error = exc
            print(f"[{NODE_NAME}] error: {exc}", file=sys.stderr, flush=True)
        except Exception as exc:  # noqa: BLE001 - anything else also stops the recording loudly
            self._error = exc
            print(f"[{NODE_NAME}] error: {exc!r}", file=sys.stderr, flush=True)

    def _trust(self) -> dict[str, str]:
        """The metadata record ``softarm_trust``: publishers seen per topic, and on the state topics (one publisher,
        stamps never back) those with more than one and the messages stamped before the one before."""
        publishers = {s.name: len(s.last_seq) for s in self._states.values() if s.received}
        several = sorted(s.name for s in self._states.values() if s.state and len(s.last_seq) > 1)
        backward = {s.name: s.backward for s in self._states.values() if s.state and s.backward}
        return {
            "publishers": json.dumps(publishers, sort_keys=True),
            "state_topics_with_several_publishers": ",".join(several),
            "backward_stamps": str(sum(backward.values())),
            "backward_by_topic": json.dumps(backward, sort_keys=True),
        }

    def close(self) -> None:
        """Drain the queue and finish the file (summary, index); called once at shutdown."""
        self._stop.set()
        self._thread.join()
        received = sum(s.received for s in self._states.values())
        lost = sum(s.lost for s in self._states.values())
        if self._error is None:
            try:
                self._writer.add_metadata(
                    "softarm_recorder",
                    {
                        "received": str(received),
                        "written": str(self._writer.message_count),
                        "lost_by_sequence": str(lost),
                        "stop_time_ns": str(time.time_ns()),
                    },
                )
                self._writer.add_metadata("softarm_trust", self._trust())
            except SoftarmError as exc:
                self._error = exc
        try:
            self._writer.close()
        except SoftarmError as exc:
            self._error = self._error or exc
        msg = (
            f"wrote {self._writer.message_count} of {received} received messages on "
            f"{sum(1 for s in self._states.values() if s.received)} topics to {self._writer.path}"
            f" (publisher sequence gaps: {lost})"
        )
        print(f"[{NODE_NAME}] {msg}", file=sys.stderr, flush=True)
        if self._error is not None:
            print(f"[{NODE_NAME}] error: recording incomplete: {self._error}", file=sys.stderr, flush=True)
            raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="recorder", description="Record topics to a rosbag2-compatible MCAP file.")
    p.add_argument("topics", nargs="*", help="topic names or contract keys (default: the whole contract)")
    p.add_argument("-o", "--output", required=True, help="the MCAP file to write")
    p.add_argument("--all", action="store_true", help="record every topic on the graph")
    p.add_argument("--regex", help="record topics whose name matches this regular expression")
    p.add_argument("--compression", choices=sorted(COMPRESSIONS), default="zstd", help="chunk compression")
    p.add_argument("--scenario", help="scenario file to store in the metadata")
    p.add_argument("--flush-interval", type=float, default=0.5, help="seconds between chunk flushes (<= 1)")
    p.add_argument(
        "--priority",
        type=int,
        default=0,
        metavar="P",
        help="run at SCHED_FIFO priority P (1-99) where permitted, so that a loaded machine cannot starve the recorder",
    )
    p.add_argument(
        "--ready-file",
        metavar="PATH",
        help="write this file (JSON: pid, output) once the recorder has taken its subscriptions (what a "
        "supervisor such as softarm bringup waits for before it starts the other nodes)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ros2 run softarm_ros recorder``."""
    full = sys.argv if argv is None else argv
    args = _parser().parse_args(remove_ros_args(full)[1:])
    if not 0 < args.flush_interval <= 1.0:
        print("recorder: --flush-interval must be in (0, 1] s", file=sys.stderr)
        return 2
    if args.all and (args.regex or args.topics):
        print("recorder: --all takes no topics and no --regex", file=sys.stderr)
        return 2

    refused = ""
    if args.priority:
        try:  # before rclpy starts its DDS threads: they inherit it
            refused = set_realtime_priority(args.priority)
        except SoftarmError as exc:
            print(f"recorder: {exc}", file=sys.stderr)
            return 2
    status = 0
    try:
        with rclpy.init(args=full):
            try:
                node = RecorderNode(
                    args.output,
                    args.topics,
                    args.all,
                    args.regex,
                    args.scenario,
                    args.compression,
                    args.flush_interval,
                    full,
                )
            except SoftarmError as exc:
                print(f"[{NODE_NAME}] error: {exc}", file=sys.stderr, flush=True)
                return 2
            if refused:
                node.get_logger().warning(f"--priority {args.priority}: {refused}; normal scheduling")
            if args.ready_file:
                tmp = Path(args.ready_file).with_name(Path(args.ready_file).name + ".tmp")
                tmp.write_text(json.dumps({"pid": os.getpid(), "output": str(args.output)}), encoding="utf-8")
                os.replace(tmp, args.ready_file)  # whole or absent: the supervisor never reads a partial file
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            try:
                executor.spin()
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
            except SoftarmError as exc:
                node.get_logger().error(str(exc))
                status = 2
            finally:
                try:
                    node.close()
                except SystemExit as exc:
                    status = int(exc.code or 2)
                node._taps.destroy_node()
                node.destroy_node()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return status


if __name__ == "__main__":
    sys.exit(main())
