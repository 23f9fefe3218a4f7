"""The regulator line protocol, version 1 (``R1``): ASCII lines with a CRC-16, spec in docs/regulator-protocol.md.

One request line from the host, one reply line from the device::

    R1 <seq> <VERB> [args...]*<CRC>\\n

``CRC`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor) of every byte
before the ``*``, as four upper-case hex digits. Pressures are integers in Pa (gauge). This module
encodes and decodes both directions; it knows nothing of ports or timing. Errors are typed:
:class:`~softarm_ros.errors.ChecksumError` for a corrupted line, :class:`~softarm_ros.errors.ProtocolError`
for anything else malformed.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from ..errors import ChecksumError, ProtocolError

__all__ = [
    "ARITY",
    "CHANNELS",
    "DEFAULT_LINK_TIMEOUT",
    "ERROR_CODES",
    "LINK_TIMEOUT_MAX_MS",
    "MAX_LINE",
    "STATUS_FAULT",
    "STATUS_LIMIT",
    "STATUS_VENTED",
    "STATUS_WATCHDOG",
    "VERBS",
    "VERSION",
    "DeviceInfo",
    "Reply",
    "Request",
    "crc16",
    "decode_reply",
    "decode_request",
    "encode_error",
    "error_code",
    "encode_id_reply",
    "encode_pressure_reply",
    "encode_request",
    "frame",
    "unframe",
]

VERSION = "R1"
CHANNELS = 3
MAX_LINE = 96  # bytes, LF included; longer lines are discarded by both sides
SEQ_MAX = 65535
VERBS = ("ID", "SET", "GET", "VENT", "LINK")
# how many integer arguments each verb takes (LINK: the device's link timeout in ms, 0 = off)
ARITY = {"ID": 0, "SET": CHANNELS, "GET": 0, "VENT": 0, "LINK": 1}
LINK_TIMEOUT_MAX_MS = 60000  # the largest link timeout a LINK request may set
DEFAULT_LINK_TIMEOUT = 0.5  # s: a device vents by itself after this long without a valid request (section 7)
ERROR_CODES = ("CRC", "VERSION", "SYNTAX", "UNKNOWN", "ARGS", "RANGE", "BUSY")

# status bits of a pressure reply
STATUS_VENTED = 1  # the device is venting (after VENT or its own watchdog) until the next SET
STATUS_LIMIT = 2  # a channel is at its maximum pressure
STATUS_FAULT = 4  # a sensor or valve fault
STATUS_WATCHDOG = 8  # the device's own link watchdog vented it (no valid frame in its timeout)


def crc16(data: bytes) -> int:
    """Return the CRC-16/CCITT-FALSE of ``data`` (check value of ``b"123456789"``: 0x29B1)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def frame(body: str) -> bytes:
    """Return the line for ``body``: ``body*CRC\\n`` in ASCII."""
    raw = body.encode("ascii")
    if b"*" in raw or b"\n" in raw or b"\r" in raw:
        raise ProtocolError(f"a frame body cannot contain '*', CR or LF: {body!r}")
    line = raw + b"*%04X\n" % crc16(raw)
    if len(line) > MAX_LINE:
        raise ProtocolError(f"frame of {len(line)} bytes exceeds {MAX_LINE}")
    return line


_CRC_FIELD = re.compile(rb"[0-9A-F]{4}")


def unframe(line: bytes) -> str:
    """Check one received line (with or without its CR/LF) and return its body."""
    text = line.rstrip(b"\r\n")
    star = text.rfind(b"*")
    if star < 0 or len(text) - star != 5:
        raise ProtocolError(f"no '*CRC' trailer in {line!r}")
    body, crc_text = text[:star], text[star + 1 :]
    if not _CRC_FIELD.fullmatch(crc_text):  # exactly four upper-case hex digits (docs/regulator-protocol.md)
        raise ProtocolError(f"CRC field {crc_text!r} is not four upper-case hex digits")
    crc = int(crc_text, 16)
    if crc16(body) != crc:
        raise ChecksumError(f"CRC mismatch in {line!r}: computed {crc16(body):04X}")
    try:
        return body.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError(f"non-ASCII bytes in {line!r}") from None


def _perr(message: str, code: str = "SYNTAX") -> ProtocolError:
    """Return a ProtocolError carrying the protocol error code a device would answer with."""
    exc = ProtocolError(message)
    exc.code = code  # type: ignore[attr-defined]
    return exc


def error_code(exc: ProtocolError) -> str:
    """Return the ``ERR`` code for a decoding error (``CRC`` for a ChecksumError, else its code or SYNTAX)."""
    if isinstance(exc, ChecksumError):
        return "CRC"
    return getattr(exc, "code", "SYNTAX")


def _split(body: str) -> tuple[int, list[str]]:
    fields = body.split(" ")
    if len(fields) < 3 or "" in fields:
        raise ProtocolError(f"expected 'R1 <seq> <verb> ...', got {body!r}")
    if fields[0] != VERSION:
        raise _perr(f"protocol version {fields[0]!r} is not {VERSION}", "VERSION")
    return _int(fields[1], 0, SEQ_MAX, "seq"), fields[2:]


def _int(text: str, lo: int | None, hi: int | None, what: str) -> int:
    digits = text[1:] if text.startswith("-") else text
    if not digits.isdigit() or len(text) > 10:
        raise ProtocolError(f"{what} {text!r} is not a decimal integer")
    value = int(text)
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ProtocolError(f"{what} {value} outside [{lo}, {hi}]")
    return value


@dataclass(frozen=True)
class Request:
    """One host request: ``verb`` with its integer arguments (SET: three pressures in Pa)."""

    seq: int
    verb: str
    args: tuple[int, ...] = ()


@dataclass(frozen=True)
class DeviceInfo:
    """What a device says about itself in its ``ID`` reply."""

    model: str
    channels: int
    p_max: int  # Pa
    firmware: str


@dataclass(frozen=True)
class Reply:
    """One device reply: measured pressures (``kind == "P"``), identity (``"ID"``) or an error (``"ERR"``)."""

    seq: int
    kind: str
    pressures: tuple[int, ...] = ()
    status: int = 0
    info: DeviceInfo | None = None
    error: str = ""
    detail: str = ""

    @property
    def ok(self) -> bool:
        """Return whether this is an ``OK`` reply."""
        return self.kind != "ERR"


def encode_request(seq: int, verb: str, args: tuple[int, ...] | list[int] = ()) -> bytes:
    """Return the request line for ``verb`` (SET takes three integer pressures in Pa, LINK one timeout in ms)."""
    if verb not in VERBS:
        raise ProtocolError(f"unknown verb {verb!r} (known: {', '.join(VERBS)})")
    want = ARITY[verb]
    if len(args) != want:
        raise ProtocolError(f"{verb} takes {want} arguments, got {len(args)}")
    if not 0 <= seq <= SEQ_MAX:
        raise ProtocolError(f"seq {seq} outside [0, {SEQ_MAX}]")
    parts = [VERSION, str(seq), verb]
    for a in args:
        if isinstance(a, bool) or int(a) != a or a < 0:
            raise ProtocolError(f"{verb} argument {a!r} is not a non-negative integer")
        parts.append(str(int(a)))
    return frame(" ".join(parts))


def decode_request(line: bytes) -> Request:
    """Parse a request line (device side); raises ChecksumError or ProtocolError."""
    seq, fields = _split(unframe(line))
    verb, args = fields[0], fields[1:]
    if verb not in VERBS:
        raise _perr(f"unknown verb {verb!r}", "UNKNOWN")
    want = ARITY[verb]
    if len(args) != want:
        raise _perr(f"{verb} takes {want} arguments, got {len(args)}", "ARGS")
    values = tuple(_int(a, 0, None, f"{verb} argument") for a in args)
    if verb == "LINK" and values[0] > LINK_TIMEOUT_MAX_MS:
        raise _perr(f"LINK timeout {values[0]} ms above {LINK_TIMEOUT_MAX_MS}", "RANGE")
    return Request(seq, verb, values)


def encode_pressure_reply(seq: int, pressures: Sequence[float], status: int = 0) -> bytes:
    """Return ``OK P m1 m2 m3 status`` (the reply to SET, GET, VENT and LINK)."""
    if len(pressures) != CHANNELS:
        raise ProtocolError(f"a pressure reply has {CHANNELS} values, got {len(pressures)}")
    values = " ".join(str(int(round(p))) for p in pressures)
    return frame(f"{VERSION} {seq} OK P {values} {int(status)}")


def encode_id_reply(seq: int, info: DeviceInfo) -> bytes:
    """Return ``OK ID model channels p_max firmware`` (the reply to ID)."""
    for token in (info.model, info.firmware):
        if not token or " " in token:
            raise ProtocolError(f"ID tokens cannot be empty or contain spaces: {token!r}")
    return frame(f"{VERSION} {seq} OK ID {info.model} {info.channels} {info.p_max} {info.firmware}")


def encode_error(seq: int, code: str, detail: str = "") -> bytes:
    """Return ``ERR code [detail]``; ``detail`` is one token without spaces."""
    if code not in ERROR_CODES:
        raise ProtocolError(f"unknown error code {code!r}")
    detail = "_".join(detail.split())[:24]
    return frame(f"{VERSION} {seq} ERR {code}" + (f" {detail}" if detail else ""))


def decode_reply(line: bytes) -> Reply:
    """Parse a reply line (host side); raises ChecksumError or ProtocolError."""
    seq, fields = _split(unframe(line))
    head = fields[0]
    if head == "ERR":
        if len(fields) not in (2, 3) or fields[1] not in ERROR_CODES:
            raise ProtocolError(f"malformed error reply {fields!r}")
        return Reply(seq, "ERR", error=fields[1], detail=fields[2] if len(fields) == 3 else "")
    if head != "OK" or len(fields) < 2:
        raise ProtocolError(f"reply must start with OK or ERR, got {fields!r}")
    kind = fields[1]
    if kind == "P":
        if len(fields) != 3 + CHANNELS:
            raise ProtocolError(f"pressure reply needs {CHANNELS} values and a status, got {fields[2:]!r}")
        values = tuple(_int(v, None, None, "pressure") for v in fields[2 : 2 + CHANNELS])
        return Reply(seq, "P", pressures=values, status=_int(fields[-1], 0, 255, "status"))
    if kind == "ID":
        if len(fields) != 6:
            raise ProtocolError(f"ID reply needs model, channels, p_max, firmware; got {fields[2:]!r}")
        info = DeviceInfo(fields[2], _int(fields[3], 1, 64, "channels"), _int(fields[4], 1, None, "p_max"), fields[5])
        return Reply(seq, "ID", info=info)
    raise ProtocolError(f"unknown reply kind {kind!r}")
