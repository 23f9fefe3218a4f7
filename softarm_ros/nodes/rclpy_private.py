"""Every use the package makes of rclpy beyond its stable public API, in one place.

Each one says what asked for it (docs/benchmarks.md, "rclpy beyond its public API", holds the evidence), and
``test/test_rclpy_private.py`` fails, naming the call, when an rclpy release changes it. Nothing else in the package
reaches into rclpy's private parts (``_rclpy_pybind11``, ``handle``, underscore attributes) or its experimental ones.
"""

from __future__ import annotations

from typing import Any

from rclpy._rclpy_pybind11 import RCLError
from rclpy.node import Node

__all__ = ["RCLError", "events_executor", "parameter_overrides", "take_waiting"]

# ``RCLError`` (``rclpy._rclpy_pybind11``, no public name): what ``spin_once`` raises when the context was shut down
# under it (a signal during shutdown); ``common.run`` stops spinning on it only then (docs/benchmarks.md, "rclpy beyond
# its public API").


def take_waiting(sub: Any, limit: int = 100_000, info: bool = False) -> list[Any]:
    """Take every message waiting on a raw subscription, oldest first, without an executor.

    ``sub.handle.take_message`` is the call rclpy's executors make for each message, and rclpy has no public call
    that takes one outside a callback: the nodes take inputs when they need them, with no executor wake-up a
    message (docs/graph.md, "Realtime pacing"; the cost a message: docs/benchmarks.md, "rclpy beyond its public
    API"). Inside a subscription's own callback this takes a backlog at once (the executor's later events find
    nothing to take).

    Parameters
    ----------
    sub : rclpy.subscription.Subscription
        A subscription created with ``raw=True``.
    limit : int
        At most this many messages.
    info : bool
        Return ``(bytes, message info dict)`` pairs instead of the bytes alone.

    Returns
    -------
    list
        The CDR bytes of each message (or the pairs), oldest first; empty when none waits.
    """
    out = []
    for _ in range(limit):
        with sub.handle:
            got = sub.handle.take_message(sub.msg_type, True)
        if got is None:
            break
        out.append(got if info else got[0])  # (message, info)
    return out


def parameter_overrides(node: Node) -> dict[str, Any]:
    """Return the values given to ``node`` on its command line (``-p``, ``--params-file``), by parameter name.

    ``Node._parameter_overrides`` (no public getter): ``declare_parameter`` refuses an integer override of a float
    parameter (``-p controller.k1:=500``), so the nodes declare with ``ignore_override=True`` and apply the override
    themselves, an integer made a float as every other way of giving a parameter does (docs/configuration.md,
    "Number forms"; what rclpy says: docs/benchmarks.md, "rclpy beyond its public API").

    Parameters
    ----------
    node : rclpy.node.Node
        The node, before its parameters are declared.

    Returns
    -------
    dict
        ``{name: rclpy.parameter.Parameter}``.

    Raises
    ------
    RuntimeError
        If rclpy no longer keeps the overrides there (the overrides would otherwise be lost without a word).
    """
    try:
        overrides = node._parameter_overrides
    except AttributeError:
        raise RuntimeError(
            "rclpy.node.Node._parameter_overrides is gone: the command-line parameters cannot be read "
            "(softarm_ros.nodes.rclpy_private.parameter_overrides)"
        ) from None
    return dict(overrides)


def events_executor(context: Any = None) -> Any:
    """Return rclpy's experimental ``EventsExecutor`` (C++), a fraction of the SingleThreadedExecutor's CPU a callback.

    It fails on subscriptions whose callback takes message info, so only nodes without such callbacks choose it
    (``common.run``; both measured: docs/benchmarks.md, "rclpy beyond its public API").

    Parameters
    ----------
    context : rclpy.context.Context, optional
        Its context (default: rclpy's default context).

    Returns
    -------
    rclpy.experimental.EventsExecutor
    """
    from rclpy.experimental import EventsExecutor  # experimental: imported only by the nodes that run on it

    return EventsExecutor(context=context)
