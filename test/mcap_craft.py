"""MCAP files built record by record (mcap's own record writers), for the hostile inputs of the reader's tests:
chunks whose compression, stated sizes and records are whatever a test says, indexed (summary and footer) or not.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import lz4.frame
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Schema,
    Statistics,
)

from softarm_ros import contract
from softarm_ros.messages import builders as M
from softarm_ros.messages import encode
from softarm_ros.messages.definitions import schema_text

MAGIC = b"\x89MCAP0\r\n"
GIB = 1024**3
TIP = contract.topic("tip_pose")


def record_bytes(records: Iterable[McapRecord]) -> bytes:
    """The records serialized one after the other."""
    b = RecordBuilder()
    for r in records:
        r.write(b)
    return b.end()


def tip_schema(schema_id: int = 1) -> Schema:
    """The tip pose's schema record (ros2msg, as the package writes it)."""
    return Schema(id=schema_id, name=TIP.type, encoding="ros2msg", data=schema_text(TIP.type).encode())


def tip_channel(channel_id: int = 1, schema_id: int = 1, encoding: str = "cdr", topic: str = TIP.name) -> Channel:
    """A channel of the tip pose topic."""
    return Channel(id=channel_id, topic=topic, message_encoding=encoding, metadata={}, schema_id=schema_id)


def tip_message(i: int, channel_id: int = 1) -> Message:
    """A tip pose message at ``i`` ms."""
    ns = 1_000_000 * i
    data = encode(TIP.type, M.pose_stamped(ns, "softarm_base", [0.0, 0.0, 0.17 + 1e-4 * i], [0, 0, 0, 1]))
    return Message(channel_id=channel_id, sequence=i, log_time=ns, publish_time=ns, data=data)


@dataclass
class ChunkSpec:
    """One chunk as written: compressed bytes, the stated size and CRC, the time range."""

    compression: str
    data: bytes
    uncompressed_size: int
    uncompressed_crc: int = 0
    start: int = 0
    end: int = 0
    messages: int = 0

    def record(self) -> Chunk:
        """The chunk record."""
        return Chunk(
            compression=self.compression,
            data=self.data,
            message_start_time=self.start,
            message_end_time=self.end,
            uncompressed_size=self.uncompressed_size,
            uncompressed_crc=self.uncompressed_crc,
        )


def chunk_of(records: Sequence[McapRecord], compression: str = "zstd", content_size: bool = True) -> ChunkSpec:
    """A truthful chunk holding ``records`` (CRC and size stated), its time range from its messages."""
    raw = record_bytes(records)
    times = [r.log_time for r in records if isinstance(r, Message)] or [0]
    if compression == "zstd":
        data = zstandard.ZstdCompressor(write_content_size=content_size).compress(raw)
    elif compression == "lz4":
        data = lz4.frame.compress(raw, store_size=content_size)
    else:
        data = raw
    n = sum(isinstance(r, Message) for r in records)
    return ChunkSpec(compression, data, len(raw), zlib.crc32(raw), min(times), max(times), n)


def zeros_chunk(
    size: int, compression: str = "zstd", stated: int | None = None, content_size: bool = True
) -> ChunkSpec:
    """A chunk of ``size`` zero bytes compressed piece by piece (never held whole), stating ``stated`` bytes."""
    piece = bytes(16 * 1024 * 1024)
    if compression == "zstd":
        cobj = zstandard.ZstdCompressor(level=1, write_content_size=content_size).compressobj(size=size)
        parts = [cobj.compress(piece[: min(len(piece), size - k)]) for k in range(0, size, len(piece))]
        parts.append(cobj.flush())
    else:
        comp = lz4.frame.LZ4FrameCompressor(content_checksum=False)
        parts = [comp.begin(source_size=size if content_size else 0)]
        parts += [comp.compress(piece[: min(len(piece), size - k)]) for k in range(0, size, len(piece))]
        parts.append(comp.flush())
    return ChunkSpec(compression, b"".join(parts), size if stated is None else stated, 0, 0, 1_000_000)


def mcap_file(
    chunks: Sequence[ChunkSpec],
    indexed: bool = True,
    before: Sequence[McapRecord] = (),
    channel_encoding: str = "cdr",
    schema: Schema | None = None,
) -> bytes:
    """A file: header, a schema (the tip's) and the tip channel, ``before``, the chunks; with ``indexed`` a summary
    and footer."""
    schema = tip_schema() if schema is None else schema
    channel = tip_channel(encoding=channel_encoding, schema_id=schema.id)
    out = bytearray(MAGIC)
    out += record_bytes([Header(profile="ros2", library="mcap_craft"), schema, channel, *before])
    indexes = []
    for c in chunks:
        offset = len(out)
        body = record_bytes([c.record()])
        out += body
        indexes.append(
            ChunkIndex(
                chunk_length=len(body),
                chunk_start_offset=offset,
                compression=c.compression,
                compressed_size=len(c.data),
                message_end_time=c.end,
                message_index_length=0,
                message_index_offsets={},
                message_start_time=c.start,
                uncompressed_size=c.uncompressed_size,
            )
        )
    out += record_bytes([DataEnd(data_section_crc=0)])
    if indexed:
        summary_start = len(out)
        stats = Statistics(
            attachment_count=0,
            channel_count=1,
            channel_message_counts={1: sum(c.messages for c in chunks)},
            chunk_count=len(chunks),
            message_count=sum(c.messages for c in chunks),
            message_end_time=max((c.end for c in chunks), default=0),
            message_start_time=min((c.start for c in chunks), default=0),
            metadata_count=0,
            schema_count=1,
        )
        out += record_bytes([schema, channel, stats, *indexes])
        out += record_bytes([Footer(summary_start=summary_start, summary_offset_start=0, summary_crc=0)])
    else:
        out += record_bytes([Footer(summary_start=0, summary_offset_start=0, summary_crc=0)])
    out += MAGIC
    return bytes(out)
