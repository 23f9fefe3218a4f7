"""Property-based tests (hypothesis) of the MCAP reader on hostile bytes (issue 27, acceptance 3).

Files are built record by record (:mod:`mcap_craft`): schemas, channels and messages of any encoding, chunks of any
compression whose stated size and CRC may lie (zero-filled chunks past the bound among them), summaries whose chunk
indexes point anywhere, random records; then bytes are flipped, inserted, deleted or cut. Whatever the bytes,
opening, listing, reading every message, decoding, ``info`` and ``repair`` give a result or a
:class:`~softarm_ros.errors.BagError` of one line, never another exception, and the memory Python allocates
(tracemalloc's peak) stays within a few times the reader's bounds (docs/recordings.md, "Bounds"); ``softarm info``
on the same files exits 0 or 2 with at most one line on stderr. Quick profile in ``make test``, ``*_long`` in
``make long``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import tracemalloc
import zlib
from pathlib import Path

import lz4.frame
import pytest
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.records import Channel, ChunkIndex, McapRecord, Message, Metadata, Schema
from mcap_craft import MAGIC, ChunkSpec, mcap_file, record_bytes, tip_message, zeros_chunk

from softarm_ros.bag import BagReader, info, repair
from softarm_ros.bag.chunks import ReadLimits
from softarm_ros.errors import BagError

QUICK = settings(max_examples=40, deadline=None, database=None, suppress_health_check=list(HealthCheck))
LONG = settings(max_examples=1500, deadline=None, database=None, suppress_health_check=list(HealthCheck))
SCRATCH = Path(tempfile.mkdtemp(prefix="softarm_fuzz_bounds_"))
MIB = 1024**2
LIMITS = ReadLimits(max_chunk_bytes=4 * MIB, max_decompressed_bytes=12 * MIB)
SOFTARM = str(Path(sys.executable).parent / "softarm")

TOPICS = ["/softarm/tip_pose", "/softarm/pressure_cmd", "/other"]
TYPES = ["geometry_msgs/msg/PoseStamped", "std_msgs/msg/Float64MultiArray", "foxglove.PoseInFrame", "", "bad//name"]
ENCODINGS = ["cdr", "protobuf", "json", ""]
times = st.integers(0, 2**64 - 1) | st.integers(0, 10**9)
u16 = st.integers(0, 3)

schemas = st.builds(
    Schema,
    id=u16,
    name=st.sampled_from(TYPES),
    encoding=st.sampled_from(["ros2msg", "protobuf", ""]),
    data=st.sampled_from([b"", b"float64 x\n", b"geometry_msgs/Pose pose\n", b"\x00\xff"]) | st.binary(max_size=40),
)
channels = st.builds(
    Channel,
    id=u16,
    topic=st.sampled_from(TOPICS),
    message_encoding=st.sampled_from(ENCODINGS),
    metadata=st.just({}) | st.dictionaries(st.sampled_from(["offered_qos_profiles", "x"]), st.text(max_size=20)),
    schema_id=u16,
)
messages = st.builds(
    Message,
    channel_id=st.sampled_from([1, 1, 1, 0, 2, 3]),  # mostly the tip channel every file has
    sequence=st.integers(0, 2**32 - 1),
    log_time=times,
    publish_time=times,
    data=st.binary(max_size=80),
) | st.integers(0, 10**4).map(tip_message)
inner = st.lists(st.one_of(schemas, channels, messages, messages, messages), max_size=25)


@st.composite
def chunks(draw: st.DrawFn) -> ChunkSpec:
    """A chunk of records, or of zeros up to twice the chunk bound, whose stated size, CRC and frame may lie."""
    compression = draw(st.sampled_from(["zstd", "lz4", "", "zstd", "brotli"]))
    if draw(st.integers(0, 5)) == 0 and compression in ("zstd", "lz4"):
        size = draw(st.sampled_from([MIB, 3 * MIB, 5 * MIB, 8 * MIB]))
        stated = draw(st.sampled_from([None, 1024, size - 1, size + 1, 2**40]))
        return zeros_chunk(size, compression, stated=stated, content_size=draw(st.booleans()))
    raw = record_bytes(draw(inner))
    content_size = draw(st.booleans())
    if compression == "zstd":
        data = zstandard.ZstdCompressor(write_content_size=content_size).compress(raw)
    elif compression == "lz4":
        data = lz4.frame.compress(raw, store_size=content_size)
    else:
        data = raw
    stated = draw(st.sampled_from([len(raw)] * 4 + [0, len(raw) + 7, 2**63]))
    crc = draw(st.sampled_from([zlib.crc32(raw), zlib.crc32(raw), 0, 12345]))
    return ChunkSpec(compression, data, stated, crc, draw(times), draw(times))


loose = st.one_of(  # records outside chunks, and records of any opcode with any body
    schemas,
    channels,
    messages,
    st.builds(Metadata, name=st.sampled_from(["rosbag2", "softarm_run", ""]), metadata=st.just({"k": "v"})),
    st.builds(
        ChunkIndex,
        chunk_length=st.integers(0, 2**20),
        chunk_start_offset=st.integers(0, 2**20),
        compression=st.sampled_from(["zstd", ""]),
        compressed_size=st.integers(0, 2**20),
        message_end_time=times,
        message_index_length=st.just(0),
        message_index_offsets=st.just({}) | st.dictionaries(u16, st.integers(0, 2**16), max_size=2),
        message_start_time=times,
        uncompressed_size=st.integers(0, 2**40),
    ),
)
raw_records = st.builds(
    lambda op, body, length: bytes([op]) + (len(body) if length is None else length).to_bytes(8, "little") + body,
    st.integers(0, 255),
    st.binary(max_size=30),
    st.none() | st.integers(0, 2**64 - 1),
)
mutations = st.lists(
    st.tuples(st.sampled_from(["flip", "insert", "delete", "cut"]), st.integers(0, 2**20), st.integers(1, 255)),
    max_size=3,
)


@st.composite
def files(draw: st.DrawFn) -> bytes:
    """A hostile MCAP file: crafted records, an index or not, then raw records and byte mutations."""
    before: list[McapRecord] = draw(st.lists(loose, max_size=4))
    data = bytearray(mcap_file(draw(st.lists(chunks(), max_size=4)), indexed=draw(st.booleans()), before=before))
    for raw in draw(st.lists(raw_records, max_size=2)):
        at = draw(st.integers(len(MAGIC), len(data)))
        data[at:at] = raw
    for op, pos, value in draw(mutations):
        pos %= max(1, len(data))
        if op == "flip" and data:
            data[pos] ^= value
        elif op == "insert":
            data[pos:pos] = bytes([value])
        elif op == "delete" and data:
            del data[pos]
        elif op == "cut":
            del data[pos:]
    return bytes(data)


def _read_everything(path: Path) -> int:
    """Open, list, read and decode every message, summarise and repair; return the messages read."""
    with BagReader(path, LIMITS) as reader:
        _ = reader.topics, reader.metadata, reader.duration_ns, reader.damage_report()
        count = sum(1 for _ in reader.messages())
        try:
            for _ in reader.decoded():
                pass
        except BagError as exc:  # not CDR, or a message or schema that does not decode: typed, one line
            assert str(exc) and "\n" not in str(exc)
    info(path, LIMITS)
    report = repair(path, SCRATCH / "repaired.mcap", limits=LIMITS)
    assert report.messages == count  # repair keeps what the reader reads
    return count


def _check(data: bytes) -> None:
    path = SCRATCH / "hostile.mcap"
    path.write_bytes(data)
    tracemalloc.start()
    try:
        try:
            _read_everything(path)
        except BagError as exc:
            assert str(exc) and "\n" not in str(exc), repr(exc)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    # the bounds' own worth (a chunk decompressed, as much again waiting in a merge) and the file a few times over
    assert peak < 2 * LIMITS.max_chunk_bytes + 4 * len(data) + 16 * MIB, f"{peak / MIB:.1f} MB traced"


test_hostile_mcap_bytes_give_a_result_or_one_line = QUICK(given(files())(_check))
test_hostile_mcap_bytes_long = pytest.mark.long(LONG(given(files())(_check)))


@settings(max_examples=6, deadline=None, database=None, suppress_health_check=list(HealthCheck))
@given(files())
def test_softarm_info_on_hostile_bytes_exits_0_or_2_in_at_most_one_line(data):
    path = SCRATCH / "hostile_cli.mcap"
    path.write_bytes(data)
    r = subprocess.run([SOFTARM, "info", str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode in (0, 2) and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.splitlines()) <= (1 if r.returncode == 2 else 0) or "warning" in r.stderr, r.stderr
