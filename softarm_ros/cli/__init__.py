"""The ``softarm`` command line: one console script, one module per subcommand.

Each subcommand module defines ``add_arguments(parser)`` and ``run(args) -> int``. The table below names every
subcommand with its one-line help; only the chosen subcommand's module is imported (so ``softarm --help`` and
each command start without loading the others). Every error the package raises on purpose
(:class:`softarm_ros.errors.SoftarmError`) becomes one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import importlib.util
import os
import sys

from ..errors import SoftarmError

# subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "statics": ("softarm_ros.cli.statics", "solve the static shape for given pressures and tip wrench"),
    "inverse": ("softarm_ros.cli.inverse", "the chamber pressures whose static tip is at a point"),
    "workspace": ("softarm_ros.cli.workspace", "the reachable tip set of the pressure cube (cached per arm)"),
    "simulate": ("softarm_ros.cli.simulate", "run a scenario in one process (no DDS)"),
    "bench": ("softarm_ros.cli.bench", "measure solver speed (JSON)"),
    "plot": ("softarm_ros.cli.plot", "draw the paper's panels for a run (MCAP or CSV)"),
    "animate": ("softarm_ros.cli.animate", "render the moving arm beside tip z and the pressures (GIF or MP4)"),
    "info": ("softarm_ros.cli.info", "summarise an MCAP recording (like ros2 bag info)"),
    "bag": ("softarm_ros.cli.bag", "recording tools (repair)"),
    "compare": ("softarm_ros.cli.compare", "re-simulate a recording and compare the tip trajectories"),
    "twin": ("softarm_ros.cli.twin", "run a recording through the twin: its residual, fitted parameters and faults"),
    "bringup": ("softarm_ros.cli.bringup", "start the ROS 2 graph for a scenario, one process per node"),
    "demo": ("softarm_ros.cli.demo", "the main job: the set-point scenario through the ROS graph"),
    "sweep": ("softarm_ros.cli.sweep", "run a scenario over a grid or random samples of parameters (Dask)"),
    "regulator-emulator": ("softarm_ros.cli.regulator_emulator", "emulate three pressure regulators"),
    "params": ("softarm_ros.cli.params", "list every parameter: range, unit, default (--markdown: docs/parameters.md)"),
    "calibrate": ("softarm_ros.cli.calibrate", "fit arm parameters to measured tip positions (CSV, MCAP)"),
    "register": ("softarm_ros.cli.register", "fit the capture frame to the arm's base and the marker's offset"),
    "table2": ("softarm_ros.cli.table2", "the paper's Table 2: Cosserat, constant curvature and experiment"),
}


def chosen_command(argv: list[str]) -> str | None:
    """The subcommand named in ``argv``: its first word that is not an option (``softarm`` itself has only -h)."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Build the argument parser: every present subcommand by name and help, the options of ``command`` only.

    Parameters
    ----------
    command:
        The subcommand whose module is imported and whose options are declared; the others get a bare parser
        (``softarm --help`` shows only their names and help). None: none.

    Returns
    -------
    The parser; a parsed ``command`` carries its module's ``run`` as ``_run``.
    """
    parser = argparse.ArgumentParser(prog="softarm", description="Pneumatic soft arm: Cosserat model and control")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (module_name, help_text) in COMMANDS.items():
        if importlib.util.find_spec(module_name) is None:
            continue  # not built yet in this version
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def _one_line(text: str) -> str:
    """Escape line breaks and other control characters (e.g. from a file name), so an error is one line."""
    return "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in text)


def _stdout_closed() -> int:
    """The reader of stdout went away (``softarm info FILE | head``): stop quietly, as Python's docs advise."""
    # Point stdout at /dev/null so that the interpreter's final flush does not raise BrokenPipeError again.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return 1


# A write that failed for want of room or a device (stdout on /dev/full, a full disk): one line, not a traceback.
_WRITE_FAILED = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO)


def _write_failed(command: str, exc: OSError) -> int:
    """Say in one line that the output could not be written; keep the interpreter's final flush quiet."""
    where = f" ({exc.filename})" if exc.filename else " (the standard output)"
    print(f"softarm {command}: error: cannot write the output{where}: {exc.strerror or exc}", file=sys.stderr)
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass
    return 2


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``softarm``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(chosen_command(argv))
    try:
        args = parser.parse_args(argv)  # --help into a closed pipe is caught as well
    except BrokenPipeError:
        return _stdout_closed()
    try:
        status = int(args._run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's shutdown
        return status
    except BrokenPipeError:
        return _stdout_closed()
    except SoftarmError as exc:
        print(f"softarm {args.command}: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"softarm {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        if exc.errno not in _WRITE_FAILED:
            raise
        return _write_failed(args.command, exc)


if __name__ == "__main__":
    sys.exit(main())
