"""Inspect and repair recordings: :func:`info` (like ``ros2 bag info``) and :func:`repair`."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import BagError, MessageDefinitionError
from .chunks import ReadLimits
from .reader import BagReader, DamagedChunk
from .writer import BagWriter

__all__ = ["BagInfo", "RepairReport", "TopicSummary", "format_info", "info", "repair"]


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a recording."""

    name: str
    type: str
    count: int
    rate_hz: float
    serialization_format: str
    qos: str  # e.g. "reliable, keep_last(10), volatile"


@dataclass(frozen=True)
class BagInfo:
    """What ``softarm info`` prints."""

    path: str
    size_bytes: int
    complete: bool
    truncated_bytes: int
    profile: str
    library: str
    start_ns: int
    end_ns: int
    duration_s: float
    message_count: int
    topics: list[TopicSummary] = field(default_factory=list)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    chunks: int = 0
    damaged_chunks: list[DamagedChunk] = field(default_factory=list)
    lost_messages: int | None = 0  # messages in damaged chunks (None: some count unknown)


def info(path: str | os.PathLike[str], limits: ReadLimits | None = None) -> BagInfo:
    """Summarise a recording: duration, topics, types, counts, rates, metadata.

    Parameters
    ----------
    path:
        The MCAP file.
    limits:
        The reader's decompression bounds (default: the package's ``bag.*``).

    Returns
    -------
    The summary (raises :class:`~softarm_ros.errors.BagReadError` for an unreadable or refused file).
    """
    with BagReader(path, limits) as reader:
        duration = reader.duration_ns * 1e-9
        topics = []
        for t in sorted(reader.topics.values(), key=lambda t: t.name):
            rate = (t.count - 1) / duration if duration > 0 and t.count > 1 else 0.0
            qos = ", ".join(f"{q.reliability}, {q.history}({q.depth}), {q.durability}" for q in t.offered_qos[:1])
            topics.append(TopicSummary(t.name, t.type, t.count, rate, t.serialization_format, qos or "-"))
        return BagInfo(
            path=str(path),
            size_bytes=reader.size,
            complete=reader.complete,
            truncated_bytes=reader.truncated_bytes,
            profile=reader.profile,
            library=reader.library,
            start_ns=reader.start_ns,
            end_ns=reader.end_ns,
            duration_s=duration,
            message_count=reader.message_count,
            topics=topics,
            metadata=list(reader.metadata),
            chunks=reader.chunk_count,
            damaged_chunks=list(reader.damaged_chunks),
            lost_messages=reader.lost_messages,
        )


def format_info(bag: BagInfo, metadata_values: bool = False) -> str:
    """Return the summary as text, laid out like ``ros2 bag info``."""
    state = (
        "complete (summary and index)"
        if bag.complete
        else (f"UNFINISHED (no summary; {bag.truncated_bytes} trailing bytes unreadable) - see softarm bag repair")
    )
    if bag.damaged_chunks:
        lost = "an unknown number of" if bag.lost_messages is None else str(bag.lost_messages)
        state = (
            f"DAMAGED: {len(bag.damaged_chunks)} of {bag.chunks} chunks unreadable, {lost} messages lost "
            f"(file otherwise {state}) - see softarm bag repair"
        )
    lines = [
        f"Files:             {bag.path}",
        f"Bag size:          {bag.size_bytes / 1024**2:.3f} MiB",
        "Storage id:        mcap",
        f"Profile:           {bag.profile}   (writer: {bag.library})",
        f"State:             {state}",
        f"Duration:          {bag.duration_s:.3f} s",
        f"Start:             {bag.start_ns / 1e9:.9f} s",
        f"End:               {bag.end_ns / 1e9:.9f} s",
        f"Messages:          {bag.message_count}",
    ]
    for c in bag.damaged_chunks:
        span = "" if c.start_ns is None else f", log time {c.start_ns * 1e-9:.9f} .. {(c.end_ns or 0) * 1e-9:.9f} s"
        held = "unknown messages" if c.lost is None else ", ".join(f"{n} {t}" for t, n in sorted(c.lost.items()))
        lines.append(f"Damaged chunk:     #{c.index} at byte {c.offset}: {c.reason}{span}; lost: {held or 'none'}")
    lines += [
        "Topic information:",
    ]
    width = max((len(t.name) for t in bag.topics), default=10)
    for t in bag.topics:
        lines.append(
            f"  {t.name:<{width}}  {t.type:<45} {t.count:>8} msgs  {t.rate_hz:9.2f} Hz  "
            f"{t.serialization_format}  [{t.qos}]"
        )
    if bag.metadata:
        lines.append("Metadata:")
        for name, values in bag.metadata:
            if name == "rosbag2" and not metadata_values:
                lines.append("  rosbag2: serialized_metadata (rosbag2 bag metadata, version in the YAML)")
                continue
            lines.append(f"  {name}:")
            for k, v in values.items():
                text = (
                    v
                    if metadata_values or len(v) <= 80 and "\n" not in v
                    else (v.splitlines()[0][:60] + f" ... ({len(v)} chars)")
                )
                lines.append(f"    {k}: {text}")
    return "\n".join(lines)


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair` did."""

    source_complete: bool
    messages: int
    topics: int
    metadata_records: int
    dropped_tail_bytes: int
    damaged_chunks: int = 0
    lost_messages: int | None = 0  # in the damaged chunks (None: unknown)
    warning: str | None = None  # the reader's damage report, if any


def repair(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    compression: str = "zstd",
    chunk_size: int = 1024 * 1024,
    limits: ReadLimits | None = None,
) -> RepairReport:
    """Rewrite a (possibly unfinished or damaged) recording as a complete, indexed one.

    Every message of every intact chunk is kept; damaged chunks are skipped and counted in the report. A file
    refused by the reader's bounds (``limits``, default the package's ``bag.*``) writes no output.
    """
    if Path(src).resolve() == Path(dst).resolve():
        raise BagError(f"repair writes a new file: output {dst} is the input")
    with (
        BagReader(src, limits) as reader,
        BagWriter(dst, compression=compression, chunk_size=chunk_size, overwrite=True) as writer,
    ):
        topics = reader.topics
        for t in topics.values():
            qos_text = None
            for channel_id, ch in reader._channels.items():  # the original offered_qos_profiles text, verbatim
                if channel_id in t.channel_ids:
                    qos_text = ch.metadata.get("offered_qos_profiles")
                    break
            try:
                writer.add_topic(
                    t.name,
                    t.type,
                    offered_qos=qos_text if qos_text is not None else t.offered_qos,
                    type_hash_=t.type_hash,
                    schema=t.schema,
                    schema_encoding=t.schema_encoding or "ros2msg",
                    serialization_format=t.serialization_format or "cdr",
                )
            except MessageDefinitionError as exc:  # a channel without a schema, or of a foreign type name
                raise MessageDefinitionError(f"{src}: topic {t.name}: cannot be written again: {exc}") from None
        kept = 0
        for name, values in reader.metadata:
            if name != "rosbag2":
                writer.add_metadata(name, values)
                kept += 1
        count = 0
        for m in reader.messages():
            writer.write(m.topic, m.data, m.log_time, m.publish_time, m.sequence)
            count += 1
        return RepairReport(
            reader.complete,
            count,
            len(topics),
            kept,
            reader.truncated_bytes,
            len(reader.damaged_chunks),
            reader.lost_messages,
            reader.damage_report(),
        )
