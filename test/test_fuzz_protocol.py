"""Property-based tests (hypothesis) of the regulator line protocol parser (softarm_ros/hil/protocol.py).

Whatever bytes arrive, the parsers raise only :class:`~softarm_ros.errors.ProtocolError` (a corrupted
line: its :class:`~softarm_ros.errors.ChecksumError`); what the encoders write decodes to what was
encoded; and a line with one byte changed is never read as a different valid message (CRC-16 detects
every error burst up to 16 bits). Quick profile in ``make test``, ``*_long`` in ``make long``.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from softarm_ros.errors import ProtocolError
from softarm_ros.hil import protocol as P

QUICK = settings(max_examples=100, deadline=None, database=None, suppress_health_check=list(HealthCheck))
LONG = settings(max_examples=20000, deadline=None, database=None, suppress_health_check=list(HealthCheck))

seqs = st.integers(0, P.SEQ_MAX)
pressures = st.lists(st.integers(0, 10**9), min_size=P.CHANNELS, max_size=P.CHANNELS)
requests = st.one_of(
    st.tuples(seqs, st.just("SET"), pressures.map(tuple)),
    st.tuples(seqs, st.sampled_from(["ID", "GET", "VENT"]), st.just(())),
)
TOKENS = [
    "R1",
    "R2",
    "OK",
    "ERR",
    "P",
    "ID",
    "SET",
    "GET",
    "VENT",
    "CRC",
    "SYNTAX",
    "0",
    "-1",
    "65535",
    "65536",
    "99999999999",
    "1e5",
    "",
    " ",
    "*",
    "-",
    "+5",
    "x",
]
bodies = st.lists(
    st.one_of(
        st.sampled_from(TOKENS),
        st.integers(-(10**12), 10**12).map(str),
        st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126, blacklist_characters="*"), max_size=6),
    ),
    max_size=9,
).map(" ".join)


def _decode_both(line: bytes) -> tuple[object, object]:
    """Decode as a request and as a reply; each is a message or the ProtocolError it raised."""
    out = []
    for decode in (P.decode_request, P.decode_reply):
        try:
            out.append(decode(line))
        except ProtocolError as exc:
            assert P.error_code(exc) in P.ERROR_CODES
            out.append(exc)
    return out[0], out[1]


def _check_random_bytes(line: bytes) -> None:
    _decode_both(line)


def _check_framed_body(body: str) -> None:
    try:
        line = P.frame(body)
    except ProtocolError:
        return
    _decode_both(line)


def _check_request_round_trip(req: tuple) -> None:
    seq, verb, args = req
    line = P.encode_request(seq, verb, args)
    assert len(line) <= P.MAX_LINE
    assert P.decode_request(line) == P.Request(seq, verb, tuple(args))


def _check_reply_round_trip(seq: int, values: list[int], status: int) -> None:
    try:
        line = P.encode_pressure_reply(seq, values, status)
    except ProtocolError:  # too long for one line: refused when encoding, never sent
        return
    reply = P.decode_reply(line)
    assert (reply.seq, reply.kind, reply.pressures, reply.status) == (seq, "P", tuple(values), status)


def _check_one_byte_changed(req: tuple, where: int, new: int) -> None:
    seq, verb, args = req
    line = bytearray(P.encode_request(seq, verb, args))
    i = where % (len(line) - 1)  # not the final LF
    if line[i] == new:
        return
    line[i] = new
    try:
        got = P.decode_request(bytes(line))
    except ProtocolError:
        return
    # accepted: it must be the same message (e.g. a CRC digit written in lower case), never another one
    assert got == P.Request(seq, verb, tuple(args)), (bytes(line), got)


test_random_bytes = QUICK(given(st.binary(max_size=120))(_check_random_bytes))
test_random_bytes_long = pytest.mark.long(LONG(given(st.binary(max_size=120))(_check_random_bytes)))
test_framed_bodies = QUICK(given(bodies)(_check_framed_body))
test_framed_bodies_long = pytest.mark.long(LONG(given(bodies)(_check_framed_body)))
test_request_round_trip = QUICK(given(requests)(_check_request_round_trip))
test_request_round_trip_long = pytest.mark.long(LONG(given(requests)(_check_request_round_trip)))
measured = st.lists(st.integers(-(10**8), 10**9), min_size=P.CHANNELS, max_size=P.CHANNELS)
test_reply_round_trip = QUICK(given(seqs, measured, st.integers(0, 255))(_check_reply_round_trip))
test_reply_round_trip_long = pytest.mark.long(LONG(given(seqs, measured, st.integers(0, 255))(_check_reply_round_trip)))
test_one_byte_changed = QUICK(given(requests, st.integers(0, 200), st.integers(0, 255))(_check_one_byte_changed))
test_one_byte_changed_long = pytest.mark.long(
    LONG(given(requests, st.integers(0, 200), st.integers(0, 255))(_check_one_byte_changed))
)
