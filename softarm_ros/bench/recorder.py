"""Recorder throughput benchmark: publishers in their own processes -> the recorder process -> MCAP.

:func:`recorder_throughput` starts the recorder and ``publishers`` publisher processes (each with
``topics_per_publisher`` contract-typed topics of small messages) that publish as fast as they can for
``duration`` s, then stops everything and counts what the file holds against what was published. It
returns messages/s and MB/s written with the drop count (the target: >= 20,000 messages/s, zero drops). Uses
loopback DDS and its own domain. This module imports the recorder node (rclpy): ``softarm_ros.bench`` loads it
only for this case.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from ..bag import BagReader
from ..nodes import recorder
from ..rosenv import local_ros_env

__all__ = ["recorder_throughput"]

_PUBLISHER = r'''
import json, sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from std_msgs.msg import Float64MultiArray
from softarm_ros.messages import builders as M, encode
names, duration, rate = sys.argv[1].split(","), float(sys.argv[2]), float(sys.argv[3])
rclpy.init()
node = rclpy.create_node("bench_pub")
qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
pubs = [node.create_publisher(Float64MultiArray, n, qos) for n in names]
deadline = time.monotonic() + 30
while any(p.get_subscription_count() < 1 for p in pubs) and time.monotonic() < deadline:
    time.sleep(0.01)
time.sleep(0.3)
data = encode("std_msgs/msg/Float64MultiArray", M.pressure_array([1.0, 2.0, 3.0]))
count = failures = 0
period = 1.0 / rate if rate > 0 else 0.0
t0 = time.monotonic()
wall0 = time.time_ns()
while (now := time.monotonic()) - t0 < duration:
    if period:
        target = t0 + count * period
        if now < target:
            time.sleep(max(0.0, target - now - 0.0002))
            continue
    try:
        pubs[count % len(pubs)].publish(data)
    except Exception:  # a reliable writer whose history the recorder has not acknowledged in time refuses it
        failures += 1
        continue
    count += 1
elapsed = time.monotonic() - t0
wall1 = time.time_ns()
time.sleep(1.0)
print(json.dumps({"count": count, "failures": failures, "elapsed": elapsed, "bytes": len(data), "start": wall0,
                  "end": wall1}), flush=True)
'''


def recorder_throughput(
    duration: float = 5.0,
    publishers: int = 2,
    topics_per_publisher: int = 3,
    rate_per_publisher: float = 10_500.0,
    priority: int = 20,
) -> dict[str, Any]:
    """Measure the recorder: messages/s and MB/s written, and the drops.

    The recorder runs with ``--priority`` (SCHED_FIFO where permitted, else normal scheduling with a
    warning in ``recorder_log``): on the shared machine a starved recorder measures the load, not itself.
    Only the recorder's command line is taken from the node; it runs in its own process.

    Parameters
    ----------
    duration:
        Seconds of publishing.
    publishers:
        Publisher processes.
    topics_per_publisher:
        Topics of each publisher (small ``Float64MultiArray`` messages).
    rate_per_publisher:
        Messages/s each publisher offers (0: as fast as it can).
    priority:
        The recorder's SCHED_FIFO priority.

    Returns
    -------
    Published, written and dropped counts, messages/s and MB/s over the publishing window, the target, and the
    recorder's priority, exit status and last log line (JSON-ready).
    """
    env = dict(os.environ)
    local_ros_env(env, new_domain=True)
    with tempfile.TemporaryDirectory(prefix="softarm_bench_") as tmp:
        out = Path(tmp) / "bench.mcap"
        script = Path(tmp) / "pub.py"
        script.write_text(_PUBLISHER)
        names = [[f"/bench/p{p}/t{t}" for t in range(topics_per_publisher)] for p in range(publishers)]
        flat = [n for group in names for n in group]
        rec = subprocess.Popen(
            recorder.command(out, topics=flat, priority=priority),
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        pubs = [
            subprocess.Popen(
                [sys.executable, str(script), ",".join(group), str(duration), str(rate_per_publisher)],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for group in names
        ]
        results = []
        for p in pubs:
            o, e = p.communicate(timeout=duration + 90)
            if p.returncode != 0:
                rec.kill()
                raise RuntimeError(f"bench publisher failed: {e[-500:]}")
            results.append(json.loads(o.strip().splitlines()[-1]))
        rec.send_signal(signal.SIGINT)
        log, _ = rec.communicate(timeout=60)
        with BagReader(out) as r:
            written = r.message_count
            span = r.duration_ns / 1e9
        size = out.stat().st_size
    published = sum(r["count"] for r in results)
    elapsed = (max(r["end"] for r in results) - min(r["start"] for r in results)) / 1e9  # all publishers' window
    payload = sum(r["count"] * r["bytes"] for r in results)
    return {
        "published": published,
        "written": written,
        "dropped": published - written,
        "messages_per_s": written / elapsed if elapsed > 0 else 0.0,  # over the publishing window
        "recorded_span_s": span,
        "offered_messages_per_s": published / elapsed if elapsed > 0 else 0.0,
        "payload_MB_per_s": payload / 1e6 / elapsed if elapsed > 0 else 0.0,
        "file_MB_per_s": size / 1e6 / elapsed if elapsed > 0 else 0.0,
        "topics": len(flat),
        "duration_s": elapsed,
        "target_messages_per_s": 20_000,
        "publish_refused": sum(r.get("failures", 0) for r in results),
        "recorder_priority": 0 if "--priority" in log and "normal scheduling" in log else priority,
        "recorder_exit": rec.returncode,
        "recorder_log": log.strip().splitlines()[-1][-300:] if log.strip() else "",
    }
