"""Links to the pressure regulators: the package's line protocol over a serial port, and Modbus holding registers.

Every link has the same small interface (:class:`RegulatorLink`): ``open`` (returns what the device
says about itself), ``set_pressures``, ``read``, ``vent`` (each returns a :class:`Measurement`) and
``close``. Links never decide what is safe to send: that is :mod:`softarm_ros.hil.safety`'s job;
a link only refuses values it cannot encode. Failures raise :class:`~softarm_ros.errors.LinkError`
(port gone, connection refused), :class:`~softarm_ros.errors.LinkTimeout` (no reply in time),
:class:`~softarm_ros.errors.ChecksumError` (a corrupted reply, skipped) or
:class:`~softarm_ros.errors.DeviceError` (the device refused the request).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from ..errors import ChecksumError, DeviceError, LinkError, LinkTimeout, ProtocolError
from . import protocol
from .protocol import DeviceInfo
from .settings import BridgeSettings, bridge_defaults

if TYPE_CHECKING:  # imported where used: pyserial and pymodbus are needed only by a link of their kind
    import serial
    from pymodbus.client import ModbusSerialClient, ModbusTcpClient

__all__ = [
    "LinkCounters",
    "Measurement",
    "ModbusLink",
    "RegisterMap",
    "RegulatorLink",
    "SerialLink",
    "link_from_settings",
]


@dataclass(frozen=True)
class Measurement:
    """Pressures (Pa gauge) reported by the device, its status bits, and the request's round-trip time (s)."""

    pressures: tuple[float, ...]
    status: int
    rtt: float
    t: float  # time.monotonic() when the reply arrived


@dataclass
class LinkCounters:
    """What went wrong on a link since it was created (kept across reconnects)."""

    exchanges: int = 0
    timeouts: int = 0
    checksum_errors: int = 0
    protocol_errors: int = 0
    device_errors: int = 0
    stray_replies: int = 0  # replies whose seq is not the request's (a late answer to an earlier request)


class RegulatorLink(Protocol):
    """Something that talks to three pressure regulators."""

    name: str
    counters: LinkCounters

    @property
    def is_open(self) -> bool:
        """Return whether the port or connection is open."""

    def open(self) -> DeviceInfo:
        """Open the port or connection and identify the device."""

    def close(self) -> None:
        """Close the port or connection (idempotent)."""

    def set_pressures(self, pressures: Sequence[float]) -> Measurement:
        """Command the three pressures (Pa) and return the measured ones."""

    def read(self) -> Measurement:
        """Return the measured pressures without changing the command."""

    def vent(self) -> Measurement:
        """Vent every chamber to zero gauge and return the measured pressures."""


class SerialLink:
    """The package's line protocol (:mod:`softarm_ros.hil.protocol`) over a serial port (pyserial).

    ``baudrate`` and ``timeout`` (s, one reply) default to ``bridge.baud`` and ``bridge.reply_timeout``.
    """

    def __init__(self, port: str, baudrate: int | None = None, timeout: float | None = None) -> None:
        d = bridge_defaults()
        self.port = port
        self.baudrate = int(d.baud if baudrate is None else baudrate)
        self.timeout = float(d.reply_timeout if timeout is None else timeout)
        self.name = f"serial:{port}@{self.baudrate}"
        self.counters = LinkCounters()
        self._ser: serial.Serial | None = None
        self._seq = 0
        self._buf = b""

    @property
    def is_open(self) -> bool:
        """Return whether the port is open."""
        return self._ser is not None

    def open(self) -> DeviceInfo:
        """Open the port and ask the device for its identity (``ID``)."""
        import serial

        self.close()
        try:
            self._ser = serial.Serial(self.port, self.baudrate, timeout=self.timeout, write_timeout=self.timeout)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open {self.port}: {exc}") from None
        self._buf = b""
        try:
            self._ser.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            self.close()
            raise LinkError(f"{self.port}: {exc}") from None
        reply = self._exchange("ID")
        if reply.kind != "ID" or reply.info is None:
            self.close()
            raise ProtocolError(f"{self.port}: ID answered with {reply.kind}")
        return reply.info

    def close(self) -> None:
        """Close the port."""
        if self._ser is not None:
            try:
                self._ser.close()
            except OSError:
                pass
            self._ser = None

    def set_pressures(self, pressures: Sequence[float]) -> Measurement:
        """Send ``SET`` with the pressures rounded to whole Pa."""
        return self._measurement("SET", tuple(int(round(p)) for p in pressures))

    def read(self) -> Measurement:
        """Send ``GET``."""
        return self._measurement("GET")

    def vent(self) -> Measurement:
        """Send ``VENT``."""
        return self._measurement("VENT")

    def set_link_timeout(self, seconds: float) -> Measurement:
        """Send ``LINK``: the device vents by itself after ``seconds`` without a valid request (0: never).

        Raises DeviceError if the device refuses it (``ERR UNKNOWN`` from a device without ``LINK``)."""
        ms = int(round(float(seconds) * 1000.0))
        if not 0 <= ms <= protocol.LINK_TIMEOUT_MAX_MS:
            raise ProtocolError(f"link timeout {seconds!r} s outside [0, {protocol.LINK_TIMEOUT_MAX_MS / 1000:g}] s")
        return self._measurement("LINK", (ms,))

    def _measurement(self, verb: str, args: tuple[int, ...] = ()) -> Measurement:
        t0 = time.monotonic()
        reply = self._exchange(verb, args)
        t1 = time.monotonic()
        if reply.kind != "P":
            self.counters.protocol_errors += 1
            raise ProtocolError(f"{verb} answered with {reply.kind}")
        return Measurement(tuple(float(p) for p in reply.pressures), reply.status, t1 - t0, t1)

    def _exchange(self, verb: str, args: tuple[int, ...] = ()) -> protocol.Reply:
        import serial

        if self._ser is None:
            raise LinkError(f"{self.port} is not open")
        self._seq = (self._seq + 1) % (protocol.SEQ_MAX + 1)
        line = protocol.encode_request(self._seq, verb, args)
        deadline = time.monotonic() + self.timeout
        try:
            self._ser.write(line)
            while True:
                raw = self._readline(deadline)
                try:
                    reply = protocol.decode_reply(raw)
                except ChecksumError:
                    self.counters.checksum_errors += 1
                    raise
                except ProtocolError:
                    self.counters.protocol_errors += 1
                    raise
                if reply.seq != self._seq and not (reply.kind == "ERR" and reply.error == "CRC"):
                    self.counters.stray_replies += 1
                    continue
                self.counters.exchanges += 1
                if reply.kind == "ERR":
                    self.counters.device_errors += 1
                    raise DeviceError(f"{verb}: device error {reply.error} {reply.detail}".rstrip())
                return reply
        except (serial.SerialException, OSError) as exc:
            if isinstance(exc, LinkError):
                raise
            self.close()
            raise LinkError(f"{self.port}: {exc}") from None

    def _readline(self, deadline: float) -> bytes:
        while True:
            nl = self._buf.find(b"\n")
            if nl >= 0:
                raw, self._buf = self._buf[: nl + 1], self._buf[nl + 1 :]
                if len(raw) > protocol.MAX_LINE:
                    self.counters.protocol_errors += 1
                    continue
                return raw
            if len(self._buf) > protocol.MAX_LINE:
                self._buf = b""  # garbage without a line end
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.counters.timeouts += 1
                raise LinkTimeout(f"{self.port}: no reply within {self.timeout * 1e3:.0f} ms")
            ser = self._ser
            if ser is None:  # closed meanwhile (_exchange checked it was open)
                raise LinkError(f"{self.port} is not open")
            ser.timeout = remaining
            chunk = ser.read(max(1, ser.in_waiting))
            self._buf += chunk


@dataclass(frozen=True)
class RegisterMap:
    """Where a Modbus regulator keeps its values (holding registers, 0-based addresses) and how they scale.

    ``setpoint`` and ``measured`` are the first of three consecutive registers (chambers 1..3);
    ``vent`` is a register written with 1 to vent (-1: the device has none, venting writes zero set-points).
    A register holds ``round(pressure / scale)`` as an unsigned 16-bit count. The defaults are ``bridge.modbus.*``'s.
    """

    setpoint: int = field(default_factory=lambda: bridge_defaults().modbus.setpoint_register)
    measured: int = field(default_factory=lambda: bridge_defaults().modbus.measured_register)
    vent: int = field(default_factory=lambda: bridge_defaults().modbus.vent_register)
    scale: float = field(default_factory=lambda: bridge_defaults().modbus.scale)  # Pa per count
    channels: int = field(default=protocol.CHANNELS)

    def to_counts(self, pressures: Sequence[float]) -> list[int]:
        """Return register counts for pressures (Pa); a value outside 0..65535 counts is a ProtocolError."""
        counts = [int(round(p / self.scale)) for p in pressures]
        for c in counts:
            if not 0 <= c <= 0xFFFF:
                raise ProtocolError(f"count {c} does not fit a 16-bit register (scale {self.scale} Pa/count)")
        return counts

    def to_pressures(self, counts: Sequence[int]) -> tuple[float, ...]:
        """Return pressures (Pa) for register counts."""
        return tuple(float(c) * self.scale for c in counts)


class ModbusLink:
    """Three regulators behind Modbus holding registers (pymodbus), over TCP or RTU on a serial port.

    ``host``, ``port`` and ``unit`` default to ``bridge.modbus.*``, ``baudrate`` and ``timeout`` (s, one reply) to
    ``bridge.baud`` and ``bridge.reply_timeout``; no ``serial_port``: TCP.
    """

    def __init__(
        self,
        registers: RegisterMap,
        host: str | None = None,
        port: int | None = None,
        unit: int | None = None,
        serial_port: str = "",
        baudrate: int | None = None,
        timeout: float | None = None,
    ) -> None:
        d = bridge_defaults()
        host = d.modbus.host if host is None else host
        port = d.modbus.port if port is None else port
        unit = d.modbus.unit if unit is None else unit
        baudrate = d.baud if baudrate is None else baudrate
        timeout = d.reply_timeout if timeout is None else timeout
        self.registers = registers
        self.host, self.tcp_port, self.unit = host, int(port), int(unit)
        self.serial_port, self.baudrate, self.timeout = serial_port, int(baudrate), float(timeout)
        where = f"rtu:{serial_port}@{self.baudrate}" if serial_port else f"tcp:{host}:{self.tcp_port}"
        self.name = f"modbus-{where}/unit {self.unit}"
        self.counters = LinkCounters()
        self._client: ModbusSerialClient | ModbusTcpClient | None = None

    @property
    def is_open(self) -> bool:
        """Return whether the client is connected."""
        return self._client is not None

    def open(self) -> DeviceInfo:
        """Connect and read the measured registers once (Modbus has no standard identity for this)."""
        from pymodbus.client import ModbusSerialClient, ModbusTcpClient

        self.close()
        client: ModbusSerialClient | ModbusTcpClient
        if self.serial_port:
            client = ModbusSerialClient(self.serial_port, baudrate=self.baudrate, timeout=self.timeout, retries=0)
        else:
            client = ModbusTcpClient(self.host, port=self.tcp_port, timeout=self.timeout, retries=0)
        try:
            ok = client.connect()
        except Exception as exc:  # noqa: BLE001 - pymodbus raises several kinds here
            ok = False
            reason = str(exc)
        else:
            reason = "connection refused or port missing"
        if not ok:
            client.close()
            raise LinkError(f"{self.name}: cannot connect ({reason})")
        self._client = client
        self.read()
        return DeviceInfo("modbus", self.registers.channels, 0xFFFF * int(self.registers.scale), "-")

    def close(self) -> None:
        """Close the connection."""
        if self._client is not None:
            try:
                self._client.close()
            except Exception:  # noqa: BLE001 - closing must not raise
                pass
            self._client = None

    def set_pressures(self, pressures: Sequence[float]) -> Measurement:
        """Write the set-point registers (FC 16), then read the measured ones (FC 3)."""
        counts = self.registers.to_counts(pressures)
        t0 = time.monotonic()
        self._call("write_registers", self.registers.setpoint, counts)
        return self._read_measured(t0)

    def read(self) -> Measurement:
        """Read the measured registers."""
        return self._read_measured(time.monotonic())

    def vent(self) -> Measurement:
        """Write zero set-points and, if the map has one, 1 to the vent register."""
        t0 = time.monotonic()
        self._call("write_registers", self.registers.setpoint, [0] * self.registers.channels)
        if self.registers.vent >= 0:
            self._call("write_register", self.registers.vent, 1)
        return self._read_measured(t0)

    def _read_measured(self, t0: float) -> Measurement:
        rr = self._call("read_holding_registers", self.registers.measured, count=self.registers.channels)
        regs = list(rr.registers)
        t1 = time.monotonic()
        if len(regs) != self.registers.channels:
            self.counters.protocol_errors += 1
            raise ProtocolError(f"{self.name}: read {len(regs)} registers, expected {self.registers.channels}")
        self.counters.exchanges += 1
        return Measurement(self.registers.to_pressures(regs), 0, t1 - t0, t1)

    def _call(self, method: str, *args, **kwargs):
        from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException

        if self._client is None:
            raise LinkError(f"{self.name} is not connected")
        try:
            rr = getattr(self._client, method)(*args, device_id=self.unit, **kwargs)
        except ConnectionException as exc:
            self.close()
            raise LinkError(f"{self.name}: {exc}") from None
        except ModbusIOException as exc:
            self.counters.timeouts += 1
            self.close()  # pymodbus cannot tell a late reply from the next one: start a clean connection
            raise LinkTimeout(f"{self.name}: no reply ({exc})") from None
        except (ModbusException, OSError) as exc:
            self.close()
            raise LinkError(f"{self.name}: {exc}") from None
        if rr.isError():
            self.counters.device_errors += 1
            raise DeviceError(f"{self.name}: {method} answered exception code {getattr(rr, 'exception_code', '?')}")
        return rr


def link_from_settings(s: BridgeSettings) -> RegulatorLink:
    """Build the link the bridge's settings describe (``transport``: serial, modbus_tcp, modbus_rtu); opens nothing.

    Parameters
    ----------
    s:
        The bridge's settings (its link fields and ``modbus``).

    Returns
    -------
    A :class:`SerialLink` or a :class:`ModbusLink`, not yet open.
    """
    kind, timeout, modbus = s.transport, s.reply_timeout, s.modbus
    if kind == "serial":
        return SerialLink(s.port, s.baud, timeout)
    registers = RegisterMap(
        setpoint=modbus.setpoint_register,
        measured=modbus.measured_register,
        vent=modbus.vent_register,
        scale=modbus.scale,
    )
    if kind == "modbus_tcp":
        return ModbusLink(registers, host=modbus.host, port=modbus.port, unit=modbus.unit, timeout=timeout)
    if kind == "modbus_rtu":
        return ModbusLink(registers, unit=modbus.unit, serial_port=s.port, baudrate=s.baud, timeout=timeout)
    raise LinkError(f"bridge.transport = {kind!r}: must be serial, modbus_tcp or modbus_rtu")
