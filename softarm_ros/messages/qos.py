"""QoS profiles as rosbag2 stores them (``offered_qos_profiles``), without ROS.

rosbag2 (Jazzy, Kilted: bag metadata version 9) writes each topic's offered profiles as a YAML list
with policy names as strings (``history: keep_last``, ``reliability: reliable``...) and durations
as ``{sec, nsec}`` (infinite = ``RMW_DURATION_INFINITE`` = 9223372036 s 854775807 ns). Older bags
(version <= 8) use the rmw enum integers; :func:`parse_offered` reads both.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

import yaml

from ..contract import QosSpec
from ..errors import BagReadError

__all__ = ["INFINITE_NS", "QosProfile", "adapt_offers", "adapt_request", "dump_offered", "parse_offered"]

INFINITE_NS = 9223372036 * 10**9 + 854775807  # RMW_DURATION_INFINITE
_FOXY_INFINITE = {(2147483647, 4294967295), (2147483647, 2147483647), (9223372036, 854775807)}

_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"}
_LIVELINESS = {
    0: "system_default",
    1: "automatic",
    2: "manual_by_node",
    3: "manual_by_topic",
    4: "unknown",
    5: "best_available",
}


@dataclass(frozen=True)
class QosProfile:
    """One QoS profile, with policy names as rosbag2 (version 9) spells them; durations in ns."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = "automatic"
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    @classmethod
    def from_spec(cls, spec: QosSpec) -> QosProfile:
        """Return the profile of a contract QoS spec (other policies at their defaults)."""
        return cls(history=spec.history, depth=spec.depth, reliability=spec.reliability, durability=spec.durability)

    def as_dict(self) -> dict[str, object]:
        """Return the profile as rosbag2's version-9 YAML mapping."""
        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": _duration(self.deadline_ns),
            "lifespan": _duration(self.lifespan_ns),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": _duration(self.liveliness_lease_duration_ns),
            "avoid_ros_namespace_conventions": self.avoid_ros_namespace_conventions,
        }


def _duration(ns: int) -> dict[str, int]:
    return {"sec": ns // 10**9, "nsec": ns % 10**9}


def _dump_one(p: QosProfile) -> str:
    def dur(name: str, ns: int) -> str:
        d = _duration(ns)
        return f"  {name}:\n    sec: {d['sec']}\n    nsec: {d['nsec']}\n"

    return (
        f"- history: {p.history}\n  depth: {p.depth}\n  reliability: {p.reliability}\n"
        f"  durability: {p.durability}\n"
        + dur("deadline", p.deadline_ns)
        + dur("lifespan", p.lifespan_ns)
        + f"  liveliness: {p.liveliness}\n"
        + dur("liveliness_lease_duration", p.liveliness_lease_duration_ns)
        + f"  avoid_ros_namespace_conventions: {'true' if p.avoid_ros_namespace_conventions else 'false'}"
    )


def dump_offered(profiles: Iterable[QosProfile]) -> str:
    """Return profiles as the ``offered_qos_profiles`` string (YAML list, as yaml-cpp dumps it)."""
    items = [_dump_one(p) for p in profiles]
    return "\n".join(items) if items else "[]"


def _policy(value: object, table: dict[int, str]) -> str:
    if isinstance(value, bool):
        raise ValueError(f"bad policy {value!r}")
    if isinstance(value, int):
        return table.get(value, "unknown")
    text = str(value).lower()
    if text not in table.values():
        raise ValueError(f"unknown policy {value!r}")
    return text


def _parse_duration(value: object) -> int:
    if not isinstance(value, dict):
        return INFINITE_NS
    sec, nsec = int(value.get("sec", 0)), int(value.get("nsec", 0))
    if (sec, nsec) in _FOXY_INFINITE:
        return INFINITE_NS
    return sec * 10**9 + nsec


def parse_offered(text: str | Sequence[dict] | None) -> list[QosProfile]:
    """Return the profiles of an ``offered_qos_profiles`` value (version-9 strings or older integers)."""
    if not text:
        return []
    try:
        items = yaml.safe_load(text) if isinstance(text, str) else list(text)
    except yaml.YAMLError as exc:
        raise BagReadError(f"offered_qos_profiles is not YAML: {exc}") from None
    if not items:
        return []
    out = []
    try:
        for item in items:
            out.append(
                QosProfile(
                    history=_policy(item.get("history", 1), _HISTORY),
                    depth=int(item.get("depth", 0)),
                    reliability=_policy(item.get("reliability", 1), _RELIABILITY),
                    durability=_policy(item.get("durability", 2), _DURABILITY),
                    deadline_ns=_parse_duration(item.get("deadline")),
                    lifespan_ns=_parse_duration(item.get("lifespan")),
                    liveliness=_policy(item.get("liveliness", 1), _LIVELINESS),
                    liveliness_lease_duration_ns=_parse_duration(item.get("liveliness_lease_duration")),
                    avoid_ros_namespace_conventions=bool(item.get("avoid_ros_namespace_conventions", False)),
                )
            )
    except (AttributeError, TypeError, ValueError) as exc:
        raise BagReadError(f"offered_qos_profiles is malformed: {exc}") from None
    return out


def adapt_request(offers: Sequence[QosProfile], depth: int = 5000) -> QosProfile:
    """Return the subscription profile that matches every offer (rosbag2's ``adapt_request_to_offers``).

    Reliable only if every publisher offers reliable, transient-local only if every one does; the
    history is keep-last with a deep queue so that a busy moment drops nothing.
    """
    reliable = bool(offers) and all(o.reliability == "reliable" for o in offers)
    transient = bool(offers) and all(o.durability == "transient_local" for o in offers)
    return QosProfile(
        history="keep_last",
        depth=depth,
        reliability="reliable" if reliable else "best_effort",
        durability="transient_local" if transient else "volatile",
    )


def adapt_offers(offers: Sequence[QosProfile]) -> QosProfile:
    """Return the profile a replay publisher offers (rosbag2's ``adapt_offer_to_recorded_offers``).

    When every recorded offer has the same compatibility policies, the first one (with its depth);
    otherwise, or with none recorded, the default reliable/volatile keep-last 10.
    """
    if not offers:
        return QosProfile()
    first = offers[0]
    same = all(
        (o.reliability, o.durability, o.deadline_ns, o.liveliness, o.liveliness_lease_duration_ns)
        == (
            first.reliability,
            first.durability,
            first.deadline_ns,
            first.liveliness,
            first.liveliness_lease_duration_ns,
        )
        for o in offers
    )
    if not same:
        return QosProfile()
    if first.history not in ("keep_last", "keep_all") or first.depth <= 0:
        return replace(first, history="keep_last", depth=10)
    return first
