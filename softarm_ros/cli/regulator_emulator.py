"""``softarm regulator-emulator``: three emulated pressure regulators on a pty (line protocol, or Modbus RTU with
``--modbus-rtu``) or behind Modbus TCP on 127.0.0.1 (``--modbus-port``).

Prints the port to open on stdout (the pty path, or ``127.0.0.1:PORT`` with ``--modbus-port``) and
runs until SIGINT or SIGTERM. SIGUSR1 disconnects it for ``--disconnect-for`` seconds (fault injection).
``--dead-time`` delays each set-point before it reaches the lag; ``--priority`` asks for SCHED_FIFO (beside a loop
that runs at it: docs/hil.md). ``python -m softarm_ros.cli.regulator_emulator`` runs it too (how ``softarm bringup``
starts it as a child process).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from ..errors import ConfigError
from ..hil.emulator import CommandLog, Faults, ModbusEmulator, RegulatorBank, RegulatorSpec, SerialEmulator
from ..hil.protocol import DEFAULT_LINK_TIMEOUT
from ..hil.transport import RegisterMap
from ..realtime import process_threads, set_realtime_priority

__all__ = ["add_arguments", "main", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument(
        "--modbus-port",
        type=int,
        default=None,
        metavar="N",
        help="serve Modbus TCP on 127.0.0.1:N instead of a pty (0: pick a free port)",
    )
    parser.add_argument(
        "--modbus-rtu",
        action="store_true",
        help="serve Modbus RTU on a pty (its port: --link PATH, required) instead of the line protocol",
    )
    parser.add_argument("--unit", type=int, default=1, help="Modbus unit (device) id (default 1)")
    parser.add_argument("--setpoint-register", type=int, default=0, help="first set-point holding register")
    parser.add_argument("--measured-register", type=int, default=16, help="first measured holding register")
    parser.add_argument("--vent-register", type=int, default=32, help="vent register (-1: none)")
    parser.add_argument("--scale", type=float, default=10.0, help="Modbus scaling, Pa per count (default 10)")
    parser.add_argument(
        "--link",
        default=None,
        metavar="PATH",
        help="keep a symlink at PATH pointing at the current pty (so clients can reconnect)",
    )
    parser.add_argument("--tau", type=float, default=0.04, help="first-order lag time constant, s (default 0.04)")
    parser.add_argument(
        "--dead-time",
        type=float,
        default=0.0,
        metavar="S",
        help="each set-point reaches the lag S seconds after it arrives (default 0: at once)",
    )
    parser.add_argument("--resolution", type=float, default=10.0, help="set-point resolution, Pa (default 10)")
    parser.add_argument("--deadband", type=float, default=0.0, help="valve deadband, Pa (default 0)")
    parser.add_argument("--p-max", type=float, default=300e3, help="maximum pressure, Pa (default 300e3)")
    parser.add_argument("--noise", type=float, default=0.0, help="sensor noise standard deviation, Pa")
    parser.add_argument("--seed", type=int, default=None, help="seed of the sensor noise")
    parser.add_argument("--drop-every", type=int, default=0, metavar="N", help="drop every N-th reply")
    parser.add_argument("--corrupt-every", type=int, default=0, metavar="N", help="corrupt every N-th reply's CRC")
    parser.add_argument(
        "--link-timeout",
        type=float,
        default=DEFAULT_LINK_TIMEOUT,
        metavar="S",
        help="vent by itself when no valid request arrives for S seconds (0: never; default "
        f"{DEFAULT_LINK_TIMEOUT:g}; the bridge sets it with LINK on the line protocol)",
    )
    parser.add_argument(
        "--offset",
        type=float,
        default=0.0,
        metavar="PA",
        help="calibration error: each regulator delivers (and reads) set-point + PA (default 0)",
    )
    parser.add_argument(
        "--disconnect-for",
        type=float,
        default=1.0,
        metavar="S",
        help="how long SIGUSR1 or --disconnect-after keep it disconnected (default 1 s)",
    )
    parser.add_argument(
        "--disconnect-after", type=float, default=None, metavar="S", help="disconnect once, S seconds after start"
    )
    parser.add_argument(
        "--log", default=None, metavar="FILE", help="append every command received to FILE (JSON lines)"
    )
    parser.add_argument(
        "--priority",
        type=int,
        default=0,
        metavar="P",
        help="SCHED_FIFO priority where permitted (1-99; 0, the default: normal scheduling)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the emulator until SIGINT/SIGTERM."""
    if args.tau < 0 or args.resolution < 0 or args.deadband < 0 or args.noise < 0 or args.p_max <= 0:
        raise ConfigError("--tau, --resolution, --deadband, --noise must be >= 0 and --p-max > 0")
    if not 0 <= args.dead_time <= 1:
        raise ConfigError(f"--dead-time {args.dead_time:g}: must be in [0, 1] s")
    if not 0 <= args.priority <= 99:
        raise ConfigError(f"--priority {args.priority}: must be in 0..99 (0: normal scheduling)")
    if not 0 <= args.link_timeout <= 60:
        raise ConfigError(f"--link-timeout {args.link_timeout:g}: must be in [0, 60] s (0: never vent by itself)")
    if not abs(args.offset) < args.p_max:
        raise ConfigError(f"--offset {args.offset:g}: must be within (-p_max, p_max) = ±{args.p_max:g} Pa")
    if args.modbus_port is not None and not 0 <= args.modbus_port <= 65535:
        raise ConfigError(f"--modbus-port {args.modbus_port}: must be in [0, 65535]")
    bank = RegulatorBank(
        RegulatorSpec(
            args.tau, args.resolution, args.deadband, args.p_max, args.noise, args.seed, args.offset, args.dead_time
        )
    )
    if args.priority:  # before the serving thread starts: it inherits the policy
        refused = set_realtime_priority(args.priority, process_threads())
        if refused:
            print(
                f"regulator-emulator: priority {args.priority}: SCHED_FIFO refused ({refused}); normal scheduling",
                file=sys.stderr,
            )
    log = CommandLog(args.log)
    stop = threading.Event()
    if args.modbus_rtu and (args.modbus_port is not None or not args.link):
        raise ConfigError("--modbus-rtu needs --link PATH (the port a client opens) and no --modbus-port")
    emu: ModbusEmulator | SerialEmulator
    if args.modbus_port is not None or args.modbus_rtu:
        registers = RegisterMap(args.setpoint_register, args.measured_register, args.vent_register, args.scale)
        emu = ModbusEmulator(
            bank,
            log,
            registers,
            port=args.modbus_port or 0,
            unit=args.unit,
            link_timeout=args.link_timeout,
            rtu_link=args.link if args.modbus_rtu else None,
        )
        emu.start()
        where = emu.path
    else:
        emu = SerialEmulator(bank, log, Faults(args.drop_every, args.corrupt_every, args.link_timeout), link=args.link)
        where = emu.start()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: emu.disconnect(args.disconnect_for))
    print(where, flush=True)
    try:
        if args.disconnect_after is not None and not stop.wait(args.disconnect_after):
            emu.disconnect(args.disconnect_for)
        while not stop.wait(0.2):
            pass
    finally:
        emu.stop()
        log.close()
    print("regulator-emulator: stopped", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``softarm regulator-emulator`` with ``argv`` (default: the command line's), as the ``softarm`` command does
    (its errors one line on stderr, exit status 2)."""
    from . import main as softarm_main

    return softarm_main(["regulator-emulator", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
