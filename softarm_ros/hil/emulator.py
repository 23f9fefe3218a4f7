"""Three emulated pressure regulators behind a pseudo-terminal (line protocol) or a Modbus TCP server on loopback.

Each regulator follows its set-point with a first-order lag (time constant ``tau``), after a dead time
(``dead_time``: a set-point, a vent's zero included, reaches the lag that much later on the emulator's clock, a
delay line of timestamped set-points; docs/hil.md, "The emulated chain in bringup"), quantises the
set-point to ``resolution``, misses it by ``offset`` (a calibration error: what it delivers, and its sensor
reads, is set-point + offset), holds still while the error is within ``deadband``, never exceeds
``p_max`` (a SET above it is refused with ``ERR RANGE``), and reports its pressure with Gaussian
sensor noise. Like a device should (docs/regulator-protocol.md, section 7), it vents by itself when no valid
request arrives for its link timeout (``DEFAULT_LINK_TIMEOUT``, 0.5 s; the host may change it with ``LINK``).
Faults can be injected: drop every n-th reply, corrupt the CRC of every n-th reply, disconnect (close the
pty or stop the server) for a while. Every command received, valid or not, is appended to a JSON-lines log
with the time (``time.monotonic()``, the same clock in every process of the machine) and the true pressures
after it, so that a test can prove what did (not) arrive.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import HilError, ProtocolError
from . import protocol
from .protocol import DEFAULT_LINK_TIMEOUT, DeviceInfo
from .transport import RegisterMap

if TYPE_CHECKING:  # imported where used: only the Modbus emulator needs pymodbus
    from pymodbus.server import ModbusSerialServer, ModbusTcpServer

__all__ = [
    "DEFAULT_LINK_TIMEOUT",
    "CommandLog",
    "Faults",
    "ModbusEmulator",
    "RegulatorBank",
    "RegulatorSpec",
    "SerialEmulator",
    "read_log",
]


@dataclass(frozen=True)
class RegulatorSpec:
    """How each emulated regulator behaves."""

    tau: float = 0.04  # s, first-order lag time constant
    resolution: float = 10.0  # Pa, set-point quantisation step (0: none)
    deadband: float = 0.0  # Pa, the valve holds while |set-point - pressure| <= deadband
    p_max: float = 300e3  # Pa gauge, the regulator's maximum
    noise: float = 0.0  # Pa, standard deviation of the sensor noise
    seed: int | None = None
    offset: float = 0.0  # Pa, delivered = set-point + offset for a set-point > 0 (clamped to [0, p_max])
    dead_time: float = 0.0  # s, a set-point reaches the lag this much later (0: at once)


@dataclass(frozen=True)
class Faults:
    """Faults to inject (0 = never)."""

    drop_every: int = 0  # no reply to every n-th request
    corrupt_every: int = 0  # a wrong CRC on every n-th reply
    link_timeout: float = DEFAULT_LINK_TIMEOUT  # s; the device vents itself when no valid frame arrives (0: never)


class RegulatorBank:
    """The pressures of three regulators as a function of time (thread-safe).

    ``_target`` is the set-point the lag follows; ``_commanded`` the newest one received. Without dead time they are
    the same; with it, each received set-point waits in ``_pending`` (due time, set-point) until ``dead_time`` later.
    """

    def __init__(self, spec: RegulatorSpec, channels: int = protocol.CHANNELS) -> None:
        self.spec = spec
        self.channels = channels
        self._p = np.zeros(channels)
        self._target = np.zeros(channels)
        self._commanded = np.zeros(channels)
        self._pending: deque[tuple[float, np.ndarray]] = deque()
        self._t: float | None = None  # time of the last update (the first call sets it)
        self.vented = True
        self.watchdog_tripped = False
        self._rng = np.random.default_rng(spec.seed)
        self._lock = threading.Lock()

    def _advance(self, now: float) -> None:
        # the set-points due by now reach the lag at their own due time (the lag runs up to each, then switches)
        while self._pending and self._pending[0][0] <= now:
            due, target = self._pending.popleft()
            self._relax(due)
            self._target[:] = target
        self._relax(now)

    def _relax(self, now: float) -> None:
        if self._t is None:
            self._t = now
        dt = max(0.0, now - self._t)
        self._t = max(self._t, now)
        if dt == 0.0:
            return
        decay = math.exp(-dt / self.spec.tau) if self.spec.tau > 0 else 0.0
        db = self.spec.deadband
        for i in range(self.channels):
            err0 = self._p[i] - self._target[i]
            if abs(err0) <= db:
                continue  # inside the deadband the valve does not move
            err = err0 * decay
            if abs(err) < db:
                err = math.copysign(db, err0)
            self._p[i] = self._target[i] + err

    def _set_target(self, now: float) -> None:
        """The newest set-point (``_commanded``) reaches the lag now, or ``dead_time`` later."""
        if self.spec.dead_time > 0:
            self._pending.append((now + self.spec.dead_time, self._commanded.copy()))
        else:
            self._target[:] = self._commanded

    def command(self, pressures: Sequence[float], now: float | None = None) -> None:
        """Apply new set-points (Pa), quantised to the resolution, missed by the offset, limited to [0, p_max];
        they reach the lag ``dead_time`` after ``now``."""
        now = time.monotonic() if now is None else now
        res = self.spec.resolution
        with self._lock:
            self._advance(now)
            for i, p in enumerate(pressures):
                q = round(p / res) * res if res > 0 else float(p)
                q = q + self.spec.offset if q > 0 else 0.0  # a set-point of zero exhausts, whatever the offset
                self._commanded[i] = min(max(q, 0.0), self.spec.p_max)
            self._set_target(now)
            self.vented = False
            self.watchdog_tripped = False

    def vent(self, now: float | None = None, watchdog: bool = False) -> None:
        """Exhaust every chamber (set-points zero; through the same valves, so after the dead time too)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            self._advance(now)
            self._commanded[:] = 0.0
            self._set_target(now)
            self.vented = True
            self.watchdog_tripped = watchdog

    def pressures(self, now: float | None = None) -> list[float]:
        """Return the true pressures (Pa) at ``now``."""
        now = time.monotonic() if now is None else now
        with self._lock:
            self._advance(now)
            return [float(v) for v in self._p]

    def targets(self) -> list[float]:
        """Return the newest (quantised) set-points received (Pa; with a dead time the lag follows them later)."""
        with self._lock:
            return [float(v) for v in self._commanded]

    def measure(self, now: float | None = None) -> list[float]:
        """Return the sensed pressures: true pressure plus noise (Pa)."""
        p = self.pressures(now)
        if self.spec.noise > 0:
            with self._lock:
                noise = self._rng.normal(0.0, self.spec.noise, self.channels)
            p = [v + float(n) for v, n in zip(p, noise)]
        return p

    def status(self) -> int:
        """Return the protocol status bits."""
        s = protocol.STATUS_VENTED if self.vented else 0
        if self.watchdog_tripped:
            s |= protocol.STATUS_WATCHDOG
        with self._lock:
            if (self._commanded >= self.spec.p_max).any():
                s |= protocol.STATUS_LIMIT
        return s


class CommandLog:
    """Append-only JSON-lines log of every command received and every fault injected."""

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = Path(path) if path else None
        self.entries: list[dict[str, Any]] = []
        self._fh = self.path.open("a", encoding="utf-8") if self.path else None
        self._lock = threading.Lock()

    def add(self, **entry: Any) -> None:
        """Append one entry (``t`` = time.monotonic() is added)."""
        entry = {"t": time.monotonic(), **entry}
        with self._lock:
            self.entries.append(entry)
            if self._fh is not None:
                self._fh.write(json.dumps(entry) + "\n")
                self._fh.flush()

    def close(self) -> None:
        """Close the file."""
        with self._lock:
            if self._fh is not None:
                self._fh.close()
                self._fh = None


def read_log(path: str | Path) -> list[dict[str, Any]]:
    """Read an emulator log (tolerates a partly written last line)."""
    out = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


class SerialEmulator:
    """The regulators behind a pseudo-terminal speaking the line protocol; ``path`` is the port to open.

    With ``link`` set, a symlink at that path always points at the current pty, so a bridge can
    reconnect after :meth:`disconnect` (which closes the pty and opens a new one later).
    """

    def __init__(
        self,
        bank: RegulatorBank,
        log: CommandLog,
        faults: Faults = Faults(),  # noqa: B008 - frozen dataclass
        link: str | Path | None = None,
        model: str = "SOFTARM-EMU",
        firmware: str = "emu-1",
    ) -> None:
        self.bank, self.log, self.faults = bank, log, faults
        self.link = Path(link) if link else None
        self.link_timeout = float(faults.link_timeout)  # s; LINK requests change it
        self.info = DeviceInfo(model, bank.channels, int(bank.spec.p_max), firmware)
        self.pty_name = ""
        self._master = -1
        self._slave = -1
        self._buf = b""
        self._replies = 0
        self._last_valid = time.monotonic()
        self._stop = threading.Event()
        self._disconnect_for: float | None = None
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = os.pipe()

    @property
    def path(self) -> str:
        """Return the port a client opens: the symlink if any, else the pty."""
        return str(self.link) if self.link else self.pty_name

    def __enter__(self) -> SerialEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> str:
        """Open the pty and start serving; return the port path."""
        self._open_pty()
        self._thread = threading.Thread(target=self._serve, name="regulator-emulator", daemon=True)
        self._thread.start()
        return self.path

    def stop(self) -> None:
        """Stop serving and close the pty."""
        self._stop.set()
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(2.0)
        self._close_pty()
        if self.link is not None and self.link.is_symlink():
            self.link.unlink()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def disconnect(self, duration: float) -> None:
        """Close the pty now (the client sees the port vanish) and open a new one after ``duration`` s."""
        self._disconnect_for = float(duration)
        os.write(self._wake_w, b"d")

    def _open_pty(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line editing, no CR/LF translation
        os.set_blocking(self._master, False)
        self.pty_name = os.ttyname(self._slave)
        self._buf = b""
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()
            tmp.symlink_to(self.pty_name)
            os.replace(tmp, self.link)

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = -1

    def _serve(self) -> None:
        while not self._stop.is_set():
            if self._disconnect_for is not None:
                duration, self._disconnect_for = self._disconnect_for, None
                self._close_pty()
                if self.link is not None and self.link.is_symlink():
                    self.link.unlink()
                self.log.add(fault="disconnect", duration=duration)
                end = time.monotonic() + duration
                while (left := end - time.monotonic()) > 0:  # the cable is out: the device's watchdog still runs
                    if self._stop.wait(min(left, 0.01)):
                        return
                    self._watchdog()
                self._open_pty()
                self._last_valid = time.monotonic()
                self.log.add(fault="reconnect", port=self.pty_name)
            try:
                ready, _, _ = select.select([self._master, self._wake_r], [], [], 0.01)
            except (OSError, ValueError):
                continue
            if self._wake_r in ready:
                os.read(self._wake_r, 64)
            self._watchdog()
            if self._master in ready:
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    continue
                except OSError:
                    continue
                self._buf += data
                while True:
                    nl = self._buf.find(b"\n")
                    if nl < 0:
                        if len(self._buf) > protocol.MAX_LINE:
                            self.log.add(raw=self._buf.decode("latin-1"), valid=False, error="line too long")
                            self._buf = b""
                        break
                    line, self._buf = self._buf[: nl + 1], self._buf[nl + 1 :]
                    reply = self.handle_line(line)
                    if reply:
                        self._send(reply)

    def _watchdog(self) -> None:
        lt = self.link_timeout
        if lt > 0 and not self.bank.vented and time.monotonic() - self._last_valid > lt:
            self.bank.vent(watchdog=True)
            self.log.add(
                fault="device_watchdog_vent", p=self.bank.pressures(), last_valid=self._last_valid, link_timeout=lt
            )

    def _send(self, reply: bytes) -> None:
        try:
            os.write(self._master, reply)
        except OSError:
            pass

    def handle_line(self, line: bytes) -> bytes:
        """Answer one request line (the device's logic, without the pty); b"" means no reply."""
        now = time.monotonic()
        text = line.decode("latin-1").rstrip("\r\n")
        try:
            req = protocol.decode_request(line)
        except ProtocolError as exc:  # ChecksumError included
            self.log.add(raw=text, valid=False, error=str(exc))
            code = protocol.error_code(exc)
            seq = 0
            if code != "CRC":
                fields = text.split("*")[0].split(" ")
                seq = int(fields[1]) if len(fields) > 1 and fields[1].isdigit() and int(fields[1]) < 65536 else 0
            return protocol.encode_error(seq, code)
        if req.verb == "SET" and any(a > self.bank.spec.p_max for a in req.args):
            self.log.add(raw=text, verb=req.verb, args=list(req.args), valid=False, error="over p_max")
            return protocol.encode_error(req.seq, "RANGE", f"p_max={int(self.bank.spec.p_max)}")
        self._last_valid = now
        if req.verb == "SET":
            self.bank.command(req.args, now)
        elif req.verb == "VENT":
            self.bank.vent(now)
        elif req.verb == "LINK":
            self.link_timeout = req.args[0] / 1000.0
        self.log.add(raw=text, verb=req.verb, args=list(req.args), valid=True, p=self.bank.pressures(now))
        if req.verb == "ID":
            reply = protocol.encode_id_reply(req.seq, self.info)
        else:
            reply = protocol.encode_pressure_reply(req.seq, self.bank.measure(now), self.bank.status())
        self._replies += 1
        if self.faults.drop_every and self._replies % self.faults.drop_every == 0:
            self.log.add(fault="drop", seq=req.seq)
            return b""
        if self.faults.corrupt_every and self._replies % self.faults.corrupt_every == 0:
            self.log.add(fault="corrupt", seq=req.seq)
            crc = reply[-5:-1]
            bad = b"%04X" % (int(crc, 16) ^ 0x0001)
            return reply[:-5] + bad + b"\n"
        return reply


class _NullModem:
    """Two pseudo-terminals joined back to back (what a null-modem cable does): bytes written to one slave are read
    from the other. A Modbus RTU server opens ``server_port``, a client ``client_port``."""

    def __init__(self) -> None:
        self._fds: list[int] = []
        ends = []
        for _ in range(2):
            master, slave = os.openpty()
            tty.setraw(slave)
            self._fds += [master, slave]
            ends.append((master, os.ttyname(slave)))
        (self._a, self.server_port), (self._b, self.client_port) = ends
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._relay, name="null-modem", daemon=True)
        self._thread.start()

    def _relay(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._a, self._b], [], [], 0.05)
                for fd in ready:
                    data = os.read(fd, 4096)
                    os.write(self._b if fd == self._a else self._a, data)
            except OSError:
                if self._stop.wait(0.01):
                    return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass


class ModbusEmulator:
    """The regulators behind a Modbus TCP server on 127.0.0.1 (holding registers laid out by a RegisterMap), or
    behind Modbus RTU on a pseudo-terminal (``rtu_link``: a symlink to the port a client opens; RTU framing over a
    null-modem pair of ptys, the server on one end)."""

    def __init__(
        self,
        bank: RegulatorBank,
        log: CommandLog,
        registers: RegisterMap | None = None,  # None: RegisterMap() (bridge.modbus.*'s layout)
        port: int = 0,
        unit: int = 1,
        link_timeout: float = DEFAULT_LINK_TIMEOUT,
        rtu_link: str | Path | None = None,
        baudrate: int = 115200,
    ) -> None:
        self.bank, self.log, self.registers = bank, log, registers if registers is not None else RegisterMap()
        self.rtu_link = Path(rtu_link) if rtu_link else None
        self.baudrate = int(baudrate)
        self._modem: _NullModem | None = None
        self.port, self.unit = int(port), int(unit)
        self.link_timeout = float(link_timeout)  # s; set on the device (no register for it in the map)
        self._last_valid = time.monotonic()
        self._watchdog_task: asyncio.Task | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: ModbusSerialServer | ModbusTcpServer | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    def __enter__(self) -> ModbusEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> int:
        """Start the server in its own thread; return the TCP port it listens on (0 for RTU: see ``path``)."""
        if self.rtu_link is not None:
            self._modem = _NullModem()
            tmp = self.rtu_link.with_name(self.rtu_link.name + ".tmp")
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()
            tmp.symlink_to(self._modem.client_port)
            os.replace(tmp, self.rtu_link)
        self._thread = threading.Thread(target=self._run, name="modbus-emulator", daemon=True)
        self._thread.start()
        if not self._ready.wait(10.0) or self._error is not None:
            raise HilError(f"Modbus emulator did not start: {self._error}")
        return self.port

    @property
    def path(self) -> str:
        """Return where a client connects: the RTU port (symlink), or 127.0.0.1:PORT."""
        return str(self.rtu_link) if self.rtu_link is not None else f"127.0.0.1:{self.port}"

    def stop(self) -> None:
        """Stop the server."""
        if self._loop is not None and self._loop.is_running():
            asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(5.0)
            self._loop.call_soon_threadsafe(self._loop.stop)
        if self._thread is not None:
            self._thread.join(5.0)
        if self._modem is not None:
            self._modem.close()
            if self.rtu_link is not None and self.rtu_link.is_symlink():
                self.rtu_link.unlink()

    def disconnect(self, duration: float) -> None:
        """Stop the server now and listen again on the same port after ``duration`` s."""
        if self._loop is not None:
            asyncio.run_coroutine_threadsafe(self._bounce(duration), self._loop)

    def _run(self) -> None:
        self._loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._start_server())
        except BaseException as exc:  # noqa: BLE001 - reported to start()
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self._loop.run_forever()
        self._loop.close()

    async def _start_server(self) -> None:
        from pymodbus.server import ModbusTcpServer
        from pymodbus.simulator import DataType, SimData, SimDevice

        m = self.registers
        size = max(m.setpoint, m.measured, m.vent) + m.channels + 1
        device = SimDevice(
            id=self.unit,
            simdata=[SimData(address=0, count=size, values=0, datatype=DataType.REGISTERS)],
            action=self._action,
        )
        if self._modem is not None:
            from pymodbus.server import ModbusSerialServer

            rtu = ModbusSerialServer(device, port=self._modem.server_port, baudrate=self.baudrate)
            self._server = rtu
            await rtu.serve_forever(background=True)
        else:
            tcp = ModbusTcpServer(device, address=("127.0.0.1", self.port))
            self._server = tcp
            await tcp.serve_forever(background=True)
            # a listener's transport is the asyncio.Server (pymodbus annotates it as BaseTransport)
            self.port = tcp.transport.sockets[0].getsockname()[1]  # type: ignore[attr-defined]
        if self._watchdog_task is None:
            self._watchdog_task = asyncio.get_running_loop().create_task(self._watchdog())

    async def _watchdog(self) -> None:
        """Vent when no request has arrived for the link timeout (what a device should do, protocol section 7)."""
        while True:
            await asyncio.sleep(0.01)
            lt = self.link_timeout
            if lt > 0 and not self.bank.vented and time.monotonic() - self._last_valid > lt:
                self.bank.vent(watchdog=True)
                self.log.add(
                    fault="device_watchdog_vent", p=self.bank.pressures(), last_valid=self._last_valid, link_timeout=lt
                )

    async def _shutdown(self) -> None:
        if self._watchdog_task is not None:
            self._watchdog_task.cancel()
            self._watchdog_task = None
        await self._stop_server()

    async def _stop_server(self) -> None:
        if self._server is not None:
            await self._server.shutdown()
            self._server = None

    async def _bounce(self, duration: float) -> None:
        await self._stop_server()
        self.log.add(fault="disconnect", duration=duration)
        await asyncio.sleep(duration)
        await self._start_server()
        self.log.add(fault="reconnect", port=self.port)

    async def _action(
        self,
        function_code: int,
        start_address: int,
        address: int,
        count: int,
        registers: list[int],
        set_values: list[int] | list[bool] | None,
    ):
        from pymodbus.constants import ExcCodes

        now = time.monotonic()
        self._last_valid = now
        m = self.registers
        span = range(address, address + count)
        if set_values is None and function_code not in (3, 4, 23):
            return None  # the read-back of a write's echo
        if set_values is None:  # a read: refresh the measured registers first
            measured = self.bank.measure(now)
            for i, p in enumerate(measured):
                registers[m.measured + i - start_address] = min(max(int(round(p / m.scale)), 0), 0xFFFF)
            self.log.add(
                verb="GET",
                args=[],
                valid=True,
                p=self.bank.pressures(now),
                fc=function_code,
                address=address,
                count=count,
            )
            return None
        values = [int(v) for v in set_values]
        written = dict(zip(span, values))
        entry: dict[str, Any] = {"fc": function_code, "address": address, "values": values}
        if any(m.setpoint + i in written for i in range(m.channels)):
            counts = [written.get(m.setpoint + i, registers[m.setpoint + i - start_address]) for i in range(m.channels)]
            pressures = [c * m.scale for c in counts]
            if any(p > self.bank.spec.p_max for p in pressures):
                self.log.add(verb="SET", args=pressures, valid=False, error="over p_max", **entry)
                return ExcCodes.ILLEGAL_VALUE
            self.bank.command(pressures, now)
            if m.vent >= 0 and m.vent not in written:
                registers[m.vent - start_address] = 0
            self.log.add(verb="SET", args=pressures, valid=True, p=self.bank.pressures(now), **entry)
        if m.vent >= 0 and written.get(m.vent):
            self.bank.vent(now)
            self.log.add(verb="VENT", args=[], valid=True, p=self.bank.pressures(now), **entry)
        return None
