"""Helpers for the graph tests: node processes started the way ``ros2 run`` does, and an in-test probe node.

The probe is a real rclpy node (its own context, on the test's domain) that records every contract
topic with receive times, publishes where a test needs to, calls parameter services and queries the
graph; it spins in a background thread.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import rclpy
from ament_index_python.packages import get_package_prefix
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from softarm_ros import contract
from softarm_ros.nodes.common import create_publisher, message_class, qos_profile

LIB = Path(get_package_prefix("softarm_ros")) / "lib" / "softarm_ros"


class NodeProc:
    """One node as its own process, started through ``<prefix>/lib/softarm_ros/<name>`` (what ros2 run runs)."""

    def __init__(self, name: str, env: dict[str, str], cwd: Path, ros_args: Sequence[str] = ()) -> None:
        self.name = name
        self.log = cwd / f"{name}.{time.monotonic_ns()}.log"
        self._fh = self.log.open("w")
        env = dict(env, PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")
        self.proc = subprocess.Popen(
            [str(LIB / name), "--ros-args", *ros_args],
            env=env,
            cwd=cwd,
            stdout=self._fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def text(self) -> str:
        """Return the log so far."""
        return self.log.read_text(errors="replace")

    def wait_log(self, needle: str, timeout: float) -> bool:
        """Wait until ``needle`` appears in the log."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if needle in self.text():
                return True
            if self.proc.poll() is not None:
                return needle in self.text()
            time.sleep(0.05)
        return False

    def kill(self, sig: int = signal.SIGKILL) -> None:
        """Send a signal to the node."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, then SIGKILL; return the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._fh.close()
        return self.proc.returncode


class Probe:
    """An rclpy node in the test process that records the contract topics."""

    def __init__(self, env: dict[str, str], name: str = "probe") -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node(name, context=self.context)
        self.lock = threading.Lock()
        # Messages are kept serialized and decoded when read (get): decoding every message of a dozen 1 kHz topics in
        # the callback (a MarkerArray takes milliseconds) made the probe fall behind a lockstep graph, which runs
        # faster than real time, and lose messages from the contract's keep_last histories.
        self.msgs: dict[str, list[tuple[float, Any]]] = defaultdict(list)  # key -> [(monotonic, bytes or msg)]
        self._decoded: dict[str, int] = defaultdict(int)  # key -> how many of msgs[key] are decoded
        self._classes = {key: message_class(t.type) for key, t in contract.topics().items()}
        for key, t in contract.topics().items():
            self.node.create_subscription(
                self._classes[key], t.name, lambda m, key=key: self._on(key, m), qos_profile(t.qos), raw=True
            )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - shutting down
            pass

    def _on(self, key: str, msg: Any) -> None:
        with self.lock:
            self.msgs[key].append((time.monotonic(), msg))

    def get(self, key: str) -> list[Any]:
        """Return the messages received on a topic so far."""
        with self.lock:
            items = self.msgs[key]
            cls = self._classes[key]
            for i in range(self._decoded[key], len(items)):
                items[i] = (items[i][0], deserialize_message(items[i][1], cls))
            self._decoded[key] = len(items)
            return [m for _, m in items]

    def publisher(self, key: str) -> Any:
        """Create a publisher on a contract topic."""
        return create_publisher(self.node, key)

    def wait(self, predicate: Callable[[], bool], timeout: float, what: str = "") -> None:
        """Wait until predicate() holds; fail with ``what`` on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")

    def diagnostics(self) -> dict[str, str]:
        """Return the values of the simulator's newest diagnostics status."""
        for msg in reversed(self.get("diagnostics")):
            for status in msg.status:
                if status.name == "softarm/simulator":
                    return {kv.key: kv.value for kv in status.values}
        return {}

    def sim_time(self) -> float:
        """Return the newest tip pose stamp (s)."""
        poses = self.get("tip_pose")
        if not poses:
            return -1.0
        st = poses[-1].header.stamp
        return st.sec + st.nanosec * 1e-9

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(2.0)


def all_finite(msg: Any) -> bool:
    """Whether every float field of a message (recursively) is finite."""
    if isinstance(msg, float):
        return math.isfinite(msg)
    if isinstance(msg, (list, tuple)) or type(msg).__name__ == "array":
        return all(all_finite(v) for v in msg)
    if hasattr(msg, "get_fields_and_field_types"):
        return all(all_finite(getattr(msg, f)) for f in msg.get_fields_and_field_types())
    return True


def write_scenario(path: Path, text: str) -> Path:
    """Write a scenario file and return its path."""
    path.write_text(text, encoding="utf-8")
    return path


def children_of(pid: int) -> list[int]:
    """Return the pids whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                out.append(int(entry))
    return out


def cmdline(pid: int) -> str:
    """Return a process's command line."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def pressure_command(values: Sequence[float]) -> Any:
    """A ``std_msgs/Float64MultiArray`` pressure command, as the controller publishes it (one chamber dimension)."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label="chamber", size=len(values), stride=len(values))]
    msg.data = [float(v) for v in values]
    return msg
