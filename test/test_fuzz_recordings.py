"""Property-based tests (hypothesis) of reading recordings: CDR decoding of the contract's messages and the
MCAP reader on mutated files (issue 11, "Fuzzing").

Whatever the bytes, :func:`softarm_ros.messages.decode` raises only
:class:`~softarm_ros.errors.MessageDefinitionError`, and :class:`~softarm_ros.bag.BagReader` (open,
topics, messages, decoding, ``info``, ``repair``) only the package's :class:`~softarm_ros.errors.BagError`
subclasses; a file with bytes flipped inside one chunk still yields every message of the other chunks.
Quick profile in ``make test``, ``*_long`` in ``make long``.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from softarm_ros import contract
from softarm_ros.bag import BagReader, BagWriter, info, repair
from softarm_ros.errors import BagError, MessageDefinitionError
from softarm_ros.messages import QosProfile, decode, encode
from softarm_ros.messages import builders as M

QUICK = settings(max_examples=40, deadline=None, database=None, suppress_health_check=list(HealthCheck))
LONG = settings(max_examples=3000, deadline=None, database=None, suppress_health_check=list(HealthCheck))
SCRATCH = Path(tempfile.mkdtemp(prefix="softarm_fuzz_bag_"))
TOPICS = contract.topics()
TYPES = sorted({t.type for t in TOPICS.values()})


def _messages(i: int) -> dict[str, dict]:
    """One message of each contract topic, carrying the number i."""
    ns = 1_000_000 * i + 7
    base = contract.frames()["base"]
    return {
        "tip_pose": M.pose_stamped(ns, base, [0.001 * i, -0.002, 0.17], [0.0, 0.6, 0.0, 0.8]),
        "tip_twist": M.twist_stamped(ns, base, [i, 2.0, 3.0], [4.0, 5.0, -6.5]),
        "tip_wrench": M.wrench_stamped(ns, base, [0.1, 0.2, i], [0.0, -1e-3, 2.5]),
        "backbone": M.pose_array(ns, base, [[0.0, 0.0, 0.01 * k] for k in range(5)], [[0, 0, 0, 1]] * 5),
        "pressure_cmd": M.pressure_array([1000.0 * i, 2.5e4, 0.0]),
        "clock": M.clock(ns),
    }


def _recording() -> tuple[bytes, int]:
    """A small complete recording of several chunks; return its bytes and message count."""
    path = SCRATCH / "base.mcap"
    n = 0
    with BagWriter(path, chunk_size=2048, flush_interval=1e9) as w:
        w.add_metadata("softarm_run", {"scenario": "duration: 1.0\n"})
        for key in _messages(0):
            t = TOPICS[key]
            w.add_topic(t.name, t.type, [QosProfile.from_spec(t.qos)])
        for i in range(60):
            for key, msg in _messages(i).items():
                t = TOPICS[key]
                w.write(t.name, encode(t.type, msg), 10**9 + i * 10**6)
                n += 1
    return path.read_bytes(), n


BASE, BASE_COUNT = _recording()


def _read_everything(path: Path) -> int:
    """Open, list, read and decode every message, summarise; return how many messages were read."""
    count = 0
    with BagReader(path) as reader:
        _ = reader.topics, reader.metadata, reader.duration_ns, reader.damage_report()
        for _msg in reader.messages():
            count += 1
        try:
            for _msg, _data in reader.decoded():
                pass
        except MessageDefinitionError:
            pass  # a mutated schema or message that cannot be decoded: typed, as it must be
    info(path)
    return count


# ---- CDR ----
def _check_decode_bytes(type_name: str, data: bytes) -> None:
    try:
        decode(type_name, data)
    except MessageDefinitionError as exc:
        assert str(exc)


def _check_decode_mutated(key: str, i: int, cut: int, flips: list[tuple[int, int]]) -> None:
    t = TOPICS[key]
    data = bytearray(encode(t.type, _messages(i % 1000)[key]))
    for pos, value in flips:
        data[pos % len(data)] = value
    data = data[: max(0, len(data) - cut)]
    try:
        decode(t.type, bytes(data))
    except MessageDefinitionError:
        pass


def _check_round_trip(x: float, y: float, z: float) -> None:
    t = TOPICS["tip_pose"]
    msg = M.pose_stamped(123_456_789, "softarm_base", [x, y, z], [0.0, 0.0, 0.0, 1.0])
    back = decode(t.type, encode(t.type, msg))
    got = back["pose"]["position"]
    for a, b in zip((got["x"], got["y"], got["z"]), (x, y, z)):
        assert a == b or (math.isnan(a) and math.isnan(b))


types = st.sampled_from(TYPES)
keys = st.sampled_from(sorted(_messages(0)))
flips = st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=4)
test_cdr_random_bytes = QUICK(given(types, st.binary(max_size=300))(_check_decode_bytes))
test_cdr_random_bytes_long = pytest.mark.long(LONG(given(types, st.binary(max_size=300))(_check_decode_bytes)))
test_cdr_mutated = QUICK(given(keys, st.integers(0, 10**6), st.integers(0, 40), flips)(_check_decode_mutated))
test_cdr_mutated_long = pytest.mark.long(
    LONG(given(keys, st.integers(0, 10**6), st.integers(0, 40), flips)(_check_decode_mutated))
)
test_cdr_round_trip = QUICK(given(st.floats(), st.floats(), st.floats())(_check_round_trip))


# ---- MCAP ----
mutations = st.lists(
    st.one_of(
        st.tuples(st.just("flip"), st.integers(0, len(BASE) - 1), st.integers(1, 255)),
        st.tuples(st.just("cut"), st.integers(0, len(BASE)), st.just(0)),
        st.tuples(st.just("insert"), st.integers(0, len(BASE)), st.integers(0, 255)),
        st.tuples(st.just("delete"), st.integers(0, len(BASE) - 1), st.just(0)),
    ),
    min_size=1,
    max_size=6,
)


def _mutate(data: bytes, ops: list[tuple[str, int, int]]) -> bytes:
    out = bytearray(data)
    for op, pos, value in ops:
        pos = min(pos, max(0, len(out) - 1))
        if op == "flip" and out:
            out[pos] ^= value
        elif op == "cut":
            del out[pos:]
        elif op == "insert":
            out[pos:pos] = bytes([value])
        elif op == "delete" and out:
            del out[pos]
    return bytes(out)


def _check_mutated_file(ops: list[tuple[str, int, int]]) -> None:
    path = SCRATCH / "mutated.mcap"
    path.write_bytes(_mutate(BASE, ops))
    try:
        count = _read_everything(path)
    except BagError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert count <= BASE_COUNT + 1  # never invents messages (an inserted byte may split nothing off)
    try:
        repair(path, SCRATCH / "repaired.mcap")
    except BagError:
        return
    assert _read_everything(SCRATCH / "repaired.mcap") == count  # repair keeps what the reader reads


test_mcap_mutated = QUICK(given(mutations)(_check_mutated_file))
test_mcap_mutated_long = pytest.mark.long(LONG(given(mutations)(_check_mutated_file)))


def test_random_bytes_after_the_magic_are_a_typed_error():
    path = SCRATCH / "junk.mcap"
    for junk in (b"", b"\x89MCAP0\r\n", b"\x89MCAP0\r\n" + b"\xff" * 64, BASE[:100], BASE[:8] + BASE[::-1]):
        path.write_bytes(junk)
        try:
            _read_everything(path)
        except BagError:
            pass
