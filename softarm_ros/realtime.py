"""Real-time scheduling for the nodes' loops, ROS-free and standard library only.

- :func:`set_realtime_priority`: ``SCHED_FIFO`` for some threads (or every one: :func:`process_threads`), where
  permitted; the caller goes on with normal scheduling when it is refused. Why the loops ask for it:
  docs/graph.md ("CPU per message", "Priorities").
- :class:`RunQueueClock` / :func:`runqueue_wait_ns`: how long a thread has waited, runnable, for a CPU (Linux
  ``schedstat``), so a late wake-up can be told as the machine's, not the waiter's.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

from .errors import ConfigError

__all__ = ["RunQueueClock", "process_threads", "runqueue_wait_ns", "set_realtime_priority"]


def set_realtime_priority(priority: int, threads: Iterable[int] = (0,)) -> str:
    """Ask for ``SCHED_FIFO`` at ``priority`` for ``threads`` and the threads they start later.

    A thread that ended meanwhile is skipped; a thread that mostly sleeps is harmless at real-time priority.

    Parameters
    ----------
    priority:
        The ``SCHED_FIFO`` priority, 1-99 (else :class:`~softarm_ros.errors.ConfigError`).
    threads:
        Thread ids; 0, the default, is the calling thread. :func:`process_threads` gives every thread of the process.

    Returns
    -------
    "" when granted, else why not (it needs CAP_SYS_NICE or an RLIMIT_RTPRIO).
    """
    if not 1 <= int(priority) <= 99:
        raise ConfigError(f"real-time priority must be in 1..99, got {priority}")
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


class RunQueueClock:
    """The calling thread's total run-queue wait (ns), from ``/proc/thread-self/schedstat`` (0 if unavailable).

    The file is per thread: open the clock in the thread it measures.
    """

    def __init__(self) -> None:
        try:
            self._fd: int | None = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._fd = None

    def read(self) -> int:
        """Return the thread's run-queue wait so far (ns; 0 if unknown)."""
        if self._fd is None:
            return 0
        try:
            return int(os.pread(self._fd, 128, 0).split()[1])
        except (OSError, IndexError, ValueError):
            return 0

    def close(self) -> None:
        """Close the file (reads then return 0)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def runqueue_wait_ns() -> int:
    """Return how long the calling thread has waited, runnable, for a CPU so far (ns; 0 if unknown)."""
    clock = RunQueueClock()
    try:
        return clock.read()
    finally:
        clock.close()
