"""The regulator line protocol (docs/regulator-protocol.md) and the emulated regulators' physics.

References: the CRC against Python's own ``binascii.crc_hqx`` (an independent CRC-16/CCITT
implementation) and the catalogue check value 0x29B1; the spec's example lines are read from the doc
itself; the regulator lag against the closed form of a first-order step response.
"""

from __future__ import annotations

import binascii
import math
import random
import re

import pytest

from softarm_ros.errors import ChecksumError, ProtocolError
from softarm_ros.hil import protocol as P
from softarm_ros.hil.emulator import CommandLog, RegulatorBank, RegulatorSpec, SerialEmulator


def test_crc_is_ccitt_false_check_value():
    assert P.crc16(b"123456789") == 0x29B1  # the catalogue check value of CRC-16/CCITT-FALSE


def test_crc_matches_binascii_on_random_lines():
    rng = random.Random(6)
    for _ in range(300):
        data = bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, 90)))
        assert P.crc16(data) == binascii.crc_hqx(data, 0xFFFF)


def test_doc_example_lines_decode_and_their_crc_is_right(repo):
    doc = (repo / "docs" / "regulator-protocol.md").read_text(encoding="utf-8")
    lines = set(re.findall(r"(R1 [^*`\n]*\*[0-9A-F]{4})", doc))
    assert len(lines) >= 8
    for line in lines:
        body, crc = line.rsplit("*", 1)
        assert binascii.crc_hqx(body.encode(), 0xFFFF) == int(crc, 16), line
        head = body.split(" ")[2]
        if head in ("OK", "ERR"):
            P.decode_reply(line.encode() + b"\n")
        else:
            P.decode_request(line.encode() + b"\n")
    # the worked example, field by field
    req = P.decode_request(b"R1 7 SET 120000 80000 0*AA16\n")
    assert (req.seq, req.verb, req.args) == (7, "SET", (120000, 80000, 0))
    rep = P.decode_reply(b"R1 7 OK P 119870 80040 0 0*45B2\r\n")  # one CR before LF is tolerated
    assert rep.pressures == (119870, 80040, 0) and rep.status == 0 and rep.ok


def test_encode_decode_round_trip():
    line = P.encode_request(65535, "SET", (0, 1, 600000))
    assert line.endswith(b"\n") and line.count(b"*") == 1
    assert P.decode_request(line) == P.Request(65535, "SET", (0, 1, 600000))
    reply = P.decode_reply(P.encode_pressure_reply(3, (-12, 0, 99999), P.STATUS_VENTED | P.STATUS_LIMIT))
    assert reply.pressures == (-12, 0, 99999) and reply.status == 3
    info = P.DeviceInfo("LAB-BOARD", 3, 250000, "v2.1")
    assert P.decode_reply(P.encode_id_reply(1, info)).info == info
    err = P.decode_reply(P.encode_error(4, "RANGE", "p max"))
    assert not err.ok and err.error == "RANGE" and err.detail == "p_max"


def test_any_single_corrupted_byte_is_detected():
    line = P.encode_request(7, "SET", (120000, 80000, 0))
    for i in range(len(line) - 1):
        for flip in (0x01, 0x10, 0x04):
            bad = bytearray(line)
            bad[i] ^= flip
            if bad[i] == ord("\n"):
                continue
            with pytest.raises(ProtocolError):  # ChecksumError, or a broken trailer
                P.decode_request(bytes(bad))
    with pytest.raises(ChecksumError):
        P.decode_request(b"R1 7 SET 120000 80000 1*AA16\n")


@pytest.mark.parametrize(
    ("body", "code"),
    [
        ("R2 1 GET", "VERSION"),
        ("R1 1 FLY", "UNKNOWN"),
        ("R1 1 SET 1 2", "ARGS"),
        ("R1 1 GET 5", "ARGS"),
        ("R1 1 SET -1 0 0", "SYNTAX"),
        ("R1 1 SET 1.5 0 0", "SYNTAX"),
        ("R1 1  GET", "SYNTAX"),
        ("R1 70000 GET", "SYNTAX"),
    ],
)
def test_malformed_requests_raise_typed_errors_with_codes(body, code):
    with pytest.raises(ProtocolError) as info:
        P.decode_request(P.frame(body))
    assert P.error_code(info.value) == code


def test_encoder_refuses_what_the_protocol_cannot_say():
    for args in [(-1, 0, 0), (1.5, 0, 0), (0, 0)]:
        with pytest.raises(ProtocolError):
            P.encode_request(1, "SET", args)
    with pytest.raises(ProtocolError):
        P.encode_request(1, "BOOM")
    with pytest.raises(ProtocolError):
        P.frame("R1 1 GET*")


def test_regulator_lag_matches_first_order_closed_form():
    tau = 0.04
    bank = RegulatorBank(RegulatorSpec(tau=tau, resolution=0.0))
    t0 = 1000.0
    bank.pressures(t0)
    bank.command([100e3, 50e3, 0.0], t0)
    for t in (0.01, 0.04, 0.1):
        p = bank.pressures(t0 + t)
        assert p[0] == pytest.approx(100e3 * (1 - math.exp(-t / tau)), rel=1e-9)
        assert p[1] == pytest.approx(50e3 * (1 - math.exp(-t / tau)), rel=1e-9)
    p_before = bank.pressures(t0 + 0.1)[0]
    bank.vent(t0 + 0.1)
    assert bank.pressures(t0 + 0.1 + tau)[0] == pytest.approx(p_before * math.exp(-1), rel=1e-9)


def test_regulator_resolution_deadband_and_limit():
    bank = RegulatorBank(RegulatorSpec(tau=0.01, resolution=100.0, deadband=500.0, p_max=200e3))
    t0 = 50.0
    bank.pressures(t0)
    bank.command([12345.0, 250e3, 40.0], t0)
    assert bank.targets() == [12300.0, 200e3, 0.0]
    p = bank.pressures(t0 + 10.0)  # long after: each valve stopped at the deadband's edge
    assert p[0] == pytest.approx(12300.0 - 500.0)
    assert p[1] == pytest.approx(200e3 - 500.0)
    assert p[2] == 0.0  # within the deadband of its set-point from the start: never moved


def test_device_refuses_set_above_its_maximum_and_logs_it():
    bank = RegulatorBank(RegulatorSpec(p_max=150e3))
    emu = SerialEmulator(bank, CommandLog())
    reply = P.decode_reply(emu.handle_line(P.encode_request(5, "SET", (150001, 0, 0))))
    assert reply.error == "RANGE" and reply.seq == 5
    assert bank.targets() == [0.0, 0.0, 0.0]
    bad_crc = emu.handle_line(b"R1 6 GET*0000\n")
    assert P.decode_reply(bad_crc).error == "CRC"
    ok = P.decode_reply(emu.handle_line(P.encode_request(7, "SET", (150000, 0, 0))))
    assert ok.kind == "P" and ok.seq == 7 and ok.status & P.STATUS_LIMIT
    assert [e["valid"] for e in emu.log.entries] == [False, False, True]


def test_link_request_sets_the_device_link_timeout_and_is_range_checked():
    """LINK <ms> (protocol section 4): one argument, 0..60000, answered with a pressure reply; a device's default link
    timeout is 0.5 s (section 7)."""
    assert P.DEFAULT_LINK_TIMEOUT == 0.5
    emu = SerialEmulator(RegulatorBank(RegulatorSpec()), CommandLog())
    assert emu.link_timeout == 0.5
    ok = P.decode_reply(emu.handle_line(P.encode_request(3, "LINK", (250,))))
    assert ok.kind == "P" and ok.seq == 3 and emu.link_timeout == 0.25
    too_long = P.decode_reply(emu.handle_line(P.encode_request(4, "LINK", (60001,))))
    assert too_long.error == "RANGE" and emu.link_timeout == 0.25
    no_arg = P.decode_reply(emu.handle_line(P.frame("R1 5 LINK")))
    assert no_arg.error == "ARGS"
    with pytest.raises(ProtocolError):
        P.encode_request(6, "LINK", ())


def test_regulator_offset_is_added_to_positive_set_points_only():
    """The emulator's calibration error: a set-point p > 0 is delivered (and read) as p + offset, within [0, p_max];
    zero stays zero (vented)."""
    bank = RegulatorBank(RegulatorSpec(tau=0.01, resolution=10.0, offset=-2000.0, p_max=100e3))
    bank.pressures(0.0)
    bank.command([12000.0, 1500.0, 0.0], 0.0)
    assert bank.targets() == [10000.0, 0.0, 0.0]
    bank.command([12000.0, 99e3, 0.0], 1.0)
    assert bank.pressures(11.0) == pytest.approx([10000.0, 97e3, 0.0])
    up = RegulatorBank(RegulatorSpec(offset=5000.0, p_max=100e3))
    up.command([99e3, 0.0, 10.0], 0.0)
    assert up.targets() == [100e3, 0.0, 5010.0]


def _body_with_small_crc() -> bytes:
    """A request body whose CRC is below 0x100 and has a letter digit, so every int() form below parses to it."""
    for i in range(100000):
        body = f"SET 1 {i}".encode()
        crc = P.crc16(body)
        if crc < 0x100 and any(c in "ABCDEF" for c in f"{crc:02X}"):
            return body
    raise AssertionError("no such body")


@pytest.mark.parametrize("form", ["lower", "0x", "plus", "space", "trailing space"])
def test_a_crc_field_must_be_four_upper_case_hex_digits(form):
    """The spec's `crc` is exactly four upper-case hex digits. Python's int(text, 16) also takes lower case, 0x,
    a sign and white space for the same value (a fuzz finding): each is refused, not taken as the right CRC."""
    body = _body_with_small_crc()
    crc = P.crc16(body)
    assert P.unframe(body + f"*{crc:04X}".encode()) == body.decode()
    field = {
        "lower": f"{crc:04x}",
        "0x": f"0x{crc:02X}",
        "plus": f"+{crc:03X}",
        "space": f" {crc:03X}",
        "trailing space": f"{crc:03X} ",
    }[form]
    assert int(field, 16) == crc  # what the old parser accepted
    with pytest.raises(ProtocolError):
        P.unframe(body + f"*{field}".encode() + b"\r\n")
