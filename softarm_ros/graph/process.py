"""A node as a supervised child process: its argv and environment, its log forwarded line by line, its stop
(SIGINT, then SIGTERM, then SIGKILL). No ROS import: the child is ``python -m softarm_ros.nodes.<name>`` (the
emulated chain's regulator emulator: ``python -m softarm_ros.cli.regulator_emulator``).
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import tempfile
import threading
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from ..rosenv import local_ros_env

if TYPE_CHECKING:  # annotations only
    from .params import RegulatorEmulation

__all__ = ["NodeProcess", "child_env", "emulator_command", "node_command"]

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


@dataclass
class NodeProcess:
    """A node running as a child process, its log forwarded line by line."""

    name: str
    argv: list[str]
    env: dict[str, str]
    echo: Callable[[str], None] | None = print
    keep: int = 200
    lines: deque[str] = field(default_factory=deque)
    proc: subprocess.Popen | None = None
    _thread: threading.Thread | None = None
    _seen: threading.Condition = field(default_factory=threading.Condition)

    def start(self) -> NodeProcess:
        """Start the process (own session: a terminal's Ctrl-C reaches bringup only)."""
        self.lines = deque(maxlen=self.keep)
        self.proc = subprocess.Popen(
            self.argv,
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            preexec_fn=_die_with_parent,
            text=True,
            bufsize=1,
            cwd=tempfile.gettempdir(),
        )
        self._thread = threading.Thread(target=self._pump, name=f"log-{self.name}", daemon=True)
        self._thread.start()
        return self

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for raw in self.proc.stdout:
            line = raw.rstrip("\n")
            with self._seen:
                self.lines.append(line)
                self._seen.notify_all()
            if self.echo is not None:
                self.echo(f"[{self.name}] {line}")

    def poll(self) -> int | None:
        """Return the exit status, or None while running."""
        return None if self.proc is None else self.proc.poll()

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL; return the exit status."""
        if self.proc is None:
            return None
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if self.proc.poll() is not None:
                break
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        if self._thread is not None:
            self._thread.join(2.0)
        return self.proc.poll()

    def tail(self, n: int) -> list[str]:
        """Return the last n log lines."""
        with self._seen:
            return list(self.lines)[-n:]


def node_command(name: str, params_file: Path, extra: Sequence[str] = ()) -> list[str]:
    """Return the argv of one node: ``python -m softarm_ros.nodes.<name> --ros-args --params-file F``."""
    return [sys.executable, "-m", f"softarm_ros.nodes.{name}", "--ros-args", "--params-file", str(params_file), *extra]


def emulator_command(emulation: RegulatorEmulation, link: Path, log: Path, priority: int = 0) -> list[str]:
    """Return the argv of the emulated chain's regulator emulator (``softarm regulator-emulator`` as a module).

    Parameters
    ----------
    emulation:
        Its lag, dead time and resolution (from ``regulator.*``).
    link:
        The symlink it keeps at its pty (the bridge's ``bridge.port``).
    log:
        Its JSON-lines command log (the run's status reads it).
    priority:
        SCHED_FIFO priority where permitted (0: normal scheduling).

    Returns
    -------
    The argv.
    """
    return [
        sys.executable,
        "-m",
        "softarm_ros.cli.regulator_emulator",
        "--link",
        str(link),
        "--log",
        str(log),
        *emulation.arguments(),
        "--priority",
        str(int(priority)),
    ]


def child_env(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """Return the environment for the nodes: loopback DDS and this run's domain, unbuffered, plain logs."""
    out = dict(os.environ if env is None else env)
    local_ros_env(out)
    out.update(PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0", RCUTILS_LOGGING_BUFFERED_STREAM="0")
    out.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return out
