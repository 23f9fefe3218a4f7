"""Bounded reading of MCAP chunks: the size limits and a decompression that cannot outgrow them.

A chunk record states its decompressed size; a zstd or lz4 frame may state a content size of its own. Neither is
trusted: the size is checked against :class:`ReadLimits` before anything is decompressed, and the decompression
itself is capped at the stated size, so a lying header yields a damaged chunk, never a large allocation
(docs/recordings.md, "Bounds").
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import CRCValidationError

from ..config import parse_set, settings, settings_keys, validate
from ..errors import ConfigError

__all__ = [
    "ChunkDamage",
    "ReadLimits",
    "chunk_records",
    "decompress_chunk",
    "default_limits",
    "format_bytes",
    "limits_from_sets",
    "message_times",
]

_MIB = 1024**2
_HEAD = struct.Struct("<BQ")  # a record's opcode and length
_MESSAGE = struct.Struct("<HIQQ")  # a message's channel id, sequence, log time and publish time
_LOG_TIME = struct.Struct("<Q")


@dataclass(frozen=True)
class ReadLimits:
    """How much the reader decompresses: per chunk and in all (``bag.*``, config/nodes.yaml)."""

    GROUP: ClassVar[str] = "bag"
    max_chunk_bytes: int
    max_decompressed_bytes: int


def default_limits() -> ReadLimits:
    """Return the package's default limits (config/nodes.yaml, ``bag:``).

    Returns
    -------
    The :class:`ReadLimits` of the package defaults.
    """
    return settings(ReadLimits, {})


def limits_from_sets(items: Iterable[str]) -> ReadLimits:
    """Return the package's limits with ``--set bag.KEY=VALUE`` items applied (the commands that only read).

    Parameters
    ----------
    items:
        ``KEY=VALUE`` texts; each key must be one of the ``bag.*`` bounds.

    Returns
    -------
    The :class:`ReadLimits`.

    Raises
    ------
    ConfigError
        A malformed item, another key (naming the bounds there are) or a value out of range.
    """
    keys = settings_keys(ReadLimits)
    values = dict(parse_set(item) for item in items)
    for key in values:
        if key not in keys:
            raise ConfigError(f"--set {key}: this command takes only the reader's bounds ({', '.join(keys)})")
    return settings(ReadLimits, validate(values, base={}, where="--set"))


class ChunkDamage(ValueError):
    """A chunk's content contradicts its record (more data than stated, a foreign frame size, bad records)."""


def format_bytes(n: int) -> str:
    """Return ``n`` bytes as text with a binary unit (``1.5 GiB``), for the one-line errors.

    Parameters
    ----------
    n:
        A byte count.

    Returns
    -------
    ``"n bytes"`` below a KiB, else the value in KiB, MiB or GiB with one decimal.
    """
    if n < 1024:
        return f"{n} bytes"
    for unit, size in (("GiB", 1024**3), ("MiB", _MIB), ("KiB", 1024)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n} bytes"  # pragma: no cover - the loop always returns


def _read_capped(stream: Any, cap: int) -> bytes:
    """Read at most ``cap`` bytes from a decompressing stream, in pieces (the stream may return short reads)."""
    parts: list[bytes] = []
    got = 0
    while got < cap:
        piece = stream.read(min(cap - got, 4 * _MIB))
        if not piece:
            break
        parts.append(piece)
        got += len(piece)
    return b"".join(parts)


def decompress_chunk(chunk: Chunk) -> bytes:
    """Return the chunk's records, decompressed to at most the size its record states.

    Parameters
    ----------
    chunk:
        A chunk record whose stated ``uncompressed_size`` the caller has checked against its limits.

    Returns
    -------
    The decompressed bytes, their CRC checked (where the record gives one).

    Raises
    ------
    ChunkDamage
        The frame states another size, or decompresses to more than the record states.
    CRCValidationError
        The CRC of the decompressed bytes differs from the record's.
    """
    stated = chunk.uncompressed_size
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "zstd":
        declared = zstandard.frame_content_size(chunk.data)  # -1: the frame does not say
        if declared not in (-1, stated):
            raise ChunkDamage(f"its zstd frame states {declared} bytes, the chunk record {stated}")
        reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data))
        data = _read_capped(reader, stated + 1)
    elif chunk.compression == "lz4":
        declared = lz4.frame.get_frame_info(chunk.data)["content_size"]  # 0: the frame does not say
        if declared not in (0, stated):
            raise ChunkDamage(f"its lz4 frame states {declared} bytes, the chunk record {stated}")
        data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=stated + 1)
    else:
        raise ChunkDamage(f"unknown compression {chunk.compression[:20]!r}")
    if chunk.compression and len(data) > stated:
        raise ChunkDamage(f"it decompresses to more than the {stated} bytes its record states")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise CRCValidationError(expected=chunk.uncompressed_crc, actual=zlib.crc32(data), record=chunk)
    return data


def _walk(data: bytes) -> Iterator[tuple[int, int, int]]:
    """Yield ``(opcode, start, end)`` of each record of a decompressed chunk (its body is ``data[start:end]``)."""
    pos, end = 0, len(data)
    while pos < end:
        if end - pos < 9:
            raise ChunkDamage("a torn record at the end of the chunk")
        opcode, length = _HEAD.unpack_from(data, pos)
        if opcode == 0:
            raise ChunkDamage(f"a record with the invalid opcode 0 at byte {pos} of the chunk")
        start = pos + 9
        if length > end - start:
            raise ChunkDamage(f"a record of {length} bytes runs past the end of the chunk")
        if opcode == Opcode.MESSAGE and length < _MESSAGE.size:
            raise ChunkDamage(f"a message record of {length} bytes, shorter than its fields")
        pos = start + length
        yield opcode, start, pos


def _definition(opcode: int, body: bytes) -> Schema | Channel:
    """Parse a schema or channel record's body (within its stated length: a field past it is damage)."""
    stream = ReadDataStream(io.BytesIO(body))
    return Channel.read(stream) if opcode == Opcode.CHANNEL else Schema.read(stream)


def chunk_records(data: bytes) -> Iterator[Schema | Channel | Message]:
    """Yield the schema, channel and message records of a decompressed chunk, one at a time.

    Parameters
    ----------
    data:
        What :func:`decompress_chunk` returned.

    Returns
    -------
    An iterator over the records (others are skipped, as the MCAP specification says).

    Raises
    ------
    ChunkDamage
        A record with opcode 0 (invalid in MCAP: zeros are no records), one running past the end, a message
        shorter than its fields.
    """
    for opcode, start, end in _walk(data):
        if opcode == Opcode.MESSAGE:
            channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(data, start)
            yield Message(
                channel_id=channel_id,
                sequence=sequence,
                log_time=log_time,
                publish_time=publish_time,
                data=data[start + _MESSAGE.size : end],
            )
        elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
            yield _definition(opcode, data[start:end])


def message_times(data: bytes) -> Iterator[int]:
    """Yield the log times of a decompressed chunk's messages, checking every record as :func:`chunk_records` does.

    Parameters
    ----------
    data:
        What :func:`decompress_chunk` returned.

    Returns
    -------
    An iterator over the log times (ns), in record order (raises :class:`ChunkDamage` as :func:`chunk_records`).
    """
    for opcode, start, end in _walk(data):
        if opcode == Opcode.MESSAGE:
            yield _LOG_TIME.unpack_from(data, start + 6)[0]
        elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
            _definition(opcode, data[start:end])
