"""The replay node: republishes a recording with its original timing and QoS.

Command line::

    ros2 run softarm_ros replay FILE.mcap [--rate R] [--loop] [--start S] [--end S] [--topics T ...]
        [--remap OLD:=NEW ...] [--clock [HZ]] [--delay S] [--wait-subscribers N] [--priority P]
        [--stats FILE.json] [--ros-args ...]

Reads files of this package and of ``ros2 bag record -s mcap`` alike (:class:`softarm_ros.bag.BagReader`).
Each topic gets a publisher with the QoS its publishers offered when recorded (``offered_qos_profiles``,
adapted as rosbag2 does); the recorded CDR bytes are published unchanged. ``--start/--end`` are
seconds from the first message; ``--clock HZ`` (default 100 Hz when given without a value) publishes
``/clock`` with the playback position on the recording's time axis, like ``ros2 bag play --clock``
(the recorded ``/clock`` is then not republished). The timing is :func:`softarm_ros.bag.timing.replay`.
``--priority P`` asks for SCHED_FIFO priority P (before ROS starts, so its DDS threads get it too) and
goes on with normal scheduling, with a warning, where that is not permitted; ``--stats`` writes each
message's lateness and the time the OS kept the replay waiting for a CPU (JSON).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.publisher import Publisher

from .. import contract
from ..bag.reader import BagMessage, BagReader
from ..bag.timing import ReplayOptions, parse_remaps, replay, selected_topics
from ..errors import SoftarmError
from ..messages import builders as M
from ..messages import encode
from ..messages.qos import adapt_offers
from ..realtime import set_realtime_priority
from .common import message_class, qos_profile, stop_on_signals

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="replay", description="Republish an MCAP recording with its timing and QoS.")
    p.add_argument("file", help="the MCAP recording")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--start", type=float, default=None, help="start at S seconds from the first message")
    p.add_argument("--end", type=float, default=None, help="stop at S seconds from the first message")
    p.add_argument("--topics", nargs="+", default=None, help="only these topics")
    p.add_argument("--remap", nargs="+", default=[], metavar="OLD:=NEW", help="publish topic OLD as NEW")
    p.add_argument(
        "--clock",
        nargs="?",
        type=float,
        const=100.0,
        default=0.0,
        metavar="HZ",
        help="publish /clock at HZ (default 100) from the recording's time",
    )
    p.add_argument("--delay", type=float, default=0.5, help="seconds to wait for discovery before starting")
    p.add_argument(
        "--wait-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="wait (up to 30 s) until every publisher has N subscribers",
    )
    p.add_argument(
        "--priority",
        type=int,
        default=0,
        metavar="P",
        help="run at SCHED_FIFO priority P (1-99) where permitted, for timing on a loaded machine",
    )
    p.add_argument(
        "--stats",
        default=None,
        metavar="FILE.json",
        help="write per-message lateness and run-queue wait (ns) to FILE.json",
    )
    return p


class ReplayNode(Node):
    """Publishers for the recording's topics; :meth:`play` runs the replay."""

    def __init__(self, reader: BagReader, options: ReplayOptions, remaps: dict[str, str]) -> None:
        super().__init__("softarm_replay")
        self.reader = reader
        self.options = options
        self._pubs: dict[str, Any] = {}
        topics = reader.topics
        for name in selected_topics(reader, options):
            info = topics[name]
            try:
                cls = message_class(info.type)
            except (ImportError, AttributeError, ValueError):
                self.get_logger().warning(f"skipping {name}: message type {info.type} is not installed")
                continue
            qos = qos_profile(adapt_offers(info.offered_qos))
            self._pubs[name] = self.create_publisher(cls, remaps.get(name, name), qos)
        self._clock_pub: Publisher[Any] | None = None
        if options.clock_hz > 0:
            t = contract.topic("clock")
            self._clock_pub = self.create_publisher(message_class(t.type), t.name, qos_profile(t.qos))

    def wait_for_subscribers(self, count: int, timeout: float = 30.0) -> bool:
        """Wait until every publisher has ``count`` subscribers; return whether they all do."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() >= count for p in self._pubs.values()):
                return True
            time.sleep(0.02)
        return False

    def publish(self, msg: BagMessage) -> None:
        """Publish one recorded message, bytes unchanged."""
        pub = self._pubs.get(msg.topic)
        if pub is not None:
            pub.publish(msg.data)

    def publish_clock(self, t_ns: int) -> None:
        """Publish ``/clock`` at recording time ``t_ns``."""
        if self._clock_pub is not None:
            self._clock_pub.publish(encode(contract.topic("clock").type, M.clock(t_ns)))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ros2 run softarm_ros replay``."""
    full = list(sys.argv if argv is None else argv)
    # our options first, ROS's after --ros-args (rclpy would take "OLD:=NEW" for its own legacy remap)
    cut = full.index("--ros-args") if "--ros-args" in full else len(full)
    args = _parser().parse_args(full[1:cut])
    ros_argv = [full[0], *full[cut:]]
    stop = threading.Event()
    try:
        refused = set_realtime_priority(args.priority) if args.priority else ""
        remaps = dict(parse_remaps(args.remap))
        with BagReader(args.file) as reader:
            exclude = (contract.topic("clock").name,) if args.clock > 0 else ()
            options = ReplayOptions(
                rate=args.rate,
                loop=args.loop,
                start_s=args.start,
                end_s=args.end,
                topics=tuple(args.topics) if args.topics else None,
                exclude=exclude,
                clock_hz=args.clock,
            )
            with stop_on_signals(stop) as signals, rclpy.init(args=ros_argv, signal_handler_options=signals) as init:
                init.context.on_shutdown(stop.set)
                node = ReplayNode(reader, options, remaps)
                log = node.get_logger()
                damage = reader.damage_report()
                if damage:
                    log.warning(damage)
                if refused:
                    log.warning(f"--priority {args.priority}: {refused}; normal scheduling")
                if args.wait_subscribers > 0 and not node.wait_for_subscribers(args.wait_subscribers):
                    log.warning(f"not every topic has {args.wait_subscribers} subscriber(s); starting anyway")
                time.sleep(max(0.0, args.delay))
                log.info(f"replaying {len(node._pubs)} topics of {args.file} at rate {args.rate}")

                def loop_done(n: int) -> None:
                    log.info(f"loop {n} done")

                stats = replay(reader, node.publish, options, node.publish_clock, stop, on_loop=loop_done)
                log.info(
                    f"published {stats.published} messages; lateness p99 {stats.lateness_p99_ms():.3f} ms; "
                    f"{stats.descheduled()} waited > 1 ms for a CPU"
                )
                if args.stats:
                    try:
                        with open(args.stats, "w", encoding="utf-8") as fh:
                            json.dump(
                                {
                                    **stats.as_dict(),
                                    "priority": 0 if refused else args.priority,
                                    "priority_refused": refused,
                                },
                                fh,
                            )
                    except OSError as exc:
                        raise SoftarmError(f"--stats {args.stats}: cannot write ({exc.strerror})") from None
                time.sleep(0.5)  # let reliable writers hand the last samples over
                node.destroy_node()
    except SoftarmError as exc:
        print(f"replay: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
