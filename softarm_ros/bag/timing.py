"""Replay timing, without ROS: which messages go out when, and a precise waiter to send them.

:func:`replay` walks a recording in log-time order and calls ``publish(message)`` when the wall
clock reaches ``start + (log_time - first) / rate``; the replay node only supplies ``publish`` (and
``publish_clock`` for ``--clock``). :class:`Pacer` waits for absolute deadlines on the monotonic
clock (no drift accumulates: a late message does not delay the next), sleeping until shortly before
each deadline and spinning only the last ``spin_s`` (0.3 ms). Spinning longer makes things worse on a
loaded machine: a thread that burns its share is preempted for a whole scheduler slice (measured on
the shared 2-core machine: p99 interval error 7.3 ms spinning 2 ms, 3.3 ms spinning 0.3 ms).

What no waiter can undo is the OS not running the thread at all: :func:`runqueue_wait_ns` reads how
long the calling thread has waited on a run queue (Linux ``schedstat``), so each wait reports how much
of its lateness was the machine's (:attr:`ReplayStats.runqueue_ns`), and :func:`set_realtime_priority`
asks for ``SCHED_FIFO`` (``replay --priority``), which removes it where permitted.
"""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

from ..errors import BagError
from .reader import BagMessage, BagReader

__all__ = [
    "Pacer",
    "ReplayOptions",
    "ReplayStats",
    "parse_remaps",
    "process_threads",
    "replay",
    "runqueue_wait_ns",
    "selected_topics",
    "set_realtime_priority",
]

SPIN_S = 0.0003  # s spun before each deadline (the sleep's wake-up latency on an idle machine is ~0.1 ms)


def set_realtime_priority(priority: int, threads: Iterable[int] = (0,)) -> str:
    """Ask for ``SCHED_FIFO`` at ``priority`` (1-99) for ``threads`` (thread ids; 0, the default: the calling
    thread) and threads they start later; :func:`process_threads` gives every thread of the process.

    Return "" when granted, else why not (needs CAP_SYS_NICE or an RLIMIT_RTPRIO; the caller goes on
    with normal scheduling). A thread that ended meanwhile is skipped. A thread that mostly sleeps is
    harmless at real-time priority.
    """
    if not 1 <= int(priority) <= 99:
        raise BagError(f"real-time priority must be in 1..99, got {priority}")
    if not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling is not available on this system"
    try:
        for tid in threads:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
            except ProcessLookupError:
                continue  # the thread ended meanwhile
    except PermissionError:
        return "not permitted (needs CAP_SYS_NICE or an RLIMIT_RTPRIO)"
    except OSError as exc:
        return f"refused ({exc.strerror})"
    return ""


def process_threads() -> list[int]:
    """Return the ids of every thread of this process (``/proc/self/task``; ``[0]``, the calling one, if unknown)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


class _RunQueueClock:
    """The calling thread's total run-queue wait (ns), from ``/proc/thread-self/schedstat`` (0 if unavailable)."""

    def __init__(self) -> None:
        try:
            self._fd: int | None = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._fd = None

    def read(self) -> int:
        if self._fd is None:
            return 0
        try:
            return int(os.pread(self._fd, 128, 0).split()[1])
        except (OSError, IndexError, ValueError):
            return 0

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def runqueue_wait_ns() -> int:
    """Return how long the calling thread has waited, runnable, for a CPU so far (ns; 0 if unknown)."""
    clock = _RunQueueClock()
    try:
        return clock.read()
    finally:
        clock.close()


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
        self._rq: _RunQueueClock | None = None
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
            self._rq = _RunQueueClock()  # opened by the thread that waits (the file is per thread)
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
