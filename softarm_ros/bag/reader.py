"""Read MCAP recordings (this package's, ``ros2 bag record -s mcap``'s, rosbags'), finished or not.

A finished file (footer and summary) is read through its index, messages in log-time order. An
unfinished one (the writer was killed: no summary, maybe a torn last record) is read by streaming
through the records from the start and stopping at the first incomplete or corrupt one: every chunk
that was completely written is recovered, in file order (which is log-time order for a live recorder).

Every chunk is checked when the file is opened (decompressed, its CRC compared, its records parsed). A
damaged chunk (flipped bits, a bad CRC, a torn compression frame) is skipped, never fatal: it is listed
in :attr:`BagReader.damaged_chunks` with the messages it held (counted from the chunk's message index
records where they are readable), and :meth:`BagReader.damage_report` says so in one line. Every
message of every intact chunk is still read.

Every chunk's stated decompressed size is checked against :class:`~softarm_ros.bag.chunks.ReadLimits` (per chunk
and in all) before it is decompressed: past a bound the file is refused in one line naming the chunk, the size
and the parameter (docs/recordings.md, "Bounds"). Messages are read from the chunks by this module (not by
mcap's reader, whose decompression trusts the stated size and whose log-time order holds every chunk that
overlaps in time): a chunk at a time, the messages still waiting from earlier chunks bounded as well.
"""

from __future__ import annotations

import heapq
import io
import os
import struct
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import TracebackType
from typing import IO, Any, cast

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message, MessageIndex, Metadata, Schema

from ..errors import BagReadError, MessageDefinitionError
from ..messages.cdr import decode
from ..messages.definitions import normalize_type
from ..messages.qos import QosProfile, parse_offered
from .chunks import ReadLimits, chunk_records, decompress_chunk, default_limits, format_bytes, message_times

__all__ = ["BagMessage", "BagReader", "DamagedChunk", "TopicInfo"]

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 20 + 8
# What a message waiting in the log-time merge costs, besides its data: the record's opcode, length, channel id,
# sequence and two times, and the Python objects holding it (a record object, its fields, the heap entry: measured
# 312 bytes for an empty one, counted as 330: docs/recordings.md "Bounds").
_WAITING_COST = 9 + 22 + 330


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: topic, type, times (ns) and the serialized bytes."""

    topic: str
    type: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass(frozen=True)
class DamagedChunk:
    """A chunk that cannot be read (bad CRC, broken compression, unparsable records): skipped."""

    index: int  # position among the file's chunks, from 0
    offset: int  # byte offset of the chunk record
    start_ns: int | None  # message log times it covers (from its index or header), if known
    end_ns: int | None
    reason: str
    lost: dict[str, int] | None  # messages per topic it held (from the message index), None if unknown

    @property
    def lost_messages(self) -> int | None:
        """Return the number of messages lost with this chunk, None if unknown."""
        return None if self.lost is None else sum(self.lost.values())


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

    def __init__(self, path: str | os.PathLike[str], limits: ReadLimits | None = None) -> None:
        """Open ``path`` and read its topics, metadata and statistics (raises :class:`BagReadError`).

        Parameters
        ----------
        path:
            The MCAP file.
        limits:
            How much may be decompressed, per chunk and in all (default: the package's ``bag.*`` defaults).
        """
        self.path = Path(path)
        self.limits = default_limits() if limits is None else limits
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
        self.chunk_count = 0
        self._counts_from_statistics = False
        self.damaged_chunks: list[DamagedChunk] = []
        self._damaged_offsets: dict[int, DamagedChunk] = {}
        self._reader: SeekingReader | None = None  # the indexed reader (None: a scanned file)
        self._chunk_indexes: list[ChunkIndex] = []  # the intact indexed chunks (an indexed file)
        self._chunk_numbers: dict[int, int] = {}  # an indexed chunk's offset -> its position among the chunks
        self._chunk_spans: dict[int, _Span] = {}  # an intact indexed chunk's offset -> its messages' log times
        try:
            self._open()
        except BagReadError:
            self._file.close()
            raise
        except (
            McapError,
            struct.error,
            ValueError,
            EOFError,
            KeyError,
            IndexError,
            OverflowError,
            MemoryError,
            UnicodeDecodeError,
        ) as exc:
            self._file.close()
            raise BagReadError(f"{self.path}: not a readable MCAP file ({_one_line(exc)})") from None

    # ---- context manager ----
    def __enter__(self) -> BagReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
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
        if 8 + 9 + length > self.size:  # (a read of the stated length would allocate it first, file or not)
            raise BagReadError(f"{self.path}: the header record states {length} bytes, more than the file holds")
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
        # no record is longer than the file, and no field within one: mcap's reader reads fields straight from the file
        within = cast(IO[bytes], _WithinFile(self._file, self.size))  # read, seek and tell are all mcap calls
        reader = SeekingReader(within, record_size_limit=self.size)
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
            self._counts_from_statistics = True
        else:
            self._count_by_scan()
        self.metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        self._check_indexed_chunks(summary)
        self._reader = reader
        self.complete = True

    def _check_indexed_chunks(self, summary: Any) -> None:
        """Read every indexed chunk once; drop the damaged ones from the index the reader iterates."""
        intact: list[ChunkIndex] = []
        indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        self.chunk_count = len(indexes)
        total = 0
        for i, ci in enumerate(indexes):
            self._chunk_numbers[ci.chunk_start_offset] = i
            reason = ""
            try:
                if ci.chunk_start_offset + 9 + 1 > self.size:
                    raise ValueError("chunk offset beyond the end of the file")
                self._file.seek(ci.chunk_start_offset)
                head = self._file.read(9)
                opcode, length = struct.unpack("<BQ", head)
                if opcode != Opcode.CHUNK or ci.chunk_start_offset + 9 + length > self.size:
                    raise ValueError("the index points at no complete chunk record")
                body = self._file.read(length)
                chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
                total = self._check_bounds(chunk, i, ci.chunk_start_offset, total)
                span = _span(message_times(decompress_chunk(chunk)))  # record by record: only the bytes held
            except BagReadError:
                raise  # a bound: the file is refused, not one chunk
            except Exception as exc:  # noqa: BLE001 - zstd, lz4, CRC and parse errors alike mean "damaged"
                reason = _reason(exc)
            if reason:
                lost = self._lost_from_index(ci.message_index_offsets, summary.channels)
                self._mark_damaged(
                    DamagedChunk(i, ci.chunk_start_offset, ci.message_start_time, ci.message_end_time, reason, lost)
                )
            else:
                intact.append(ci)
                self._chunk_spans[ci.chunk_start_offset] = span
        summary.chunk_indexes = intact
        self._chunk_indexes = intact

    def _lost_from_index(self, offsets: dict[int, int], channels: dict[int, Channel]) -> dict[str, int] | None:
        """Count a chunk's messages per topic from its message index records (None if unreadable)."""
        lost: dict[str, int] = defaultdict(int)
        by_channel: dict[int, int] = {}
        try:
            for _, offset in sorted(offsets.items()):
                self._file.seek(offset)
                opcode, length = struct.unpack("<BQ", self._file.read(9))
                if opcode != Opcode.MESSAGE_INDEX or offset + 9 + length > self.size:
                    return None
                mi = MessageIndex.read(ReadDataStream(io.BytesIO(self._file.read(length))))
                ch = channels.get(mi.channel_id)
                lost[ch.topic if ch is not None else f"channel {mi.channel_id}"] += len(mi.records)
                by_channel[mi.channel_id] = by_channel.get(mi.channel_id, 0) + len(mi.records)
        except Exception:  # noqa: BLE001 - a damaged index: the count is unknown, not a failure
            return None
        # the statistics count what was written; from here on the counts are of the readable messages
        for cid, n in by_channel.items() if self._counts_from_statistics else ():
            self._counts[cid] = max(0, self._counts.get(cid, 0) - n)
            self.message_count = max(0, self.message_count - n)
        return dict(lost)

    def _check_bounds(self, chunk: Chunk, index: int, offset: int, total: int) -> int:
        """Refuse a chunk whose stated size passes a bound, before decompressing it; return the running total."""
        size = len(chunk.data) if chunk.compression == "" else chunk.uncompressed_size
        lim = self.limits
        where = f"{self.path}: chunk {index} at byte {offset}"
        if size > lim.max_chunk_bytes:
            raise BagReadError(
                f"{where} states {size} bytes decompressed ({format_bytes(size)}), more than bag.max_chunk_bytes = "
                f"{lim.max_chunk_bytes} ({format_bytes(lim.max_chunk_bytes)}): refused before decompressing "
                "(raise the bound for a trusted file: docs/recordings.md, Bounds)"
            )
        total += size
        if total > lim.max_decompressed_bytes:
            raise BagReadError(
                f"{where} brings the decompressed total to {total} bytes ({format_bytes(total)}), more than "
                f"bag.max_decompressed_bytes = {lim.max_decompressed_bytes} "
                f"({format_bytes(lim.max_decompressed_bytes)}): refused before decompressing "
                "(raise the bound for a trusted file: docs/recordings.md, Bounds)"
            )
        return total

    def _mark_damaged(self, chunk: DamagedChunk) -> None:
        if chunk.offset not in self._damaged_offsets:
            self._damaged_offsets[chunk.offset] = chunk
            self.damaged_chunks.append(chunk)

    @property
    def lost_messages(self) -> int | None:
        """Return the messages in damaged chunks (0 when none are damaged, None if some count is unknown)."""
        counts = [c.lost_messages for c in self.damaged_chunks]
        return None if any(n is None for n in counts) else sum(n for n in counts if n is not None)

    def damage_report(self) -> str | None:
        """Return one line naming the damaged chunks and counting the messages lost, or None if all are intact."""
        if not self.damaged_chunks:
            return None
        n = len(self.damaged_chunks)
        lost = self.lost_messages
        counted = "an unknown number of messages" if lost is None else f"{lost} messages"
        which = "; ".join(f"chunk {c.index} at byte {c.offset}: {c.reason}" for c in self.damaged_chunks[:5])
        more = f"; and {n - 5} more" if n > 5 else ""
        return (
            f"{self.path}: {n} damaged chunk{'s' if n > 1 else ''} skipped ({which}{more}); "
            f"{counted} lost, every other chunk read"
        )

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
        """Yield the records of the data section (chunks opened) up to the first incomplete one.

        A complete chunk record that cannot be read is skipped and recorded as damaged (its message
        index records, which follow it, give the messages it held).
        """
        f = self._file
        f.seek(8)
        pos = 8
        chunk_no = 0
        total = 0  # decompressed bytes of this pass, against bag.max_decompressed_bytes
        damaged: DamagedChunk | None = None  # the last damaged chunk, while its message indexes follow
        lost: dict[str, int] = defaultdict(int)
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
            if damaged is not None and opcode != Opcode.MESSAGE_INDEX:
                self._mark_damaged(replace(damaged, lost=dict(lost) if lost else None))
                damaged, lost = None, defaultdict(int)
            try:
                if opcode == Opcode.CHUNK:
                    chunk_no += 1
                    chunk = None
                    try:
                        chunk = Chunk.read(stream)
                        total = self._check_bounds(chunk, chunk_no - 1, pos, total)
                        data = decompress_chunk(chunk)
                        for _ in message_times(data):
                            pass  # the whole chunk parses (else it is damaged) before any record is yielded
                        records: Iterable[Any] = chunk_records(data)
                    except BagReadError:
                        raise
                    except Exception as exc:  # noqa: BLE001 - zstd, lz4, CRC and parse errors alike
                        # the record is complete (its length fits the file): skip it, read on
                        damaged = DamagedChunk(
                            chunk_no - 1,
                            pos,
                            getattr(chunk, "message_start_time", None),
                            getattr(chunk, "message_end_time", None),
                            _reason(exc),
                            None,
                        )
                        records = []
                elif opcode == Opcode.MESSAGE_INDEX and damaged is not None:
                    mi = MessageIndex.read(stream)
                    ch = self._channels.get(mi.channel_id)
                    lost[ch.topic if ch is not None else f"channel {mi.channel_id}"] += len(mi.records)
                    records = []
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
            except BagReadError:
                raise
            except Exception:  # noqa: BLE001 - a corrupt tail (bad CRC, torn compression) ends the scan
                break
            pos += 9 + length
            yield from records
            if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                break
        if damaged is not None:
            self._mark_damaged(replace(damaged, lost=dict(lost) if lost else None))
        if not self.complete:
            self.chunk_count = max(self.chunk_count, chunk_no)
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

    def messages(
        self, topics: Iterable[str] | None = None, start: int | None = None, end: int | None = None
    ) -> Iterator[BagMessage]:
        """Yield messages (optionally of some topics, log time in [start, end) ns), in log-time order."""
        wanted = None if topics is None else set(topics)
        channels = {cid: ch for cid, ch in self._channels.items() if wanted is None or ch.topic in wanted}
        types = {
            cid: (self._schemas[ch.schema_id].name if ch.schema_id in self._schemas else "")
            for cid, ch in channels.items()
        }
        try:
            if self._reader is not None and self.chunk_count:
                if not channels or not self._chunk_indexes:
                    return  # no wanted topic, or no intact chunk left
                source: Iterator[Message] = self._indexed_messages(set(channels), start, end)
            else:  # a scanned file, or an index that lists no chunk (the data section may hold messages)
                source = self._scan_messages(set(channels))
            for m in source:
                ch = channels.get(m.channel_id)
                if ch is None:
                    continue
                if (start is not None and m.log_time < start) or (end is not None and m.log_time >= end):
                    continue
                yield BagMessage(ch.topic, types[m.channel_id], m.log_time, m.publish_time, m.sequence, bytes(m.data))
        except (McapError, struct.error, EOFError, ValueError, KeyError, IndexError, OverflowError, MemoryError) as exc:
            raise BagReadError(f"{self.path}: damaged while reading messages ({_reason(exc)})") from None

    def _indexed_messages(self, channel_ids: set[int], start: int | None, end: int | None) -> Iterator[Message]:
        """Yield the messages of the intact indexed chunks in log-time order, ties in file order (as mcap's reader).

        The chunks are taken by the log times their messages hold (found when the file was opened; the index's
        may lie). A chunk in order within itself that overlaps no other is streamed a record at a time; the
        others are merged, and the messages waiting in the merge may not cost more than ``bag.max_chunk_bytes``.
        """
        chunks = []
        for ci in self._chunk_indexes:
            span = self._chunk_spans[ci.chunk_start_offset]
            if span.first is None or span.last is None:
                continue  # no message in it
            if ci.message_index_offsets and not channel_ids & ci.message_index_offsets.keys():
                continue
            if (start is not None and span.last < start) or (end is not None and span.first >= end):
                continue
            chunks.append((span.first, ci.chunk_start_offset, span.last, span.ordered, ci))
        chunks.sort(key=lambda c: c[:2])
        waiting: list[tuple[int, int, int, Message]] = []  # (log time, chunk offset, record number, message)
        held = 0
        for k, (first, offset, last, ordered, ci) in enumerate(chunks):
            while waiting and waiting[0][:2] < (first, offset):
                msg = heapq.heappop(waiting)[3]
                held -= _WAITING_COST + len(msg.data)
                yield msg
            records = chunk_records(self._read_chunk(ci))
            if not waiting and ordered and (k + 1 == len(chunks) or (last, offset) < chunks[k + 1][:2]):
                yield from (r for r in records if isinstance(r, Message) and r.channel_id in channel_ids)
                continue
            for i, rec in enumerate(records):
                if not isinstance(rec, Message) or rec.channel_id not in channel_ids:
                    continue
                heapq.heappush(waiting, (rec.log_time, offset, i, rec))
                held += _WAITING_COST + len(rec.data)
                if held > self.limits.max_chunk_bytes:
                    raise BagReadError(
                        f"{self.path}: chunks overlapping in time (or out of order within): reading them in "
                        f"log-time order would hold {len(waiting)} messages ({format_bytes(held)}) at once at the "
                        f"chunk at byte {offset}, more than bag.max_chunk_bytes = {self.limits.max_chunk_bytes} "
                        f"({format_bytes(self.limits.max_chunk_bytes)}) (raise the bound for a trusted file: "
                        "docs/recordings.md, Bounds)"
                    )
        while waiting:
            yield heapq.heappop(waiting)[3]

    def _read_chunk(self, ci: ChunkIndex) -> bytes:
        """Return the decompressed records of the indexed chunk ``ci`` (checked when the file was opened)."""
        self._file.seek(ci.chunk_start_offset)
        opcode, length = struct.unpack("<BQ", self._file.read(9))
        if opcode != Opcode.CHUNK or ci.chunk_start_offset + 9 + length > self.size:
            raise ValueError(f"the index points at no complete chunk record at byte {ci.chunk_start_offset}")
        chunk = Chunk.read(ReadDataStream(io.BytesIO(self._file.read(length))))
        # the file may have changed since it was opened
        self._check_bounds(chunk, self._chunk_numbers[ci.chunk_start_offset], ci.chunk_start_offset, 0)
        return decompress_chunk(chunk)

    def decoded(
        self, topics: Iterable[str] | None = None, start: int | None = None, end: int | None = None
    ) -> Iterator[tuple[BagMessage, dict[str, Any]]]:
        """Yield ``(message, decoded dict)`` pairs, decoded with the schema stored in the file.

        Only CDR channels can be decoded: a wanted topic stored in another encoding (protobuf, JSON...) is
        refused before any message is read, and a message that does not decode names the file and its topic.
        """
        infos = self.topics
        wanted = infos.keys() if topics is None else [t for t in topics if t in infos]
        for name in sorted(wanted):
            t = infos[name]
            if t.serialization_format != "cdr":
                raise BagReadError(
                    f"{self.path}: topic {name}: its messages are {t.serialization_format or 'of no encoding'!r} "
                    f"(schema encoding {t.schema_encoding or 'none'!r}, type {t.type or 'none'!r}), not CDR: "
                    "only cdr channels (ROS 2 messages) can be decoded"
                )
        schemas = {t.name: t.schema for t in infos.values()}
        for msg in self.messages(topics, start, end):
            try:
                data = decode(msg.type, msg.data, schemas.get(msg.topic) or None)
            except MessageDefinitionError as exc:
                raise MessageDefinitionError(f"{self.path}: topic {msg.topic}: {_one_line(exc)}") from None
            yield msg, data

    def check_types(self, expected: Mapping[str, str]) -> None:
        """Refuse a recording whose topic of an expected name carries another message type.

        Parameters
        ----------
        expected:
            Message type by topic name (e.g. the contract's); topics absent from the recording are not checked.

        Raises
        ------
        BagReadError
            Naming the file, the topic, the recorded type and the expected one.
        """
        topics = self.topics
        for name, want in sorted(expected.items()):
            t = topics.get(name)
            if t is None or _same_type(t.type, want):
                continue
            raise BagReadError(
                f"{self.path}: topic {name} is recorded as {t.type or 'no type'!r} "
                f"({t.serialization_format or 'no encoding'}), not {want}: not a recording this command can read"
            )


class _WithinFile:
    """A file whose reads never ask for more bytes than remain in it.

    A buffered read of ``n`` bytes allocates ``n`` first; mcap's reader asks for the lengths the records state (a
    3 KB file's schema stating 100 MB of data allocated 100 MB).
    """

    def __init__(self, file: IO[bytes], size: int) -> None:
        self._file = file
        self._size = size

    def read(self, n: int | None = -1) -> bytes:
        """Read at most ``n`` bytes, and never more than remain before the end of the file."""
        left = max(0, self._size - self._file.tell())
        return self._file.read(left if n is None or n < 0 else min(n, left))

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        """Move to ``offset`` (as :meth:`io.IOBase.seek`)."""
        return self._file.seek(offset, whence)

    def tell(self) -> int:
        """Return the position in the file."""
        return self._file.tell()


@dataclass(frozen=True)
class _Span:
    """The log times of a chunk's messages: first, last (None: no message) and whether they never go back."""

    first: int | None
    last: int | None
    ordered: bool


def _span(times: Iterable[int]) -> _Span:
    """Return the :class:`_Span` of a chunk's message log times (read one at a time)."""
    first: int | None = None
    last: int | None = None
    previous = -1
    ordered = True
    for t in times:
        ordered = ordered and t >= previous
        previous = t
        first = t if first is None else min(first, t)
        last = t if last is None else max(last, t)
    return _Span(first, last, ordered)


def _same_type(recorded: str, expected: str) -> bool:
    """Whether two message type names are the same type (``pkg/Name`` is ``pkg/msg/Name``)."""
    try:
        return normalize_type(recorded) == normalize_type(expected)
    except MessageDefinitionError:
        return False


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _reason(exc: BaseException) -> str:
    """Say in a few words why a chunk cannot be read."""
    from mcap.stream_reader import CRCValidationError

    if isinstance(exc, CRCValidationError):
        return "CRC mismatch"
    name = type(exc).__name__
    text = _one_line(exc)
    if "zstd" in name.lower() or "zstd" in text.lower():
        return f"zstd decompression failed ({text[:80]})"
    if "lz4" in name.lower() or "lz4" in text.lower() or "LZ4" in text:
        return f"lz4 decompression failed ({text[:80]})"
    return f"unreadable ({name}: {text[:80]})"
