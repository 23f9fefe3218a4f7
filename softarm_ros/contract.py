"""The topic contract (``msg_defs/topics.yaml``): every topic's name, type, QoS, units and frame.

This is the only place that knows topic names and QoS. It imports no ROS: nodes turn a
:class:`QosSpec` into an ``rclpy.qos.QoSProfile`` with ``softarm_ros.nodes.common.qos_profile``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import yaml

from .errors import ContractError
from .paths import msg_defs_path

__all__ = ["QosSpec", "Topic", "frames", "load_contract", "markdown_table", "topic", "topics"]

_RELIABILITY = ("reliable", "best_effort")
_HISTORY = ("keep_last", "keep_all")
_DURABILITY = ("volatile", "transient_local")


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as the contract states it."""

    reliability: str
    history: str
    depth: int
    durability: str


@dataclass(frozen=True)
class Topic:
    """One topic of the contract."""

    key: str
    name: str
    type: str  # e.g. geometry_msgs/msg/PoseStamped
    qos: QosSpec
    units: str
    frame: str
    description: str

    @property
    def package(self) -> str:
        """Return the message package, e.g. ``geometry_msgs``."""
        return self.type.split("/")[0]

    @property
    def message(self) -> str:
        """Return the message name, e.g. ``PoseStamped``."""
        return self.type.split("/")[-1]


@lru_cache(maxsize=4)
def load_contract(path: str | None = None) -> tuple[dict[str, Topic], dict[str, str]]:
    """Read and check the contract; return ``(topics by key, frames)``."""
    file = Path(path) if path else msg_defs_path("topics.yaml")
    try:
        doc = yaml.safe_load(file.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ContractError(f"{file}: cannot read the topic contract ({exc})") from None
    out: dict[str, Topic] = {}
    for key, t in (doc.get("topics") or {}).items():
        try:
            q = t["qos"]
            qos = QosSpec(str(q["reliability"]), str(q["history"]), int(q["depth"]), str(q["durability"]))
            topic_ = Topic(
                key, str(t["name"]), str(t["type"]), qos, str(t["units"]), str(t["frame"]), str(t["description"])
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ContractError(f"{file}: topic '{key}' is malformed ({exc})") from None
        if (
            qos.reliability not in _RELIABILITY
            or qos.history not in _HISTORY
            or qos.durability not in _DURABILITY
            or qos.depth < 1
        ):
            raise ContractError(f"{file}: topic '{key}' has an invalid QoS {qos}")
        if topic_.type.count("/") != 2:
            raise ContractError(f"{file}: topic '{key}' type must be pkg/msg/Name, got {topic_.type}")
        out[key] = topic_
    frames_ = {str(k): str(v) for k, v in (doc.get("frames") or {}).items()}
    if not out or "base" not in frames_ or "tip" not in frames_:
        raise ContractError(f"{file}: needs 'topics' and 'frames: {{base, tip}}'")
    return out, frames_


def topics() -> dict[str, Topic]:
    """Return every topic of the contract, by key."""
    return load_contract()[0]


def topic(key: str) -> Topic:
    """Return one topic by its contract key (``tip_pose``, ``pressure_cmd``...)."""
    all_topics = topics()
    if key not in all_topics:
        raise ContractError(f"topic '{key}' is not in the contract (known: {', '.join(all_topics)})")
    return all_topics[key]


def frames() -> dict[str, str]:
    """Return the frame ids: ``{'base': 'softarm_base', 'tip': 'softarm_tip'}``."""
    return load_contract()[1]


def markdown_table() -> str:
    """Return the contract as a Markdown table (for the README)."""
    rows = ["| topic | type | QoS | units | frame |", "|---|---|---|---|---|"]
    for t in topics().values():
        q = t.qos
        qos = f"{q.reliability}, {q.history}({q.depth}), {q.durability}"
        rows.append(f"| `{t.name}` | `{t.type}` | {qos} | {t.units} | {t.frame or '-'} |")
    return "\n".join(rows)
