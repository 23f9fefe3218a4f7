"""Read MCAP recordings (this package's, ``ros2 bag record -s mcap``'s, rosbags'), finished or not.

A finished file (footer and summary) is read through its index, messages in log-time order. An
unfinished one (the writer was killed: no summary, maybe a torn last record) is read by streaming
through the records from the start and stopping at the first incomplete or corrupt one: every chunk
that was completely written is recovered, in file order (which is log-time order for a live recorder).
"""

from __future__ import annotations

import io
import os
import struct
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from ..errors import BagReadError
from .cdr import decode
from .qos import QosProfile, parse_offered

__all__ = ["BagMessage", "BagReader", "TopicInfo"]

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 20 + 8


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: topic, type, times (ns) and the serialized bytes."""

    topic: str
    type: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class TopicInfo:
    """What a recording says about one topic."""

    name: str
    type: str
    serialization_format: str
    schema_encoding: str
    schema: str
    offered_qos: list[QosProfile]
    type_hash: str
    count: int = 0
    channel_ids: list[int] = field(default_factory=list)


class BagReader:
    """Read one MCAP recording; use as a context manager."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        """Open ``path`` and read its topics, metadata and statistics (raises :class:`BagReadError`)."""
        self.path = Path(path)
        try:
            self._file: IO[bytes] = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise BagReadError(f"{self.path}: cannot open ({exc.strerror or exc})") from None
        self.size = os.fstat(self._file.fileno()).st_size
        self.profile = ""
        self.library = ""
        self.complete = False
        self.truncated_bytes = 0  # bytes after the last complete record (unfinished files)
        self.message_count = 0
        self.start_ns = 0
        self.end_ns = 0
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._counts: dict[int, int] = defaultdict(int)
        self.metadata: list[tuple[str, dict[str, str]]] = []
        try:
            self._open()
        except BagReadError:
            self._file.close()
            raise
        except (McapError, struct.error, ValueError, EOFError) as exc:
            self._file.close()
            raise BagReadError(f"{self.path}: not a readable MCAP file ({exc})") from None

    # ---- context manager ----
    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Close the file."""
        self._file.close()

    # ---- opening ----
    def _open(self) -> None:
        f = self._file
        if f.read(8) != MAGIC:
            raise BagReadError(f"{self.path}: not an MCAP file (bad magic)")
        header = self._read_header()
        self.profile, self.library = header.profile, header.library
        if self._has_footer():
            try:
                self._open_indexed()
                return
            except (McapError, struct.error, ValueError, KeyError, EOFError):
                pass  # a damaged summary: fall back to the scan
        self._open_scanning()

    def _read_header(self) -> Header:
        head = self._file.read(9)
        if len(head) < 9:
            raise BagReadError(f"{self.path}: truncated before the header record")
        opcode, length = struct.unpack("<BQ", head)
        if opcode != Opcode.HEADER:
            raise BagReadError(f"{self.path}: first record is not an MCAP header")
        body = self._file.read(length)
        return Header.read(ReadDataStream(io.BytesIO(body)))

    def _has_footer(self) -> bool:
        if self.size < 8 + _FOOTER_LEN:
            return False
        self._file.seek(self.size - _FOOTER_LEN)
        tail = self._file.read(_FOOTER_LEN)
        self._file.seek(0)
        return tail[-8:] == MAGIC and tail[0] == Opcode.FOOTER

    def _open_indexed(self) -> None:
        reader = SeekingReader(self._file)
        summary = reader.get_summary()
        if summary is None or not summary.channels:
            raise ValueError("no summary")
        self._schemas = dict(summary.schemas)
        self._channels = dict(summary.channels)
        if summary.statistics is not None:
            st = summary.statistics
            self._counts = defaultdict(int, st.channel_message_counts)
            self.message_count = st.message_count
            self.start_ns, self.end_ns = st.message_start_time, st.message_end_time
        else:
            self._count_by_scan()
        self.metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        self._reader = reader
        self.complete = True

    def _count_by_scan(self) -> None:
        first = True
        for msg in self._scan_messages(None):
            self._counts[msg.channel_id] += 1
            self.message_count += 1
            if first:
                self.start_ns = self.end_ns = msg.log_time
                first = False
            self.start_ns = min(self.start_ns, msg.log_time)
            self.end_ns = max(self.end_ns, msg.log_time)

    def _open_scanning(self) -> None:
        first = True
        for rec in self._scan():
            if isinstance(rec, Schema):
                self._schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                self._channels[rec.id] = rec
            elif isinstance(rec, Metadata):
                self.metadata.append((rec.name, dict(rec.metadata)))
            elif isinstance(rec, Message):
                self._counts[rec.channel_id] += 1
                self.message_count += 1
                if first:
                    self.start_ns = self.end_ns = rec.log_time
                    first = False
                self.start_ns = min(self.start_ns, rec.log_time)
                self.end_ns = max(self.end_ns, rec.log_time)
        self._reader = None

    def _scan(self) -> Iterator[Any]:
        """Yield the records of the data section (chunks opened) up to the first incomplete one."""
        f = self._file
        f.seek(8)
        pos = 8
        while True:
            f.seek(pos)
            head = f.read(9)
            if len(head) < 9:
                break
            opcode, length = struct.unpack("<BQ", head)
            if pos + 9 + length > self.size:
                break  # torn record
            body = f.read(length)
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.CHUNK:
                    records: list[Any] = breakup_chunk(Chunk.read(stream), validate_crc=True)
                elif opcode == Opcode.SCHEMA:
                    records = [Schema.read(stream)]
                elif opcode == Opcode.CHANNEL:
                    records = [Channel.read(stream)]
                elif opcode == Opcode.MESSAGE:
                    records = [Message.read(stream, length)]
                elif opcode == Opcode.METADATA:
                    records = [Metadata.read(stream)]
                elif opcode == Opcode.DATA_END:
                    records = [DataEnd.read(stream)]
                elif opcode == Opcode.FOOTER:
                    records = [Footer.read(stream)]
                else:
                    records = []
            except Exception:  # noqa: BLE001 - a corrupt tail (bad CRC, torn compression) ends the scan
                break
            pos += 9 + length
            yield from records
            if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                break
        self.truncated_bytes = max(0, self.size - pos) if not self.complete else 0

    def _scan_messages(self, channel_ids: set[int] | None) -> Iterator[Message]:
        for rec in self._scan():
            if isinstance(rec, Message) and (channel_ids is None or rec.channel_id in channel_ids):
                yield rec

    # ---- what is in it ----
    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Return every topic (channels merged by topic name), with types, QoS and counts."""
        out: dict[str, TopicInfo] = {}
        for cid, ch in sorted(self._channels.items()):
            schema = self._schemas.get(ch.schema_id)
            if ch.topic in out:
                out[ch.topic].channel_ids.append(cid)
                out[ch.topic].count += self._counts.get(cid, 0)
                continue
            try:
                qos = parse_offered(ch.metadata.get("offered_qos_profiles", ""))
            except BagReadError:
                qos = []
            out[ch.topic] = TopicInfo(
                name=ch.topic,
                type=schema.name if schema else "",
                serialization_format=ch.message_encoding,
                schema_encoding=schema.encoding if schema else "",
                schema=schema.data.decode("utf-8", "replace") if schema else "",
                offered_qos=qos,
                type_hash=ch.metadata.get("topic_type_hash", ""),
                count=self._counts.get(cid, 0),
                channel_ids=[cid],
            )
        return out

    def metadata_dict(self, name: str) -> dict[str, str]:
        """Return the last metadata record called ``name`` (empty if none)."""
        found: dict[str, str] = {}
        for n, values in self.metadata:
            if n == name:
                found = values
        return found

    @property
    def duration_ns(self) -> int:
        """Return the time between the first and the last message (log time)."""
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    def messages(self, topics: Iterable[str] | None = None, start: int | None = None,
                 end: int | None = None) -> Iterator[BagMessage]:
        """Yield messages (optionally of some topics, log time in [start, end) ns), in log-time order."""
        wanted = None if topics is None else set(topics)
        channels = {cid: ch for cid, ch in self._channels.items() if wanted is None or ch.topic in wanted}
        types = {cid: (self._schemas[ch.schema_id].name if ch.schema_id in self._schemas else "")
                 for cid, ch in channels.items()}
        try:
            if self._reader is not None:
                names = sorted({ch.topic for ch in channels.values()})
                if not names:
                    return
                source: Iterator[Message] = (
                    m for _, _, m in self._reader.iter_messages(topics=names, starting_at=start, ending_before=end,
                                                                 log_time_order=True)
                )
            else:
                source = self._scan_messages(set(channels))
            for m in source:
                ch = channels.get(m.channel_id)
                if ch is None:
                    continue
                if (start is not None and m.log_time < start) or (end is not None and m.log_time >= end):
                    continue
                yield BagMessage(ch.topic, types[m.channel_id], m.log_time, m.publish_time, m.sequence, bytes(m.data))
        except (McapError, struct.error, EOFError) as exc:
            raise BagReadError(f"{self.path}: damaged while reading messages ({exc})") from None

    def decoded(self, topics: Iterable[str] | None = None, start: int | None = None,
                end: int | None = None) -> Iterator[tuple[BagMessage, dict[str, Any]]]:
        """Yield ``(message, decoded dict)`` pairs, decoded with the schema stored in the file."""
        schemas = {t.name: t.schema for t in self.topics.values()}
        for msg in self.messages(topics, start, end):
            yield msg, decode(msg.type, msg.data, schemas.get(msg.topic) or None)
