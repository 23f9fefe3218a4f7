"""A rosbag2-compatible MCAP writer (no ROS): what ``ros2 bag record -s mcap`` writes, crash-tolerant.

Layout, as rosbag2's MCAP storage plugin writes it (rosbag2_storage_mcap ``mcap_storage.cpp``):
- header profile ``ros2``; one schema per type, encoding ``ros2msg``, data = the concatenated ``.msg``
  text (:func:`softarm_ros.messages.definitions.schema_text`), name ``pkg/msg/Name``;
- one channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (YAML, version-9
  form) and ``topic_type_hash`` (``RIHS01_...``);
- messages with ``log_time`` = receive time and ``publish_time`` = send time, in ns;
- at close a metadata record ``rosbag2`` with ``serialized_metadata`` (the bag's ``metadata.yaml``
  content, version 9), then the summary (schemas, channels, statistics, chunk and metadata indexes).

Durability: chunks (zstd, lz4 or none) are closed, written and flushed to the kernel at least every
``flush_interval`` seconds (and ``fsync``-ed), so a killed process loses at most that much; the
reader reads such an unfinished file and :func:`softarm_ros.bag.repair` completes it. Any OS error
(full disk, unwritable path) raises :class:`~softarm_ros.errors.BagWriteError`, never a silent gap.
"""

from __future__ import annotations

import errno
import os
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import yaml
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as _McapWriter

from .. import __version__
from ..errors import BagReadError, BagWriteError
from ..messages.definitions import normalize_type, schema_text, type_hash
from ..messages.qos import QosProfile, dump_offered, parse_offered

__all__ = ["COMPRESSIONS", "BagWriter", "TopicEntry", "run_metadata"]

COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
METADATA_VERSION = 9  # rosbag2 bag metadata version (Jazzy, Kilted)
ROS_DISTRO = "kilted"


@dataclass
class TopicEntry:
    """A topic registered in a writer."""

    name: str
    type: str
    channel_id: int
    offered_qos: list[QosProfile]
    type_hash: str
    serialization_format: str = "cdr"
    count: int = 0


def _describe(exc: OSError, path: Path) -> str:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"{path}: disk full ({exc.strerror}); the recording stops here"
    if exc.errno == errno.EFBIG:
        return f"{path}: file too large ({exc.strerror})"
    return f"{path}: cannot write ({exc.strerror or exc})"


def run_metadata(scenario: str | os.PathLike[str] | None = None, **extra: str) -> dict[str, str]:
    """Return the run context as MCAP metadata: package version, start time, scenario file text, extras."""
    now_ns = time.time_ns()
    meta = {
        "package": "softarm_ros",
        "package_version": __version__,
        "start_time_ns": str(now_ns),
        "start_time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(now_ns / 1e9)) + f".{now_ns % 10**9:09d}Z",
    }
    if scenario:
        path = Path(scenario)
        meta["scenario_path"] = str(path)
        try:
            meta["scenario"] = path.read_text(encoding="utf-8")
        except OSError as exc:
            meta["scenario"] = f"<unreadable: {exc.strerror}>"
    meta.update({str(k): str(v) for k, v in extra.items()})
    return meta


class BagWriter:
    """Write one MCAP recording (not thread-safe: one writer thread)."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        compression: str = "zstd",
        chunk_size: int = 1024 * 1024,
        flush_interval: float = 0.5,
        fsync: bool = True,
        overwrite: bool = False,
    ) -> None:
        """Open ``path`` for writing (raises :class:`BagWriteError` if it cannot be created)."""
        if compression not in COMPRESSIONS:
            raise BagWriteError(f"compression must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
        self.path = Path(path)
        self.compression = compression
        self.flush_interval = float(flush_interval)
        self._fsync = fsync
        self._topics: dict[str, TopicEntry] = {}
        self._schemas: dict[str, int] = {}
        self._failed: BagWriteError | None = None
        self._closed = False
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        if self.path.exists() and not overwrite and self.path.is_file():
            raise BagWriteError(f"{self.path}: exists already (not overwriting)")
        try:
            if self.path.parent and not self.path.parent.exists():
                self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise BagWriteError(_describe(exc, self.path)) from None
        self._mcap = _McapWriter(
            self._file,
            chunk_size=chunk_size,
            compression=COMPRESSIONS[compression],
            index_types=IndexType.ALL,
            repeat_channels=True,
            repeat_schemas=True,
            use_chunking=True,
            use_statistics=True,
            use_summary_offsets=True,
            enable_crcs=True,
        )
        try:
            self._guard(lambda: self._mcap.start(profile="ros2", library=f"softarm_ros {__version__} (mcap-python)"))
            self._guard(self._file.flush)
        except BagWriteError:
            self._closed = True
            try:
                self._file.close()
            except OSError:
                pass
            raise
        self._last_flush = time.monotonic()

    # ---- context manager ----
    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # ---- internals ----
    def _guard(self, fn: Any) -> Any:
        if self._failed is not None:
            raise self._failed
        if self._closed:
            raise BagWriteError(f"{self.path}: writer is closed")
        try:
            return fn()
        except OSError as exc:
            self._failed = BagWriteError(_describe(exc, self.path))
            raise self._failed from None

    # ---- public API ----
    @property
    def topics(self) -> dict[str, TopicEntry]:
        """Return the registered topics by name."""
        return dict(self._topics)

    def add_topic(
        self,
        name: str,
        type_name: str,
        offered_qos: Iterable[QosProfile] | str | None = None,
        type_hash_: str | None = None,
        schema: str | None = None,
        schema_encoding: str = "ros2msg",
        serialization_format: str = "cdr",
    ) -> TopicEntry:
        """Register a topic (once); ``schema`` defaults to the rosbag2 concatenated definition of the type."""
        if name in self._topics:
            return self._topics[name]
        full = normalize_type(type_name)
        if full not in self._schemas:
            text = schema if schema is not None else schema_text(full)
            self._schemas[full] = self._guard(
                lambda: self._mcap.register_schema(full, schema_encoding, text.encode("utf-8"))
            )
        if isinstance(offered_qos, str):  # kept verbatim (e.g. copied from another recording)
            raw = offered_qos
            try:
                profiles = parse_offered(offered_qos)
            except BagReadError:
                profiles = []
        else:
            profiles = list(offered_qos or [])
            raw = dump_offered(profiles)
        digest = type_hash(full) if type_hash_ is None else type_hash_
        meta = {"offered_qos_profiles": raw, "topic_type_hash": digest}
        channel_id = self._guard(
            lambda: self._mcap.register_channel(name, serialization_format, self._schemas[full], meta)
        )
        entry = TopicEntry(name, full, channel_id, profiles, digest, serialization_format)
        self._topics[name] = entry
        return entry

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None, sequence: int = 0) -> None:
        """Append one serialized message (times in ns); flushes the chunk when ``flush_interval`` has passed."""
        entry = self._topics.get(topic)
        if entry is None:
            raise BagWriteError(f"{self.path}: topic {topic} was not added (add_topic first)")
        pub = log_time if publish_time is None else publish_time
        self._guard(lambda: self._mcap.add_message(entry.channel_id, int(log_time), data, int(pub), sequence))
        entry.count += 1
        self.message_count += 1
        if self.start_ns is None or log_time < self.start_ns:
            self.start_ns = int(log_time)
        if self.end_ns is None or log_time > self.end_ns:
            self.end_ns = int(log_time)
        self.maybe_flush()

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Write a metadata record (string values) now: it survives a crash from here on."""
        values = {str(k): str(v) for k, v in data.items()}
        self._guard(lambda: self._mcap.add_metadata(name, values))
        self.flush()

    def maybe_flush(self, now: float | None = None) -> bool:
        """Flush if ``flush_interval`` seconds have passed since the last flush; return whether it did."""
        now = time.monotonic() if now is None else now
        if now - self._last_flush >= self.flush_interval:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk, write it and its message index, and hand everything to the OS (fsync)."""
        self._guard(self._mcap.flush)
        if self._fsync:
            try:
                os.fsync(self._file.fileno())
            except OSError as exc:
                if exc.errno not in (errno.EINVAL, errno.EROFS, errno.ENOTSUP):
                    self._failed = BagWriteError(_describe(exc, self.path))
                    raise self._failed from None
        self._last_flush = time.monotonic()

    def rosbag2_metadata(self) -> dict[str, Any]:
        """Return the bag metadata as rosbag2 serializes it (``rosbag2_bagfile_information`` content)."""
        start = self.start_ns or 0
        duration = (self.end_ns - start) if self.end_ns is not None else 0
        topics = [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": [p.as_dict() for p in t.offered_qos],
                    "type_description_hash": t.type_hash,
                },
                "message_count": t.count,
            }
            for t in self._topics.values()
        ]
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": topics,
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.path.name],
            "files": [
                {
                    "path": self.path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": self.message_count,
                }
            ],
            "custom_data": {"writer": f"softarm_ros {__version__}", "chunk_compression": self.compression},
            "ros_distro": ROS_DISTRO,
        }

    def close(self) -> None:
        """Finish the file: rosbag2 metadata, summary and index, footer (a failed writer just closes)."""
        if self._closed:
            return
        try:
            if self._failed is None:
                text = yaml.safe_dump(self.rosbag2_metadata(), sort_keys=False, default_flow_style=False)
                self._guard(lambda: self._mcap.add_metadata("rosbag2", {"serialized_metadata": text}))
                self._guard(self._mcap.finish)
                self._guard(self._file.flush)
                if self._fsync:
                    try:
                        os.fsync(self._file.fileno())
                    except OSError:
                        pass
        finally:
            self._closed = True
            try:
                self._file.close()
            except OSError as exc:
                if self._failed is None:
                    self._failed = BagWriteError(_describe(exc, self.path))
                    raise self._failed from None
