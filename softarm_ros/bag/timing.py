"""Replay timing, without ROS: which messages go out when, and a precise waiter to send them.

:func:`replay` walks a recording in log-time order and calls ``publish(message)`` when the wall
clock reaches ``start + (log_time - first) / rate``; the replay node only supplies ``publish`` (and
``publish_clock`` for ``--clock``). :class:`Pacer` waits for absolute deadlines on the monotonic
clock (no drift accumulates: a late message does not delay the next), sleeping until shortly before
each deadline and spinning only the last ``spin_s``: spinning longer makes things worse on a loaded
machine, where a thread that burns its share is preempted for a whole scheduler slice
(docs/benchmarks.md, "Replay pacing").

What no waiter can undo is the OS not running the thread at all: each wait reports how much of its
lateness was the machine's (:attr:`ReplayStats.runqueue_ns`, from :class:`softarm_ros.realtime.RunQueueClock`),
and :func:`softarm_ros.realtime.set_realtime_priority` (``replay --priority``) removes it where permitted.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

from ..errors import BagError
from ..realtime import RunQueueClock
from .reader import BagMessage, BagReader

__all__ = [
    "Pacer",
    "ReplayOptions",
    "ReplayStats",
    "parse_remaps",
    "replay",
    "selected_topics",
]

SPIN_S = 0.0003  # s spun before each deadline: a little more than the sleep's wake-up latency (docs/benchmarks.md)


class Pacer:
    """Wait until absolute deadlines on a recording's time axis, scaled by ``rate`` (sleep, then spin briefly)."""

    def __init__(self, rate: float = 1.0, spin_s: float = SPIN_S) -> None:
        """``rate`` > 0 speeds up (2 = twice as fast); the last ``spin_s`` before a deadline are spun."""
        if not rate > 0:
            raise BagError(f"replay rate must be > 0, got {rate}")
        self.rate = float(rate)
        self.spin_ns = int(spin_s * 1e9)
        self._wall0 = 0
        self._bag0 = 0
        self._rq: RunQueueClock | None = None
        self._rq_mark = 0
        # run-queue wait of the waiting thread from the end of the previous wait() to the end of the last one
        # (that covers the previous message's publish too)
        self.last_runqueue_ns = 0

    def start(self, bag_time_ns: int, wall_ns: int | None = None) -> None:
        """Anchor recording time ``bag_time_ns`` to now (or to monotonic ``wall_ns``)."""
        self._bag0 = int(bag_time_ns)
        self._wall0 = time.monotonic_ns() if wall_ns is None else int(wall_ns)

    def deadline(self, bag_time_ns: int) -> int:
        """Return the monotonic time (ns) at which recording time ``bag_time_ns`` is due."""
        return self._wall0 + int((bag_time_ns - self._bag0) / self.rate)

    def wait(self, bag_time_ns: int, stop: threading.Event | None = None) -> int:
        """Block until ``bag_time_ns`` is due (or ``stop`` is set); return the lateness in ns (>= 0)."""
        target = self.deadline(bag_time_ns)
        if self._rq is None:
            self._rq = RunQueueClock()  # opened by the thread that waits (the file is per thread)
            self._rq_mark = self._rq.read()
        while True:
            now = time.monotonic_ns()
            remaining = target - now
            if remaining <= 0 or (stop is not None and stop.is_set()):
                mark = self._rq.read()
                self.last_runqueue_ns, self._rq_mark = mark - self._rq_mark, mark
                return -remaining if remaining <= 0 else 0
            if remaining > self.spin_ns:
                # sleep in slices of at most 50 ms so that a stop request is seen quickly
                time.sleep(min(remaining - self.spin_ns, 50_000_000) / 1e9)

    def close(self) -> None:
        """Release the run-queue clock (the pacer can be used again)."""
        if self._rq is not None:
            self._rq.close()
            self._rq = None


@dataclass(frozen=True)
class ReplayOptions:
    """What to replay and how (times in seconds from the recording's first message)."""

    rate: float = 1.0
    loop: bool = False
    start_s: float | None = None
    end_s: float | None = None
    topics: tuple[str, ...] | None = None
    exclude: tuple[str, ...] = ()
    clock_hz: float = 0.0  # > 0: call publish_clock at this rate (recording time), like ros2 bag play --clock
    spin_s: float = SPIN_S


@dataclass
class ReplayStats:
    """What a replay did."""

    published: int = 0
    loops: int = 0
    clock_ticks: int = 0
    lateness_ns: list[int] = field(default_factory=list)  # per message: how late it went out
    runqueue_ns: list[int] = field(default_factory=list)  # per message: run-queue wait during its wait (the OS)

    def lateness_p99_ms(self) -> float:
        """Return the 99th percentile of how late messages went out, in ms."""
        if not self.lateness_ns:
            return 0.0
        values = sorted(self.lateness_ns)
        return values[min(len(values) - 1, int(0.99 * len(values)))] / 1e6

    def descheduled(self, threshold_ns: int = 1_000_000) -> int:
        """Return how many messages waited longer than ``threshold_ns`` for a CPU (the machine, not the replay)."""
        return sum(1 for v in self.runqueue_ns if v > threshold_ns)

    def as_dict(self) -> dict[str, object]:
        """Return the statistics as plain data (JSON)."""
        return {
            "published": self.published,
            "loops": self.loops,
            "clock_ticks": self.clock_ticks,
            "lateness_ns": self.lateness_ns,
            "runqueue_ns": self.runqueue_ns,
        }


def selected_topics(reader: BagReader, options: ReplayOptions) -> list[str]:
    """Return the topics of the recording that the options select."""
    names = list(reader.topics)
    if options.topics:
        unknown = [t for t in options.topics if t not in reader.topics]
        if unknown:
            raise BagError(f"{reader.path}: no such topic(s) {', '.join(unknown)} (has {', '.join(names)})")
        names = [t for t in names if t in options.topics]
    return [t for t in names if t not in options.exclude]


def replay(
    reader: BagReader,
    publish: Callable[[BagMessage], None],
    options: ReplayOptions = ReplayOptions(),
    publish_clock: Callable[[int], None] | None = None,
    stop: threading.Event | None = None,
    on_loop: Callable[[int], None] | None = None,
) -> ReplayStats:
    """Publish the selected messages of ``reader`` with their recorded timing; return what was done."""
    pacer = Pacer(options.rate, options.spin_s)
    stats = ReplayStats()
    topics = selected_topics(reader, options)
    if not topics or reader.message_count == 0:
        return stats
    first = reader.start_ns
    lo = first + int(options.start_s * 1e9) if options.start_s is not None else None
    hi = first + int(options.end_s * 1e9) + 1 if options.end_s is not None else None
    clock_period = int(1e9 / options.clock_hz) if options.clock_hz > 0 and publish_clock else 0
    try:
        while True:
            begin = lo if lo is not None else first
            # open the iterator (index, first chunk) before anchoring the clock, or the first message goes late
            messages = reader.messages(topics, start=lo, end=hi)
            head = next(messages, None)
            pacer.start(begin)
            next_clock = begin
            for msg in itertools.chain(() if head is None else (head,), messages):
                if stop is not None and stop.is_set():
                    return stats
                while clock_period and next_clock <= msg.log_time:
                    pacer.wait(next_clock, stop)
                    publish_clock(next_clock)  # type: ignore[misc]
                    stats.clock_ticks += 1
                    next_clock += clock_period
                stats.lateness_ns.append(pacer.wait(msg.log_time, stop))
                stats.runqueue_ns.append(pacer.last_runqueue_ns)
                if stop is not None and stop.is_set():
                    return stats
                publish(msg)
                stats.published += 1
            stats.loops += 1
            if on_loop is not None:
                on_loop(stats.loops)
            if not options.loop or (stop is not None and stop.is_set()):
                return stats
    finally:
        pacer.close()


def parse_remaps(items: Iterable[str]) -> Mapping[str, str]:
    """Return ``{old: new}`` from ``OLD:=NEW`` items."""
    out = {}
    for item in items:
        if ":=" not in item:
            raise BagError(f"remap must be OLD:=NEW, got {item!r}")
        old, new = item.split(":=", 1)
        if not old.startswith("/") or not new.startswith("/"):
            raise BagError(f"remap topics must be absolute names (/topic), got {item!r}")
        out[old] = new
    return out
